"""The site's write lock: one writing command at a time, a clear message, no stale lock."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from fortezza.cli import main
from fortezza.errors import UserError
from fortezza.site import site_lock

HOLD = """
import sys, time
from fortezza.site import site_lock
with site_lock(sys.argv[1], "reconstruct"):
    print("held", flush=True)
    time.sleep(60)
"""


@pytest.fixture
def site(tmp_path):
    (tmp_path / "site.toml").write_text('[site]\nname = "t"\n', encoding="utf-8")
    return tmp_path


def test_reentrant_in_one_process(site):
    with site_lock(site, "process"), site_lock(site, "markers"):
        pass
    with site_lock(site, "markers"):  # released: taken again
        pass


def test_a_second_writer_is_told_who_holds_it(site, capsys):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(site)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with (
            pytest.raises(UserError, match=r"fortezza reconstruct, pid \d+") as e,
            site_lock(site, "markers"),
        ):
            pass
        assert "wait for it" in str(e.value)
        # the command line: one line, exit code 2, nothing written
        assert main(["markers", str(site)]) == 2
        err = capsys.readouterr().err
        assert "being written by another fortezza command" in err and "Traceback" not in err
        assert not (site / "markers").exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder died without cleaning up: the lock went with it
    t0 = time.monotonic()
    with site_lock(site, "markers"):
        assert time.monotonic() - t0 < 1.0


def test_no_folder_is_created_for_a_wrong_path(tmp_path):
    with site_lock(tmp_path / "nope", "markers"):
        pass
    assert not (tmp_path / "nope").exists()
