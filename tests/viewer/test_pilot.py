"""Pilot mode: the route with numbered waypoints coloured by clearance, the flight
time, and a download button per flight file."""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from overlays.scene.pilot import CLEARANCE_RGB, PilotOverlay, clearance_class
from tests.viewer import site_builder as sb


def test_route_downloads_and_flight_time(viewer_site, tmp_path):
    import shutil

    from viewer.app import start

    site_root = tmp_path / "site"
    shutil.copytree(viewer_site.root, site_root)
    toml = site_root / "site.toml"
    toml.write_text(
        toml.read_text().replace(
            'reference_epoch = "2026-01-15"\n',
            'reference_epoch = "2026-01-15"\n[site.origin]\nlat_deg = 43.55\nlon_deg = 10.3\nalt_m = 2.0\n',
        )
    )
    from fortezza.site import SiteFolder

    a = start(SiteFolder(site_root), port=0, mode="pilot")
    try:
        p = a.pilot
        assert p.flights and p.viewpoints
        f = p.flights[0]
        assert a.server.scene.get_handle_by_name(f"/overlays/pilot/route/{f.number}/line")
        n = len(f.waypoints)
        assert a.server.scene.get_handle_by_name(f"/overlays/pilot/route/{f.number}/wp/{n}")
        assert f.min_clearance_m >= p.safety_m - 1e-3  # checked against the viewer's model
        for v in p.viewpoints:  # in front of the wall
            assert v.position[1] < sb.WALL_Y_M[0] - p.safety_m + 1e-3
        assert "min" in p.flights_markdown() and f"{f.n_photos} photos" in p.flights_markdown()
        assert sorted(p.download_buttons) == sorted(
            ["reinspection.plan", "reinspection.kmz", "reinspection.litchi.csv",
             "reinspection.kml", "reinspection.gis.kmz"]
        )  # fmt: skip
        sent = []
        client = SimpleNamespace(send_file_download=lambda name, data: sent.append((name, data)))
        cb = p._download_callback("reinspection.kmz", p.downloads["reinspection.kmz"])
        cb(SimpleNamespace(client=client))
        with zipfile.ZipFile(io.BytesIO(sent[0][1])) as z:
            assert "wpmz/waylines.wpml" in z.namelist()
    finally:
        a.stop()


@dataclass
class _W:
    position: tuple[float, float, float]
    clearance_m: float


@dataclass
class _F:
    number: int = 1
    duration_s: float = 300.0
    waypoints: list = field(default_factory=list)
    n_photos: int = 6

    def path(self) -> np.ndarray:
        h = np.zeros(3)
        top = h + [0, 0, 10]
        return np.vstack([h, top, *[w.position for w in self.waypoints], top, h])


class _Server:
    def __init__(self) -> None:
        self.added: dict[str, dict] = {}
        self.scene = self

    def add_line_segments(self, name, **kw):
        self.added[name] = kw
        return name

    def add_label(self, name, text, **kw):
        self.added[name] = {"text": text, **kw}
        return name


def test_waypoints_too_close_are_coloured_and_labelled():
    assert clearance_class(5.0, 3.0, 1.0) == "ok"
    assert clearance_class(3.5, 3.0, 1.0) == "near"
    assert clearance_class(2.0, 3.0, 1.0) == "too close"
    f = _F(waypoints=[_W((0, -6, 2), 6.0), _W((1, -3.5, 2), 3.5), _W((2, -2, 2), 2.0)])
    ov = PilotOverlay(areas=[], viewpoints=[], flights=[f], safety_m=3.0)
    srv = _Server()
    ov.install(srv, gui=False)
    line = srv.added["/overlays/pilot/route/1/line"]
    assert line["points"].shape == (6, 2, 3)  # home → over home → 3 waypoints → over home → home
    seg = [tuple(c[0]) for c in line["colors"]]
    assert seg[2] == CLEARANCE_RGB["near"] and seg[3] == CLEARANCE_RGB["too close"]
    assert seg[0] == CLEARANCE_RGB["ok"] and seg[1] == CLEARANCE_RGB["ok"]
    assert srv.added["/overlays/pilot/route/1/wp/1"]["text"] == "1"
    assert "⚠ 2.0 m" in srv.added["/overlays/pilot/route/1/wp/3"]["text"]
    assert "waypoints 2, 3 within 4 m" in ov.flights_markdown()
