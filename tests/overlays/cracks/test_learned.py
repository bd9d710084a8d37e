"""The shipped learned crack classifier, on held-out real images only, and the
classical fallback when the model file is absent."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from overlays.cracks import learned
from overlays.cracks.segment import segment_cracks
from overlays.cracks.train import f1_tolerant, is_training, load_pair, real_sets, split
from tests.conftest import shared_data


def _held_out(name: str, n: int = 20):
    shared_data(name)  # skips without the data
    pairs = split(real_sets()[name], training=False)
    idx = np.linspace(0, len(pairs) - 1, min(n, len(pairs))).round().astype(int)
    return [load_pair(pairs[i]) for i in idx]


# Every held-out image of both sets (131 small masonry patches, 62 crackforest
# images): both F1 are near the target, and a subset is noise (30 masonry patches
# read 0.68 where all 131 read 0.73).
@pytest.mark.parametrize(("name", "n"), [("masonry_cracks", 1000), ("crackforest", 1000)])
def test_learned_f1_on_held_out(name: str, n: int) -> None:
    model = learned.load_model()
    assert model is not None, "the model file ships with the package"
    data = _held_out(name, n)
    gts = [g for _, g in data]
    _, _, f = f1_tolerant([learned.segment_learned(im, model).mask for im, _ in data], gts)
    assert f >= 0.70
    if name == "masonry_cracks":  # where the classical method falls short (joint shadows)
        _, _, fc = f1_tolerant([segment_cracks(im).mask for im, _ in data], gts)
        assert f > fc + 0.1


def test_split_is_deterministic_and_halves() -> None:
    names = [f"{i:03d}.png" for i in range(400)]
    tr = [n for n in names if is_training(n)]
    assert 150 < len(tr) < 250
    assert tr == [n for n in names if is_training(n)]


def test_fallback_without_model(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(learned, "MODEL_PATH", tmp_path / "absent.npz")
    learned._load_cached.cache_clear()
    try:
        assert learned.load_model(tmp_path / "absent.npz") is None
        rng = np.random.default_rng(0)
        img = (150 + 10 * rng.standard_normal((120, 160))).clip(0, 255).astype(np.uint8)
        xs = np.arange(20, 140)
        ys = 60 + 6 * np.sin(xs / 12.0)  # a dark, meandering line
        pts = np.column_stack([xs, ys]).round().astype(np.int32)
        cv2.polylines(img, [pts], False, 40, 2)
        got = learned.segment_auto(img, method="learned")
        want = segment_cracks(img)
        assert np.array_equal(got.mask, want.mask)
        assert got.mask[ys.round().astype(int)[10:-10], xs[10:-10]].mean() > 0.8
    finally:
        learned._load_cached.cache_clear()


def test_uav75_val_formwork_joints_are_not_cracks() -> None:
    """uav75's 10 val photos (never trained on): the model trained with the planking
    label as non-crack beats the classical method, and marks far fewer joint pixels."""
    from overlays.cracks.train import load_labels

    shared_data("uav75")
    pairs = split(real_sets()["uav75"], training=False)
    assert len(pairs) == 10 and all(p[0].parent.name == "val_img" for p in pairs)
    model = learned.load_model()
    assert model is not None
    data = [load_labels(p) for p in pairs]
    gts = [g for _, g, _ in data]
    ours = [learned.segment_learned(im, model).mask for im, _, _ in data]
    classical = [segment_cracks(im).mask for im, _, _ in data]
    f = f1_tolerant(ours, gts)[2]
    fc = f1_tolerant(classical, gts)[2]
    assert f > fc + 0.1, (f, fc)

    def on_joints(masks: list[np.ndarray]) -> float:
        return sum(int((m & d).sum()) for m, (_, _, d) in zip(masks, data, strict=True)) / max(
            sum(int(m.sum()) for m in masks), 1
        )

    assert on_joints(ours) < 0.5 * on_joints(classical)


def _crack_and_joints(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A concrete-like wall with a straight formwork joint every 64 px (dark, 3 px,
    full height) and a thin meandering crack across them: (image, crack, joints)."""
    rng = np.random.default_rng(seed)
    h = w = 256
    img = 160 + 6 * cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 1.5)
    img += 3 * rng.standard_normal((h, w))
    joints = np.zeros((h, w), np.uint8)
    for x in range(30, w, 64):
        joints[:, x : x + 3] = 1
    img[joints > 0] -= 55
    crack = np.zeros((h, w), np.uint8)
    ys = np.arange(10, h - 10)
    xs = 40 + 0.6 * ys + 9 * np.sin(ys / 9.0) + 4 * np.sin(ys / 3.7)
    cv2.polylines(crack, [np.column_stack([xs, ys]).round().astype(np.int32)], False, 1, 1)
    img[crack > 0] -= 45
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return img.clip(0, 255).astype(np.uint8), crack > 0, joints > 0


