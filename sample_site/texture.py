"""Procedural textures of the bastion, baked into mip-mapped atlases.

The wall atlas is indexed by the wall's surface coordinates (s along the wall, z
up; metres), which travel with each block as vertex attributes, so the masonry
moves with the block it belongs to. The ground atlas tiles the terrain. Albedos
are linear RGB in [0, 1]; atlases store them gamma-2 encoded in uint8 to keep
memory small (a 2 mm atlas of the 18 x 6.5 m bastion is ~90 MB).

Sampling picks the mip level from each ray's footprint on the surface (metres per
pixel), so distant masonry is filtered as a lens would average it instead of
aliasing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sample_site.choices import Preset
from sample_site.layout import Layout

# Linear-RGB palettes (from sRGB swatches of Livorno brick, panchina and limestone).
_BRICKS = np.array(
    [
        [0.34, 0.13, 0.075],
        [0.27, 0.09, 0.055],
        [0.40, 0.19, 0.10],
        [0.16, 0.075, 0.05],
        [0.44, 0.27, 0.15],
        [0.30, 0.16, 0.11],
    ],
    np.float32,
)
_BRICK_P = np.cumsum([0.3, 0.26, 0.18, 0.08, 0.08, 0.1])
_MORTAR = np.array([0.36, 0.33, 0.27], np.float32)
_PANCHINA = np.array([0.43, 0.36, 0.25], np.float32)
_LIMESTONE = np.array([0.58, 0.55, 0.48], np.float32)
_MOSS = np.array([0.05, 0.065, 0.035], np.float32)
_LICHEN = np.array([0.42, 0.36, 0.2], np.float32)
_CAPER = np.array([0.04, 0.09, 0.025], np.float32)


def _flat_map(x: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    """cv2.remap wants 2D maps shorter than 32767 per side: fold N points."""
    shape = x.shape
    n = x.size
    cols = 4096
    rows = -(-n // cols)
    pad = rows * cols - n
    flat = np.concatenate([x.ravel().astype(np.float32), np.zeros(pad, np.float32)])
    return flat.reshape(rows, cols), shape


class Noise:
    """Smooth value noise of wavelength `scale_m` over a bounded domain (bicubic
    interpolation of a random lattice); deterministic from the generator."""

    def __init__(
        self, rng: np.random.Generator, scale_m: float, x0: float, y0: float, w_m: float, h_m: float
    ):
        self.scale = scale_m
        self.x0, self.y0 = x0 - 2 * scale_m, y0 - 2 * scale_m
        nx = int(np.ceil(w_m / scale_m)) + 5
        ny = int(np.ceil(h_m / scale_m)) + 5
        if nx >= 32000 or ny >= 32000:
            raise ValueError("noise lattice too fine for its domain")
        self.grid = rng.random((ny, nx), dtype=np.float32)

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """At arbitrary points (any shape)."""
        mx, shape = _flat_map((np.asarray(x) - self.x0) / self.scale)
        my, _ = _flat_map((np.asarray(y) - self.y0) / self.scale)
        v = cv2.remap(self.grid, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        return v.ravel()[: int(np.prod(shape))].reshape(shape)

    def on_grid(self, g: Grid, *, ks: float = 1.0, kz: float = 1.0, ds: float = 0.0) -> np.ndarray:
        """On a regular grid, at (ks * s + ds, kz * z): much faster than __call__."""
        lam = self.scale
        M = np.array(
            [
                [ks * g.ds / lam, 0.0, (ks * g.s0 + ds - self.x0) / lam],
                [0.0, kz * g.dz / lam, (kz * g.z0 - self.y0) / lam],
            ]
        )
        return cv2.warpAffine(
            self.grid,
            M,
            (g.ns, g.nz),
            flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_WRAP,
        )


@dataclass(frozen=True)
class Grid:
    """A regular grid of surface coordinates: s = s0 + j ds, z = z0 + i dz."""

    s0: float
    ds: float
    ns: int
    z0: float
    dz: float
    nz: int

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        s = (self.s0 + np.arange(self.ns) * self.ds).astype(np.float32)
        z = (self.z0 + np.arange(self.nz) * self.dz).astype(np.float32)
        return np.meshgrid(s, z)


def _hash01(*ints: np.ndarray | int) -> np.ndarray:
    """A cheap deterministic hash of integer lattice indices to [0, 1)."""
    acc = np.zeros(np.broadcast(*ints).shape, np.float64)
    for k, i in enumerate(ints):
        acc = acc + np.asarray(i, np.float64) * (12.9898 + 66.0 * k) + 0.1 * k
    v = np.sin(acc) * 43758.5453
    return (v - np.floor(v)).astype(np.float32)


@dataclass
class Atlas:
    """A mip-mapped texture over a rectangle of surface coordinates."""

    levels: list[np.ndarray]
    """uint8 (H, W, 3) images, gamma-2 encoded linear albedo; level k is 2^k coarser."""
    x0: float
    y0: float
    texel_m: float
    wrap: bool = False

    def sample(self, x: np.ndarray, y: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
        """Linear albedo (N, 3) at surface coords (x, y), trilinear in footprint
        (bilinear in each of the two nearest mip levels, decoded to linear, then
        blended)."""
        n_lv = len(self.levels)
        inv = np.float32(1.0 / self.texel_m)
        lvl = np.log2(np.maximum(np.asarray(footprint_m, np.float32) * inv, np.float32(1e-6)))
        np.clip(lvl, 0.0, n_lv - 1.0001, out=lvl)
        # Group -1: magnified (footprint under a texel), level 0 alone.
        lo = np.where(lvl > 0, lvl.astype(np.int32), -1)
        out = np.empty((len(x), 3), np.float32)
        counts = np.bincount(lo + 1, minlength=n_lv + 1)
        for k in np.flatnonzero(counts) - 1:
            sel = slice(None) if counts[k + 1] == len(x) else np.flatnonzero(lo == k)
            m = int(counts[k + 1])
            if k < 0:
                mixed = self._bilinear(0, take_rows(x, sel), take_rows(y, sel))
            else:
                frac = _folded(take_rows(lvl, sel), np.float32(1.0), np.float32(-k))
                xs, ys = take_rows(x, sel), take_rows(y, sel)
                a0 = self._bilinear(k, xs, ys)
                a1 = self._bilinear(k + 1, xs, ys)
                mixed = cv2.blendLinear(a0, a1, np.float32(1.0) - frac, frac)
            if m == len(x):
                return mixed.reshape(-1, 3)[:m]
            put_rows(out, sel, mixed.reshape(-1, 3)[:m])
        return out

    def _bilinear(self, k: int | np.integer, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Linear albedo at level k, folded (rows, _FOLD, 3) float32 (see `_folded`)."""
        sc = np.float32(0.5**k / self.texel_m)
        mx = _folded(x, sc, np.float32(-self.x0 * sc - 0.5))
        my = _folded(y, sc, np.float32(-self.y0 * sc - 0.5))
        border = cv2.BORDER_WRAP if self.wrap else cv2.BORDER_REPLICATE
        img = cv2.remap(self.levels[k], mx, my, cv2.INTER_LINEAR, borderMode=border)
        return cv2.LUT(img, _DECODE)


