"""markers/<epoch>.json: what `write_epoch` writes, `read_epoch` reads back, and old or
newer files are refused with a message that says what to do."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fortezza.formats import FormatError
from fortezza.io import dumps_json
from fortezza.site import SiteFolder
from overlays.markers.io import (
    FORMAT_VERSION,
    ByDistance,
    CrackFrameAxes,
    EpochMarkers,
    MarkerEntry,
    PairEntry,
    PoseCovariance,
    RegistrationEntry,
    epoch_json,
    epoch_path,
    load_all,
    load_epoch,
    read_epoch,
    write_epoch,
)


def _T(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3)
    return T


def full_record(epoch: str = "2026-03-01", seed: int = 0) -> EpochMarkers:
    """A record with every field the markers step writes, random values."""
    rng = np.random.default_rng(seed)
    markers = tuple(
        MarkerEntry.from_pose(
            id=mid,
            size_m=0.1,
            T_site_marker=_T(rng),
            center_cov_mm2=np.diag(rng.uniform(0.01, 0.1, 3)),
            n_images=7,
            reproj_px=float(rng.uniform(0.01, 0.1)),
        )
        for mid in (27, 20)
    )
    measured = PairEntry(
        id="27-20",
        crack="C1",
        markers=(27, 20),
        relative_to="stable block",
        distance_mm=412.3456789,
        distance_sigma_mm=0.031,
        delta_distance_mm=0.25,
        delta_distance_sigma_mm=0.02,
        opening_mm=0.3,
        sliding_mm=-0.01,
        out_of_plane_mm=0.002,
        displacement_sigma_mm=(0.01, 0.02, 0.03),
        rotation_deg=(0.001, -0.002, 0.01),
        rotation_sigma_deg=(0.004, 0.004, 0.002),
        crack_frame=CrackFrameAxes(
            opening=np.array([1.0, 0, 0]),
            sliding=np.array([0, 0, 1.0]),
            normal=np.array([0, -1.0, 0]),
        ),
        by_distance=(
            ByDistance(distance_m=3.01, n_images=6, distance_mm=412.3, distance_sigma_mm=0.04),
            ByDistance(distance_m=9.0, n_images=2, distance_mm=None, distance_sigma_mm=None),
        ),
        pose_cov=np.cov(rng.normal(size=(12, 40))),
    )
    unmeasured = PairEntry.unmeasured(
        id="3-4", crack="C2", markers=(3, 4), reason="marker(s) [3, 4] not mapped in this epoch"
    )
    return EpochMarkers(
        epoch=epoch,
        status="ok",
        reason=None,
        n_images=9,
        n_images_used=8,
        markers=markers,
        pairs=(measured, unmeasured),
        unknown_ids=(11,),
        single_view_ids=(4,),
        warnings=("notes.jpg: not a readable image, skipped",),
        registration=RegistrationEntry(
            source="stable markers",
            markers=(27, 3),
            residual_mm=0.012,
            scale_ratio=None,
            T_site_map=_T(rng),
        ),
        sigma0=1.07,
        gauge_marker=27,
        camera_sources=("site.toml",),
        pose_cov_all=PoseCovariance(ids=(20, 27), cov=np.cov(rng.normal(size=(12, 40)))),
        sfm_triangulation={"used": False, "n_images": 10, "pairs": []},
        tone={"Canon Canon EOS M": {"contrast": 0.04, "sigma": 0.01, "edge_shift_sigma_px": None}},
        seconds=12.5,
    )


def test_write_then_read_gives_the_same_record(tmp_path) -> None:
    site = SiteFolder(tmp_path)
    for rec in (full_record(), EpochMarkers.not_available("2026-04-01", "no photos in this epoch")):
        path = write_epoch(site, rec)
        assert path == epoch_path(site, rec.epoch)
        assert json.loads(path.read_text())["format_version"] == FORMAT_VERSION
        back = read_epoch(path)
        assert dumps_json(epoch_json(back)) == dumps_json(epoch_json(rec))
    ok = read_epoch(epoch_path(site, "2026-03-01"))
    assert ok.pair("27-20").crack_frame is not None
    assert ok.pair("3-4").distance_mm is None and ok.pair("3-4").pose_cov is None
    m = ok.marker(20)
    np.testing.assert_allclose(m.center_site_m, m.T_site_marker[:3, 3])
    np.testing.assert_allclose(m.corners_site_m.mean(axis=0), m.center_site_m, atol=1e-12)
    np.testing.assert_allclose(ok.poses[20].normal_site, m.T_site_marker[:3, 2])
    assert [e.epoch for e in load_all(site)] == ["2026-03-01", "2026-04-01"]


def _rewrite(path, **changes) -> None:
    data = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    path.write_text(json.dumps(data))


@pytest.mark.parametrize(
    ("version", "message"),
    [
        (None, "no format_version (written by an older Fortezza"),
        (FORMAT_VERSION + 1, f"newer than this Fortezza reads ({FORMAT_VERSION})"),
    ],
)
def test_old_or_newer_files_are_refused_with_what_to_do(tmp_path, version, message) -> None:
    site = SiteFolder(tmp_path)
    path = write_epoch(site, full_record())
    _rewrite(path, format_version=version)
    with pytest.raises(FormatError, match="fortezza markers SITE --force") as e:
        read_epoch(path)
    assert message in str(e.value) and str(path) in str(e.value)
    # the tolerant readers say the same, as an n.a. epoch or a warning
    na = load_epoch(site, "2026-03-01")
    assert na is not None and na.status == "n.a." and message in (na.reason or "")
    warnings: list[str] = []
    assert load_all(site, warnings=warnings) == [] and message in warnings[0]


def test_a_malformed_file_names_the_problem(tmp_path) -> None:
    site = SiteFolder(tmp_path)
    path = write_epoch(site, full_record())
    _rewrite(path, pairs=[{"id": "27-20"}])
    with pytest.raises(FormatError, match="malformed marker map"):
        read_epoch(path)
    path.write_text("[1, 2]")
    with pytest.raises(FormatError, match="expected a JSON object"):
        read_epoch(path)
