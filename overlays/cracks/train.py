"""Train the learned crack classifier (`learned.CrackMLP`) on real crack images.

    python -m overlays.cracks.train [--data DIR] [--out PATH] [--cache DIR]

Data: masonry_cracks (240 brick/stone patches, 224×224), crackforest (118
concrete images with masks, 480×320) and uav75 (60 drone photos 512×512 of
concrete with formwork joints; its planking label is sampled as non-crack) from the
shared data folder (``--data``, else
``$FORTEZZA_SHARED_DATA``, else ``../shared/data`` beside the repository).

**Split, by image, deterministic**: an image is for training when the first byte of
the SHA-1 of its file name (e.g. ``a_0_10.png``, ``001.png``) is below 128, else it
is held out (`is_training`); uav75 keeps its own train_/val_ split. About half of
each set trains (50 of uav75's 60); the rest is used only for evaluation (`bench/cracks.py`, `tests/overlays/cracks/test_learned.py`).

The training images are split again (`is_tuning`, a second hash): about a quarter
only choose the hysteresis thresholds and the number of stages; the rest fit.

Training: per fit image, up to 500 crack pixels and as many non-crack pixels — a
third among the classical method's false positives (the hard cases: joint shadows,
brick edges), a third on the distractor label, the rest elsewhere —; pixels within
2 px of a true crack but outside it carry no label (the evaluation tolerates them
either way). One model for all sets: each set is weighted equally. A cascade of
one-hidden-layer MLPs (tanh, cross-entropy, Adam, a fixed seed) is fitted with
numpy (`train`). Takes 3.5 min of CPU (``--cache DIR`` keeps the filter banks,
a third of it, between runs).

The shipped `model/crack_mlp.npz` is still the one-stage model this script made at
commit 28102f9 (600 samples per image, 24 hidden units, thresholds on the training
images): the cascade it makes now (`model/crack_mlp_cascade.npz`, made with
``--out overlays/cracks/model/crack_mlp_cascade.npz``) is not better on the held-out
images (docs/cracks.md). Mind ``--out``: the default replaces the shipped model.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from fortezza.errors import UserError
from overlays.cracks.learned import (
    MODEL_PATH,
    CrackMLP,
    LearnedParams,
    context_features,
    features,
    probability,
)
from overlays.cracks.segment import mask_from_probability

logger = logging.getLogger(__name__)

TOL_PX = 2
DISTRACTOR_LABEL = 204  # uav75: planking pattern
SAMPLES_PER_IMAGE = 1000
"""Pixels sampled per training image, half of them crack."""
HIDDEN = 32
"""Hidden units of each stage's MLP."""
N_STAGES = 3
"""Most stages tried (auto-context); the number kept is the best on the tuning images."""
PRIOR_POWER = 0.0
"""Samples weigh (stratum size / samples) ** PRIOR_POWER: 1 keeps each image's real
crack prior in the probabilities, 0 balances crack and non-crack (chosen on the
tuning images: the real prior starves uav75's sparse, faint cracks)."""


