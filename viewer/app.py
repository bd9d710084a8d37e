"""`serve(site, host, port, mode)`: the site in the browser with viser.

Modes:
- **public**: the monument, cracks and sensors with plain-language text and the
  guided tour; nothing that writes or reveals file paths.
- **engineer** (default): also the marker pairs, the epoch slider, the measure
  tool, the section plane and the light control.
- **pilot**: the areas beyond their limits highlighted and a drone viewpoint per
  area, with a button per viewpoint that moves the browser camera there.

Scene tree: ``/site/mesh``, ``/overlays/{cracks,pairs,sensors,pilot}/...``,
``/tools/...``, ``/lights/...``. Scene updates are batched in ``server.atomic()``.
"""

from __future__ import annotations

import contextlib
import errno
import io
import logging
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np
import viser

from fortezza.config import SiteConfig
from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.cracks.crackmap import load_map
from overlays.scene.crackmap import CrackMapLayer
from overlays.scene.cracks import CrackOverlay
from overlays.scene.markers import MarkerPairOverlay, pair_label
from overlays.scene.pilot import PilotOverlay
from overlays.scene.sensors import SensorOverlay
from viewer import describe, streaming
from viewer.choices import MODES, Mode
from viewer.data import SiteData, load_site_data
from viewer.labels import Callout, layout_labels
from viewer.panels import DetailsPanels, Kind
from viewer.scene import SiteModel, SurfaceQuery, framing, load_model
from viewer.tools import LightTool, MeasureTool, SectionTool
from viewer.tour import Tour
from viewer.viewpoints import areas_of, fov_of, plan

logger = logging.getLogger(__name__)


def check_port_free(host: str, port: int) -> None:
    """Raise `UserError` when `port` cannot be bound on `host`."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise UserError(
                    f"port {port} on {host} is in use (another viewer?): pass another "
                    f"one, e.g. --port {port + 1}"
                ) from None
            raise UserError(f"cannot listen on {host}:{port}: {e.strerror}") from None


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """Where an overlay sits on the model."""

    points_site_m: np.ndarray
    normal_site: np.ndarray


def _outward(normals: np.ndarray, points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip face normals that point into the model (towards its centre, horizontally)."""
    out = normals.copy()
    radial = points - centre
    radial[:, 2] = 0.0
    flip = np.einsum("ij,ij->i", out, radial) < 0
    out[flip] *= -1
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def crack_geometry(
    cfg: SiteConfig, data: SiteData, model: SiteModel, surface: SurfaceQuery, crack_id: str
) -> Geometry | None:
    """The crack's polyline on the surface: site.toml's `polyline`, else a short
    segment across the midpoint of each of its marker pairs (perpendicular to the
    pair, in the wall's plane). None when neither is known."""
    crack = next(c for c in cfg.cracks if c.id == crack_id)
    pts = np.asarray(crack.polyline, dtype=float).reshape(-1, 3)
    if len(pts) < 2:
        segs = []
        for pid in data.crack_pairs(crack_id):
            rows = data.pairs.get(pid, [])
            s = rows[0] if rows else None
            if s is None or s.T_site_ref is None or s.T_site_moving is None:
                continue
            a, b = s.T_site_ref[:3, 3], s.T_site_moving[:3, 3]
            along = np.cross(s.T_site_ref[:3, 2], b - a)
            along /= max(np.linalg.norm(along), 1e-12)
            mid = (a + b) / 2
            segs += [mid - 0.15 * along, mid + 0.15 * along]
        if len(segs) < 2:
            return None
        pts = np.asarray(segs)
        pts = pts[np.argsort(pts[:, 2])]
    on_surface, normals = surface.closest(pts)
    normals = _outward(normals, on_surface, model.centre_site_m)
    n = normals.mean(axis=0)
    return Geometry(points_site_m=on_surface, normal_site=n / max(np.linalg.norm(n), 1e-12))


