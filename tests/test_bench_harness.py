from __future__ import annotations

from pathlib import Path

from bench import harness


def test_tables_written(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(harness, "DOCS_BENCH", tmp_path)
    t = harness.Table("demo", ["method", "time s"])
    t.add("baseline", 2.0)
    t.add("ours", 0.5)
    path = harness.write_tables("demo", [t], command="python -m bench.demo")
    text = path.read_text()
    assert "| baseline | 2.00 |" in text and "python -m bench.demo" in text
    med, res = harness.median_time(lambda: 42, repeat=3)
    assert res == 42 and med >= 0
