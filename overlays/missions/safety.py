"""Clearance from the model: viewpoints, legs, line of sight, re-routing.

`Clearance` holds the site's mesh in open3d's ray-casting scene (a BVH, built once)
and answers, in the site frame (metres):

* `distance(points)`: unsigned distance to the nearest triangle;
* `leg_clearance(a, b)`: a lower bound of the distance from the segment a→b to the
  mesh (sampled, with the Lipschitz bound between samples, refined where it matters);
* `sees(position, target)`: the ray from the camera reaches the target without
  hitting the structure first;
* `route(a, b, safety_m)`: the straight leg when it is clear, else a detour (out from
  the wall, across, back in; or over the top), else None.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fortezza.errors import UserError
from fortezza.site import SiteFolder

logger = logging.getLogger(__name__)

TOL_M = 0.001
"""Tolerance of the clearance checks, metres: the float32 precision of open3d's
distances and the sampling bound's refinement limit."""

MESH_FILES = ("mesh.glb", "mesh.obj", "mesh_full.ply")
"""Model files tried (model/ of the site folder, site frame): the web-budget mesh the
viewer shows first (100 k triangles: its distance queries take milliseconds, and its
decimation error is millimetres against a safety distance of metres), the full mesh
last (millions of triangles: tens of seconds to index)."""


def load_site_mesh(site: SiteFolder) -> tuple[np.ndarray, np.ndarray, Path]:
    """(vertices (N, 3) metres, faces (M, 3), path) of the site's model.

    Raises:
        UserError: no model (build it with `fortezza process`).
    """
    import trimesh

    for name in MESH_FILES:
        path = site.model_dir / name
        if path.is_file():
            mesh = trimesh.load(path, process=False, force="mesh")
            if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces):
                return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), path
    raise UserError(
        f"{site.model_dir}: no model to check the flight against (mesh_full.ply, mesh.obj "
        f"or mesh.glb); build it with `fortezza process {site.root}`, or plan without the "
        "check (--no-model-check) and review every leg yourself"
    )


@dataclass(frozen=True, kw_only=True)
class Route:
    """A leg as flown: the straight segment or a detour through via points."""

    points: tuple[tuple[float, float, float], ...]
    """Start, via points, end; metres, site frame."""
    clearance_m: float
    """Lower bound of the distance from the route to the mesh, metres."""
    detour: str = ""
    """"" (straight), "out" (back off from the wall) or "over" (over the top)."""

    @property
    def length_m(self) -> float:
        p = np.asarray(self.points, float)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


