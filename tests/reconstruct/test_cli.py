"""`fortezza reconstruct --help` teaches; a bad site gives a one-line error."""

from __future__ import annotations

from fortezza.cli import main


def test_help(capsys):
    assert main(["reconstruct", "--help"]) == 0
    out = capsys.readouterr().out
    for word in ("mesh.glb", "sparse", "transform.json", "Example", "--working-size"):
        assert word in out


def test_missing_site(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nope")]) == 2
    assert "no such site folder" in capsys.readouterr().err
