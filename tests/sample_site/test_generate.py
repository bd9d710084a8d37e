"""The quick sample site against its own ground truth: config, geometry (marker
corners reproject where ArUco finds them), determinism, EXIF, sensors."""

from __future__ import annotations

import datetime as dt
import io
import time
from pathlib import Path

import cv2
import numpy as np
import piexif
import pytest
from PIL import Image

from fortezza.config import load_config
from fortezza.io import read_json


@pytest.fixture(scope="module")
def gt(quick_site):
    g = quick_site.ground_truth_dir
    return {
        "cameras": read_json(g / "cameras.json")["images"],
        "markers": read_json(g / "markers.json"),
        "epochs": read_json(g / "epochs.json"),
        "pairs": read_json(g / "pairs.json"),
        "manifest": read_json(g / "manifest.json"),
        "scene": read_json(g / "scene.json"),
    }


def test_site_config_is_valid_and_complete(quick_site, gt) -> None:
    cfg = load_config(quick_site.config_path)
    ids = {m.id for m in cfg.markers.list}
    assert {27, 20, 38, 23, 3, 4, 31, 26, 25, 18, 5, 10} <= ids
    assert [p.id for p in cfg.pairs] == ["27-20", "38-23", "3-4", "31-26", "25-18", "5-10"]
    for p in cfg.pairs:
        a, b = (cfg.marker(i) for i in p.markers)
        assert a.stable and not b.stable
    assert sum(m.surveyed_corners is not None for m in cfg.markers.list) >= 2
    assert cfg.markers.dictionary == "DICT_4X4_50"
    assert cfg.site.reference_epoch == quick_site.epochs()[0]
    assert {s.kind for s in cfg.sensors} >= {"temperature_humidity", "crackmeter", "tiltmeter"}
    assert 3 <= len(cfg.tour) <= 5
    it = cfg.i18n["it"]  # the public texts in Italian too, every tour stop
    assert len(it.tour) == len(cfg.tour) and it.description and it.name
    assert set(it.cracks) == {c.id for c in cfg.cracks if c.name}
    assert cfg.cracks[0].id == "C1" and len(cfg.cracks[0].polyline) > 10
    # every crack is on the wall, the fine-crack panel's too (the viewer labels it, a
    # reinspection flight reaches it): its polyline lies on the true stable block
    import open3d as o3d
    import trimesh

    stable = trimesh.load(quick_site.ground_truth_dir / "meshes" / "stable.ply", process=False)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(stable.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(stable.faces, np.uint32)),
    )
    for c in cfg.cracks:
        assert len(c.polyline) >= 2, c.id
        if c.kind == "hairline":
            pts = o3d.core.Tensor(np.asarray(c.polyline, np.float32))
            dist = scene.compute_distance(pts).numpy()
            assert dist.max() < 0.01, (c.id, dist)
    # Every epoch: >= 6 photos at each of 3, 6.5 and 9 m; the survey at the reference.
    for ep in quick_site.epochs():
        photos = quick_site.epoch_photos(ep)
        for d in ("d3m", "d6.5m", "d9m"):
            assert sum(p.parent.name == d for p in photos) >= 6
    assert sum(c["group"] == "survey" for c in gt["cameras"]) >= 24
    assert len(gt["epochs"]["anomaly_epochs"]) == 1
    # Pair truth: distances in 0.3-0.6 m, the anomaly a step of millimetres.
    ref = gt["pairs"][cfg.site.reference_epoch]
    assert all(300 <= p["distance_mm"] <= 620 for p in ref)
    anom = gt["pairs"][gt["epochs"]["anomaly_epochs"][0]]
    assert all(1.5 < p["opening_mm"] < 8 for p in anom)
    # The highest marker is ~3.3 m above the ground.
    z = [m["center_site_m"][2] for m in gt["markers"][cfg.site.reference_epoch].values()]
    assert 3.1 < max(z) < 3.5


def _detect(path: Path) -> dict[int, np.ndarray]:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = det.detectMarkers(img)
    return (
        {}
        if ids is None
        else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners, strict=True)}
    )


def _project(cam: dict, pts: np.ndarray) -> np.ndarray:
    T_cs = np.linalg.inv(np.array(cam["T_site_camera"]))
    rvec, _ = cv2.Rodrigues(T_cs[:3, :3])
    px, _ = cv2.projectPoints(
        pts.reshape(-1, 1, 3), rvec, T_cs[:3, 3], np.array(cam["K"]), np.array(cam["dist_opencv"])
    )
    return px.reshape(-1, 2)


