"""Train the learned crack classifier (`learned.CrackMLP`) on real crack images.

    python -m overlays.cracks.train [--data DIR] [--out PATH]

Data: masonry_cracks (240 brick/stone patches, 224×224), crackforest (118
concrete images with masks, 480×320) and uav75 (60 drone photos 512×512 of
concrete with formwork joints; its planking label is sampled as non-crack) from the
shared data folder (``--data``, else
``$FORTEZZA_SHARED_DATA``, else ``../shared/data`` beside the repository).

**Split, by image, deterministic**: an image is for training when the first byte of
the SHA-1 of its file name (e.g. ``a_0_10.png``, ``001.png``) is below 128, else it
is held out (`is_training`); uav75 keeps its own train_/val_ split. About half of
each set trains (50 of uav75's 60); the rest is used only for evaluation (`bench/cracks.py`, `tests/overlays/cracks/test_learned.py`).

Training: per training image, every crack pixel (up to a cap) and as many non-crack
pixels — half drawn at random, half among the classical method's false positives
(the hard cases: joint shadows, brick edges) —; pixels within 2 px of a true crack
but outside it carry no label (the evaluation tolerates them either way). One
model for both sets: each set is weighted equally. A one-hidden-layer MLP (tanh,
cross-entropy, Adam, a fixed seed) is fitted with numpy; the hysteresis thresholds
are then chosen on the *training* images (best pooled F1 over both sets). Takes
a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import logging
import os
import time
from pathlib import Path

import cv2
import numpy as np
from skimage.filters import apply_hysteresis_threshold

from fortezza.errors import UserError
from overlays.cracks.learned import MODEL_PATH, CrackMLP, LearnedParams, features, segment_learned

logger = logging.getLogger(__name__)

TOL_PX = 2
DISTRACTOR_LABEL = 204  # uav75: planking pattern
SAMPLES_PER_IMAGE = 600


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


def sample_image(img, gt, rng, params: LearnedParams, distractor: np.ndarray | None = None):
    """Features of up to SAMPLES_PER_IMAGE/2 crack pixels and as many non-crack ones:
    a third (half when there is no distractor label) among the classical method's
    false positives, a third on the distractor (e.g. formwork joints), the rest at
    random."""
    f, seg = features(img, params)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * TOL_PX + 1, 2 * TOL_PX + 1))
    band = cv2.dilate(gt.astype(np.uint8), k) > 0
    pos = np.flatnonzero(gt)
    neg_all = np.flatnonzero(~band)
    hard = np.flatnonzero(seg.mask & ~band)
    dis = np.flatnonzero(distractor & ~band) if distractor is not None else hard[:0]
    n = SAMPLES_PER_IMAGE // 2
    pos = rng.choice(pos, min(n, len(pos)), replace=False) if len(pos) else pos
    n_dis = min(n // 3, len(dis))
    n_hard = min(n // 3 if n_dis else n // 2, len(hard))
    neg = np.concatenate([
        rng.choice(hard, n_hard, replace=False) if n_hard else hard[:0],
        rng.choice(dis, n_dis, replace=False) if n_dis else dis[:0],
        rng.choice(neg_all, n - n_hard - n_dis, replace=False),
    ])  # fmt: skip
    idx = np.concatenate([pos, neg])
    y = np.concatenate([np.ones(len(pos)), np.zeros(len(neg))])
    return f.reshape(-1, f.shape[-1])[idx], y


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


def _post(prob: np.ndarray, high: float, low: float, min_length_px: int) -> np.ndarray:
    m = apply_hysteresis_threshold(prob, low, high)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) >= (
        min_length_px
    )
    return keep[lab]


def choose_thresholds(model, train_imgs, params: LearnedParams) -> LearnedParams:
    """Hysteresis thresholds with the best (min + mean) F1 over the sets, on training
    images. (Training is balanced, so the probabilities overstate the crack prior and
    the best thresholds are high.)"""
    probs = {
        name: [segment_learned(im, model, params).ridge for im in imgs]
        for name, (imgs, _) in train_imgs.items()
    }
    best, best_f = params, -1.0
    for high in (0.8, 0.9, 0.95, 0.97, 0.98, 0.99):
        for low_rel in (0.8, 0.9, 1.0):
            low = round(high * low_rel, 4)
            fs = []
            for name, (_, gts) in train_imgs.items():
                pred = [_post(pr, high, low, params.min_length_px) for pr in probs[name]]
                fs.append(f1_tolerant(pred, gts)[2])
            logger.info("high %.2f low %.3f: F1 %s", high, low, [round(v, 3) for v in fs])
            if min(fs) + np.mean(fs) > best_f:
                best = dataclasses.replace(params, high=high, low=low)
                best_f = min(fs) + np.mean(fs)
    return best


def train(data: Path | None = None, out: Path = MODEL_PATH, *, seed: int = 0) -> CrackMLP:
    sets = real_sets(data)
    if not sets:
        raise SystemExit(f"no training data under {data or default_data_dir()}")
    rng = np.random.default_rng(seed)
    params = LearnedParams()
    xs, ys, ws, tune = [], [], [], {}
    t0 = time.perf_counter()
    for name, pairs in sets.items():
        tr = split(pairs, training=True)
        logger.info("%s: %d training images of %d", name, len(tr), len(pairs))
        n0 = sum(len(v) for v in ys)
        imgs, gts = [], []
        for pair in tr:
            img, gt, dis = load_labels(pair)
            x, y = sample_image(img, gt, rng, params, dis)
            xs.append(x)
            ys.append(y)
            imgs.append(img)
            gts.append(gt)
        n = sum(len(v) for v in ys) - n0
        ws += [np.full(len(v), 1.0 / n) for v in ys[len(ws) :]]
        sub = np.linspace(0, len(imgs) - 1, min(40, len(imgs))).round().astype(int)
        tune[name] = ([imgs[i] for i in sub], [gts[i] for i in sub])
    x, y, w = np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)
    w = w / w.mean()
    logger.info("%d samples, %d features (%.0f s)", len(y), x.shape[1], time.perf_counter() - t0)
    model = fit_mlp(x, y, w, seed=seed)
    logger.info("fitted (%.0f s)", time.perf_counter() - t0)
    best = choose_thresholds(model, tune, params)
    model = dataclasses.replace(model, high=best.high, low=best.low)
    model.save(out)
    logger.info("thresholds high %.2f low %.2f; saved %s (%.0f s)", best.high, best.low, out,
                time.perf_counter() - t0)  # fmt: skip
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder")
    ap.add_argument("--out", type=Path, default=MODEL_PATH, help="model file (.npz)")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    train(a.data, a.out)


if __name__ == "__main__":
    main()
