"""A small learned per-pixel crack classifier: a filter bank and a tiny MLP.

The classical method (`segment.segment_cracks`) confuses mortar-joint shadows and
brick edges with cracks on masonry. Here a per-pixel classifier weighs a bank of
cheap filter responses instead of fixed thresholds:

- local darkness ``1 − I/B`` (smoothed and sharp background), black-hat at two sizes,
  intensity normalised by the local mean and spread at two scales;
- Hessian eigenvalues of the darkness at σ = 1, 2, 4 px (ridge strength and
  anisotropy, i.e. line-ness vs blob/edge-ness) and Sato's ridge response;
- context: the same darkness and ridge responses blurred at σ = 8 px, and the
  classical segmentation's mask (and its blurred density);
- the wall's pattern (what tells a crack from a mortar or formwork joint): the
  local ridge direction's alignment with the image's dominant direction and pair
  of directions, and straightness (the darkness along 41-px lines, best direction
  against the mean);

every response normalised by an image-level statistic, so that one model serves
photos of different exposure and texture. The model is an MLP with one hidden
layer (tanh), optionally followed by context stages (auto-context, Tu & Bai 2010):
each next MLP reads the bank and `context_features` of the previous probability map
(does the crack continue along a line, is that line ruler-straight over 61 px).
Trained by `overlays.cracks.train` with numpy only and shipped as a small ``.npz``
(`model/crack_mlp.npz`, one stage). Its probability map is thresholded with
hysteresis and short components are removed; the result is a `Segmentation` like
the classical one, so `crack_paths` (skeleton, longest path) works unchanged.

When the model file is absent, `load_model` warns and returns None, and callers
fall back to the classical method (`segment_auto`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, get_args

import cv2
import numpy as np
from skimage.feature import hessian_matrix, hessian_matrix_eigvals

from fortezza.errors import UserError
from overlays.cracks.cnn import CnnParams, load_cnn, segment_cnn
from overlays.cracks.segment import (
    Segmentation,
    SegmentParams,
    darkness,
    mask_from_probability,
    segment_cracks,
    to_gray01,
)

logger = logging.getLogger(__name__)

MODEL_PATH = Path(__file__).with_name("model") / "crack_mlp.npz"
"""The shipped model (written by `python -m overlays.cracks.train`)."""

HESSIAN_SIGMAS_PX = (1.0, 2.0, 4.0)


@dataclass(frozen=True, kw_only=True)
class LearnedParams:
    """Post-processing of the learned classifier's probability map."""

    high: float | None = None
    """Probability that seeds a crack (None: the model's, chosen on its training images)."""
    low: float | None = None
    """Probability to which a seeded crack extends (None: the model's)."""
    min_length_px: int = 20
    """Shortest component kept (bounding-box side), pixels."""
    classical: SegmentParams = field(default_factory=SegmentParams)
    """Parameters of the classical segmentation, one of the features."""


@dataclass(frozen=True, kw_only=True)
class CrackMLP:
    """One-hidden-layer perceptron over standardised features."""

    mean: np.ndarray
    """(F,) feature means (training set)."""
    std: np.ndarray
    """(F,) feature standard deviations."""
    w1: np.ndarray
    """(F, H) first-layer weights."""
    b1: np.ndarray
    """(H,)"""
    w2: np.ndarray
    """(H,) output weights."""
    b2: float
    high: float = 0.6
    """Hysteresis thresholds chosen at training (on training images)."""
    low: float = 0.35
    context: CrackMLP | None = None
    """Next stage (auto-context), or None: an MLP over the features followed by
    `context_features` of this stage's probability map, whose output replaces it
    (and may have a next stage in turn); its ``high``/``low`` are unused (the first
    stage's are)."""

    def predict(self, feats: np.ndarray) -> np.ndarray:
        """Crack probability for (N, F) features (this stage only: see `probability`)."""
        z = np.tanh(((feats - self.mean) / self.std) @ self.w1 + self.b1)
        return 1.0 / (1.0 + np.exp(-(z @ self.w2 + self.b2)))

    @property
    def n_features(self) -> int:
        """Filter-bank features the model reads (the first ones of `features`)."""
        return int(self.mean.size)

    def _arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        a = {"mean": self.mean, "std": self.std, "w1": self.w1, "b1": self.b1, "w2": self.w2,
             "b2": np.float32(self.b2), "high": np.float32(self.high), "low": np.float32(self.low)}  # fmt: skip
        out = {prefix + k: np.asarray(v) for k, v in a.items()}
        if self.context is not None:
            out.update(self.context._arrays(prefix + "ctx_"))
        return out

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **self._arrays())  # type: ignore[arg-type]
        tmp.replace(path)

    @classmethod
    def _from(cls, z: Any, prefix: str = "") -> CrackMLP:
        return cls(
            mean=z[prefix + "mean"], std=z[prefix + "std"], w1=z[prefix + "w1"],
            b1=z[prefix + "b1"], w2=z[prefix + "w2"], b2=float(z[prefix + "b2"]),
            high=float(z[prefix + "high"]), low=float(z[prefix + "low"]),
            context=cls._from(z, prefix + "ctx_") if prefix + "ctx_mean" in z else None,
        )  # fmt: skip

    @classmethod
    def load(cls, path: Path) -> CrackMLP:
        with np.load(path) as z:
            return cls._from(z)


