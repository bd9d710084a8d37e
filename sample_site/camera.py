"""The camera (Canon EOS M + 24 mm with a calibrated OPENCV distortion), its rays,
and where the photographer and the drone stand in every epoch.

Pixel convention: OpenCV, the centre of the top-left pixel is (0, 0). Camera
frame: OpenCV (x right, y down, z forward). Poses are `T_site_camera`.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import cv2
import numpy as np

from sample_site.geometry import plan_normal, surface_point
from sample_site.layout import Layout

SENSOR_W_MM, SENSOR_H_MM = 22.3, 14.9
FULL_W, FULL_H = 5184, 3456
FOCAL_MM = 24.0
#: The lens as a calibration would find it: a slightly longer true focal length,
#: an off-centre principal point and moderate barrel distortion (normalised coords).
TRUE_FOCAL_MM = 24.32
DISTORTION = (-0.0862, 0.0418, 0.00031, -0.00022)


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    """Principal point, OpenCV convention (pixels)."""
    cy: float
    dist: tuple[float, float, float, float]
    """OPENCV model k1, k2, p1, p2."""

    @classmethod
    def canon(cls, scale: float) -> Intrinsics:
        w, h = round(FULL_W * scale), round(FULL_H * scale)
        f = TRUE_FOCAL_MM * w / SENSOR_W_MM
        return cls(
            width=w,
            height=h,
            fx=f,
            fy=f * 1.00035,
            cx=(w - 1) / 2 + 0.0041 * w,
            cy=(h - 1) / 2 - 0.0029 * h,
            dist=DISTORTION,
        )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def colmap_params(self) -> tuple[float, ...]:
        """COLMAP OPENCV params (fx, fy, cx, cy, k1, k2, p1, p2); COLMAP's pixel
        centres are at +0.5."""
        return (self.fx, self.fy, self.cx + 0.5, self.cy + 0.5, *self.dist)

    def project(self, T_site_camera: np.ndarray, points_site: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixel coords of (N, 3) site points (OpenCV convention)."""
        T_cs = np.linalg.inv(T_site_camera)
        rvec, _ = cv2.Rodrigues(T_cs[:3, :3])
        px, _ = cv2.projectPoints(
            np.asarray(points_site, float).reshape(-1, 1, 3),
            rvec,
            T_cs[:3, 3],
            self.K,
            np.array(self.dist),
        )
        return px.reshape(-1, 2)

    @cached_property
    def _undistort_map(self) -> np.ndarray:
        """(H+2, W+2, 2) float32 normalised undistorted coords of pixel centres
        from -1 to W (a one-pixel apron for sub-pixel interpolation)."""
        xs = np.arange(-1, self.width + 1, dtype=np.float64)
        ys = np.arange(-1, self.height + 1, dtype=np.float64)
        X, Y = np.meshgrid(xs, ys)
        pts = np.stack([X.ravel(), Y.ravel()], 1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)
        und = cv2.undistortPoints(pts, self.K, np.array(self.dist), R=None, P=None, criteria=crit)
        return und.reshape(len(ys), len(xs), 2).astype(np.float32)

    def rays(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, 3) unit ray directions (camera frame) through distorted pixel positions."""
        x = np.asarray(x, np.float32).ravel()
        n = len(x)
        if n == 0:
            return np.zeros((0, 3), np.float32)
        # Maps folded to (rows, 4096): cv2.remap wants sides under 32767.
        rows = -(-n // 4096)
        maps = np.zeros((2, rows * 4096), np.float32)
        maps[0, :n] = x
        maps[1, :n] = np.asarray(y, np.float32).ravel()
        maps += 1.0
        xy = cv2.remap(
            self._undistort_map,
            maps[0].reshape(rows, 4096),
            maps[1].reshape(rows, 4096),
            cv2.INTER_LINEAR,
        ).reshape(-1, 2)[:n]
        d = np.empty((n, 3), np.float32)
        d[:, :2] = xy
        d[:, 2] = 1.0
        d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        return d

    @cached_property
    def pixel_rays(self) -> np.ndarray:
        """(H*W, 3) rays through every pixel centre, row-major."""
        m = self._undistort_map[1:-1, 1:-1].reshape(-1, 2)
        d = np.concatenate([m, np.ones((len(m), 1), np.float32)], 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def look_at(position: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """T_site_camera of a camera at `position` looking at `target`, horizon level
    up to `roll_deg` (positive = clockwise as seen by the photographer)."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.radians(roll_deg)
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