class ViewerApp:
    """One viser server showing one site. `start()` is non-blocking; `serve()` blocks."""

    def __init__(self, site: SiteFolder, *, mode: Mode = "engineer") -> None:
        if mode not in MODES:
            raise UserError(f"--mode: {mode!r} is not one of {', '.join(MODES)}")
        self.site, self.mode = site, mode
        self.cfg = site.load_config()
        self.model = load_model(site)
        self.data = load_site_data(site, self.cfg)
        self.surface = SurfaceQuery(self.model.mesh)
        self.epoch: str | None = self.data.epochs[-1] if self.data.epochs else None
        self.cracks: dict[str, CrackOverlay] = {}
        self.pairs: dict[str, MarkerPairOverlay] = {}
        self.sensors: dict[str, SensorOverlay] = {}
        self.pilot: PilotOverlay | None = None
        self.crack_map: CrackMapLayer | None = None
        self.measure: MeasureTool | None = None
        self.section: SectionTool | None = None
        self.light = LightTool()
        self.tour = Tour(stops=self.cfg.tour)
        self.panels = DetailsPanels(data=self.data, mode=mode)
        self.server: viser.ViserServer | None = None
        self.camera = framing(self.model, towards=self._interest_direction())

    def _interest_direction(self) -> np.ndarray | None:
        """Mean outward normal of the surface at the cracks and sensors (the side of
        the monument that is monitored, which the camera opens on)."""
        pts = [p for c in self.cfg.cracks for p in c.polyline] + [
            s.position for s in self.cfg.sensors
        ]
        for rows in self.data.pairs.values():
            if rows and rows[0].T_site_ref is not None:
                pts.append(tuple(rows[0].T_site_ref[:3, 3]))
        if not pts:
            return None
        p, n = self.surface.closest(np.asarray(pts, dtype=float))
        n = _outward(n, p, self.model.centre_site_m).mean(axis=0)
        return n if np.linalg.norm(n) > 1e-6 else None

    # --- lifecycle ----------------------------------------------------------------
    @property
    def url(self) -> str:
        assert self.server is not None
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.server.get_port()}/"

    def start(self, *, host: str = "127.0.0.1", port: int = 8080) -> ViewerApp:
        check_port_free(host, port)
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; we print the URL
            server = viser.ViserServer(host=host, port=port, verbose=False)
        if port != 0 and server.get_port() != port:  # taken between the check and now
            server.stop()
            raise UserError(f"port {port} on {host} is in use: pass another one with --port")
        self.server = server
        self.build(server)
        return self

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    # --- scene --------------------------------------------------------------------
    def build(self, server: viser.ViserServer) -> None:
        """Everything drawn and every control, for the app's mode."""
        server.gui.configure_theme(
            titlebar_content=None,
            control_width="medium",
            show_logo=False,
            show_share_button=False,
            brand_color=(150, 90, 40),
        )
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("+z")
        server.scene.world_axes.visible = False
        cam = self.camera
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.initial_camera.fov = cam.fov_rad
        server.initial_camera.position = cam.position
        server.initial_camera.look_at = cam.look_at
        server.initial_camera.near = max(0.01, self.model.size_m / 2000)
        server.initial_camera.far = self.model.size_m * 50
        with server.atomic():
            self.light.install(server)
            if (streamer := streaming.for_site(self.site)) is None:
                server.scene.add_glb("/site/mesh", self.model.glb)
            else:  # the levels of detail of lod/, per browser
                streamer.install(server)
            self.streamer = streamer
            self._install_overlays(server)
        self._install_gui(server)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(lambda c: self.panels.forget(c.client_id))

    def _click(self, kind: Kind):
        def cb(obj_id: str, client: viser.ClientHandle | None) -> None:
            if client is not None:
                self.panels.show(client, kind, obj_id, self.epoch)

        return cb

    def _install_overlays(self, server: viser.ViserServer) -> None:
        cfg, data, e = self.cfg, self.data, self.epoch
        for crack in cfg.cracks:
            geo = crack_geometry(cfg, data, self.model, self.surface, crack.id)
            if geo is None:
                logger.info("crack %s: no polyline nor marker pair, not drawn", crack.id)
                continue
            ov = CrackOverlay(
                crack_id=crack.id,
                polyline_site_m=geo.points_site_m,
                normal_site=geo.normal_site,
                status=data.crack_status(crack.id, e),
                label=(
                    describe.public_crack_label(data, crack.id)
                    if self.mode == "public"
                    else describe.crack_text_label(data, crack.id, e)
                ),
                tube_radius_m=max(0.008, self.model.size_m / 300),
                on_click=self._click("crack"),
            )
            self.cracks[crack.id] = ov
        if self.mode == "engineer":
            for pair in cfg.pairs:
                s = data.pair_state(pair.id, e)
                if s is None or s.T_site_ref is None or s.T_site_moving is None:
                    continue
                marker = cfg.marker(pair.markers[0])
                ov = MarkerPairOverlay(
                    pair_id=pair.id,
                    T_site_ref=s.T_site_ref,
                    T_site_moving=s.T_site_moving,
                    marker_size_m=marker.size_m if marker else 0.1,
                    status=data.pair_status(pair.id, e),
                    label=pair_label(
                        pair.id, distance_mm=s.distance_mm, sigma_mm=s.distance_sigma_mm
                    ),
                    on_click=self._click("pair"),
                )
                self.pairs[pair.id] = ov
        for sensor in cfg.sensors:
            ov = SensorOverlay(
                sensor_id=sensor.id,
                kind=sensor.kind,
                position_site_m=np.asarray(sensor.position, dtype=float),
                label=describe.sensor_text_label(data, sensor.id, e),
                status=data.sensor_status(sensor.id, e),
                size_m=max(0.05, self.model.size_m / 60),
                on_click=self._click("sensor"),
            )
            self.sensors[sensor.id] = ov
        self._layout_labels()
        for ov in self._labelled_overlays:
            ov.install(server)
        if self.mode == "engineer" and (cmap := load_map(self.site)) is not None:
            n = self._interest_direction()
            self.crack_map = CrackMapLayer(
                crack_map=cmap, normal_site=np.array([0.0, -1.0, 0.0]) if n is None else n
            )
            self.crack_map.install(server)
        if self.mode == "pilot":
            pp = plan(self.site, data, self.model.mesh)
            fov, aspect = fov_of(pp.viewpoints)
            crack_pts = {cid: ov.polyline_site_m for cid, ov in self.cracks.items()}
            self.pilot = PilotOverlay(
                areas=areas_of(pp.viewpoints, crack_pts),
                viewpoints=pp.viewpoints,
                fov_vertical_rad=fov,
                aspect=aspect,
                flights=pp.flights,
                safety_m=pp.safety_m,
                downloads=pp.files,
                notes=pp.notes,
            )

    @property
    def _labelled_overlays(self) -> list[CrackOverlay | MarkerPairOverlay | SensorOverlay]:
        """Cracks, then pairs, then sensors: the order their labels keep their place."""
        return [*self.cracks.values(), *self.pairs.values(), *self.sensors.values()]

    def _layout_labels(self) -> None:
        """Move the labels that would cover each other in the opening view (cracks
        keep their place first, then pairs, then sensors), with a leader line."""
        overlays = self._labelled_overlays
        callouts = [
            Callout(
                key=ov.root,
                position_site_m=ov.label_position,
                text=ov.label or ov.root.rsplit("/", 1)[-1],
                anchor=ov.label_anchor,
            )
            for ov in overlays
        ]
        moved = layout_labels(callouts, self.camera)
        # Moved labels and their leaders come forward, off the wall, so that the
        # mesh does not hide the leader lines (labels are drawn over everything).
        towards = np.asarray(self.camera.position) - np.asarray(self.camera.look_at)
        lift = towards / max(np.linalg.norm(towards), 1e-9) * max(0.03, self.model.size_m / 300)
        for ov in overlays:
            if ov.root in moved:
                ov.label_moved_to_site_m = moved[ov.root] + lift
                ov.label_leader_from_site_m = ov.label_position + lift

    # --- GUI ----------------------------------------------------------------------
    def _install_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        cfg = self.cfg
        desc = cfg.site.description or ""
        gui.add_markdown(f"## {cfg.site.name}\n\n{desc}", order=0)
        notes = list(self.data.notes)
        if not self.model.textured:
            notes.append("The model has no texture: it is shown in a flat colour.")
        if notes and self.mode != "public":
            gui.add_markdown("\n".join(f"- {n}" for n in notes), order=1)
        elif not self.data.has_monitoring:
            gui.add_markdown("_No monitoring data yet._", order=1)
        if self.mode == "pilot" and self.pilot is not None:
            self.pilot.install(server)
        objects = [("crack", c.id) for c in cfg.cracks if c.id in self.cracks]
        if self.mode == "engineer":
            objects += [("pair", p) for p in self.pairs]
        objects += [("sensor", s.id) for s in cfg.sensors]
        if objects:
            with gui.add_folder("Cracks and sensors", order=10):
                gui.add_markdown("Click one here or in 3D for its details and history.")
                for kind, oid in objects:
                    label = {"crack": "Crack", "pair": "Pair", "sensor": "Sensor"}[kind]
                    b = gui.add_button(f"{label} {oid}", icon=viser.Icon.CHART_LINE)
                    b.on_click(self._button_click(kind, oid))
        if self.mode != "public" and len(self.data.epochs) > 1:
            self._install_epoch_slider(server)
        if self.mode == "engineer":
            with gui.add_folder("Engineer tools", order=30):
                self.measure = MeasureTool(surface=self.surface)
                self.measure.install(server)
                self.section = SectionTool(model=self.model)
                self.section.install(server)
                self.light.install_gui(server)
                if self.crack_map is not None:
                    self.crack_map.install_switch(server)

    def _button_click(self, kind: Kind, oid: str):
        def cb(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.panels.show(event.client, kind, oid, self.epoch)

        return cb

    def _install_epoch_slider(self, server: viser.ViserServer) -> None:
        epochs = self.data.epochs
        with server.gui.add_folder("Epoch", order=20):
            slider = server.gui.add_slider(
                "Acquisition", min=0, max=len(epochs) - 1, step=1, initial_value=len(epochs) - 1
            )
            shown = server.gui.add_markdown(f"State at **{epochs[-1]}**")

        @slider.on_update
        def _(_: object) -> None:
            epoch = epochs[int(slider.value)]
            shown.content = f"State at **{epoch}**"
            self.set_epoch(epoch)

    def set_epoch(self, epoch: str) -> None:
        """Show every overlay (and open panel) as it was at `epoch`."""
        self.epoch = epoch
        data = self.data
        assert self.server is not None
        with self.server.atomic():
            for cid, ov in self.cracks.items():
                ov.update(
                    status=data.crack_status(cid, epoch),
                    label=describe.crack_text_label(data, cid, epoch),
                )
            for pid, ov in self.pairs.items():
                s = data.pair_state(pid, epoch)
                if s is None:
                    continue
                ov.update(
                    status=data.pair_status(pid, epoch),
                    label=pair_label(pid, distance_mm=s.distance_mm, sigma_mm=s.distance_sigma_mm),
                    T_site_ref=s.T_site_ref,
                    T_site_moving=s.T_site_moving,
                )
            for sid, ov in self.sensors.items():
                ov.update(
                    label=describe.sensor_text_label(data, sid, epoch),
                    status=data.sensor_status(sid, epoch),
                )
        self.panels.refresh(self.server.get_clients(), epoch)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self.mode == "public":
            self.tour.install_for(client)


def start(
    site: SiteFolder, *, host: str = "127.0.0.1", port: int = 8080, mode: Mode = "engineer"
) -> ViewerApp:
    """Build the viewer and start serving in the background; returns the app."""
    return ViewerApp(site, mode=mode).start(host=host, port=port)


def serve(
    site: SiteFolder, *, host: str = "127.0.0.1", port: int = 8080, mode: Mode = "engineer"
) -> None:
    """Serve `site` until interrupted (Ctrl-C); prints the URL to open."""
    app = start(SiteFolder(site.root), host=host, port=port, mode=mode)
    sys.stdout.write(f"Fortezza viewer ({mode} mode): {app.url}\n")
    sys.stdout.flush()
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
