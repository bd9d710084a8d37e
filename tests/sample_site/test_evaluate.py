"""`fortezza evaluate`: dispatch to each topic's evaluation, merge, refuse real sites."""

from __future__ import annotations

import shutil
import sys
import types
from pathlib import Path

import pytest

from fortezza.errors import UserError
from fortezza.io import read_json


def _mini_site(quick_site, tmp_path: Path) -> Path:
    root = tmp_path / "site"
    (root / "ground_truth").mkdir(parents=True)
    shutil.copy(quick_site.config_path, root / "site.toml")
    shutil.copy(
        quick_site.ground_truth_dir / "manifest.json", root / "ground_truth" / "manifest.json"
    )
    return root


def test_evaluate_merges_topics_and_survives_a_broken_one(
    quick_site, tmp_path, monkeypatch
) -> None:
    from sample_site import evaluate as ev

    good = types.ModuleType("sample_site.evaluate_fake_good")
    good.evaluate = lambda site: {"median_error_mm": 0.12, "n": 6}
    bad = types.ModuleType("sample_site.evaluate_fake_bad")

    def boom(site):
        raise RuntimeError("kaput")

    bad.evaluate = boom
    monkeypatch.setitem(sys.modules, good.__name__, good)
    monkeypatch.setitem(sys.modules, bad.__name__, bad)
    monkeypatch.setattr(ev, "TOPICS", ("fake_good", "fake_bad", "fake_absent"))
    root = _mini_site(quick_site, tmp_path)
    res = ev.evaluate_site(root)
    assert res["topics"]["fake_good"] == {"status": "ok", "median_error_mm": 0.12, "n": 6}
    assert (
        res["topics"]["fake_bad"]["status"] == "failed"
        and "kaput" in res["topics"]["fake_bad"]["reason"]
    )
    assert res["topics"]["fake_absent"] == {"status": "not built"}
    on_disk = read_json(root / "reports" / "accuracy.json")
    assert on_disk["topics"]["fake_good"]["median_error_mm"] == 0.12
    ev.print_table(res)


def test_evaluate_refuses_a_site_without_ground_truth(quick_site, tmp_path) -> None:
    from sample_site.evaluate import evaluate_site

    root = tmp_path / "real"
    root.mkdir()
    shutil.copy(quick_site.config_path, root / "site.toml")
    with pytest.raises(UserError, match="no ground_truth"):
        evaluate_site(root)


def test_cli_evaluate_error_is_one_line(tmp_path, capsys) -> None:
    from fortezza.cli import main

    (tmp_path / "site.toml").write_text('[site]\nname = "x"\n')
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no ground_truth" in err and "Traceback" not in err
