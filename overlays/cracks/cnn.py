"""A small convolutional crack segmenter (U-Net-like), run with onnxruntime.

The per-pixel classifiers (`segment.segment_cracks`, `learned.segment_learned`) judge
a pixel by filters of fixed size around it; what tells a crack from a formwork or
mortar joint is the wall's pattern over tens of pixels (a joint is straight, long and
repeats; a crack wanders). Here an encoder–decoder network (`UNET_CHANNELS` per level,
three 2× downsamplings, a dilated bottleneck: ~100 px receptive field, 96 k
parameters) reads two channels per pixel (`cnn_inputs`):

- the grey value normalised by its local mean and spread (σ = `LOCAL_SIGMA_PX`), so
  exposure, tone curve and shading drop out;
- the local darkness ``1 − I/B`` against the grey-closing background of the
  classical method (`segment.darkness`);

and gives a crack probability per pixel. Hysteresis on it (the thresholds chosen at
training, on training images, are stored in the model file) and removal of short
components give a `Segmentation` like the other methods.

Trained by `overlays.cracks.train_cnn` (PyTorch, training only) and shipped as ONNX
(`model/crack_unet.onnx`, under 1 MB); running it needs onnxruntime only. Large photos
run in overlapping tiles (`CnnParams.tile_px`). When the model file or onnxruntime is
missing, `load_cnn` warns and returns None and `learned.segment_auto` falls back to
the classical method.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.errors import UserError
from overlays.cracks.segment import (
    Segmentation,
    SegmentParams,
    darkness,
    mask_from_probability,
    to_gray01,
)

logger = logging.getLogger(__name__)

CNN_PATH = Path(__file__).with_name("model") / "crack_unet.onnx"
"""The shipped network (written by `python -m overlays.cracks.train_cnn`)."""

UNET_CHANNELS = (8, 16, 32, 48)
"""Channels at full, 1/2, 1/4 and 1/8 resolution."""
DOWNSAMPLE = 8
"""The network's input sides must be multiples of this (three 2× poolings)."""
LOCAL_SIGMA_PX = 12.0
"""σ of the local mean and spread that normalise the grey value, pixels."""
N_INPUTS = 2


def cnn_inputs(gray01: np.ndarray) -> np.ndarray:
    """(2, H, W) float32 network input of a (H, W) grey image in [0, 1]: the grey value
    normalised by its local mean and spread, and the local darkness 1 − I/B."""
    g = gray01.astype(np.float32)
    mu = cv2.GaussianBlur(g, (0, 0), LOCAL_SIGMA_PX)
    sd = np.sqrt(np.maximum(cv2.GaussianBlur(g * g, (0, 0), LOCAL_SIGMA_PX) - mu * mu, 0.0))
    z = np.clip((g - mu) / (sd + 0.02), -5.0, 5.0) / 2.0
    p = SegmentParams()
    c = darkness(g, p.background_px, p.background_blur_px) * 4.0
    return np.stack([z, c]).astype(np.float32)


@dataclass(frozen=True, kw_only=True)
class CnnParams:
    """Post-processing and tiling of the network's probability map."""

    high: float | None = None
    """Probability that seeds a crack (None: the model's, chosen on its training images)."""
    low: float | None = None
    """Probability to which a seeded crack extends (None: the model's)."""
    min_length_px: int = 20
    """Shortest component kept (bounding-box side), pixels."""
    tile_px: int = 1024
    """Side of the tiles a large image is run in, pixels (a multiple of `DOWNSAMPLE`)."""
    margin_px: int = 64
    """Overlap of the tiles: each keeps its centre, `margin_px` from its border."""


@dataclass(frozen=True)
class CrackCNN:
    """An onnxruntime session of the network and its training-time thresholds."""

    session: Any
    """onnxruntime.InferenceSession: input (1, 2, H, W), output (1, 1, H, W) logits."""
    high: float
    low: float
    path: Path