def default_data_dir() -> Path:
    env = os.environ.get("FORTEZZA_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"


def is_training(name: str) -> bool:
    """Whether the image named `name` (file name, no folder) is in the training half."""
    return hashlib.sha1(name.encode()).digest()[0] < 128


def real_sets(data: Path | None = None) -> dict[str, list[tuple[Path, Path]]]:
    """(image, mask) pairs of each real set present under `data`."""
    data = data or default_data_dir()
    out = {}
    m = data / "masonry_cracks" / "dataset"
    if m.is_dir():
        imgs = sorted((m / "crack_detection_224_images").glob("*.png"))
        out["masonry_cracks"] = [(p, m / "crack_detection_224_masks" / p.name) for p in imgs]
    c = data / "crackforest"
    if c.is_dir():
        masks = sorted((c / "masks_png_derived").glob("*.png"))
        out["crackforest"] = [(c / "image" / f"{p.stem}.jpg", p) for p in masks]
    u = data / "uav75"
    if u.is_dir():
        out["uav75"] = [
            (p, u / f"{part}_lab" / f"{p.stem}.png")
            for part in ("train", "val")
            for p in sorted((u / f"{part}_img").glob("*.jpg"))
        ]
    return out


def _pair_is_training(image: Path) -> bool:
    """uav75 keeps its own split (train_img/ trains, val_img/ is held out); the other
    sets are split by `is_training` on the file name."""
    if image.parent.name in ("train_img", "val_img"):
        return image.parent.name == "train_img"
    return is_training(image.name)


def split(pairs: list[tuple[Path, Path]], *, training: bool) -> list[tuple[Path, Path]]:
    return [(a, b) for a, b in pairs if _pair_is_training(a) == training]


def load_labels(pair: tuple[Path, Path]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(BGR image, crack mask, distractor mask): uav75's label 204 (formwork
    planking) is a distractor, not a crack; the other sets have none."""
    img = cv2.imread(str(pair[0]), cv2.IMREAD_COLOR)
    lab = cv2.imread(str(pair[1]), cv2.IMREAD_GRAYSCALE)
    if img is None or lab is None:
        raise UserError(f"unreadable training pair {pair[0]} / {pair[1]}")
    distractor = lab == DISTRACTOR_LABEL
    return img, (lab > 127) & ~distractor, distractor


def load_pair(pair: tuple[Path, Path]) -> tuple[np.ndarray, np.ndarray]:
    img, gt, _ = load_labels(pair)
    return img, gt


def f1_tolerant(preds, gts, tol_px: int = TOL_PX) -> tuple[float, float, float]:
    """Dataset-wide precision, recall, F1 with a `tol_px` boundary tolerance."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tol_px + 1, 2 * tol_px + 1))
    tp_p = n_p = tp_g = n_g = 0
    for p, g in zip(preds, gts, strict=True):
        gd = cv2.dilate(g.astype(np.uint8), k) > 0
        pd = cv2.dilate(p.astype(np.uint8), k) > 0
        tp_p += int(np.count_nonzero(p & gd))
        n_p += int(np.count_nonzero(p))
        tp_g += int(np.count_nonzero(g & pd))
        n_g += int(np.count_nonzero(g))
    prec = tp_p / max(n_p, 1)
    rec = tp_g / max(n_g, 1)
    return prec, rec, 2 * prec * rec / max(prec + rec, 1e-12)


def _sample(
    feats: np.ndarray,
    gt: np.ndarray,
    cls: np.ndarray,
    distractor: np.ndarray | None,
    rng: np.random.Generator,
    n: int = SAMPLES_PER_IMAGE // 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features, label, weight) of up to `n` crack pixels and `n` non-crack ones: a
    third (half without a distractor label) among the classical method's false
    positives `cls`, a third on the distractor (e.g. formwork joints), the rest among
    the other pixels. Each sample weighs (stratum size / samples) ** `PRIOR_POWER`."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * TOL_PX + 1, 2 * TOL_PX + 1))
    band = cv2.dilate(gt.astype(np.uint8), k) > 0
    dis = np.zeros_like(gt) if distractor is None else distractor
    pos = np.flatnonzero(gt)
    hard = np.flatnonzero(cls & ~band)
    on_dis = np.flatnonzero(dis & ~band & ~cls)
    rest = np.flatnonzero(~band & ~cls & ~dis)
    n_dis = min(n // 3, len(on_dis))
    n_hard = min(n // 3 if n_dis else n // 2, len(hard))
    idx, ys, ws = [], [], []
    for pool, m, label in (
        (pos, min(n, len(pos)), 1.0),
        (hard, n_hard, 0.0),
        (on_dis, n_dis, 0.0),
        (rest, min(n - n_hard - n_dis, len(rest)), 0.0),
    ):
        if m > 0:
            idx.append(rng.choice(pool, m, replace=False))
            ys.append(np.full(m, label))
            ws.append(np.full(m, (len(pool) / m) ** PRIOR_POWER))
    flat = feats.reshape(-1, feats.shape[-1])
    i = np.concatenate(idx)
    return flat[i].astype(np.float32), np.concatenate(ys), np.concatenate(ws)


def fit_mlp(x, y, w, *, hidden: int = 24, epochs: int = 60, seed: int = 0) -> CrackMLP:
    """Weighted cross-entropy, Adam, minibatches of 1024, a fixed seed."""
    rng = np.random.default_rng(seed)
    mean, std = x.mean(0), x.std(0) + 1e-6
    xs = ((x - mean) / std).astype(np.float64)
    nf = x.shape[1]
    params = [
        rng.normal(0, 1 / np.sqrt(nf), (nf, hidden)),
        np.zeros(hidden),
        rng.normal(0, 1 / np.sqrt(hidden), hidden),
        np.zeros(1),
    ]
    m1 = [np.zeros_like(q) for q in params]
    m2 = [np.zeros_like(q) for q in params]
    lr, b1, b2, t, l2 = 3e-3, 0.9, 0.999, 0, 1e-4
    for ep in range(epochs):
        order = rng.permutation(len(xs))
        loss = 0.0
        for s in range(0, len(order), 1024):
            b = order[s : s + 1024]
            xb, yb, wb = xs[b], y[b], w[b]
            z = np.tanh(xb @ params[0] + params[1])
            logit = z @ params[2] + params[3][0]
            pr = 1 / (1 + np.exp(-logit))
            loss += float(np.sum(wb * (np.logaddexp(0, logit) - yb * logit)))
            d = wb * (pr - yb) / wb.sum()
            gz = np.outer(d, params[2]) * (1 - z * z)
            grads = [xb.T @ gz + l2 * params[0], gz.sum(0), z.T @ d + l2 * params[2], [d.sum()]]
            t += 1
            for i, gr in enumerate(grads):
                m1[i] = b1 * m1[i] + (1 - b1) * np.asarray(gr)
                m2[i] = b2 * m2[i] + (1 - b2) * np.asarray(gr) ** 2
                params[i] -= lr * (m1[i] / (1 - b1**t)) / (np.sqrt(m2[i] / (1 - b2**t)) + 1e-8)
        if ep % 10 == 0 or ep == epochs - 1:
            logger.info("epoch %d: loss %.4f", ep, loss / w.sum())
        if ep == epochs * 2 // 3:
            lr /= 3
    return CrackMLP(
        mean=mean.astype(np.float32), std=std.astype(np.float32),
        w1=params[0].astype(np.float32), b1=params[1].astype(np.float32),
        w2=params[2].astype(np.float32), b2=float(params[3][0]),
    )  # fmt: skip


HIGHS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.998)
LOWS_REL = (0.5, 0.7, 0.85, 1.0)


def choose_thresholds(
    probs: dict[str, list[np.ndarray]], gts: dict[str, list[np.ndarray]], min_length_px: int
) -> tuple[float, float]:
    """(high, low) hysteresis thresholds with the best min + mean F1 over the sets."""
    best, best_f = (0.5, 0.5), -1.0
    for high in HIGHS:
        for low_rel in LOWS_REL:
            low = round(high * low_rel, 4)
            fs = [
                f1_tolerant(
                    [mask_from_probability(pr, high, low, min_length_px) for pr in probs[name]],
                    gts[name],
                )[2]
                for name in probs
            ]
            logger.debug("high %.3f low %.3f: F1 %s", high, low, [round(v, 3) for v in fs])
            if min(fs) + float(np.mean(fs)) > best_f:
                best, best_f = (high, low), min(fs) + float(np.mean(fs))
    return best


def is_tuning(name: str) -> bool:
    """Whether the training image `name` only chooses the thresholds (about a quarter
    of the training images, by a second hash: the validation split carved from the
    training half)."""
    return hashlib.sha1(f"tune:{name}".encode()).digest()[0] < 64


def _fold(name: str) -> int:
    return hashlib.sha1(f"fold:{name}".encode()).digest()[0] % 2


@dataclasses.dataclass
class _Image:
    name: str
    feats: np.ndarray
    """(H, W, F) float16 filter bank."""
    gt: np.ndarray
    cls: np.ndarray
    distractor: np.ndarray


def _load_features(
    set_name: str, pair: tuple[Path, Path], params: LearnedParams, cache: Path | None
) -> _Image:
    """The image's filter bank (from `cache` when it holds it), labels, classical mask."""
    name = f"{pair[0].parent.name}/{pair[0].name}"
    hit = cache / f"{set_name}__{pair[0].parent.name}__{pair[0].stem}.npz" if cache else None
    img, gt, dis = load_labels(pair)
    if hit is not None and hit.is_file():
        with np.load(hit) as z:
            return _Image(name, z["x"], gt, z["cls"], dis)
    f, seg = features(img, params)
    out = _Image(name, f.astype(np.float16), gt, seg.mask, dis)
    if hit is not None:
        hit.parent.mkdir(parents=True, exist_ok=True)
        np.savez(hit, x=out.feats, cls=out.cls)
    return out


def _training_set(
    images: dict[str, list[_Image]],
    rng: np.random.Generator,
    extra: Callable[[_Image], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of every image, each set weighing the same in total."""
    xs, ys, ws = [], [], []
    for imgs in images.values():
        wset = []
        for im in imgs:
            f = im.feats if extra is None else np.concatenate([im.feats, extra(im)], axis=-1)
            x, y, w = _sample(f, im.gt, im.cls, im.distractor, rng)
            xs.append(x)
            ys.append(y)
            wset.append(w)
        total = sum(float(w.sum()) for w in wset)
        ws += [w / total for w in wset]
    w = np.concatenate(ws)
    return np.concatenate(xs), np.concatenate(ys), w / w.mean()


def train(
    data: Path | None = None, out: Path = MODEL_PATH, *, seed: int = 0, cache: Path | None = None
) -> CrackMLP:
    """Fit the cascade on the training images minus the tuning ones, choose its
    number of stages and thresholds on the tuning ones, save it to `out`.

    Stage 1: an MLP over `features`. Each next stage (auto-context): an MLP over the
    features and `context_features` of the stage before's probability, trained on
    out-of-fold maps of that stage (two folds by image), as it will see them on new
    images. Up to `N_STAGES`; the number kept is the best on the tuning images.
    """
    sets = real_sets(data)
    if not sets:
        raise SystemExit(f"no training data under {data or default_data_dir()}")
    rng = np.random.default_rng(seed)
    params = LearnedParams()
    t0 = time.perf_counter()
    fit: dict[str, list[_Image]] = {}
    tune: dict[str, list[_Image]] = {}
    for name, pairs in sets.items():
        tr = split(pairs, training=True)
        fit[name] = [_load_features(name, p, params, cache) for p in tr if not is_tuning(p[0].name)]
        tune[name] = [_load_features(name, p, params, cache) for p in tr if is_tuning(p[0].name)]
        logger.info("%s: %d training images of %d (%d fit, %d choose the thresholds) (%.0f s)",
                    name, len(tr), len(pairs), len(fit[name]), len(tune[name]),
                    time.perf_counter() - t0)  # fmt: skip
    gts = {n: [im.gt for im in ims] for n, ims in tune.items()}
    chain: list[CrackMLP] = []
    prev: dict[str, np.ndarray] = {}  # out-of-fold probability of the last stage, by image
    best: tuple[float, CrackMLP] | None = None
    for stage in range(1, N_STAGES + 1):
        extra = (lambda im, prev=prev: context_features(prev[im.name])) if chain else None
        x, y, w = _training_set(fit, rng, extra)
        chain.append(fit_mlp(x, y, w, hidden=HIDDEN, seed=seed))
        model = _nest(chain)
        probs = {n: [probability(im.feats.astype(np.float32), model) for im in ims] for n, ims in tune.items()}  # fmt: skip
        high, low = choose_thresholds(probs, gts, params.min_length_px)
        fs = [f1_tolerant([mask_from_probability(p, high, low, params.min_length_px) for p in probs[n]], gts[n])[2] for n in probs]  # fmt: skip
        score = min(fs) + float(np.mean(fs))
        logger.info("%d stage(s), %d samples of %d features: tuning images' F1 %s at %.3f/%.3f (%.0f s)",
                    stage, len(y), x.shape[1], {n: round(f, 3) for n, f in zip(probs, fs, strict=True)},
                    high, low, time.perf_counter() - t0)  # fmt: skip
        if best is None or score > best[0]:
            best = (score, dataclasses.replace(model, high=high, low=low))
        if stage == N_STAGES:
            break
        # The next stage learns from this stage's maps as it will meet them on new
        # images: each fit image's map comes from this stage refitted without its fold.
        nxt: dict[str, np.ndarray] = {}
        for k in (0, 1):
            part = {n: [im for im in ims if _fold(im.name) != k] for n, ims in fit.items()}
            mk = fit_mlp(*_training_set(part, rng, extra), hidden=HIDDEN, seed=seed)
            for ims in fit.values():
                for im in ims:
                    if _fold(im.name) == k:
                        f = im.feats.astype(np.float32)
                        if extra is not None:
                            f = np.concatenate([f, extra(im)], axis=-1)
                        nxt[im.name] = mk.predict(f.reshape(-1, f.shape[-1])).reshape(im.gt.shape)
        prev = nxt
    assert best is not None
    model = best[1]
    model.save(out)
    n = 1 + sum(1 for _ in _stages(model.context))
    logger.info("kept %d stage(s), thresholds %.3f/%.3f; saved %s (%.0f s)",
                n, model.high, model.low, out, time.perf_counter() - t0)  # fmt: skip
    return model


def _nest(chain: list[CrackMLP]) -> CrackMLP:
    """The stages as one model (each the `context` of the one before)."""
    model = chain[-1]
    for m in reversed(chain[:-1]):
        model = dataclasses.replace(m, context=model)
    return model


def _stages(m: CrackMLP | None) -> Iterator[CrackMLP]:
    while m is not None:
        yield m
        m = m.context


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder")
    ap.add_argument("--out", type=Path, default=MODEL_PATH, help="model file (.npz)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder keeping each image's filter bank between runs")  # fmt: skip
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    train(a.data, a.out, cache=a.cache)


if __name__ == "__main__":
    main()
