"""Fixtures of the reconstruct tests: small real-photo sites built from ../shared/data."""

from __future__ import annotations

import shutil
from pathlib import Path

import open3d  # noqa: F401, I001  (load before pycolmap/cv2, see reconstruct/pipeline.py)
import pytest

from tests.conftest import shared_data

SCEAUX_TOML = """\
[site]
name = "Château de Sceaux (test)"

[[cameras]]
id = "kodak_z612"
make_model = "EASTMAN KODAK COMPANY KODAK Z612 ZOOM DIGITAL CAMERA"
width = 2832
height = 2128
model = "PINHOLE"
params = [2905.88, 2905.88, 1416.0, 1064.0]
"""


def make_photo_site(root: Path, photos: list[Path], toml: str, epoch: str = "2020-01-01") -> Path:
    """A site folder whose reference epoch holds links to `photos`."""
    d = root / "photos" / epoch
    d.mkdir(parents=True, exist_ok=True)
    for p in photos:
        (d / p.name).symlink_to(p)
    (root / "site.toml").write_text(toml, encoding="utf-8")
    return root


@pytest.fixture(scope="session")
def sceaux_photos() -> list[Path]:
    return sorted(shared_data("sceaux_castle", "images").glob("*.JPG"))


@pytest.fixture(scope="session")
def sceaux_site_small(tmp_path_factory, sceaux_photos):
    """Sceaux at low resolution, reconstructed once for the session (~1 min on 2 cores)."""
    from fortezza.site import SiteFolder
    from reconstruct.pipeline import run
    from tests.reconstruct.configs import SMALL

    root = make_photo_site(tmp_path_factory.mktemp("sceaux"), sceaux_photos, SCEAUX_TOML)
    site = SiteFolder(root)
    result = run(site, show_progress=False, config=SMALL)
    return site, result


@pytest.fixture()
def copy_site(tmp_path):
    def _copy(src: Path) -> Path:
        dst = tmp_path / "site"
        shutil.copytree(src, dst, symlinks=True)
        return dst

    return _copy