def load_model(path: Path | None = None) -> CrackMLP | None:
    """The model at `path` (default `MODEL_PATH`), or None, with a warning (once per
    path), when the file is absent (classical fallback)."""
    return _load_cached(Path(path or MODEL_PATH))


@lru_cache(maxsize=4)
def _load_cached(path: Path) -> CrackMLP | None:
    if not path.is_file():
        logger.warning("no crack model at %s: the classical segmentation instead", path)
        return None
    return CrackMLP.load(path)


def _norm(x: np.ndarray, valid: np.ndarray | None, q: float = 99.0) -> np.ndarray:
    v = x if valid is None else x[valid]
    s = float(np.percentile(v, q)) if v.size else 1.0
    return x / max(s, 1e-4)


def features(
    image: np.ndarray, params: LearnedParams | None = None, *, exclude: np.ndarray | None = None
) -> tuple[np.ndarray, Segmentation]:
    """(H, W, F) float32 filter bank of `image`, and the classical segmentation."""
    p = params or LearnedParams()
    g = to_gray01(image)
    valid = None if exclude is None else ~exclude
    seg = segment_cracks(image, p.classical, exclude=exclude)
    c = seg.darkness
    sharp = darkness(g, p.classical.background_px, 0.0)
    fs = [c, _norm(c, valid), sharp, _norm(seg.ridge, valid), seg.ridge]
    for k in (7, 15):
        se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        fs.append(_norm(cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, se), valid))
    for s in (4.0, 12.0):
        mu = cv2.GaussianBlur(g, (0, 0), s)
        sd = np.sqrt(np.maximum(cv2.GaussianBlur(g * g, (0, 0), s) - mu * mu, 1e-6))
        fs.append(np.clip((g - mu) / (sd + 0.01), -6, 6))
    for s in HESSIAN_SIGMAS_PX:
        h = hessian_matrix(c, sigma=s, order="rc", use_gaussian_derivatives=False)
        l1, l2 = hessian_matrix_eigvals(h)  # l1 >= l2; bright ridge of c: l2 << 0
        ridge = np.maximum(-l2, 0) * s * s
        fs += [_norm(ridge, valid), (np.abs(l1) / (np.abs(l2) + 1e-4)).clip(0, 1)]
    fs.append(_norm(cv2.GaussianBlur(c, (0, 0), 8.0), valid))
    fs.append(_norm(cv2.GaussianBlur(seg.ridge, (0, 0), 8.0), valid))
    m = seg.mask.astype(np.float32)
    fs += [m, cv2.GaussianBlur(m, (0, 0), 3.0), cv2.GaussianBlur(m, (0, 0), 10.0)]
    fs += _pattern_features(c, valid)
    return np.stack([f.astype(np.float32) for f in fs], axis=-1), seg


def _pattern_features(c: np.ndarray, valid: np.ndarray | None) -> list[np.ndarray]:
    """What tells a crack from a joint or a formwork line: joints are straight and
    follow the wall's pattern (one or two dominant directions); cracks wander.

    - alignment of the local ridge direction (Hessian at σ = 2) with the image's
      dominant direction (doubled angles) and with its dominant pair of
      perpendicular directions (quadrupled angles), each times that dominance;
    - straightness: the darkness averaged along 41-px lines at 12 directions, the
      best direction's mean over the directions' mean, and that best mean itself.
    """
    h = hessian_matrix(c, sigma=2.0, order="rc", use_gaussian_derivatives=False)
    hrr, hrc, hcc = h
    l1, l2 = hessian_matrix_eigvals(h)
    strength = np.maximum(-l2, 0.0)
    theta = 0.5 * np.arctan2(2.0 * hrc, hrr - hcc)  # direction of largest curvature
    wgt = strength if valid is None else strength * valid
    out = []
    for k in (2, 4):
        z = np.sum(wgt * np.exp(1j * k * theta)) / max(float(np.sum(wgt)), 1e-9)
        dom, phase = float(np.abs(z)), float(np.angle(z))
        out.append((dom * np.cos(k * theta - phase)).astype(np.float32))
    r = _line_means(c, 20)
    best = r.max(axis=0)
    out.append(np.clip(best / (np.abs(r).mean(axis=0) + 1e-3), 0, 10))
    out.append(_norm(best, valid))
    return out


@lru_cache(maxsize=8)
def _line_kernels(half: int, n_dir: int = 12) -> tuple[np.ndarray, ...]:
    """Averaging kernels along straight lines of 2·half + 1 px at `n_dir` directions."""
    t = np.arange(-half, half + 1)
    out = []
    for i in range(n_dir):
        a = np.pi * i / n_dir
        kern = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
        kern[
            np.round(half + t * np.sin(a)).astype(int), np.round(half + t * np.cos(a)).astype(int)
        ] = 1.0
        out.append(kern / kern.sum())
    return tuple(out)