class Clearance:
    """Distances and rays against a triangle mesh (site frame, metres)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, step_m: float = 0.1) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)),
        )
        self.step_m = step_m
        v = np.asarray(vertices, float)
        self.lo, self.hi = v.min(axis=0), v.max(axis=0)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) unsigned distance of each point to the mesh, metres."""
        q = self._o3d.core.Tensor.from_numpy(
            np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=np.float32)))
        )
        return self.scene.compute_distance(q).numpy().astype(float)

    def away(self, point: np.ndarray) -> np.ndarray:
        """(3,) horizontal unit vector from the nearest surface point towards `point`."""
        q = self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(point, dtype=np.float32)[None])
        c = self.scene.compute_closest_points(q)["points"].numpy()[0].astype(float)
        d = np.asarray(point, float) - c
        d[2] = 0.0
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-9 else np.array([0.0, -1.0, 0.0])

    def path_clearance(self, points: np.ndarray, *, floor_m: float | None = None) -> float:
        """Lower bound of the distance from the polyline `points` (K, 3) to the mesh.

        Sampled every `step_m`; between two samples at distances d₀, d₁ a step h apart
        no point is closer than (d₀ + d₁ − h) / 2 (distance is 1-Lipschitz). Intervals
        whose bound falls below `floor_m` are halved until it holds or they are
        `TOL_M` short, so the bound is within `TOL_M` of the truth where it matters.
        """
        pts = np.asarray(points, float)
        a_list, b_list = [], []
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / self.step_m)))
            t = np.linspace(0.0, 1.0, n + 1)[:, None]
            s = a + t * (b - a)
            a_list.append(s[:-1])
            b_list.append(s[1:])
        A, B = np.vstack(a_list), np.vstack(b_list)
        dA, dB = self.distance(A), self.distance(B)
        best = float(min(dA.min(), dB.min()))
        bounds: list[np.ndarray] = []
        while len(A):
            h = np.linalg.norm(B - A, axis=1)
            bound = (dA + dB - h) / 2
            if floor_m is None:
                bounds.append(bound)
                break
            bad = (bound < floor_m) & (h > TOL_M)
            bounds.append(bound[~bad])
            if not bad.any():
                break
            A, B, dA, dB = A[bad], B[bad], dA[bad], dB[bad]
            M = (A + B) / 2
            dM = self.distance(M)
            best = min(best, float(dM.min()))
            A, B = np.vstack([A, M]), np.vstack([M, B])
            dA, dB = np.concatenate([dA, dM]), np.concatenate([dM, dB])
        lower = float(np.concatenate(bounds).min()) if bounds else best
        return min(lower, best)

    def leg_clearance(self, a: np.ndarray, b: np.ndarray, *, floor_m: float | None = None) -> float:
        return self.path_clearance(np.vstack([a, b]), floor_m=floor_m)

    def sees(self, position: np.ndarray, target: np.ndarray, *, tol_m: float = 0.05) -> bool:
        """True when the first surface the ray from `position` towards `target` meets
        is within `tol_m` of the target (or nothing is met before it): a sensor box
        or a marker plate standing proud of the wall counts as the target."""
        p, t = np.asarray(position, float), np.asarray(target, float)
        d = t - p
        dist = float(np.linalg.norm(d))
        ray = np.concatenate([p, d / max(dist, 1e-12)]).astype(np.float32)
        hit = float(
            self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(ray[None].copy()))[
                "t_hit"
            ].numpy()[0]
        )
        if not np.isfinite(hit) or hit >= dist - tol_m:
            return True
        return float(np.linalg.norm(p + hit * d / dist - t)) <= tol_m

    def route(
        self,
        a: np.ndarray,
        b: np.ndarray,
        *,
        safety_m: float,
        max_altitude_m: float | None = None,
        max_out_m: float = 30.0,
    ) -> Route | None:
        """The straight leg a→b if it keeps `safety_m`, else the shortest safe detour
        (out from the wall by 1, 2, 4 … m, across, back in; or over the structure's
        top), else None. `max_altitude_m`: highest z a detour may reach."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        floor = safety_m - TOL_M
        c = self.leg_clearance(a, b, floor_m=floor)
        if c >= floor:
            return Route(points=(tuple(a), tuple(b)), clearance_m=c)
        options: list[Route] = []
        out = self.away(a) + self.away(b)
        out = out / (np.linalg.norm(out) or 1.0)
        k = 1.0
        while k <= max_out_m:
            path = np.vstack([a, a + k * out, b + k * out, b])
            c = self.path_clearance(path, floor_m=floor)
            if c >= floor:
                options.append(Route(points=_tuple(path), clearance_m=c, detour="out"))
                break
            k *= 2
        top = float(self.hi[2]) + safety_m + self.step_m
        if max_altitude_m is None or top <= max_altitude_m:
            za = max(top, a[2], b[2])
            path = np.vstack([a, [a[0], a[1], za], [b[0], b[1], za], b])
            c = self.path_clearance(path, floor_m=floor)
            if c >= floor:
                options.append(Route(points=_tuple(path), clearance_m=c, detour="over"))
        return min(options, key=lambda r: r.length_m) if options else None


def _tuple(path: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(x), float(y), float(z)) for x, y, z in path)
