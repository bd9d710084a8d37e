"""A tiny synthetic marker site: exact renders of markers on a wall, known motion.

Independent of the sample site (which the markers step is also tested on): the
photos are drawn by `tests.reconstruct.test_detect.render_markers` (area coverage,
blur, noise, sRGB) through exact pinhole cameras, so the truth is known exactly.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from fortezza.config import (
    Camera,
    Crack,
    Marker,
    Markers,
    Pair,
    Site,
    SiteConfig,
    save_config,
)
from fortezza.site import SiteFolder
from tests.reconstruct.test_detect import pose_homography, render_markers

W, H, F = 1600, 1200, 1800.0
K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1.0]])
R_WALL = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # marker axes in site
CENTRES = {27: (0.0, 1.5), 20: (0.3, 1.5), 3: (0.8, 1.3), 4: (1.05, 1.35), 9: (0.5, 1.8)}
UNDECLARED = {11: (0.6, 1.1)}
SIZE = 0.1
#: Motion of the moving markers (20, 4) at epoch 2: translation (site, m), rotation about
#: the wall normal (deg). Opening is +x (the cracks are vertical between the pairs).
MOTION_T = np.array([0.0004, 0.0001, 0.0002])
MOTION_ROT_DEG = 0.03
EPOCHS = ("2026-01-10", "2026-04-10", "2026-07-10")


def T_site_marker(mid: int, moved: bool) -> np.ndarray:
    x, z = (CENTRES | UNDECLARED)[mid]
    T = np.eye(4)
    T[:3, :3] = R_WALL
    T[:3, 3] = (x, 0.0, z)
    if moved and mid in (20, 4):
        a = np.deg2rad(MOTION_ROT_DEG)
        Rn = cv2.Rodrigues(np.array([0, 0, a]))[0]  # about the marker z (wall normal)
        T[:3, :3] = R_WALL @ Rn
        T[:3, 3] += MOTION_T
    return T


def marker_homographies(
    T_cam_site: np.ndarray, ids, *, moved: bool = False
) -> list[tuple[int, np.ndarray]]:
    """[(id, H)] of the markers `ids` seen by a camera, for `render_markers`."""
    out = []
    for mid in ids:
        Tcm = T_cam_site @ T_site_marker(mid, moved)
        out.append((mid, pose_homography(K, Tcm[:3, :3], Tcm[:3, 3], SIZE)))
    return out


def scratch_site(synthetic: SyntheticSite, root: Path, epoch: str) -> tuple[SiteFolder, Path]:
    """A new site with the synthetic site's site.toml and an empty photos/<epoch>/."""
    root.mkdir()
    shutil.copy(synthetic.site.config_path, root / "site.toml")
    site = SiteFolder(root)
    d = site.photos_dir / epoch
    d.mkdir(parents=True)
    return site, d


def _corners(mid: int) -> tuple:
    h = SIZE / 2
    P = np.array([[-h, h, 0, 1], [h, h, 0, 1], [h, -h, 0, 1], [-h, -h, 0, 1]])
    return tuple(tuple(float(v) for v in p[:3]) for p in P @ T_site_marker(mid, False).T)


def cameras(seed: int) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for dist in (2.0, 4.0):
        for k in range(4):
            C = np.array([0.5 + rng.uniform(-0.8, 0.8), -dist, 1.45 + rng.uniform(-0.4, 0.4)])
            tgt = np.array([0.5 + rng.uniform(-0.1, 0.1), 0.0, 1.45])
            z = tgt - C
            z /= np.linalg.norm(z)
            x = np.cross(z, [0, 0, 1.0])
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            R = np.array([x, y, z])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, -R @ C
            out.append((f"d{dist:.0f}m/img_{k}.png", T))
    return out


@dataclass
class SyntheticSite:
    site: SiteFolder
    truth: dict[str, dict[int, np.ndarray]]
    """epoch → marker id → T_site_marker."""


def make_site(root: Path) -> SyntheticSite:
    cfg = SiteConfig(
        site=Site(name="synthetic wall", reference_epoch=EPOCHS[0]),
        cameras=(
            Camera(
                id="cam",
                width=W,
                height=H,
                model="PINHOLE",
                params=(F, F, W / 2, H / 2),
            ),
        ),
        markers=Markers(
            dictionary="DICT_4X4_50",
            list=tuple(
                Marker(
                    id=m,
                    size_m=SIZE,
                    stable=m in (27, 3, 9),
                    surveyed_corners=_corners(27) if m == 27 else None,
                )
                for m in sorted(CENTRES)
            ),
        ),
        pairs=(
            Pair(id="27-20", markers=(27, 20), crack="C1"),
            Pair(id="3-4", markers=(3, 4), crack="C2"),
        ),
        cracks=(
            Crack(id="C1", polyline=((0.15, 0.0, 1.0), (0.15, 0.0, 2.0))),
            Crack(id="C2", polyline=((0.925, 0.0, 1.0), (0.925, 0.0, 2.0))),
        ),
    )
    site = SiteFolder(root)
    root.mkdir(parents=True, exist_ok=True)
    save_config(cfg, site.config_path)
    truth: dict[str, dict[int, np.ndarray]] = {}
    for e, epoch in enumerate(EPOCHS):
        moved = e >= 1
        truth[epoch] = {m: T_site_marker(m, moved) for m in CENTRES}
        d = site.photos_dir / epoch
        for i, (name, T_cam_site) in enumerate(cameras(seed=e)):
            path = d / name
            path.parent.mkdir(parents=True, exist_ok=True)
            if e == 2:  # an epoch where the camera saw no marker (wrong wall)
                cv2.imwrite(str(path), np.full((H, W), 90, np.uint8))
                continue
            ms = marker_homographies(T_cam_site, list(CENTRES) + list(UNDECLARED), moved=moved)
            img = render_markers((H, W), ms, ss=6, seed=100 * e + i, blur_px=0.7, noise=0.004)
            cv2.imwrite(str(path), img)
        (d / "notes.jpg").write_bytes(b"not an image")
    return SyntheticSite(site=site, truth=truth)


@pytest.fixture(scope="session")
def synthetic_site(tmp_path_factory) -> SyntheticSite:
    return make_site(tmp_path_factory.mktemp("markers") / "site")
