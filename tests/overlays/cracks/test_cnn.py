"""The shipped crack network (`cnn`, ONNX): a crack against joint-like distractors,
tiles, the classical fallback without the model or onnxruntime, held-out real images."""

from __future__ import annotations

import logging
import sys

import cv2
import numpy as np
import pytest

from overlays.cracks import cnn, learned
from overlays.cracks.segment import segment_cracks
from overlays.cracks.train import f1_tolerant, load_labels, load_pair, real_sets, split
from tests.conftest import shared_data
from tests.overlays.cracks.test_learned import (
    _crack_and_joints,
    assert_finds_the_crack_not_the_joints,
)


def _tone_jpeg(img: np.ndarray, gamma: float, quality: int) -> np.ndarray:
    """Another camera: a tone curve and JPEG."""
    g = np.clip(255.0 * (img / 255.0) ** gamma + 0.5, 0, 255).astype(np.uint8)
    _, buf = cv2.imencode(".jpg", g, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


@pytest.mark.parametrize(("gamma", "quality"), [(1.0, 100), (1.5, 70), (0.7, 85)])
def test_shipped_cnn_tells_a_crack_from_straight_joints(gamma: float, quality: int) -> None:
    """A thin meandering crack across periodic straight joints of the same darkness
    (no data needed): the network finds most of the crack and leaves the joints,
    under tone curves and JPEG it was not shown in this form."""
    net = cnn.load_cnn()
    assert net is not None, "the network file ships with the package, onnxruntime is installed"
    img, crack, joints = _crack_and_joints()
    img = _tone_jpeg(img, gamma, quality)
    mask = cnn.segment_cnn(img, net).mask
    assert_finds_the_crack_not_the_joints(mask, crack, joints)
    # segment_auto uses it
    assert np.array_equal(learned.segment_auto(img).mask, mask)
    assert learned.method_name() == "cnn (crack_unet.onnx)"


def test_tiles_match_the_whole_image() -> None:
    """A large image (of sides not multiples of 8) runs in overlapping tiles; the
    seams do not show: the margin covers the network's reach."""
    net = cnn.load_cnn()
    assert net is not None
    img = np.tile(_crack_and_joints(2)[0], (2, 3))[:401, :701]
    whole = cnn.probability(img, net)
    tiled = cnn.probability(img, net, cnn.CnnParams(tile_px=256, margin_px=64))
    assert tiled.shape == whole.shape == img.shape
    assert np.abs(tiled - whole).max() < 1e-4


def test_marker_exclusion() -> None:
    net = cnn.load_cnn()
    assert net is not None
    img, crack, _ = _crack_and_joints()
    excl = np.zeros_like(crack)
    excl[:, :128] = True
    seg = cnn.segment_cnn(img, net, exclude=excl)
    assert not seg.mask[excl].any() and seg.mask[:, 128:].any()


def _fallback_is_classical(caplog: pytest.LogCaptureFixture, what: str) -> None:
    cnn._load_cached.cache_clear()
    try:
        img, _, _ = _crack_and_joints()
        with caplog.at_level(logging.WARNING):
            got = learned.segment_auto(img, method="auto")
        assert np.array_equal(got.mask, segment_cracks(img).mask)
        assert learned.method_name("auto") == "classical"
        assert any(what in r.getMessage() for r in caplog.records), caplog.text
    finally:
        cnn._load_cached.cache_clear()


def test_fallback_without_network_file(tmp_path, monkeypatch, caplog) -> None:
    monkeypatch.setattr(cnn, "CNN_PATH", tmp_path / "absent.onnx")
    _fallback_is_classical(caplog, "no crack network")


def test_fallback_without_onnxruntime(monkeypatch, caplog) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails
    _fallback_is_classical(caplog, "onnxruntime is not installed")


def test_unknown_method_is_refused() -> None:
    from fortezza.errors import UserError

    with pytest.raises(UserError, match="unknown segmentation method"):
        learned.segment_auto(np.zeros((64, 64), np.uint8), method="deep")


# Held-out images only (never trained on); the target is F1 ≥ 0.70 on each set.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["masonry_cracks", "crackforest", "uav75"])
def test_cnn_f1_on_held_out(name: str) -> None:
    shared_data(name)  # skips without the data
    net = cnn.load_cnn()
    assert net is not None
    pairs = split(real_sets()[name], training=False)
    data = [load_pair(p) for p in pairs]
    gts = [g for _, g in data]
    f = f1_tolerant([cnn.segment_cnn(im, net).mask for im, _ in data], gts)[2]
    fc = f1_tolerant([segment_cracks(im).mask for im, _ in data], gts)[2]
    assert f >= 0.70, (f, fc)
    assert f > fc, (f, fc)


def test_cnn_on_uav75_val_leaves_the_formwork_joints() -> None:
    """Two of uav75's val photos (never trained on): the network marks far fewer
    formwork-joint pixels than the classical method, and finds the cracks."""
    shared_data("uav75")
    net = cnn.load_cnn()
    assert net is not None
    pairs = split(real_sets()["uav75"], training=False)[:2]
    data = [load_labels(p) for p in pairs]
    ours = [cnn.segment_cnn(im, net).mask for im, _, _ in data]
    classical = [segment_cracks(im).mask for im, _, _ in data]

    def on_joints(masks: list[np.ndarray]) -> int:
        return sum(int((m & d).sum()) for m, (_, _, d) in zip(masks, data, strict=True))

    assert on_joints(ours) < 0.5 * on_joints(classical)
    _, rec, _ = f1_tolerant(ours, [g for _, g, _ in data])
    assert rec > 0.5, rec


def test_train_cnn_on_a_tiny_set(tmp_path, monkeypatch) -> None:
    """`train_cnn.train` end to end on six synthetic patches (needs PyTorch, which
    only training does): resumes from its checkpoint, exports an ONNX model that
    onnxruntime runs like PyTorch."""
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from overlays.cracks import train, train_cnn

    root = tmp_path / "masonry_cracks" / "dataset"
    (root / "crack_detection_224_images").mkdir(parents=True)
    (root / "crack_detection_224_masks").mkdir(parents=True)
    names = [n for n in (f"t_{i}.png" for i in range(200)) if train.is_training(n)]
    fit = [n for n in names if not train.is_tuning(n)][:4]
    tune = [n for n in names if train.is_tuning(n)][:2]
    for i, n in enumerate(fit + tune):
        img, crack, _ = _crack_and_joints(i)
        cv2.imwrite(str(root / "crack_detection_224_images" / n), img[:160, :160])
        cv2.imwrite(
            str(root / "crack_detection_224_masks" / n), crack[:160, :160].astype(np.uint8) * 255
        )
    monkeypatch.setattr(train_cnn, "BATCH", 2)
    out = tmp_path / "m.onnx"
    train_cnn.train(tmp_path, out, work=tmp_path / "w", steps=4)
    assert out.is_file()
    train_cnn.train(tmp_path, out, work=tmp_path / "w", steps=4, export_only=True)
    net = cnn.load_cnn(out)
    assert net is not None and 0.0 < net.high <= 1.0
