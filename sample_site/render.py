"""Ray casting the bastion: one ray per pixel, then dense supersampling only where
it matters (marker plates, the crack, silhouettes and depth steps).

Radiance is linear RGB. Lighting: sun (with cast shadows where the bastion can
shade itself: the terrain, the top, under the cordon), sky dome and ground bounce;
inside the crack only the sky seen through the gap lights its faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from sample_site.camera import Intrinsics
from sample_site.geometry import MarkerPose, Material, Part, transformed
from sample_site.layout import Layout
from sample_site.texture import Atlas

PAPER_WHITE = 0.80
INK_BLACK = 0.03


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
    """The scene of one epoch: parts placed (moving block moved) in a ray-casting scene."""

    def __init__(self, parts: list[Part], T_site_moving: np.ndarray):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.parts: list[Part] = []
        for p in parts:
            q = transformed(p, T_site_moving) if p.block == "moving" else p
            gid = self.scene.add_triangles(
                o3d.core.Tensor(q.vertices), o3d.core.Tensor(q.triangles)
            )
            assert gid == len(self.parts)
            self.parts.append(q)
        self.material = np.array([int(p.material) for p in self.parts] + [-1], np.int32)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins  # broadcast: one camera centre
        rays[:, 3:] = dirs
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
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
        gid = out["geometry_ids"].astype(np.int64)
        gid[gid >= len(self.parts)] = len(self.parts)  # INVALID_ID -> sky
        out["gid"] = gid
        return out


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
        self.bits = {m.id: marker_bits(dictionary, m.id) for m in markers}
        self.sizes = {m.id: m.size_m for m in markers}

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
        mat_all = es.material[gid_all]
        sky = mat_all < 0
        n_sky = int(np.count_nonzero(sky))
        # Shade only what was hit when much is sky; else every ray (no gathers).
        idx = np.flatnonzero(~sky) if n_sky > len(dirs) // 4 else slice(None)
        gid, mat, d = gid_all[idx], mat_all[idx], dirs[idx]
        t = hit["t_hit"][idx]
        n = hit["primitive_normals"][idx]
        dn = np.einsum("ij,ij->i", n, d)
        n *= np.where(dn > 0, np.float32(-1.0), np.float32(1.0))[:, None]
        fp = t * spread / np.maximum(np.abs(dn), 0.25)
        uv = hit["primitive_uvs"][idx]
        prim = hit["primitive_ids"][idx]
        m_n = len(gid)
        albedo = np.empty((m_n, 3), np.float32)
        attrs = np.empty((m_n, 2), np.float32)
        cavity = np.ones(m_n, np.float32)
        counts = np.bincount(gid, minlength=len(es.parts) + 1)[: len(es.parts)]
        for g in np.flatnonzero(counts):
            sel = np.flatnonzero(gid == g)
            part = es.parts[g]
            tri = part.triangles[prim[sel]]
            a = part.attrs
            u, v = uv[sel, 0:1], uv[sel, 1:2]
            at = a[tri[:, 0]] * (1 - u - v) + a[tri[:, 1]] * u + a[tri[:, 2]] * v
            attrs[sel] = at
            m = part.material
            if m == Material.WALL:
                albedo[sel] = self.wall.sample(at[:, 0], at[:, 1], fp[sel])
            elif m == Material.TERRAIN:
                g1 = self.ground.sample(at[:, 0], at[:, 1], fp[sel])
                # A trodden gravel strip along the foot of the walls.
                foot = np.clip((at[:, 1] + 1.6) / 0.5, 0, 1) * (
                    at[:, 0] < self.layout.corner_x_m + 0.8
                )
                gravel = (
                    0.34
                    * (0.55 + 1.6 * g1.mean(1, keepdims=True))
                    * np.array([1.0, 0.93, 0.82], np.float32)
                )
                albedo[sel] = g1 * (1 - foot[:, None]) + gravel * foot[:, None]
            elif m == Material.GRASS_TOP:
                albedo[sel] = self.ground.sample(
                    at[:, 0] * 0.7 + 1.3, at[:, 1] * 0.7, fp[sel]
                ) * np.array([0.8, 1.15, 0.7], np.float32)
            elif m == Material.STONE_CAP:
                g2 = self.ground.sample(at[:, 0] * 0.5 + 2.0, at[:, 1] * 0.5 + 1.0, fp[sel])
                k = 0.75 + 1.2 * (g2.mean(1, keepdims=True) - 0.1)
                albedo[sel] = np.array([0.42, 0.39, 0.33], np.float32) * np.clip(k, 0.5, 1.2)
            elif m == Material.CRACK:
                _, w = self.layout.crack_at(at[:, 1])
                albedo[sel] = np.array([0.16, 0.1, 0.07], np.float32)
                # Light reaching a crack face at depth d through a gap w: ~ w / (w + 2 d).
                cavity[sel] = w / (w + 2.0 * np.maximum(at[:, 0], 0.0))
            elif m == Material.PLATE:
                albedo[sel] = self._plate(part.marker_id, at)
            elif m == Material.DEVICE:
                albedo[sel] = at[:, 0:1] * np.array([1.0, 1.0, 0.97], np.float32)
            else:
                albedo[sel] = 0.6
        cos_l = np.clip(n @ light.sun_dir.astype(np.float32), 0.0, None)
        vis = np.ones(m_n, np.float32)
        if light.sun.max() > 0:
            need = (cos_l > 0) & np.isin(
                mat, [Material.TERRAIN, Material.GRASS_TOP, Material.PLATE_EDGE, Material.DEVICE]
            )
            # Under the cordon the torus shades the wall when the sun is high.
            need |= (
                (cos_l > 0)
                & (mat == Material.WALL)
                & (np.abs(attrs[:, 1] - self.layout.scarp_top_m + 0.3) < 0.45)
            )
            if need.any():
                p = origin + d[need] * t[need, None] + n[need] * 1e-3
                rays = np.concatenate([p, np.broadcast_to(light.sun_dir, p.shape)], 1).astype(
                    np.float32
                )
                occ = es.scene.test_occlusions(o3d.core.Tensor(rays), tnear=1e-4).numpy()
                vis[need] = 1.0 - occ.astype(np.float32)
        crack = mat == Material.CRACK
        vis[crack] = np.clip(cavity[crack] * 3 - 2, 0, 1)
        nz = n[:, 2:3]
        sky_term = ((0.6 + 0.4 * nz) + 0.12 * (0.5 - 0.5 * nz)) * light.sky.astype(np.float32)
        rad = albedo * (
            light.sun.astype(np.float32) * (cos_l * vis)[:, None] + sky_term * cavity[:, None]
        )
        if isinstance(idx, slice):
            out = rad
        else:
            out = np.empty((len(dirs), 3), np.float32)
            out[idx] = rad
        if n_sky:
            dz = np.clip(dirs[sky, 2], -0.2, 1.0)[:, None]
            out[sky] = light.sky * (
                (1.1 - 0.5 * dz) + np.array([-0.35, -0.2, 0.1], np.float32) * dz
            )
        return out

    def _plate(self, marker_id: int, xy: np.ndarray) -> np.ndarray:
        s = self.sizes[marker_id]
        bits = self.bits[marker_id]
        x, y = xy[:, 0], xy[:, 1]
        inside = (np.abs(x) < s / 2) & (np.abs(y) < s / 2)
        col = np.clip(np.floor((x + s / 2) / (s / 6)), 0, 5).astype(int)
        row = np.clip(np.floor((s / 2 - y) / (s / 6)), 0, 5).astype(int)
        white = np.where(inside, bits[row, col] > 0, True)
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
        """Linear radiance (H, W, 3) float32 and counts {rays, supersampled_px}."""
        W, H = intr.width, intr.height
        R, o = T_site_camera[:3, :3].astype(np.float32), T_site_camera[:3, 3].astype(np.float32)
        spread = 1.0 / intr.fx
        img = np.empty((H * W, 3), np.float32)
        gid = np.empty(H * W, np.int32)
        t = np.empty(H * W, np.float32)
        rays = intr.pixel_rays
        # Bands of ~3 Mpx bound the memory at full resolution (18 Mpx photos).
        band = max(1, 3_000_000 // W) * W
        for a in range(0, H * W, band):
            dirs = rays[a : a + band] @ R.T
            hit = es.cast(o, dirs)
            img[a : a + band] = self.shade(es, o, dirs, hit, spread, light)
            gid[a : a + band] = hit["gid"]
            t[a : a + band] = np.where(np.isfinite(hit["t_hit"]), hit["t_hit"], 1e4)
        gid = gid.reshape(H, W)
        t = t.reshape(H, W)
        mat = es.material[gid]
        # Supersample where one ray per pixel is wrong: object boundaries and depth
        # steps (silhouettes, the crack's lips, plate edges), inside the crack, and
        # along the printed edges of the markers (a contrast test on the plates).
        need = np.isin(mat, [Material.PLATE_EDGE, Material.CRACK])
        lum = img.reshape(H, W, 3).mean(2)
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
        need = cv2.dilate(need.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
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
        }