def load_cnn(path: Path | None = None) -> CrackCNN | None:
    """The network at `path` (default `CNN_PATH`), or None, with a warning (once per
    path), when the file or onnxruntime is missing (classical fallback)."""
    return _load_cached(Path(path or CNN_PATH))


@lru_cache(maxsize=4)
def _load_cached(path: Path) -> CrackCNN | None:
    if not path.is_file():
        logger.warning("no crack network at %s: the classical segmentation instead", path)
        return None
    try:
        import onnxruntime as ort
    except ImportError:
        logger.warning("onnxruntime is not installed: the classical crack segmentation instead")
        return None
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own, untyped errors
        raise UserError(f"the crack network {path} does not load ({e}): reinstall it") from e
    meta = sess.get_modelmeta().custom_metadata_map
    try:
        th = json.loads(meta["thresholds"])
        high, low = float(th["high"]), float(th["low"])
    except (KeyError, ValueError, TypeError) as e:
        raise UserError(f"the crack network {path} has no thresholds in its metadata") from e
    return CrackCNN(session=sess, high=high, low=low, path=path)


def _run(model: CrackCNN, x: np.ndarray) -> np.ndarray:
    """(H, W) logits of a (2, H, W) input, H and W multiples of `DOWNSAMPLE`."""
    name = model.session.get_inputs()[0].name
    out = model.session.run(None, {name: x[None]})[0]
    return np.asarray(out[0, 0], np.float32)


def probability(image: np.ndarray, model: CrackCNN, params: CnnParams | None = None) -> np.ndarray:
    """(H, W) float32 crack probability of `image` (uint8 grey/BGR or float grey in
    [0, 1]); images larger than a tile run in overlapping tiles."""
    p = params or CnnParams()
    if p.tile_px % DOWNSAMPLE or p.tile_px <= 2 * p.margin_px:
        raise UserError(
            f"tile_px {p.tile_px} must be a multiple of {DOWNSAMPLE} above 2 × margin_px"
        )
    x = cnn_inputs(to_gray01(image))
    _, h0, w0 = x.shape
    # padded once, so that the tiles see the same borders as the whole image would
    x = np.pad(x, ((0, 0), (0, -h0 % DOWNSAMPLE), (0, -w0 % DOWNSAMPLE)), mode="reflect")
    _, h, w = x.shape
    if max(h, w) <= p.tile_px:
        logit = _run(model, x)
    else:
        logit = np.zeros((h, w), np.float32)
        step = p.tile_px - 2 * p.margin_px
        for y0 in range(0, h, step):
            for x0 in range(0, w, step):
                ty0, tx0 = max(y0 - p.margin_px, 0), max(x0 - p.margin_px, 0)
                ty1, tx1 = min(ty0 + p.tile_px, h), min(tx0 + p.tile_px, w)
                ty0, tx0 = max(ty1 - p.tile_px, 0), max(tx1 - p.tile_px, 0)
                t = _run(model, x[:, ty0:ty1, tx0:tx1])
                y1, x1 = min(y0 + step, h), min(x0 + step, w)
                logit[y0:y1, x0:x1] = t[y0 - ty0 : y1 - ty0, x0 - tx0 : x1 - tx0]
    return (1.0 / (1.0 + np.exp(-logit[:h0, :w0]))).astype(np.float32)


def segment_cnn(
    image: np.ndarray,
    model: CrackCNN,
    params: CnnParams | None = None,
    *,
    exclude: np.ndarray | None = None,
) -> Segmentation:
    """Crack pixels of `image` by the network (hysteresis on its probability).

    exclude: optional (H, W) bool, pixels never taken as crack (the marker)."""
    p = params or CnnParams()
    prob = probability(image, model, p)
    if exclude is not None:
        prob[exclude] = 0.0
    high = model.high if p.high is None else p.high
    low = model.low if p.low is None else p.low
    mask = mask_from_probability(prob, high, low, p.min_length_px)
    sp = SegmentParams()
    c = darkness(to_gray01(image), sp.background_px, sp.background_blur_px)
    return Segmentation(mask=mask, darkness=c, ridge=prob)
