"""Shared fixtures: paths to ../shared/data and a quick sample site built once."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FORTEZZA_SHARED_DATA", REPO.parent / "shared" / "data"))
ARTIFACTS = Path(os.environ.get("FORTEZZA_TEST_ARTIFACTS", REPO / "test-artifacts"))


def shared_data(*parts: str) -> Path:
    """A folder of ../shared/data, or skip the test saying what is missing."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data {p} is absent (set FORTEZZA_SHARED_DATA to ../shared/data)")
    return p


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests keep pictures for people to look at (screenshots, overlays)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def _site_cache_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # FORTEZZA_TEST_SITE_CACHE keeps generated/processed sites between runs
    # (developers); CI builds them afresh in a temporary folder.
    env = os.environ.get("FORTEZZA_TEST_SITE_CACHE")
    if env:
        Path(env).mkdir(parents=True, exist_ok=True)
        return Path(env)
    return tmp_path_factory.mktemp("sites")


@pytest.fixture(scope="session")
def quick_site(tmp_path_factory: pytest.TempPathFactory):
    """The quick sample site (photos, site.toml, ground truth), generated once per session.

    Tests must not modify it: copy what you need to alter (`shutil.copytree`).
    """
    generate = pytest.importorskip("sample_site.generate", reason="sample site not built yet")
    root = _site_cache_root(tmp_path_factory) / "quick-seed0"
    return generate.generate_site(root, preset="quick", seed=0, show_progress=False)


@pytest.fixture(scope="session")
def processed_site(quick_site):
    """The quick sample site after `fortezza process` (every step but the façade crack
    map: minutes of segmentation, tested on a synthetic wall and, slow, on its own)."""
    from fortezza.pipeline import StepName, process_site

    process_site(quick_site, show_progress=False, only=[n for n in StepName if n != "crackmap"])
    return quick_site
