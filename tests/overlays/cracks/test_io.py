"""cracks/<epoch>/<stem>.json: `write_record` → `read_record` gives the record back;
old or newer files are refused with a message that says what to do."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fortezza.formats import FormatError
from fortezza.io import dumps_json
from fortezza.site import SiteFolder
from overlays.cracks.io import (
    FORMAT_VERSION,
    CrackMeasurement,
    ReferenceEntry,
    WidthSample,
    load_all,
    load_record,
    read_record,
    record_json,
    record_path,
    write_record,
)


def ok_record() -> CrackMeasurement:
    rng = np.random.default_rng(0)
    profile = tuple(
        WidthSample(
            s_mm=0.25 * i, width_mm=w, sigma_mm=0.01, x_px=10.0 + i, y_px=20.5, width_px=w / 0.05
        )
        for i, w in enumerate(rng.uniform(0.1, 0.4, 12))
    )
    return CrackMeasurement(
        photo="closeups/2026-03-01/H1_north.jpg",
        epoch="2026-03-01",
        crack="H1",
        status="ok",
        reason="",
        gsd_mm_per_px=0.05,
        width_profile=profile,
        max_width_mm=0.39,
        max_sigma_mm=0.012,
        max_at_px=(14.0, 20.5),
        mean_width_mm=0.25,
        exceeds_limit=True,
        limit_mm=0.3,
        overlay="cracks/2026-03-01/H1_north.png",
        marker=ReferenceEntry(
            kind="aruco",
            id=27,
            corners_px=rng.uniform(0, 100, (4, 2)),
            side_px=812.5,
            obliquity_deg=4.2,
            H_plane_px=rng.normal(size=(3, 3)),
        ),
        floor=0.02,
        floor_from="resolved stations",
        blur_px=0.9,
        crack_length_mm=2.75,
    )


def failed_record() -> CrackMeasurement:
    return CrackMeasurement(
        photo="closeups/2026-03-01/blank.jpg", epoch="2026-03-01", crack="H1", status="failed",
        reason="no marker found", gsd_mm_per_px=None, width_profile=(), max_width_mm=None,
        max_at_px=None, mean_width_mm=None, exceeds_limit=None, limit_mm=0.3, overlay=None,
    )  # fmt: skip


def test_write_then_read_gives_the_same_record(tmp_path) -> None:
    site = SiteFolder(tmp_path)
    for rec in (ok_record(), failed_record()):
        path = record_path(site, rec.epoch, tmp_path / rec.photo)
        write_record(path, rec)
        assert json.loads(path.read_text())["format_version"] == FORMAT_VERSION
        back = read_record(path)
        assert back.path == path
        assert dumps_json(record_json(back)) == dumps_json(record_json(rec))
    assert [r.photo for r in load_all(site)] == [ok_record().photo, failed_record().photo]


@pytest.mark.parametrize(
    ("version", "message"),
    [(None, "no format_version"), (FORMAT_VERSION + 1, "newer than this Fortezza reads")],
)
def test_old_or_newer_files_are_refused_with_what_to_do(tmp_path, version, message) -> None:
    site = SiteFolder(tmp_path)
    path = record_path(site, "2026-03-01", tmp_path / "x.jpg")
    write_record(path, ok_record())
    data = json.loads(path.read_text())
    data.pop("format_version")
    if version is not None:
        data["format_version"] = version
    path.write_text(json.dumps(data))
    with pytest.raises(FormatError, match="fortezza cracks SITE --force") as e:
        read_record(path)
    assert message in str(e.value)
    assert load_record(path) is None
    warnings: list[str] = []
    assert load_all(site, warnings=warnings) == [] and message in warnings[0]
