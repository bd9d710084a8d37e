"""The façade crack map on a synthetic wall: a plane with a known crack, photographed by
three cameras (one of them also sees a dark stroke the others do not), and the map's
file read back through its owner."""

from __future__ import annotations

import dataclasses

import numpy as np
import pycolmap
import pytest

from fortezza.errors import UserError
from fortezza.formats import FormatError
from fortezza.site import SiteFolder
from overlays.cracks import crackmap, mapping
from overlays.cracks.crackmap import CrackMap, build_map, load_map, read_map, write_map
from overlays.cracks.mapping import CrackMapConfig, MeshRays, PosedView, segment_view

W, H, F = 640, 480, 900.0
WIDTH_M = 0.005
FLOOR = 0.15
"""Crack floor / background: the contrast the map assumes (0.85)."""


def crack_x(z: np.ndarray) -> np.ndarray:
    """The true crack on the wall y = 0: x(z), metres, for z in [-0.35, 0.35]."""
    return 0.06 * np.sin(2 * np.pi * z / 0.5) + 0.05 * z + 0.004 * np.sin(2 * np.pi * z / 0.045)


def truth_polyline() -> np.ndarray:
    z = np.linspace(-0.35, 0.35, 701)
    return np.column_stack([crack_x(z), np.zeros_like(z), z])


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_cam_site of a camera at `centre` looking at `target`, site z up."""
    zc = target - centre
    zc /= np.linalg.norm(zc)
    xc = np.cross(zc, [0.0, 0.0, 1.0])
    xc /= np.linalg.norm(xc)
    yc = np.cross(zc, xc)
    R = np.stack([xc, yc, zc])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ centre
    return T


def posed(name: str, centre: tuple[float, float, float]) -> PosedView:
    cam = pycolmap.Camera(
        model="PINHOLE", width=W, height=H, params=[F, F, W / 2, H / 2]
    )  # fmt: skip
    return PosedView(name=name, camera=cam, T_cam_site=look_at(np.array(centre), np.zeros(3)))


def render(view: PosedView, *, stroke: bool = False, seed: int = 0) -> np.ndarray:
    """BGR uint8 photo of the wall: smooth mottled texture, the crack (3×3 supersampled),
    noise; `stroke`: a dark stroke on the wall only this photo shows."""
    rng = np.random.default_rng(seed)
    ss = 3
    u, v = np.meshgrid((np.arange(W * ss) + 0.5) / ss - 0.5, (np.arange(H * ss) + 0.5) / ss - 0.5)
    d = view.rays(np.column_stack([u.ravel(), v.ravel()]))
    c = view.centre
    t = -c[1] / d[:, 1]
    x, z = c[0] + t * d[:, 0], c[2] + t * d[:, 2]
    bg = 0.55 + 0.08 * np.sin(17 * x) * np.cos(23 * z) + 0.05 * np.sin(61 * x + 41 * z)
    on = (np.abs(x - crack_x(z)) < WIDTH_M / 2) & (np.abs(z) <= 0.35)
    if stroke:  # a dark, wandering stroke (a leaf's shadow) seen by this photo only
        on_s = (np.abs(z - 0.2 - 0.03 * np.sin(40 * x)) < 0.002) & (x > 0.12) & (x < 0.3)
        on |= on_s
    img = np.where(on, FLOOR * bg, bg).reshape(H * ss, W * ss)
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    img = img + rng.normal(0, 0.01, img.shape)
    g = np.clip(255 * img, 0, 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def wall_mesh(n: int = 40) -> MeshRays:
    """The wall y = 0, x and z in [-1, 1] m, as a grid of 2n² triangles."""
    g = np.linspace(-1.0, 1.0, n + 1)
    x, z = np.meshgrid(g, g)
    V = np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])
    i = np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n + 2, i.ravel() + n + 1
    return MeshRays(V, np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


def dist_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N,) distance of points `p` to the polyline `line` (K, 3)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.einsum("nkj,kj->nk", p[:, None] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-12)
    q = a[None] + t.clip(0, 1)[..., None] * ab[None]
    return np.linalg.norm(p[:, None] - q, axis=2).min(axis=1)


@pytest.fixture(scope="module")
def synthetic_map():
    cams = [posed("a.png", (-0.35, -1.5, 0.05)), posed("b.png", (0.3, -1.4, -0.1)),
            posed("c.png", (0.0, -1.6, 0.25))]  # fmt: skip
    cfg = CrackMapConfig(method="classical")
    views = [
        segment_view(p.name, render(p, stroke=(i == 0), seed=i), cfg, dictionary=None)
        for i, p in enumerate(cams)
    ]
    return build_map(views, cams, wall_mesh(), cfg)


def test_the_map_recovers_the_crack_and_drops_what_one_photo_alone_sees(synthetic_map) -> None:
    cracks, covered = synthetic_map.cracks, synthetic_map.covered_wall_m2
    truth = truth_polyline()
    assert cracks, "no crack mapped"
    pts = np.vstack([c.points_site_m for c in cracks])
    # Recall: the true centre line within 1 cm (≈ 6 px at 1.7 mm/px) of the map.
    recall = float(np.mean(dist_to_polyline(truth, pts[np.argsort(pts[:, 2])]) < 0.01))
    near = np.min(np.linalg.norm(truth[:, None] - pts[None], axis=2), axis=1) < 0.01
    assert near.mean() > 0.9, f"recall {near.mean():.2f} ({recall:.2f})"
    # Every mapped point lies on the true crack (the one-photo stroke is not in the map).
    off = dist_to_polyline(pts, truth)
    assert np.max(off) < 0.01, f"{np.sum(off >= 0.01)} mapped points off the crack"
    assert np.all(np.abs(pts[:, 1]) < 1e-3)  # on the wall
    main = cracks[0]
    assert main.length_m == pytest.approx(0.70 * 1.08, rel=0.2)
    assert np.all(main.n_views >= 2)
    # Approximate width: 5 mm at a 1.6-1.8 mm pixel footprint.
    assert np.median(main.footprint_mm) == pytest.approx(1.6, rel=0.2)
    assert main.median_width_mm == pytest.approx(WIDTH_M * 1000, rel=0.35)
    # Covered wall: what at least two of the three photos see (≈ 1 m² each, overlapping).
    assert 0.3 < covered < 1.2


def test_the_map_file_round_trips_through_its_owner(tmp_path, synthetic_map) -> None:
    cracks = synthetic_map.cracks
    m = CrackMap(epoch="2026-03-01", segmentation="classical", cracks=cracks,
                 photos=("photos/2026-03-01/a.png",), skipped={"photos/x.jpg": "no pose"},
                 covered_wall_m2=synthetic_map.covered_wall_m2,
                 n_dropped_straight=synthetic_map.n_dropped_straight)  # fmt: skip
    site = SiteFolder(tmp_path)
    write_map(crackmap.map_path(site), m)
    back = load_map(site)
    assert back is not None and back.skipped == m.skipped and len(back.cracks) == len(cracks)
    np.testing.assert_allclose(back.cracks[0].points_site_m, cracks[0].points_site_m, atol=1e-5)
    assert back.length_m == pytest.approx(m.length_m, abs=1e-4)
    path = crackmap.map_path(site)
    path.write_text(path.read_text().replace('"format_version": 1', '"format_version": 99'))
    with pytest.raises(FormatError, match="newer"):
        read_map(path)


def test_a_site_without_a_model_has_nothing_to_map(tmp_path) -> None:
    (tmp_path / "site.toml").write_text('[site]\nname = "No model"\n')
    res = crackmap.run(SiteFolder(tmp_path), show_progress=False)
    assert res.map is None and res.n_cracks == 0
    assert "no model/sparse" in res.report.read_text()


@pytest.mark.slow
def test_the_quick_site_map_finds_most_of_the_through_crack(processed_site, tmp_path) -> None:
    """The map of the quick site (seed 0) against its ground truth, through `fortezza
    evaluate`'s topic. Bounds below the figures measured on 2026-12-18 (recall 0.81,
    0.28 m of false crack per 10 m², docs/bench/cracks_facade.md; before the test of
    lines along creases 0.81 and 0.68): a regression check with some slack, not the
    issue's targets (≥ 0.80, ≤ 0.5)."""
    import shutil

    from overlays.cracks.crackmap import run
    from sample_site import evaluate_crackmap
    from sample_site.evaluate import TOPICS

    skip = shutil.ignore_patterns("dense", "work", "mesh_full.ply", "mesh.obj", "texture.png",
                                  "closeups", "cracks", "missions", "lod")  # fmt: skip
    site = SiteFolder(shutil.copytree(processed_site.root, tmp_path / "site", ignore=skip))
    res = run(site, show_progress=False)
    assert res.n_skipped == 0 and res.n_cracks > 0
    assert "crackmap" in TOPICS  # `fortezza evaluate` reports it
    topic = evaluate_crackmap.evaluate(site)
    assert topic["recall_through_crack"] >= 0.75
    assert topic["false_m_per_10m2"] <= 0.6
    assert 0.2 < topic["width_ratio_median"] < 1.5