ShotGroup = Literal["survey", "d3m", "d6.5m", "d9m"]
"""The survey, or the monitoring photos at 3, 6.5 and 9 m."""


@dataclass(frozen=True, kw_only=True)
class Shot:
    name: str
    """Path under photos/<epoch>/, e.g. "d3m/IMG_0012.JPG"."""
    epoch: int
    camera_id: str
    intrinsics: Intrinsics
    T_site_camera: np.ndarray
    time: dt.datetime
    group: ShotGroup
    distance_m: float | None
    """Horizontal distance from the crack (monitoring shots)."""
    blur_sigma_px: float
    """Gaussian PSF of defocus + lens, pixels."""
    iso: int
    seed: int
    """Seed of this photo's sensor noise."""


def _crack_point(layout: Layout, z: float) -> np.ndarray:
    s, _ = layout.crack_at(z)
    return surface_point(layout, np.array(float(s)), np.array(z))


def plan_shots(
    layout: Layout, *, survey_cam: tuple[str, Intrinsics], monitor_cam: tuple[str, Intrinsics]
) -> list[Shot]:
    """Every photo of every epoch: the reference survey (drone grid + obliques +
    high views) and, at each epoch, six hand-held photos at 3, 6.5 and 9 m."""
    shots: list[Shot] = []
    counter = 0
    for ei, ep in enumerate(layout.epochs):
        rng = np.random.default_rng([layout.seed, 4242, ei])
        t = ep.start
        poses: list[tuple[ShotGroup, str, Intrinsics, np.ndarray, str, float | None, float]] = []
        if ep.survey:
            views = _curtain_viewpoints if layout.curtain else _survey_viewpoints
            for pos, tgt in views(layout, rng):
                poses.append(
                    (
                        "survey",
                        survey_cam[0],
                        survey_cam[1],
                        look_at(pos, tgt, rng.normal(0, 0.5)),
                        "survey",
                        None,
                        8.0,
                    )
                )
        groups: tuple[tuple[float, ShotGroup], ...] = ((3.0, "d3m"), (6.5, "d6.5m"), (9.0, "d9m"))
        for dist, group in groups:
            yaws = np.linspace(-30, 30, 6) + rng.uniform(-3, 3, 6)
            for k, yaw in enumerate(yaws):
                if dist < 4:
                    zt = (1.05, 2.75)[k % 2] + rng.uniform(-0.1, 0.1)
                else:
                    zt = 1.95 + rng.uniform(-0.15, 0.15)
                c = _crack_point(layout, zt)
                d = dist + rng.uniform(-0.15, 0.15)
                a = np.radians(yaw)
                pos = np.array(
                    [c[0] + d * np.sin(a), c[1] - d * np.cos(a), rng.uniform(1.45, 1.75)]
                )
                tgt = c + rng.normal(0, 0.05, 3)
                poses.append(
                    (
                        group,
                        monitor_cam[0],
                        monitor_cam[1],
                        look_at(pos, tgt, rng.normal(0, 1.5)),
                        group,
                        dist,
                        15.0,
                    )
                )
        for group, cam_id, intr, T, sub, dist_m, dt_s in poses:
            counter += 1
            shots.append(
                Shot(
                    name=f"{sub}/IMG_{1000 + counter:04d}.JPG",
                    epoch=ei,
                    camera_id=cam_id,
                    intrinsics=intr,
                    T_site_camera=T,
                    time=t,
                    group=group,
                    distance_m=dist_m,
                    blur_sigma_px=float(rng.uniform(0.5, 0.8)),
                    iso=int(rng.choice([100, 200, 400])) if group != "survey" else 100,
                    seed=int(rng.integers(0, 2**31 - 1)),
                )
            )
            t = t + dt.timedelta(seconds=dt_s + float(rng.uniform(0, 5)))
    return shots