def _srgb_to_linear(path: Path) -> np.ndarray:
    g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0
    return np.where(g <= 0.04045, g / 12.92, ((g + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _edge_offsets_px(lin: np.ndarray, cam: dict, corners: np.ndarray) -> np.ndarray:
    """Signed distance (px, + outward) from each true outer edge of a marker's black
    square (projected with the true pose and distortion) to the 50 % crossing of
    the image's linear intensity across it, at 7 points per edge."""
    centre = _project(cam, corners.mean(0)[None])[0]
    s = np.linspace(-2.5, 2.5, 51)
    out = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        ts = np.linspace(0.2, 0.8, 7)[:, None]
        px = _project(cam, a * (1 - ts) + b * ts)
        tang = _project(cam, a * (1 - ts) + b * ts + (b - a) * 1e-3) - px
        nrm = np.stack([tang[:, 1], -tang[:, 0]], 1) / np.linalg.norm(tang, axis=1, keepdims=True)
        nrm[np.sum((px - centre) * nrm, 1) < 0] *= -1
        q = px[:, None, :] + s[None, :, None] * nrm[:, None, :]
        prof = cv2.remap(
            lin, q[..., 0].astype(np.float32), q[..., 1].astype(np.float32), cv2.INTER_LINEAR
        )
        for p in prof:
            half = (p[:5].mean() + p[-5:].mean()) / 2
            k = int(np.argmax(p >= half))
            out.append(s[k - 1] + (half - p[k - 1]) / (p[k] - p[k - 1]) * (s[k] - s[k - 1]))
    return np.array(out)


def _visible(cam: dict, corners: np.ndarray, margin: float = 10) -> bool:
    px = _project(cam, corners)
    return bool(np.all((px > margin) & (px < [cam["width"] - margin, cam["height"] - margin])))


def _monitoring_cameras(gt: dict) -> list[dict]:
    chosen = []
    for ep in (gt["manifest"]["epochs"][0], gt["epochs"]["anomaly_epochs"][0]):
        for group in ("d3m", "d6.5m", "d9m"):
            chosen += [c for c in gt["cameras"] if c["epoch"] == ep and c["group"] == group][1:3]
    return chosen


def test_marker_edges_are_where_the_truth_says(quick_site, gt) -> None:
    """Geometry + pixel coverage + PSF: the printed edges of every visible marker,
    measured in the photos (50 % crossing of the blurred step, linear intensity),
    lie on the true edges projected through the true pose and lens distortion."""
    offsets = []
    for cam in _monitoring_cameras(gt)[::2]:
        lin = _srgb_to_linear(quick_site.root / cam["path"])
        for m in gt["markers"][cam["epoch"]].values():
            c = np.array(m["corners_site_m"])
            if _visible(cam, c):
                offsets.append(_edge_offsets_px(lin, cam, c))
    e = np.concatenate(offsets)
    assert len(e) > 300
    # Measured on seed 0: median -0.01 px, 95 % within 0.07 px.
    assert abs(np.median(e)) < 0.05, np.median(e)
    assert np.percentile(np.abs(e), 95) < 0.15, np.percentile(np.abs(e), 95)


def test_aruco_finds_every_marker_where_the_truth_says(quick_site, gt) -> None:
    """cv2.aruco (sub-pixel corners) finds the visible markers at 3, 6.5 and 9 m; the
    centres agree with the truth to a small fraction of a pixel, and the corners show
    the detector's known inward (size) bias of a few tenths of a pixel, which is
    what a good marker pipeline has to correct."""
    centre_err, inward, n_found, n_expected = [], [], 0, 0
    for cam in _monitoring_cameras(gt):
        found = _detect(quick_site.root / cam["path"])
        assert not set(found) - {int(k) for k in gt["markers"][cam["epoch"]]}, "phantom marker ids"
        for mid, m in gt["markers"][cam["epoch"]].items():
            c3 = np.array(m["corners_site_m"])
            if not _visible(cam, c3):
                continue
            n_expected += 1
            if int(mid) not in found:
                continue
            n_found += 1
            px = _project(cam, c3)
            d = found[int(mid)] - px
            centre_err.append(np.linalg.norm(d.mean(0)))
            to_centre = px.mean(0) - px
            inward.append(
                np.sum(d * to_centre / np.linalg.norm(to_centre, axis=1, keepdims=True), 1)
            )
    assert n_found >= 0.9 * n_expected, (n_found, n_expected)
    # Measured on seed 0: centres within ~0.05 px; corners 0.4-0.9 px inwards.
    assert np.median(centre_err) < 0.1, np.median(centre_err)
    assert 0.2 < np.median(np.concatenate(inward)) < 1.0


def test_rendering_is_deterministic_and_seed_changes_the_site(quick_site, gt) -> None:
    from sample_site.generate import build_scene, render_photo
    from sample_site.layout import make_layout

    model = build_scene("quick", 0)
    shot = next(s for s in model.shots if s.group == "survey")
    rgb, _ = render_photo(model, shot, ideal=False)
    cam = next(c for c in gt["cameras"] if c["path"].endswith(shot.name))
    on_disk = np.asarray(Image.open(quick_site.root / cam["path"]))
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=92, subsampling=2)
    again = np.asarray(Image.open(buf))
    assert np.array_equal(again, on_disk)
    a, b = make_layout("quick", 0), make_layout("quick", 1)
    assert not np.allclose(a.crack_path, b.crack_path)
    assert [m.z_m for m in a.markers] != [m.z_m for m in b.markers]
    assert a.motion != b.motion


def test_exif(quick_site, gt) -> None:
    cam = next(c for c in gt["cameras"] if c["group"] == "d6.5m")
    ex = piexif.load(str(quick_site.root / cam["path"]))
    assert ex["0th"][piexif.ImageIFD.Model] == b"Canon EOS M"
    f = ex["Exif"][piexif.ExifIFD.FocalLength]
    assert f[0] / f[1] == pytest.approx(24.0)
    stamp = ex["Exif"][piexif.ExifIFD.DateTimeOriginal].decode()
    t = dt.datetime.strptime(stamp, "%Y:%m:%d %H:%M:%S").replace(tzinfo=dt.UTC)
    assert abs((t - dt.datetime.fromisoformat(cam["time"])).total_seconds()) < 1.0
    dms = ex["GPS"][piexif.GPSIFD.GPSLatitude]
    lat = sum(n / d / 60**i for i, (n, d) in enumerate(dms))
    assert lat == pytest.approx(cam["gps_exif"]["lat_deg"], abs=1e-6)
    assert abs(lat - cam["gps_true"]["lat_deg"]) * 111e3 < 15.0


def test_sensors_follow_the_motion(quick_site, gt) -> None:
    """The crackmeter reads the true opening at its anchor; the anomaly shows as a step."""
    rows = (quick_site.sensors_dir / "CM1.csv").read_text(encoding="utf-8").splitlines()
    assert rows[0] == "time,opening [mm]"
    times = [dt.datetime.fromisoformat(r.split(",")[0].replace("Z", "+00:00")) for r in rows[1:]]
    vals = np.array([float(r.split(",")[1]) for r in rows[1:]])
    assert len(vals) > 24 * 300 and all(
        (b - a).total_seconds() == 3600 for a, b in zip(times[:50], times[1:51], strict=True)
    )
    scene = gt["scene"]
    anchor = np.array(scene["sensors"]["CM1_anchor"])
    x_axis = np.array(scene["T_site_crack"])[:3, 0]
    for ep in gt["epochs"]["epochs"]:
        T = np.array(ep["T_site_moving"])
        want = 1000 * ((T[:3, :3] @ anchor + T[:3, 3] - anchor) @ x_axis)
        start = dt.datetime.fromisoformat(ep["start"])
        i = int(np.argmin([abs((t - start).total_seconds()) for t in times]))
        assert vals[i] == pytest.approx(want, abs=0.06), ep["date"]
    t_anom = dt.datetime.fromisoformat(gt["epochs"]["anomaly_time"])
    i = int(np.searchsorted(np.array([t.timestamp() for t in times]), t_anom.timestamp()))
    step = np.median(vals[i : i + 3]) - np.median(vals[i - 3 : i])
    assert step > 1.5
    th = (quick_site.sensors_dir / "TH1.csv").read_text(encoding="utf-8").splitlines()
    assert th[0] == "time,temperature [°C],humidity [%]" and len(th) == len(rows)


def test_generate_is_idempotent(quick_site) -> None:
    from sample_site.generate import generate_site

    t0 = time.perf_counter()
    again = generate_site(quick_site.root, preset="quick", seed=0, show_progress=False)
    assert again.root == quick_site.root and time.perf_counter() - t0 < 2.0


def test_refuses_to_overwrite_a_user_folder(tmp_path: Path) -> None:
    from fortezza.errors import UserError
    from sample_site.generate import generate_site

    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not a sample site"):
        generate_site(tmp_path, show_progress=False)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_ideal_photos_are_lossless_png_without_defects() -> None:
    """--ideal: same exposure, no blur/noise/vignetting, PNG with EXIF."""
    from sample_site.camera import Intrinsics, Shot
    from sample_site.photo import develop, encode_photo, exif_bytes

    intr = Intrinsics.canon(0.05)
    shot = Shot(name="d3m/IMG_0001.JPG", epoch=0, camera_id="c", intrinsics=intr,
                T_site_camera=np.eye(4), time=dt.datetime(2026, 1, 1, 10, tzinfo=dt.UTC),
                group="d3m", distance_m=3.0, blur_sigma_px=0.7, iso=400, seed=3)  # fmt: skip
    rad = np.full((intr.height, intr.width, 3), 0.2, np.float32)
    rad[:, : intr.width // 2] = 0.02
    ideal = develop(rad, shot, exposure_bias_ev=0.0, ideal=True)
    real = develop(rad, shot, exposure_bias_ev=0.0, ideal=False)
    col = intr.width // 2
    assert ideal[:, col - 1].std() == 0  # no noise
    assert (ideal[:, col - 1, 0] < ideal[:, col, 0]).all()  # a sharp step
    assert real[:, col + 5 :].std() > 0.5  # noise
    assert real[0, -1].mean() < real[intr.height // 2, -1].mean()  # vignetting
    data = encode_photo(
        ideal, exif_bytes(shot, gps=(43.5, 10.3, 2.0), exposure_s=1 / 250), ideal=True
    )
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    im = Image.open(io.BytesIO(data))
    assert np.array_equal(np.asarray(im), ideal) and im.getexif().get(0x0110) == "Canon EOS M"
