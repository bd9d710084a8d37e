"""`fortezza process`: the steps wired statically, one interface, nothing to do is no error."""

from __future__ import annotations

import inspect
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from fortezza.io import read_json
from fortezza.pipeline import StepName, process_site, steps
from fortezza.site import SiteFolder


def test_every_step_has_the_one_interface() -> None:
    wired = steps()
    assert list(wired) == list(StepName)  # dependency order
    for name, run in wired.items():
        params = inspect.signature(run).parameters
        assert list(params)[:1] == ["site"], name
        for kw, default in (("config", None), ("force", False), ("show_progress", True)):
            assert params[kw].kind is inspect.Parameter.KEYWORD_ONLY, (name, kw)
            assert params[kw].default is default, (name, kw)
        result_type = inspect.signature(run, eval_str=True).return_annotation
        assert result_type.__name__.endswith("Result"), name
        assert "report" in result_type.__dataclass_fields__, name


def test_a_site_of_plain_photos_goes_on_through_every_later_step(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """No markers, close-ups, sensors or alerts: each step says so and the run goes on."""
    root = tmp_path / "plain"
    (root / "photos" / "2026-03-01").mkdir(parents=True)
    (root / "site.toml").write_text('[site]\nname = "Plain photos"\n')
    img = (np.random.default_rng(0).random((60, 80, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(root / "photos" / "2026-03-01" / "a.jpg"), img)
    site = SiteFolder(root)
    later = [StepName.markers, StepName.cracks, StepName.monitor, StepName.mission]
    with caplog.at_level(logging.INFO):
        reports = process_site(site, only=later, show_progress=False)
    assert list(reports) == later
    assert all(p == site.report_path(n) and p.is_file() for n, p in reports.items())
    assert read_json(reports[StepName.markers])["status"] == "nothing to do"
    assert read_json(reports[StepName.cracks])["status"] == "no close-ups"
    assert read_json(reports[StepName.monitor])["counts"]["measurements"] == 0
    assert read_json(reports[StepName.mission])["n_viewpoints"] == 0
    said = [r.getMessage() for r in caplog.records]
    assert any("no [[markers.list]]" in m and "nothing to measure" in m for m in said)
    assert any("no close-ups" in m for m in said)
    assert any("no reinspection flight needed" in m for m in said)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


@pytest.mark.slow
def test_a_copied_processed_site_skips_every_step(
    processed_site: SiteFolder, tmp_path: Path
) -> None:
    """Fingerprints name site files relative to the site: a copy (times kept, as
    `cp -a` does) redoes nothing: no step's outputs are rewritten."""
    import shutil

    copy = SiteFolder(shutil.copytree(processed_site.root, tmp_path / "copy"))
    outputs = ["model", "markers", "cracks", "missions"]

    def stamps() -> dict[str, int]:
        files = [p for d in outputs for p in (copy.root / d).rglob("*") if p.is_file()]
        files += [p for p in copy.root.glob("*.sqlite")]
        return {p.relative_to(copy.root).as_posix(): p.stat().st_mtime_ns for p in files}

    before = stamps()
    assert any(k.startswith("markers/") for k in before) and "model/mesh.glb" in before
    process_site(copy, show_progress=False)
    assert stamps() == before
