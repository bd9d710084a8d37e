"""Every command answers --help; user mistakes give one line, not a traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fortezza.cli import app, main
from tests.conftest import shared_data

COMMANDS = sorted(c.name for c in app.registered_commands)


def test_all_commands_registered() -> None:
    expected = {
        "init", "sample-site", "reconstruct", "calibrate", "markers", "cracks", "monitor",
        "evaluate", "mission", "view", "export-static", "process", "demo", "report",
    }  # fmt: skip
    assert expected <= set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "Usage" in out and len(out) > 200


def test_top_level_help_runs_as_a_program() -> None:
    exe = shutil.which("fortezza", path=str(Path(sys.executable).parent))
    assert exe, "the fortezza console script is not installed"
    r = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "site folder" in r.stdout


def test_user_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["process", str(tmp_path / "nowhere")])
    err = capsys.readouterr().err
    assert code == 2
    assert "error:" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 2


def test_init_from_real_photos(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_data("sceaux_castle", "images")
    photos = tmp_path / "in"
    photos.mkdir()
    for p in sorted(src.glob("*.JPG"))[:3] + sorted(src.glob("*.jpg"))[:3]:
        shutil.copy(p, photos / p.name)
    (photos / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (photos / "notes.txt").write_text("field notes")
    site = tmp_path / "site"
    assert main(["init", str(site), "--photos", str(photos), "--epoch", "2026-03-01"]) == 0
    from fortezza.site import SiteFolder

    folder = SiteFolder(site)
    cfg = folder.load_config()
    assert folder.epochs() == ["2026-03-01"]
    n_real = len(list(photos.glob("*"))) - 2
    assert len(folder.epoch_photos("2026-03-01")) == n_real
    assert cfg.cameras[0].width == 2832 and cfg.cameras[0].focal_length_mm == pytest.approx(
        5.85, abs=0.01
    )
    report = folder.read_report("init")
    assert report and len(report["skipped"]) == 2
    # the same epoch again is refused, and nothing is lost
    assert main(["init", str(site), "--photos", str(photos), "--epoch", "2026-03-01"]) == 2
    assert len(folder.epoch_photos("2026-03-01")) == n_real


def test_init_rejects_folder_without_images(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.txt").write_text("x")
    assert main(["init", str(tmp_path / "s"), "--photos", str(tmp_path / "in")]) == 2
    assert "no readable photos" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["veiw", "a"], "Did you mean 'view'?"),
        (["frobnicate", "a", "b"], "No such command 'frobnicate'"),
        (["view", "--port", "abc", "x"], "Invalid value for '--port'"),
        (["process", "x", "--only", "meshes"], "Invalid value for '--only'"),
        (["reconstruct", "x", "--matching", "bogus"], "Invalid value for '--matching'"),
        (["import-model", "x", "--glb-up", "x"], "Invalid value for '--glb-up'"),
        (["mission", "x", "--home", "1,2"], "Invalid value for --home"),
        (["markers"], "Missing argument"),
    ],
)
def test_usage_errors_show_usage_and_exit_2(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = " ".join(capsys.readouterr().err.split())  # rich wraps long lines
    assert "Usage:" in err and says in err
    assert "internal error" not in err and "Traceback" not in err
