"""Ray casting the bastion: one ray per pixel, then dense supersampling only where
it matters (marker plates, the crack, silhouettes and depth steps).

Radiance is linear RGB. Lighting: sun (with cast shadows where the bastion can
shade itself: the terrain, the top, under the cordon), sky dome and ground bounce;
inside the crack only the sky seen through the gap lights its faces.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from sample_site.camera import Intrinsics
from sample_site.geometry import MarkerPose, Material, Part, transformed
from sample_site.layout import Layout
from sample_site.texture import Atlas, put_rows, take_rows

PAPER_WHITE = 0.80
INK_BLACK = 0.03
_CAST_SHADOW = np.zeros(len(Material), bool)
"""Materials that the bastion can shade from the sun (the wall, only under the cordon)."""
_CAST_SHADOW[[Material.TERRAIN, Material.GRASS_TOP, Material.PLATE_EDGE, Material.DEVICE]] = True


@dataclass(frozen=True, kw_only=True)
class Lighting:
    sun_dir: np.ndarray
    """Unit vector towards the sun, site frame."""
    sun: np.ndarray
    """Sun irradiance on a surface facing it, linear RGB (sky = ~1)."""
    sky: np.ndarray
    """Sky irradiance on an upward surface, linear RGB."""


def marker_bits(dictionary: str, marker_id: int) -> np.ndarray:
    """(6, 6) uint8 cells (border included), 1 = white, row 0 at the top."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    img = cv2.aruco.generateImageMarker(d, marker_id, 6, borderBits=1)
    return (img > 127).astype(np.uint8)


class EpochScene:
    """The scene of one epoch: parts placed (moving block moved) in a ray-casting scene.

    `threads`: ray-casting threads (0 = open3d's choice, all cores); a render
    worker that shares the machine with others should use 1.
    """

    def __init__(self, parts: list[Part], T_site_moving: np.ndarray, *, threads: int = 0):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.parts: list[Part] = []
        self.threads = threads
        for p in parts:
            q = transformed(p, T_site_moving) if p.block == "moving" else p
            gid = self.scene.add_triangles(
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(q.vertices)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(q.triangles)),
            )
            assert gid == len(self.parts)
            self.parts.append(q)
        self.material = np.array([int(p.material) for p in self.parts] + [-1], np.int8)
        self.marker_id = np.array([p.marker_id for p in self.parts] + [-1], np.int32)
        n_tri = np.array([len(p.triangles) for p in self.parts])
        self.tri_offset = np.concatenate([[0], np.cumsum(n_tri)[:-1], [0]]).astype(np.int64)
        self.tri_attrs = attribute_table(self.parts)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins  # broadcast: one camera centre
        rays[:, 3:] = dirs
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        out = {
            k: ans[k].numpy()
            for k in (
                "t_hit",
                "geometry_ids",
                "primitive_ids",
                "primitive_uvs",
                "primitive_normals",
            )
        }
        gid = out["geometry_ids"]
        # INVALID_ID (uint32 max) -> len(parts): the sky.
        out["gid"] = np.minimum(gid, np.uint32(len(self.parts))).astype(np.int32)
        return out

    def occluded(self, points: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(N,) bool: is the ray from each point towards `direction` blocked?"""
        rays = np.empty((len(points), 6), np.float32)
        rays[:, :3] = points
        rays[:, 3:] = direction
        return (
            self.scene.test_occlusions(
                o3d.core.Tensor.from_numpy(rays), tnear=1e-4, nthreads=self.threads
            )
            .numpy()
            .astype(bool)
        )


def attribute_table(parts: list[Part]) -> np.ndarray:
    """(total triangles, 6) float32: per triangle a0, a1 - a0, a2 - a0 of the vertex
    attributes, so that a hit's attributes are one gather and two multiply-adds."""
    out = []
    for p in parts:
        a = p.attrs[p.triangles]  # (M, 3, 2)
        out.append(np.concatenate([a[:, 0], a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]], 1))
    return np.concatenate(out).astype(np.float32)