def assert_finds_the_crack_not_the_joints(
    mask: np.ndarray, crack: np.ndarray, joints: np.ndarray
) -> None:
    """`mask` (of `_crack_and_joints`' image) holds most of the crack (within 2 px) and
    almost none of the joints away from it."""
    k = np.ones((5, 5), np.uint8)
    near_crack = cv2.dilate(crack.astype(np.uint8), k) > 0
    recall = (cv2.dilate(mask.astype(np.uint8), k)[crack] > 0).mean()
    on_joints = (mask & joints & ~near_crack).sum() / (joints & ~near_crack).sum()
    assert recall > 0.6, recall
    assert on_joints < 0.1, on_joints
    assert (mask & ~near_crack).sum() < 0.5 * (mask & near_crack).sum()


@pytest.mark.parametrize("file", ["crack_mlp.npz", "crack_mlp_cascade.npz"])
def test_shipped_model_tells_a_crack_from_straight_joints(file: str) -> None:
    """The shipped model and the 3-stage cascade (no data needed) load, find most of
    a thin meandering crack and leave periodic straight joints of the same darkness
    alone."""
    model = learned.load_model(learned.MODEL_PATH.with_name(file))
    assert model is not None, "the model file ships with the package"
    img, crack, joints = _crack_and_joints()
    mask = learned.segment_learned(img, model).mask
    assert_finds_the_crack_not_the_joints(mask, crack, joints)


def test_cascade_round_trip(tmp_path) -> None:
    """A cascade saves and loads with its stages; its probability is the last stage's
    over the features and the previous stage's context."""
    model = learned.load_model(learned.MODEL_PATH.with_name("crack_mlp_cascade.npz"))
    assert model is not None and model.context is not None and model.context.context is not None
    model.save(tmp_path / "m.npz")
    back = learned.CrackMLP.load(tmp_path / "m.npz")
    assert back.context is not None and back.context.context is not None
    assert back.context.context.context is None
    assert np.array_equal(back.context.context.w1, model.context.context.w1)
    assert (back.high, back.low) == pytest.approx((model.high, model.low), abs=1e-6)
    img, _, _ = _crack_and_joints(1)
    f, _ = learned.features(img)
    p1 = learned.probability(f, dataclasses.replace(model, context=None))
    two = dataclasses.replace(model, context=dataclasses.replace(model.context, context=None))
    p2 = learned.probability(f, two)
    ctx = learned.context_features(p1)
    assert ctx.shape == (*p1.shape, 11)
    want = model.context.predict(np.concatenate([f, ctx], -1).reshape(-1, f.shape[-1] + 11))
    assert np.allclose(p2.ravel(), want, atol=1e-6)


def test_train_cascade_on_a_tiny_set(tmp_path, monkeypatch) -> None:
    """`train` end to end on six synthetic wall patches (the masonry_cracks layout):
    fit and tuning images drawn by the split, stages chosen, a model that loads."""
    from overlays.cracks import train

    root = tmp_path / "masonry_cracks" / "dataset"
    (root / "crack_detection_224_images").mkdir(parents=True)
    (root / "crack_detection_224_masks").mkdir(parents=True)
    names = [n for n in (f"t_{i}.png" for i in range(200)) if train.is_training(n)]
    fit = [n for n in names if not train.is_tuning(n)][:4]
    tune = [n for n in names if train.is_tuning(n)][:2]
    for i, n in enumerate(fit + tune):
        img, crack, _ = _crack_and_joints(i)
        img, crack = img[:96, :96], crack[:96, :96]
        cv2.imwrite(str(root / "crack_detection_224_images" / n), img)
        cv2.imwrite(str(root / "crack_detection_224_masks" / n), crack.astype(np.uint8) * 255)
    monkeypatch.setattr(train, "N_STAGES", 2)
    out = tmp_path / "m.npz"
    model = train.train(tmp_path, out, cache=tmp_path / "cache")
    assert out.is_file() and len(list((tmp_path / "cache").glob("*.npz"))) == 6
    back = learned.CrackMLP.load(out)
    assert back.n_features == model.n_features
    assert (back.high, back.low) == pytest.approx((model.high, model.low), abs=1e-6)
    assert 0.0 < back.high <= 1.0
