"""Crack segmentation on real images with ground-truth masks (skips without the data)."""

from __future__ import annotations

import cv2
import numpy as np

from bench.cracks import f1_tolerant
from overlays.cracks.segment import otsu_baseline, segment_cracks
from tests.conftest import shared_data


def _subset(pairs, n=25):
    idx = np.linspace(0, len(pairs) - 1, n).round().astype(int)
    return [pairs[i] for i in idx]


def _score(pairs):
    imgs = [cv2.imread(str(a), cv2.IMREAD_COLOR) for a, _ in pairs]
    gts = [cv2.imread(str(b), cv2.IMREAD_GRAYSCALE) > 127 for _, b in pairs]
    ours = f1_tolerant([segment_cracks(im).mask for im in imgs], gts)
    base = f1_tolerant([otsu_baseline(im) for im in imgs], gts)
    return ours, base


def test_masonry_cracks() -> None:
    root = shared_data("masonry_cracks", "dataset")
    imgs = sorted((root / "crack_detection_224_images").glob("*.png"))
    pairs = _subset([(p, root / "crack_detection_224_masks" / p.name) for p in imgs])
    (p, r, f), (_, _, fb) = _score(pairs)
    assert f > 2 * fb  # far above the Otsu baseline
    assert f > 0.45 and p > 0.35


def test_crackforest() -> None:
    root = shared_data("crackforest")
    masks = sorted((root / "masks_png_derived").glob("*.png"))
    pairs = _subset([(root / "image" / f"{m.stem}.jpg", m) for m in masks])
    (p, r, f), (_, _, fb) = _score(pairs)
    assert f > 2 * fb
    assert f > 0.45 and p > 0.5