def take_rows(a: np.ndarray, idx: np.ndarray | slice) -> np.ndarray:
    """a[idx] along the first axis (np.take is several times faster than fancy
    indexing on (N, C) arrays)."""
    return a[idx] if isinstance(idx, slice) else np.take(a, idx, axis=0)


def put_rows(dst: np.ndarray, idx: np.ndarray | slice, src: np.ndarray | float) -> None:
    """dst[idx] = src for (N, C) arrays, through a one-item-per-row view (NumPy's
    fancy assignment of rows is ~2x slower)."""
    if isinstance(idx, slice) or dst.ndim == 1:
        dst[idx] = src
        return
    row = np.dtype((np.void, dst.shape[1] * dst.itemsize))
    src = np.ascontiguousarray(np.broadcast_to(src, (len(idx), dst.shape[1])), dst.dtype)
    dst.view(row).reshape(-1)[idx] = src.view(row).reshape(-1)


_FOLD = 4096
_DECODE = np.square(np.arange(256, dtype=np.float32) / np.float32(255.0))
"""uint8 atlas value -> linear albedo (the atlases are gamma-2 encoded)."""


def _folded(v: np.ndarray, scale: np.float32, offset: np.float32) -> np.ndarray:
    """scale * v + offset as a (rows, _FOLD) float32 image, zero-padded: the shape
    cv2.remap wants for maps of N points (sides under 32767)."""
    n = len(v)
    rows = max(1, -(-n // _FOLD))
    buf = np.empty(rows * _FOLD, np.float32)
    np.multiply(v, scale, out=buf[:n], casting="unsafe")
    buf[:n] += offset
    buf[n:] = 0.0
    return buf.reshape(rows, _FOLD)


def _mips(img: np.ndarray, n: int) -> list[np.ndarray]:
    levels = [img]
    for _ in range(n - 1):
        if min(levels[-1].shape[:2]) < 8:
            break
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _encode(albedo: np.ndarray) -> np.ndarray:
    return (np.sqrt(np.clip(albedo, 0, 1)) * 255.0 + 0.5).astype(np.uint8)


def _smooth_step(
    e0: float | np.floating | np.ndarray, e1: float | np.floating | np.ndarray, x: np.ndarray
) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


class WallTexture:
    """The masonry of the bastion as a function of (s, z)."""

    def __init__(self, layout: Layout):
        rng = np.random.default_rng([layout.noise_seed, 3])
        self.layout = layout
        x0, w = layout.s_min_m - 0.5, layout.s_max_m - layout.s_min_m + 1.0
        y0, h = -0.5, layout.height_m + 1.0
        mk = lambda sc: Noise(rng, sc, x0, y0, w, h)  # noqa: E731
        self.n_fine = [mk(0.004), mk(0.011), mk(0.03)]
        self.n_mid = [mk(0.08), mk(0.25)]
        self.n_large = [mk(0.7), mk(2.0)]
        self.n_streak_s = mk(0.11)
        self.n_batch = mk(1.3)
        self.n_patch = mk(0.15)
        self.n_spot = mk(0.02)
        self.n_joint = mk(0.027)
        self.n_moss = mk(0.2)
        self.n_lichen = mk(0.035)
        self.n_tuft = mk(0.08)
        self.n_tuft2 = mk(0.3)
        self.seed = layout.noise_seed

    def _fbm(self, fields: list[Noise], g: Grid) -> np.ndarray:
        acc = np.zeros((g.nz, g.ns), np.float32)
        amp = 1.0
        for f in fields:
            acc += amp * (f.on_grid(g) - 0.5)
            amp *= 0.6
        return acc

    def albedo(self, g: Grid) -> np.ndarray:
        """(nz, ns, 3) linear albedo on the grid `g` of (s, z), metres."""
        wall = self._masonry(g)
        # Weathering varies over centimetres: computed 4x coarser, then upsampled.
        gc = Grid(
            s0=g.s0 + 1.5 * g.ds,
            ds=4 * g.ds,
            ns=-(-g.ns // 4),
            z0=g.z0 + 1.5 * g.dz,
            dz=4 * g.dz,
            nz=-(-g.nz // 4),
        )
        mul, col, alpha = self._weathering(gc)

        def up(a: np.ndarray) -> np.ndarray:
            big = cv2.resize(a, (4 * gc.ns, 4 * gc.nz), interpolation=cv2.INTER_LINEAR)
            return big[: g.nz, : g.ns]

        mul, col, alpha = up(mul), up(col), up(alpha)
        wall = wall * mul
        wall += (col - wall) * alpha[..., None]
        return np.clip(wall, 0.005, 0.95)

    def _masonry(self, g: Grid) -> np.ndarray:
        L = self.layout
        s, z = g.mesh()
        fine = self._fbm(self.n_fine, g)
        mid = self._fbm(self.n_mid, g)
        f35 = 1.0 + 0.35 * fine + 0.15 * mid

        # --- brickwork (running bond, 29 x 5.7 cm bricks, 1.2 cm joints) ---
        base_z = 0.42
        hc = np.float32(0.069)
        zb = z - base_z
        row = np.floor(zb / hc)
        off = (row % 2) * 0.145 + (_hash01(row, 7) - 0.5) * 0.03
        blen = np.float32(0.29)
        sb = s + off
        col = np.floor(sb / blen)
        fs = sb - col * blen
        fz = zb - row * hc
        jw2 = 0.006 + 0.002 * (self.n_joint.on_grid(g) - 0.5)
        d_joint = np.minimum(np.minimum(fs, blen - fs), np.minimum(fz, hc - fz))
        mortar = 1.0 - _smooth_step(jw2 - 0.0015, jw2 + 0.0015, d_joint + 0.003 * fine)
        u = _hash01(row, col)
        u1, u2, u3 = u, (u * 37.77) % 1.0, (u * 511.3) % 1.0
        kind = np.clip(np.searchsorted(_BRICK_P, u1 * _BRICK_P[-1]), 0, len(_BRICKS) - 1)
        k = (0.82 + 0.3 * u2) * f35 * (0.78 + 0.22 * _smooth_step(0.0, 0.012, d_joint - jw2))
        k = np.where(u3 < 0.045, k * 0.7, k)
        brick = _BRICKS[kind] * k[..., None]
        # Eroded joints sit back in shadow: darker, most under the brick above.
        mk = (0.75 + 0.5 * fine + 0.2 * mid) * (0.62 + 0.25 * _smooth_step(0.0, hc, fz))
        m = mortar[..., None]
        wall = brick * (1 - m) + (_MORTAR * mk[..., None]) * m

        # --- panchina plinth (large porous stone blocks) ---
        rows = np.nonzero(z[:, 0] < base_z)[0]
        if len(rows):
            sl = np.s_[rows[0] : rows[-1] + 1]
            ss, zz, fi, mi = s[sl], z[sl], fine[sl], mid[sl]
            prow = np.floor(zz / 0.21)
            plen = 0.55 + 0.35 * _hash01(prow, 11)
            pcol = np.floor((ss + prow * 0.37) / plen)
            pfs = (ss + prow * 0.37) - pcol * plen
            pfz = zz - prow * 0.21
            pd = np.minimum(np.minimum(pfs, plen - pfs), np.minimum(pfz, 0.21 - pfz))
            pj = (1.0 - _smooth_step(0.006, 0.01, pd + 0.004 * fi))[..., None]
            pits = _smooth_step(0.62, 0.75, self.n_spot.on_grid(g)[sl])
            kv = (0.8 + 0.35 * _hash01(prow, pcol, 5) + 0.5 * fi + 0.2 * mi) * (1 - 0.55 * pits)
            wall[sl] = _PANCHINA * kv[..., None] * (1 - pj) + _MORTAR * 0.55 * pj

        # --- limestone cordon (torus at the top of the scarp) ---
        r = L.cordon_radius_m
        rows = np.nonzero(np.abs(z[:, 0] - L.scarp_top_m) < r * 1.05)[0]
        if len(rows):
            sl = np.s_[rows[0] : rows[-1] + 1]
            ss, zz = s[sl], z[sl]
            ccol = np.floor(ss / 0.85)
            cj = 1.0 - _smooth_step(0.003, 0.006, np.abs(ss - (ccol + 0.5) * 0.85) - 0.42 + 0.003)
            grime = _smooth_step(0.3 * r, r, np.abs(zz - L.scarp_top_m)) * (zz < L.scarp_top_m)
            kl = (
                (0.85 + 0.15 * _hash01(ccol, 9) + 0.4 * fine[sl])
                * (1 - 0.55 * grime)
                * (1 - 0.5 * cj)
            )
            wall[sl] = _LIMESTONE * kl[..., None]
        return wall

    def _weathering(self, g: Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Multiplier (3), overlay colour (3) and its opacity, on a (coarse) grid."""
        L = self.layout
        s, z = g.mesh()
        r = L.cordon_radius_m
        large = self._fbm(self.n_large, g)
        mid = self._fbm(self.n_mid, g)
        tone = 1.0 + 0.3 * large + 0.12 * mid
        streak = self.n_streak_s.on_grid(g, kz=0.03)  # long vertical runs of dirt
        drip_top = _smooth_step(L.height_m - 2.5, L.height_m, z)
        drip_cordon = _smooth_step(L.scarp_top_m - 1.2, L.scarp_top_m - 0.1, z) * (
            z < L.scarp_top_m - r
        )
        dirt = 1.0 - (0.45 * drip_top + 0.35 * drip_cordon) * _smooth_step(0.45, 0.7, streak)
        damp_top = 0.55 + 0.7 * (self.n_mid[1].on_grid(g, kz=0.0) - 0.5)
        damp = 1.0 - _smooth_step(damp_top - 0.15, damp_top, z)
        # Water seeping through the crack stains its lips.
        sc, w = L.crack_at(z)
        near = np.exp(-(((np.abs(s - sc) - w / 2) / 0.025).clip(0) ** 2))
        k = tone * dirt * (1 - 0.35 * damp) * (1 - 0.35 * near * _smooth_step(0.3, 0.6, streak))
        # Black crust where rain never washes: under the cordon and the coping.
        crust = _smooth_step(L.scarp_top_m - r - 0.35, L.scarp_top_m - r, z) * (
            z < L.scarp_top_m - r
        )
        crust = np.maximum(crust, _smooth_step(L.height_m - 0.5, L.height_m, z))
        k = k * (1 - 0.45 * crust * _smooth_step(0.35, 0.65, streak))
        # Rebuilt patches and brick batches: broad hue shifts.
        b = self.n_batch.on_grid(g) - 0.5
        mul = k[..., None] * (1 + np.stack([0.22 * b, 0.1 * b, -0.05 * b], axis=-1))
        mul = mul.astype(np.float32)
        col = np.zeros(mul.shape, np.float32)
        alpha = np.zeros(k.shape, np.float32)

        def over(a: np.ndarray, c: np.ndarray) -> None:
            nonlocal col, alpha
            a = np.clip(a, 0, 1).astype(np.float32)
            col = col * (1 - a[..., None]) + c * a[..., None]
            alpha = alpha + (1 - alpha) * a

        patch = self.n_patch.on_grid(g)
        salt = np.exp(-(((z - damp_top - 0.05) / 0.14) ** 2)) * _smooth_step(0.5, 0.75, patch)
        over(0.3 * salt, np.array([0.55, 0.54, 0.5], np.float32))
        moss = _smooth_step(0.6, 0.75, self.n_moss.on_grid(g)) * np.maximum(damp, drip_cordon)
        over(0.75 * moss, _MOSS * (1 + 0.5 * mid[..., None]))
        lichen = _smooth_step(0.82, 0.88, self.n_lichen.on_grid(g)) * (z > 2.0)
        over(0.5 * lichen, _LICHEN)
        # Capers and weeds rooted in the joints, a few here and there.
        tuft = _smooth_step(0.95, 0.98, self.n_tuft.on_grid(g)) * _smooth_step(
            0.55, 0.7, self.n_tuft2.on_grid(g)
        )
        tuft = np.maximum(tuft, _smooth_step(0.94, 0.97, self.n_tuft2.on_grid(g)) * (z < 0.8))
        over(tuft, _CAPER * (1 + 1.5 * mid[..., None]))
        return mul, col, alpha

    def atlas(self, texel_m: float, *, workers: int = 1, strip_px: int = 1024) -> Atlas:
        """Bake the albedo into a mip-mapped atlas, strips in `workers` processes."""
        L = self.layout
        x0, y0 = L.s_min_m - 0.05, -0.05
        w = int(np.ceil((L.s_max_m - L.s_min_m + 0.1) / texel_m))
        h = int(np.ceil((L.height_m + 0.1) / texel_m))
        grids = [
            Grid(
                s0=x0 + (c0 + 0.5) * texel_m,
                ds=texel_m,
                ns=min(w, c0 + strip_px) - c0,
                z0=y0 + 0.5 * texel_m,
                dz=texel_m,
                nz=h,
            )
            for c0 in range(0, w, strip_px)
        ]
        img = np.empty((h, w, 3), np.uint8)
        for k, strip in enumerate(_map_strips(self, grids, workers)):
            img[:, k * strip_px : k * strip_px + strip.shape[1]] = strip
        return Atlas(levels=_mips(img, 9), x0=x0, y0=y0, texel_m=texel_m)


_JOB: WallTexture | None = None


def _init_strips(preset: Preset, seed: int) -> None:
    global _JOB
    from sample_site.layout import make_layout

    _JOB = WallTexture(make_layout(preset, seed))


def _strip_job(g: Grid) -> np.ndarray:
    assert _JOB is not None
    return _encode(_JOB.albedo(g))


def _map_strips(tex: WallTexture, grids: list[Grid], workers: int):
    if workers <= 1:
        yield from (_encode(tex.albedo(g)) for g in grids)
        return
    from sample_site.workers import spawn_pool

    L = tex.layout
    with spawn_pool(workers, _init_strips, (L.preset, L.seed)) as pool:
        yield from pool.imap(_strip_job, grids)


def save_atlas(atlas: Atlas, folder: Path) -> None:
    """Levels as .npy (memory-mapped by render workers) + their placement."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, lv in enumerate(atlas.levels):
        np.save(folder / f"level{k}.npy", lv)
    meta = {
        "x0": atlas.x0,
        "y0": atlas.y0,
        "texel_m": atlas.texel_m,
        "wrap": atlas.wrap,
        "n": len(atlas.levels),
    }
    (folder / "atlas.json").write_text(json.dumps(meta), encoding="utf-8")


def load_atlas(folder: Path) -> Atlas:
    meta = json.loads((folder / "atlas.json").read_text(encoding="utf-8"))
    levels = [np.load(folder / f"level{k}.npy", mmap_mode="r") for k in range(meta["n"])]
    return Atlas(
        levels=levels, x0=meta["x0"], y0=meta["y0"], texel_m=meta["texel_m"], wrap=meta["wrap"]
    )


def ground_atlas(
    seed: int, *, texel_m: float = 0.004, tile_m: float = 6.0, grassy: float = 0.5
) -> Atlas:
    """A wrapping tile of gravel, trampled soil and grass tufts."""
    rng = np.random.default_rng([seed, 5])
    n = int(round(tile_m / texel_m))

    def periodic(scale: float) -> np.ndarray:
        k = max(2, int(round(tile_m / scale)))
        lattice = rng.random((k, k), dtype=np.float32)
        big = np.tile(lattice, (3, 3))
        up = cv2.resize(big, (3 * n, 3 * n), interpolation=cv2.INTER_CUBIC)
        return up[n : 2 * n, n : 2 * n]

    fine = periodic(0.006) - 0.5 + 0.6 * (periodic(0.015) - 0.5)
    mid = periodic(0.08) - 0.5 + 0.5 * (periodic(0.3) - 0.5)
    soil = np.array([0.2, 0.165, 0.12], np.float32) * (1 + 0.7 * fine + 0.3 * mid)[..., None]
    pebble = _smooth_step(0.6, 0.68, periodic(0.011)) * (1 + 0.5 * fine)
    soil = (
        soil * (1 - pebble[..., None])
        + np.array([0.42, 0.39, 0.34], np.float32) * pebble[..., None]
    )
    cover = periodic(0.12) + 0.6 * (periodic(0.03) - 0.5) + 0.3 * (periodic(1.5) - 0.5)
    grass_mask = 0.15 + 0.85 * _smooth_step(0.3 - grassy * 0.2, 0.6 - grassy * 0.2, cover)
    blades = 0.65 + 0.9 * (periodic(0.004) - 0.5) + 0.5 * fine
    green = np.array([0.085, 0.105, 0.04], np.float32)
    straw = np.array([0.19, 0.165, 0.085], np.float32)
    dry = _smooth_step(0.3, 0.8, periodic(1.2) + 0.3 * (periodic(0.1) - 0.5))[..., None]
    grass = (green * (1 - dry) + straw * dry) * (blades * (1 + 0.3 * mid))[..., None]
    img = soil * (1 - grass_mask[..., None]) + grass * grass_mask[..., None]
    return Atlas(levels=_mips(_encode(img), 10), x0=0.0, y0=0.0, texel_m=texel_m, wrap=True)
