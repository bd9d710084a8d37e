from __future__ import annotations

from pathlib import Path

import pytest

from fortezza.io import StepCache, atomic_path, atomic_write_json, fingerprint, read_json


def test_atomic_write_json(tmp_path: Path) -> None:
    atomic_write_json(tmp_path / "a" / "r.json", {"x": 1})
    assert read_json(tmp_path / "a" / "r.json") == {"x": 1}
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["r.json"]


def test_atomic_folder_keeps_old_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "model"
    with atomic_path(target) as tmp:
        tmp.mkdir()
        (tmp / "mesh.ply").write_text("v1")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.mkdir()
        (tmp / "mesh.ply").write_text("half")
        raise RuntimeError("interrupted")
    assert (target / "mesh.ply").read_text() == "v1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_step_cache(tmp_path: Path) -> None:
    f = tmp_path / "in.txt"
    f.write_text("a")
    out = tmp_path / "out.txt"
    cache = StepCache(tmp_path / "cache.json")
    fp = fingerprint(files=[f], options={"k": 1})
    assert not cache.is_fresh("s", fp, [out])
    out.write_text("done")
    cache.store("s", fp)
    assert cache.is_fresh("s", fp, [out])
    assert not cache.is_fresh("s", fingerprint(files=[f], options={"k": 2}), [out])
    out.unlink()
    assert not cache.is_fresh("s", fp, [out])


def test_atomic_write_has_normal_permissions(tmp_path: Path) -> None:
    import os

    atomic_write_json(tmp_path / "r.json", {"x": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "r.json").stat().st_mode & 0o777 == 0o666 & ~mask


def test_fingerprint_names_site_files_relative_to_the_site(tmp_path: Path) -> None:
    """A site copied with its times (or moved) keeps its fingerprints; a file outside
    any site is named by its absolute path, so moving it is a change."""
    import shutil

    site = tmp_path / "a" / "site"
    (site / "photos" / "2026-01-01").mkdir(parents=True)
    (site / "site.toml").write_text('[site]\nname = "x"\n')
    photo = site / "photos" / "2026-01-01" / "p.jpg"
    photo.write_bytes(b"jpeg")
    outside = tmp_path / "vocab.bin"
    outside.write_bytes(b"tree")
    rel = ["photos/2026-01-01/p.jpg", "site.toml"]

    def fp(root: Path, extra: Path = outside) -> str:
        return fingerprint(files=[root / r for r in rel] + [extra], options={"k": 1})

    before = fp(site)
    copy = tmp_path / "b" / "copy"
    shutil.copytree(site, copy)  # keeps modification times, as `cp -a` does
    assert fp(copy) == before
    moved = tmp_path / "moved"
    site.rename(moved)
    assert fp(moved) == before
    photo_moved = moved / rel[0]
    photo_moved.write_bytes(b"jpeg2")  # content (size) changed: a change
    assert fp(moved) != before
    other = tmp_path / "elsewhere.bin"
    shutil.copy2(outside, other)
    assert fp(copy, other) != fp(copy)  # outside the site: the path counts