def _survey_viewpoints(
    layout: Layout, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Drone-like coverage of the whole bastion: façade-parallel grids of both faces
    (~70 % overlap), obliques, the salient corner, and high views of the top."""
    out = []
    H = layout.height_m
    a = np.radians(layout.flank_angle_deg)
    d_b = np.array([np.cos(a), np.sin(a), 0.0])
    n_b = np.array([d_b[1], -d_b[0], 0.0])
    corner = np.array([layout.corner_x_m, 0.0, 0.0])
    jit = lambda: rng.normal(0, 0.15, 3)  # noqa: E731
    for x in np.arange(layout.s_min_m + 1.2, layout.corner_x_m + 0.1, 1.9):
        for z in (1.9, 4.6):
            p = np.array([x, -8.0, z]) + jit()
            out.append((p, np.array([x, 0.0, z - 0.4])))
    for sb in (1.2, 3.0, 4.8):
        base = corner + sb * d_b
        for z in (1.9, 4.6):
            out.append((base + 7.0 * n_b + [0, 0, z] + jit(), base + [0, 0, z - 0.4]))
    bis = (np.array([0, -1.0, 0]) + n_b) / np.linalg.norm(np.array([0, -1.0, 0]) + n_b)
    for z in (2.0, 5.0):
        out.append((corner + 8.5 * bis + [0, 0, z] + jit(), corner + [0, 0, z - 0.6]))
    for x, yaw in ((-6.0, 35), (-3.0, 30), (-1.0, -30), (2.0, -35)):
        r = np.radians(yaw)
        tgt = np.array([x, 0.0, 2.5])
        out.append((tgt + 7.5 * np.array([np.sin(r), -np.cos(r), 0]) + [0, 0, 0.3] + jit(), tgt))
    for x in (-6.0, -2.5, 1.0, 4.5):
        tgt = np.array([x, 0.5, H - 1.0])
        out.append((np.array([x, -6.5, H + 4.5]) + jit(), tgt))
    return out


CURTAIN_STATION_M = 0.74
"""Spacing of the large preset's survey stations along the wall (at 8 m from a face
a survey photo spans ~7.3 m: ~90 % forward overlap, a drone's façade grid)."""


def _curtain_viewpoints(
    layout: Layout, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The large preset's drone survey, in flight order along the whole wall (so that
    the first N photos are a survey of a shorter wall): a station every
    `CURTAIN_STATION_M` on each face with two façade-parallel views (8 m out, 1.9 and
    4.6 m up) and a high oblique of the top, and two views along the bisector of
    every salient corner."""
    out = []
    H = layout.height_m
    s_v = layout.vertex_s_m()
    jit = lambda: rng.normal(0, 0.15, 3)  # noqa: E731
    for k in range(len(s_v) - 1):
        a, b = float(s_v[k]), float(s_v[k + 1])
        n_st = max(1, int((b - a) / CURTAIN_STATION_M))
        for s in a + (np.arange(n_st) + 0.5) * (b - a) / n_st:
            foot = surface_point(layout, np.array(s), np.array(0.0))
            n = np.r_[plan_normal(layout, s), 0.0]
            for z in (1.9, 4.6):
                out.append((foot + 8.0 * n + [0, 0, z] + jit(), foot + [0, 0, z - 0.4]))
            out.append((foot + 6.5 * n + [0, 0, H + 4.5] + jit(), foot - 0.5 * n + [0, 0, H - 1]))
        if 0 < k + 1 < len(s_v) - 1:
            n0 = np.r_[plan_normal(layout, b - 0.5), 0.0]
            n1 = np.r_[plan_normal(layout, b + 0.5), 0.0]
            if np.cross(n0, n1)[2] > 0:  # a salient corner (the wall turns left)
                bis = (n0 + n1) / np.linalg.norm(n0 + n1)
                corner = surface_point(layout, np.array(b), np.array(0.0))
                for z in (2.0, 5.0):
                    out.append((corner + 8.5 * bis + [0, 0, z] + jit(), corner + [0, 0, z - 0.6]))
    return out