def ledge_mesh() -> MeshRays:
    """The wall y = 0 (x in [-1, 1], z in [-1, 1] m) with a ledge from z = 0 to 0.1 m,
    0.15 m deep (towards -y), as a cordon or a cornice makes creases."""
    quads = [
        [(-1, 0, -1), (1, 0, -1), (1, 0, 0), (-1, 0, 0)],  # wall below
        [(-1, 0, 0), (1, 0, 0), (1, -0.15, 0), (-1, -0.15, 0)],  # underside
        [(-1, -0.15, 0), (1, -0.15, 0), (1, -0.15, 0.1), (-1, -0.15, 0.1)],  # front
        [(-1, -0.15, 0.1), (1, -0.15, 0.1), (1, 0, 0.1), (-1, 0, 0.1)],  # top
        [(-1, 0, 0.1), (1, 0, 0.1), (1, 0, 1), (-1, 0, 1)],  # wall above
    ]
    V = np.array([v for q in quads for v in q], float)
    Fc = np.array([[4 * k, 4 * k + 1, 4 * k + 2] for k in range(5)]
                  + [[4 * k, 4 * k + 2, 4 * k + 3] for k in range(5)])  # fmt: skip
    return MeshRays(V, Fc)


def test_a_line_along_a_crease_is_suspect_and_a_crack_across_it_is_not() -> None:
    mesh = ledge_mesh()
    cfg = CrackMapConfig()
    y_wall = np.full(81, -1e-4)
    normal = np.broadcast_to([0.0, -1.0, 0.0], (81, 3))
    # A shadow line 0.2 m under the ledge, wavy (not ruler-straight): flagged.
    x = np.linspace(-0.4, 0.4, 81)
    shadow = np.column_stack([x, y_wall, -0.2 + 0.01 * np.sin(25 * x)])
    assert mapping.along_crease(shadow, normal, mesh, cfg).all()
    # Beyond `shadow_m` of the crease, or with the test off: kept.
    far = shadow - [0.0, 0.0, cfg.shadow_m + 0.1]
    assert not mapping.along_crease(far, normal, mesh, cfg).any()
    off = dataclasses.replace(cfg, shadow_m=0.0)
    assert not mapping.along_crease(shadow, normal, mesh, off).any()
    # A zigzag crack coming up to the ledge, across it: kept.
    z = np.linspace(-0.8, -0.02, 81)
    crack = np.column_stack([0.02 * np.sign(np.sin(60 * z)), y_wall, z])
    assert not mapping.along_crease(crack, normal, mesh, cfg).any()