class Renderer:
    def __init__(
        self,
        layout: Layout,
        *,
        wall: Atlas,
        ground: Atlas,
        markers: list[MarkerPose],
        dictionary: str,
    ):
        self.layout = layout
        self.wall = wall
        self.ground = ground
        # Marker id -> row of the stacked bit grids and sizes.
        self.marker_row = np.zeros(max([m.id for m in markers] + [0]) + 2, np.intp)
        self.marker_row[[m.id for m in markers]] = np.arange(len(markers))
        self.bits = np.stack([marker_bits(dictionary, m.id) for m in markers] or [np.ones((6, 6))])
        self.sizes = np.array([m.size_m for m in markers] or [1.0], np.float32)

    # --- shading ---------------------------------------------------------------
    def shade(
        self,
        es: EpochScene,
        origin: np.ndarray,
        dirs: np.ndarray,
        hit: dict[str, np.ndarray],
        spread: float,
        light: Lighting,
    ) -> np.ndarray:
        """Radiance (N, 3) of rays; `spread` = ray spacing, radians (footprints)."""
        gid_all = hit["gid"]
        sky = gid_all == len(es.parts)
        n_sky = int(np.count_nonzero(sky))
        out = np.empty((len(dirs), 3), np.float32)
        if n_sky:
            dz = np.clip(dirs[sky, 2], -0.2, 1.0)[:, None]
            out[sky] = light.sky * (
                (1.1 - 0.5 * dz) + np.array([-0.35, -0.2, 0.1], np.float32) * dz
            )
        if n_sky == len(dirs):
            return out
        if n_sky:
            idx = np.flatnonzero(~sky)
            gid, d, t = take_rows(gid_all, idx), take_rows(dirs, idx), take_rows(hit["t_hit"], idx)
            n, uv = take_rows(hit["primitive_normals"], idx), take_rows(hit["primitive_uvs"], idx)
            prim = take_rows(hit["primitive_ids"], idx)
        else:
            gid, d, t = gid_all, dirs, hit["t_hit"]
            n, uv, prim = hit["primitive_normals"], hit["primitive_uvs"], hit["primitive_ids"]
        mat = es.material[gid]
        dn = np.einsum("ij,ij->i", n, d)
        n *= np.where(dn > 0, np.float32(-1.0), np.float32(1.0))[:, None]  # face the ray
        np.abs(dn, out=dn)
        fp = t * np.float32(spread) / np.maximum(dn, np.float32(0.25))
        tab = take_rows(es.tri_attrs, es.tri_offset[gid] + prim)
        attrs = tab[:, 2:4] * uv[:, 0:1]
        attrs += tab[:, 4:6] * uv[:, 1:2]
        attrs += tab[:, 0:2]
        m_n = len(gid)
        albedo = np.empty((m_n, 3), np.float32)
        cavity = np.ones(m_n, np.float32)
        counts = np.bincount(mat, minlength=len(Material))
        for m in np.flatnonzero(counts):
            sel = slice(None) if counts[m] == m_n else np.flatnonzero(mat == m)
            at, fps = take_rows(attrs, sel), take_rows(fp, sel)
            put = functools.partial(put_rows, albedo, sel)
            if m == Material.WALL:
                put(self.wall.sample(at[:, 0], at[:, 1], fps))
            elif m == Material.TERRAIN:
                g1 = self.ground.sample(at[:, 0], at[:, 1], fps)
                # A trodden gravel strip along the foot of the walls.
                foot = np.clip((at[:, 1] + 1.6) / 0.5, 0, 1) * (
                    at[:, 0] < self.layout.corner_x_m + 0.8
                )
                gravel = (
                    0.34
                    * (0.55 + 1.6 * g1.mean(1, keepdims=True))
                    * np.array([1.0, 0.93, 0.82], np.float32)
                )
                put(g1 * (1 - foot[:, None]) + gravel * foot[:, None])
            elif m == Material.GRASS_TOP:
                g = self.ground.sample(at[:, 0] * 0.7 + 1.3, at[:, 1] * 0.7, fps)
                put(g * np.array([0.8, 1.15, 0.7], np.float32))
            elif m == Material.STONE_CAP:
                g2 = self.ground.sample(at[:, 0] * 0.5 + 2.0, at[:, 1] * 0.5 + 1.0, fps)
                k = 0.75 + 1.2 * (g2.mean(1, keepdims=True) - 0.1)
                put(np.array([0.42, 0.39, 0.33], np.float32) * np.clip(k, 0.5, 1.2))
            elif m == Material.CRACK:
                _, w = self.layout.crack_at(at[:, 1])
                put(np.array([0.16, 0.1, 0.07], np.float32))
                # Light reaching a crack face at depth d through a gap w: ~ w / (w + 2 d).
                cavity[sel] = w / (w + 2.0 * np.maximum(at[:, 0], 0.0))
            elif m == Material.PLATE:
                put(self._plate(self.marker_row[es.marker_id[take_rows(gid, sel)]], at))
            elif m == Material.DEVICE:
                put(at[:, 0:1] * np.array([1.0, 1.0, 0.97], np.float32))
            else:
                put(0.6)
        cos_l = np.clip(n @ light.sun_dir.astype(np.float32), 0.0, None)
        vis = np.ones(m_n, np.float32)
        if light.sun.max() > 0:
            need = (cos_l > 0) & _CAST_SHADOW[mat]
            # Under the cordon the torus shades the wall when the sun is high.
            need |= (
                (cos_l > 0)
                & (mat == Material.WALL)
                & (np.abs(attrs[:, 1] - self.layout.scarp_top_m + 0.3) < 0.45)
            )
            sel = np.flatnonzero(need)
            if len(sel):
                p = take_rows(d, sel) * take_rows(t, sel)[:, None]
                p += take_rows(n, sel) * np.float32(1e-3)
                p += origin
                vis[sel] = 1.0 - es.occluded(p, light.sun_dir).astype(np.float32)
        crack = mat == Material.CRACK
        vis[crack] = np.clip(cavity[crack] * 3 - 2, 0, 1)
        # Sun and sky (a dome, brighter up, plus a little ground bounce), one product.
        k_sun = cos_l * vis
        k_sky = (np.float32(0.66) + np.float32(0.34) * n[:, 2]) * cavity
        light_rgb = np.stack([k_sun, k_sky], 1) @ np.stack([light.sun, light.sky]).astype(
            np.float32
        )
        albedo *= light_rgb
        if n_sky:
            put_rows(out, idx, albedo)
            return out
        return albedo

    def _plate(self, marker_index: np.ndarray, xy: np.ndarray) -> np.ndarray:
        s = self.sizes[marker_index]
        x, y = xy[:, 0], xy[:, 1]
        inside = (np.abs(x) < s / 2) & (np.abs(y) < s / 2)
        col = np.clip(np.floor((x + s / 2) / (s / 6)), 0, 5).astype(np.intp)
        row = np.clip(np.floor((s / 2 - y) / (s / 6)), 0, 5).astype(np.intp)
        white = np.where(inside, self.bits[marker_index, row, col] > 0, True)
        a = np.where(white, PAPER_WHITE, INK_BLACK).astype(np.float32)
        return np.stack([a * 0.98, a, a * 0.95], 1)

    # --- images ----------------------------------------------------------------
    def render(
        self,
        es: EpochScene,
        intr: Intrinsics,
        T_site_camera: np.ndarray,
        light: Lighting,
        *,
        rng: np.random.Generator,
        ss: int = 4,
    ) -> tuple[np.ndarray, dict[str, float]]:
        """Linear radiance (H, W, 3) float32, and counts {rays, supersampled_px} and
        CPU seconds {pixel_rays_s, cast_s, shade_s (one ray a pixel), supersample_s}."""
        W, H = intr.width, intr.height
        R, o = T_site_camera[:3, :3].astype(np.float32), T_site_camera[:3, 3].astype(np.float32)
        spread = 1.0 / intr.fx
        img = np.empty((H * W, 3), np.float32)
        gid: np.ndarray = np.empty(H * W, np.int32)
        t: np.ndarray = np.empty(H * W, np.float32)
        c0 = time.process_time()
        rays = intr.pixel_rays  # cached per camera
        # Bands of ~3 Mpx bound the memory at full resolution (18 Mpx photos).
        band = max(1, 3_000_000 // W) * W
        cpu = {"pixel_rays_s": time.process_time() - c0, "cast_s": 0.0, "shade_s": 0.0}
        c0 = time.process_time()
        for a in range(0, H * W, band):
            dirs = rays[a : a + band] @ R.T
            hit = es.cast(o, dirs)
            c1 = time.process_time()
            img[a : a + band] = self.shade(es, o, dirs, hit, spread, light)
            c2 = time.process_time()
            cpu["cast_s"] += c1 - c0
            cpu["shade_s"] += c2 - c1
            c0 = c2
            gid[a : a + band] = hit["gid"]
            t[a : a + band] = np.where(np.isfinite(hit["t_hit"]), hit["t_hit"], 1e4)
        gid = gid.reshape(H, W)
        t = t.reshape(H, W)
        mat = es.material[gid]
        # Supersample where one ray per pixel is wrong: object boundaries and depth
        # steps (silhouettes, the crack's lips, plate edges), inside the crack, and
        # along the printed edges of the markers (a contrast test on the plates).
        need = np.isin(mat, [Material.PLATE_EDGE, Material.CRACK])
        lum = (img[:, 0] + img[:, 1] + img[:, 2]).reshape(H, W) / np.float32(3.0)
        plate = mat == Material.PLATE
        for axis in (0, 1):
            dg = np.diff(gid, axis=axis) != 0
            tt = t[:-1, :] if axis == 0 else t[:, :-1]
            e = dg | (np.abs(np.diff(t, axis=axis)) > 0.02 * np.minimum(tt, 1e3))
            pl = (plate[:-1, :] if axis == 0 else plate[:, :-1]) | (
                plate[1:, :] if axis == 0 else plate[:, 1:]
            )
            ll = lum[:-1, :] if axis == 0 else lum[:, :-1]
            e |= pl & (np.abs(np.diff(lum, axis=axis)) > 0.15 * np.maximum(ll, 1e-6))
            if axis == 0:
                need[:-1] |= e
                need[1:] |= e
            else:
                need[:, :-1] |= e
                need[:, 1:] |= e
        # Flagging both pixels of every differing 4-neighbour pair is enough: a
        # straight edge that crosses a pixel's footprint always separates its centre
        # from one of its 4 neighbours' (the neighbour along the larger component of
        # the edge normal), so no dilation is needed (it doubled the rays).
        ys, xs = np.nonzero(need)
        k = len(xs)
        if k:
            g = (np.arange(ss) + 0.5) / ss - 0.5
            ox, oy = np.meshgrid(g, g)
            jx = ox.ravel()[None, :] + rng.uniform(-0.5, 0.5, (k, ss * ss)) / ss
            jy = oy.ravel()[None, :] + rng.uniform(-0.5, 0.5, (k, ss * ss)) / ss
            px = (xs[:, None] + jx).ravel()
            py = (ys[:, None] + jy).ravel()
            acc = np.zeros((k * ss * ss, 3), np.float32)
            step = 2_000_000
            for a in range(0, len(px), step):
                d = intr.rays(px[a : a + step], py[a : a + step]) @ R.T
                h2 = es.cast(o, d)
                acc[a : a + step] = self.shade(es, o, d, h2, spread / ss, light)
            flat = img.reshape(-1, 3)
            flat[ys * W + xs] = acc.reshape(k, ss * ss, 3).mean(1)
        return img.reshape(H, W, 3), {
            "rays": float(H * W + k * ss * ss),
            "supersampled_px": float(k),
            **cpu,
            "supersample_s": time.process_time() - c0,
        }
