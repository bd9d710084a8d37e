"""`fortezza monitor` and `fortezza mission` from the command line."""

from __future__ import annotations

import pytest

from fortezza.cli import main
from tests.overlays.missions.walls import write_model
from tests.overlays.monitoring.synthetic import make_site


@pytest.mark.parametrize("command", ["monitor", "mission"])
def test_help_teaches(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "Example" in out and "fortezza monitor demo-site" in out and "--force" in out


def test_monitor_then_mission_end_to_end(tmp_path, capsys):
    site, truth = make_site(
        tmp_path / "site",
        n_epochs=4,
        anomaly_index=2,
        step_mm=3.0,
        sensor_hours=24,
        with_cracks=False,
    )
    assert main(["monitor", str(site.root)]) == 0
    out = capsys.readouterr().out
    assert "Alerts" in out and truth.anomaly_epoch in out
    args = ["mission", str(site.root), "--date", "2026-06-01", "--home", "0,-25,0"]
    assert main(args) == 2  # no model yet: refused, nothing written
    err = capsys.readouterr().err
    assert "no model to check the flight against" in err and len(err.strip().splitlines()) == 1
    assert not site.missions_dir.exists() or not any(site.missions_dir.iterdir())
    write_model(site)
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "pair-27-20" in out and "flight 1:" in out
    for suffix in (".plan", ".kmz", ".litchi.csv", ".kml"):
        assert (site.missions_dir / f"2026-06-01{suffix}").exists()


def test_bad_options_are_one_line_errors(tmp_path, capsys):
    site, _ = make_site(
        tmp_path / "site", n_epochs=2, anomaly_index=None, with_sensors=False, with_cracks=False
    )
    assert main(["mission", str(site.root), "--home", "1,2"]) == 2
    assert "--home" in capsys.readouterr().err
    assert main(["mission", str(site.root), "--date", "soon"]) == 2
    assert main(["monitor", str(site.root), "--store", "nonsense://x"]) == 2
    assert "monitoring store" in capsys.readouterr().err
    assert main(["monitor", str(tmp_path / "nowhere")]) == 2