def test_photos_the_map_cannot_use_are_skipped_with_why(tmp_path, monkeypatch) -> None:
    """A photo without a pose, a saturated one, one of another size and one that does not
    decode are skipped, each with its reason; the others are segmented."""
    import cv2

    site = SiteFolder(tmp_path)
    (tmp_path / "site.toml").write_text('[site]\nname = "Skips"\n')
    shots = tmp_path / "photos" / "2026-03-01"
    shots.mkdir(parents=True)
    cam = posed("a.png", (0.1, -1.0, 0.05))
    cv2.imwrite(str(shots / "a.png"), render(cam))
    cv2.imwrite(str(shots / "b.png"), render(cam, seed=1))  # not registered
    cv2.imwrite(str(shots / "c.png"), np.full((H, W, 3), 255, np.uint8))  # saturated
    cv2.imwrite(str(shots / "d.png"), render(cam)[::2, ::2])  # another size
    (shots / "e.png").write_bytes(b"not an image")
    poses = {n: dataclasses.replace(cam, name=n) for n in ("a.png", "c.png", "d.png", "e.png")}
    monkeypatch.setattr(crackmap, "posed_views", lambda sparse: poses)
    seg = crackmap.segment_site(site, CrackMapConfig(method="classical"), show_progress=False)
    assert [v.name for v in seg.views] == ["a.png"]
    why = {k.rsplit("/", 1)[-1]: v for k, v in seg.skipped.items()}
    assert set(why) == {"b.png", "c.png", "d.png", "e.png"}
    assert "no pose" in why["b.png"]
    assert "saturated" in why["c.png"]
    assert "320×240 px" in why["d.png"]
    assert "not a readable image" in why["e.png"]
    # One usable photo cannot be voted on: a one-line message, not an empty map.
    with pytest.raises(UserError, match="at least 3 posed photos"):
        build_map(seg.views, seg.posed, wall_mesh(), CrackMapConfig())
