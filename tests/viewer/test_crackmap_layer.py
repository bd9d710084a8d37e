"""The façade crack map as a switchable layer: dashed, its own colour, off at first."""

from __future__ import annotations

import shutil

import numpy as np

from fortezza.site import SiteFolder
from overlays.cracks.crackmap import CrackMap, MappedCrack, map_path, write_map
from overlays.scene.crackmap import MAP_RGB, CrackMapLayer, dashes
from tests.viewer import site_builder as sb


def _map() -> CrackMap:
    z = np.linspace(0.5, 1.5, 51)
    pts = np.column_stack([0.1 * np.sin(3 * z), np.full_like(z, sb.WALL_Y_M[0]), z])
    crack = MappedCrack(id="M1", points_site_m=pts, width_mm=np.full(51, 4.0),
                        footprint_mm=np.full(51, 2.0), n_views=np.full(51, 3))  # fmt: skip
    return CrackMap(epoch="2026-03-01", segmentation="classical", cracks=(crack,),
                    photos=("photos/2026-03-01/a.jpg", "photos/2026-03-01/b.jpg"),
                    covered_wall_m2=4.0)  # fmt: skip


def test_dashes_follow_the_polyline_with_gaps() -> None:
    line = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    segs = dashes(line, dash_m=0.05, gap_m=0.025)
    drawn = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum()
    assert drawn == np.float32(drawn) and abs(drawn - 1.0 * 0.05 / 0.075) < 0.03
    assert np.all(segs[:, :, 1:] == 0)


def test_the_viewer_shows_the_map_as_a_layer_switched_off_at_first(tmp_path, viewer_site) -> None:
    from viewer.app import start

    root = tmp_path / "site"
    shutil.copytree(viewer_site.root, root)
    site = SiteFolder(root)
    write_map(map_path(site), _map())
    app = start(site, port=0, mode="engineer", presenter=True, refresh_s=0)
    try:
        layer = app.crack_map_layers[None]
        assert isinstance(layer, CrackMapLayer)
        lines = app.server.scene.get_handle_by_name("/overlays/crackmap/lines")
        assert lines is not None and layer.handles["lines"] is lines
        assert not lines.visible  # off until the engineer ticks "Crack map"
        assert tuple(np.asarray(lines.colors).reshape(-1, 3)[0]) == MAP_RGB
        # Lifted off the wall towards the viewer (the wall's outward normal is -y).
        assert np.all(np.asarray(lines.points)[..., 1] < sb.WALL_Y_M[0])
        layer.set_visible(True)
        assert lines.visible and layer.handles["label"].visible
        assert layer.handles["label"].text.startswith("Crack map · 1 crack · 1.")
    finally:
        app.stop()
    public = start(site, port=0, mode="public")
    try:
        assert public.crack_map is None and not public.crack_map_layers
    finally:
        public.stop()