def _line_means(x: np.ndarray, half: int) -> np.ndarray:
    """(12, H, W) means of `x` along lines of 2·half + 1 px through each pixel."""
    return np.stack(
        [cv2.filter2D(x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT) for k in _line_kernels(half)]
    )


CONTEXT_LINE_HALVES_PX = (7, 15, 30)


def context_features(prob: np.ndarray) -> np.ndarray:
    """(H, W, 11) context of a first-stage crack probability map (auto-context): the
    map, blurred (σ = 2, 6 px) and its local maximum (5, 15 px), and its mean along
    15-, 31- and 61-px lines (best of 12 directions, and that best over the
    directions' mean): a crack continues, a speck does not; a joint is a long
    straight line, a crack wanders off any one direction."""
    p = prob.astype(np.float32)
    fs = [
        p,
        cv2.GaussianBlur(p, (0, 0), 2.0),
        cv2.GaussianBlur(p, (0, 0), 6.0),
        cv2.dilate(p, np.ones((5, 5), np.uint8)),
        cv2.dilate(p, np.ones((15, 15), np.uint8)),
    ]
    for half in CONTEXT_LINE_HALVES_PX:
        r = _line_means(p, half)
        best = r.max(axis=0)
        fs += [best, best / (r.mean(axis=0) + 0.02)]
    return np.stack(fs, axis=-1)


def probability(
    feats: np.ndarray, model: CrackMLP, *, exclude: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) crack probability of the (H, W, F) filter bank `feats` (`features`):
    the model's first stage, then each of its context stages."""
    h, w, nf = feats.shape
    if model.n_features > nf:
        raise UserError(
            f"the crack model wants {model.n_features} features, this code makes {nf}: retrain it"
        )
    # A model trained on an earlier feature bank uses its first features (new ones are appended).
    f = feats[..., : model.n_features].reshape(-1, model.n_features)
    prob = model.predict(f).reshape(h, w).astype(np.float32)
    if exclude is not None:
        prob[exclude] = 0.0
    stage = model.context
    while stage is not None:
        ctx = context_features(prob).reshape(h * w, -1)
        prob = stage.predict(np.concatenate([f, ctx], axis=1)).reshape(h, w).astype(np.float32)
        if exclude is not None:
            prob[exclude] = 0.0
        stage = stage.context
    return prob


def segment_learned(
    image: np.ndarray,
    model: CrackMLP,
    params: LearnedParams | None = None,
    *,
    exclude: np.ndarray | None = None,
) -> Segmentation:
    """Crack pixels of `image` by the learned classifier (hysteresis on its probability)."""
    p = params or LearnedParams()
    f, seg = features(image, p, exclude=exclude)
    prob = probability(f, model, exclude=exclude)
    high = model.high if p.high is None else p.high
    low = model.low if p.low is None else p.low
    return Segmentation(
        mask=mask_from_probability(prob, high, low, p.min_length_px),
        darkness=seg.darkness,
        ridge=prob,
        n_dropped_straight=seg.n_dropped_straight,
    )


SegmentMethod = Literal["auto", "cnn", "learned", "classical"]


def segment_auto(
    image: np.ndarray,
    *,
    method: str = "auto",
    params: LearnedParams | None = None,
    exclude: np.ndarray | None = None,
) -> Segmentation:
    """Segment `image` by `method` (`SegmentMethod`):

    - "auto" or "cnn": the convolutional network (`cnn.segment_cnn`, the best on the
      held-out real images) when its file and onnxruntime are present;
    - "learned": the per-pixel MLP of this module when its file is present;
    - else, and for "classical", the classical ridge method (with a warning, once,
      when a model file or onnxruntime is missing).
    """
    if method not in get_args(SegmentMethod):
        raise UserError(f"unknown segmentation method {method!r}: one of {get_args(SegmentMethod)}")
    p = params or LearnedParams()
    if method in ("auto", "cnn"):
        net = load_cnn()  # warns when absent
        if net is not None:
            return segment_cnn(
                image, net, CnnParams(min_length_px=p.min_length_px), exclude=exclude
            )
    model = load_model() if method == "learned" else None  # warns when absent
    if model is None:
        return segment_cracks(image, p.classical, exclude=exclude)
    return segment_learned(image, model, p, exclude=exclude)


def model_file(method: str = "auto") -> Path | None:
    """The model file `segment_auto(method=method)` segments with (None: the classical
    method), for fingerprints: a new model re-segments."""
    if method in ("auto", "cnn"):
        net = load_cnn()
        if net is not None:
            return net.path
    if method == "learned" and load_model() is not None:
        return MODEL_PATH
    return None


def method_name(method: str = "auto") -> str:
    """What `segment_auto(method=method)` segments with, for records:
    "cnn (crack_unet.onnx)", "learned (crack_mlp.npz)" or "classical"."""
    if method in ("auto", "cnn"):
        net = load_cnn()
        if net is not None:
            return f"cnn ({net.path.name})"
    if method == "learned" and load_model() is not None:
        return f"learned ({MODEL_PATH.name})"
    return "classical"
