"""Close-ups rendered once per test session (in memory, small: 2 m from the wall)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def closeup_2m():
    from sample_site.closeups import render_closeup

    return render_closeup(50.0, 2.0, seed=0)


@pytest.fixture(scope="session")
def closeup_2m_oblique():
    from sample_site.closeups import render_closeup

    return render_closeup(50.0, 2.0, seed=0, tilt_deg=35.0)
