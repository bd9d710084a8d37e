"""The renderer's fast paths against their plain NumPy definitions: trilinear
mip-mapped texture lookups, the tone-curve table, the row gathers and scatters."""

from __future__ import annotations

import numpy as np

from sample_site.texture import Atlas, _mips, put_rows, take_rows


def _bilinear_ref(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup at texel coords (u, v) (texel centres at integers), clamped."""
    h, w = img.shape[:2]
    x0, y0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fx, fy = (u - x0)[:, None], (v - y0)[:, None]

    def at(y, x):
        return img[np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)].astype(np.float64)

    top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
    bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bottom * fy


def test_atlas_sample_is_trilinear_in_linear_albedo() -> None:
    rng = np.random.default_rng(3)
    base = rng.integers(0, 256, (256, 384, 3), dtype=np.uint8)
    atlas = Atlas(levels=_mips(base, 6), x0=-1.0, y0=0.5, texel_m=0.01)
    n = 20000
    x = rng.uniform(-0.9, 2.7, n).astype(np.float32)
    y = rng.uniform(0.6, 3.0, n).astype(np.float32)
    fp = np.exp(rng.uniform(np.log(0.002), np.log(0.5), n)).astype(np.float32)
    got = atlas.sample(x, y, fp)
    lvl = np.clip(np.log2(np.maximum(fp / atlas.texel_m, 1e-6)), 0, len(atlas.levels) - 1.0001)
    lo = np.floor(lvl).astype(int)
    want = np.empty((n, 3))
    for k in np.unique(lo):
        s = lo == k
        lin = []
        for kk in (k, k + 1):
            sc = 0.5**kk / atlas.texel_m
            g = _bilinear_ref(
                atlas.levels[kk], (x[s] - atlas.x0) * sc - 0.5, (y[s] - atlas.y0) * sc - 0.5
            )
            lin.append((g / 255.0) ** 2)
        f = (lvl[s] - k)[:, None]
        want[s] = lin[0] * (1 - f) + lin[1] * f
    # cv2.remap interpolates with 5-bit weights and rounds to uint8 (on white noise,
    # the worst texture for it: ~1 level of 255 on average).
    assert np.percentile(np.abs(got - want), 99) < 3e-3
    assert np.abs(got - want).mean() < 1.5e-3
    assert (lo == 0).mean() > 0.2 and (lo > 0).mean() > 0.5  # both paths exercised


def test_tone_curve_table_matches_the_formula() -> None:
    from sample_site.photo import _tone_curve

    x = np.linspace(0.0, 1.0, 300001, dtype=np.float32)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    srgb = srgb + 0.08 * srgb * (1 - srgb) * (2 * srgb - 1)
    want = (np.clip(srgb, 0, 1) * 255.0 + 0.5).astype(np.uint8)
    got = _tone_curve(np.stack([x, x, x], -1).reshape(1, -1, 3).copy())[0, :, 0]
    d = np.abs(got.astype(int) - want.astype(int))
    assert d.max() <= 1 and (d > 0).mean() < 0.01
    assert _tone_curve(np.array([[[-0.2, 0.0, 1.7]]], np.float32)).tolist() == [[[0, 0, 255]]]


def test_row_gathers_and_scatters() -> None:
    rng = np.random.default_rng(0)
    a = rng.random((1000, 3), dtype=np.float32)
    idx = np.flatnonzero(rng.random(1000) > 0.3)
    assert np.array_equal(take_rows(a, idx), a[idx])
    assert take_rows(a, slice(None)) is not None and np.array_equal(
        take_rows(a, slice(2, 5)), a[2:5]
    )
    b, c = a.copy(), a.copy()
    src = rng.random((len(idx), 3), dtype=np.float32)
    put_rows(b, idx, src)
    c[idx] = src
    assert np.array_equal(b, c)
    put_rows(b, idx, np.float32(0.6))  # a scalar broadcasts
    assert np.all(b[idx] == np.float32(0.6)) and np.array_equal(
        b[~np.isin(np.arange(1000), idx)], a[~np.isin(np.arange(1000), idx)]
    )
