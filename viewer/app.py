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
import threading
import time
from dataclasses import dataclass
from typing import cast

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
from viewer import access, describe, i18n, streaming
from viewer.choices import MODES, Mode
from viewer.data import SiteData, load_site_data
from viewer.labels import Anchor, Callout, layout_labels
from viewer.live import DEFAULT_REFRESH_S, Change, LiveRefresh
from viewer.panels import DetailsPanels, Kind
from viewer.public_texts import PublicTexts
from viewer.scene import SiteModel, SurfaceQuery, framing, load_model
from viewer.tools import LightTool, MeasureTool, SectionTool
from viewer.tour import Tour
from viewer.viewpoints import areas_of, fov_of, plan
from viewer.views import View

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
    """One viser server showing one site. `start()` is non-blocking; `serve()` blocks.

    presenter: in engineer mode, one epoch and one set of tools shared by every
        browser (one engineer showing the others); by default each browser has its own.
    refresh_s: how often a started viewer looks for new data (`viewer.live`); 0: never.
    """

    def __init__(
        self,
        site: SiteFolder,
        *,
        mode: Mode = "engineer",
        presenter: bool = False,
        refresh_s: float = DEFAULT_REFRESH_S,
    ) -> None:
        if mode not in MODES:
            raise UserError(f"--mode: {mode!r} is not one of {', '.join(MODES)}")
        if refresh_s < 0:
            raise UserError(f"--refresh: {refresh_s} s; give 0 (off) or a positive number")
        self.site, self.mode = site, mode
        self.per_browser = mode == "engineer" and not presenter
        """Each browser its own epoch and tools (engineer mode without --presenter)."""
        self.refresh_s = refresh_s
        self.cfg = site.load_config()
        self.model = load_model(site)
        self.data = load_site_data(site, self.cfg)
        self.surface = SurfaceQuery(self.model.mesh)
        self.shared = View()
        """What every browser sees (per browser, the starting point it shadows)."""
        self.views: dict[int, View] = {}
        """Each browser's own view by client id (engineer mode without --presenter)."""
        self.pilot: PilotOverlay | None = None
        self.crack_map = load_map(site) if mode == "engineer" else None
        """The façade crack map (cracks/map.json), a layer of each engineer view."""
        self.crack_map_layers: dict[int | None, CrackMapLayer] = {}
        """Its layer per view (client id; None: the shared view)."""
        self.light = LightTool()
        self.tour = Tour(stops=self.cfg.tour)
        self.panels = DetailsPanels(data=self.data, mode=mode)
        self.public: PublicTexts | None = None
        self.server: viser.ViserServer | None = None
        self.live: LiveRefresh | None = None
        self.gate: access.Gate | None = None
        self._lock = threading.RLock()
        self.camera = framing(self.model, towards=self._interest_direction())

    # The shared view's state, by its former names.
    @property
    def epoch(self) -> str | None:
        return self.shared.epoch

    @property
    def cracks(self) -> dict[str, CrackOverlay]:
        return self.shared.cracks

    @property
    def pairs(self) -> dict[str, MarkerPairOverlay]:
        return self.shared.pairs

    @property
    def sensors(self) -> dict[str, SensorOverlay]:
        return self.shared.sensors

    @property
    def measure(self) -> MeasureTool | None:
        return self.shared.measure

    @property
    def section(self) -> SectionTool | None:
        return self.shared.section

    def view_of(self, client: viser.ClientHandle | None) -> View:
        """The view a browser sees: its own, or the shared one."""
        if client is None:
            return self.shared
        return self.views.get(client.client_id, self.shared)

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

    def start(
        self, *, host: str = "127.0.0.1", port: int = 8080, password: str | None = None
    ) -> ViewerApp:
        """Bind and serve in the background. Engineer and pilot modes ask for a login
        when `password` (default: $FORTEZZA_VIEW_PASSWORD) is set, and need one on a
        non-local host (`viewer.access`)."""
        secret = password if password is not None else access.required_secret(self.mode, host)
        if self.mode == "public":
            secret = None
        check_port_free(host, port)
        gate = access.Gate(secret=secret) if secret else None
        with (
            access.gated_server(gate, host, port) as gated,
            contextlib.redirect_stdout(io.StringIO()),  # viser's banner; we print the URL
        ):
            server = viser.ViserServer(host=host, port=port, verbose=False)
        if not gated():  # never serve the engineer tools unguarded
            server.stop()
            raise UserError(
                f"this viser ({viser.__version__}) cannot be put behind a login: bind "
                "127.0.0.1 and put a reverse proxy that asks for one in front"
            )
        if port != 0 and server.get_port() != port:  # taken between the check and now
            server.stop()
            raise UserError(f"port {port} on {host} is in use: pass another one with --port")
        self.server = server
        self.gate = gate
        self.build(server)
        if self.refresh_s > 0:
            self.live = LiveRefresh(
                self.site,
                self.cfg,
                self.data,
                interval_s=self.refresh_s,
                on_change=self.show_new_data,
            ).start()
        return self

    def stop(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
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
        self.shared.target = server
        with server.atomic():
            self.light.install(server)
            if (streamer := streaming.for_site(self.site)) is None:
                server.scene.add_glb("/site/mesh", self.model.glb)
            else:  # the levels of detail of lod/, per browser
                streamer.install(server)
            self.streamer = streamer
            self._install_overlays(server, self.shared)
        if self.mode == "public":  # per browser, in its language (viewer/i18n.py)
            self.public = PublicTexts(
                cfg=self.cfg, data=self.data, tour=self.tour, cracks=lambda: self.cracks,
                lang=self.panels.lang, on_change=self.panels.close,
            )  # fmt: skip
        self._install_gui(server)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def _click(self, kind: Kind):
        def cb(obj_id: str, client: viser.ClientHandle | None) -> None:
            if client is not None:
                self.panels.show(client, kind, obj_id, self.view_of(client).epoch)

        return cb

    def _crack_label(self, crack_id: str, epoch: str | None) -> str:
        if self.mode == "public":
            return describe.public_crack_label(self.data, crack_id)
        return describe.crack_text_label(self.data, crack_id, epoch)

    def _pair_overlay(self, pair_id: str, epoch: str | None) -> MarkerPairOverlay | None:
        """The pair's overlay at `epoch`, or None while it has no measured frames."""
        data = self.data
        s = data.pair_state(pair_id, epoch)
        if s is None or s.T_site_ref is None or s.T_site_moving is None:
            return None
        pair = next(p for p in self.cfg.pairs if p.id == pair_id)
        marker = self.cfg.marker(pair.markers[0])
        return MarkerPairOverlay(
            pair_id=pair_id,
            T_site_ref=s.T_site_ref,
            T_site_moving=s.T_site_moving,
            marker_size_m=marker.size_m if marker else 0.1,
            status=data.pair_status(pair_id, epoch),
            label=pair_label(pair_id, distance_mm=s.distance_mm, sigma_mm=s.distance_sigma_mm),
            on_click=self._click("pair"),
        )

    def _install_overlays(self, target: viser.ViserServer | viser.ClientHandle, view: View) -> None:
        """Build the overlays of `view` at its epoch and draw them on `target` (the
        server, or one browser for its own view)."""
        cfg, data, e = self.cfg, self.data, view.epoch
        for crack in cfg.cracks:
            geo = crack_geometry(cfg, data, self.model, self.surface, crack.id)
            if geo is None:
                logger.info("crack %s: no polyline nor marker pair, not drawn", crack.id)
                continue
            view.cracks[crack.id] = CrackOverlay(
                crack_id=crack.id,
                polyline_site_m=geo.points_site_m,
                normal_site=geo.normal_site,
                status=data.crack_status(crack.id, e),
                label=self._crack_label(crack.id, e),
                tube_radius_m=max(0.008, self.model.size_m / 300),
                on_click=self._click("crack"),
            )
        if self.mode == "engineer":
            for pair in cfg.pairs:
                if (ov := self._pair_overlay(pair.id, e)) is not None:
                    view.pairs[pair.id] = ov
        for sensor in cfg.sensors:
            view.sensors[sensor.id] = SensorOverlay(
                sensor_id=sensor.id,
                kind=sensor.kind,
                position_site_m=np.asarray(sensor.position, dtype=float),
                label=describe.sensor_text_label(data, sensor.id, e),
                status=data.sensor_status(sensor.id, e),
                size_m=max(0.05, self.model.size_m / 60),
                on_click=self._click("sensor"),
            )
        self._layout_labels(view)
        for item in view.labelled_overlays:
            item.install(target)
        if self.mode == "pilot" and view is self.shared:
            pp = plan(self.site, data, self.model.mesh)
            fov, aspect = fov_of(pp.viewpoints)
            crack_pts = {cid: c.polyline_site_m for cid, c in view.cracks.items()}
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
        """The shared view's overlays in label order (`View.labelled_overlays`)."""
        return self.shared.labelled_overlays

    def _layout_labels(self, view: View) -> None:
        """Move the labels that would cover each other in the opening view (cracks
        keep their place first, then pairs, then sensors), with a leader line."""
        overlays = view.labelled_overlays
        callouts = [
            Callout(
                key=ov.root,
                position_site_m=ov.label_position,
                text=ov.label or ov.root.rsplit("/", 1)[-1],
                anchor=cast(Anchor, ov.label_anchor),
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
        if self.public is None:  # public mode: per browser (PublicTexts)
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
        objects: list[tuple[Kind, str]] = [
            ("crack", c.id) for c in cfg.cracks if c.id in self.cracks
        ]
        if self.mode == "engineer":
            objects += [("pair", p) for p in self.pairs]
        objects += [("sensor", s.id) for s in cfg.sensors]
        if objects and self.public is not None:  # listed per browser, in its language
            self.public.objects = objects
            self.public.on_select = lambda client, kind, oid: self.panels.show(
                client, kind, oid, self.view_of(client).epoch
            )
        elif objects:
            with gui.add_folder("Cracks and sensors", order=10):
                gui.add_markdown("Click one here or in 3D for its details and history.")
                for kind, oid in objects:
                    label = {"crack": "Crack", "pair": "Pair", "sensor": "Sensor"}[kind]
                    b = gui.add_button(f"{label} {oid}", icon=viser.Icon.CHART_LINE)
                    b.on_click(self._button_click(kind, oid))
        if not self.per_browser:  # one epoch and one set of tools for everyone
            if self.mode != "public" and len(self.data.epochs) > 1:
                self._install_epoch_slider(server, self.shared)
            if self.mode == "engineer":
                self._install_tools(server, self.shared)

    def _install_tools(self, target: viser.ViserServer | viser.ClientHandle, view: View) -> None:
        """Measure, section plane and light, for `view` (shared, or one browser's)."""
        with target.gui.add_folder("Engineer tools", order=30):
            view.measure = MeasureTool(surface=self.surface)
            view.measure.install(target)
            view.section = SectionTool(model=self.model)
            view.section.install(target)
            view.light = self.light if view is self.shared else LightTool()
            view.light.install_gui(target)
            if self.crack_map is not None:
                n = self._interest_direction()
                layer = CrackMapLayer(crack_map=self.crack_map,
                                      normal_site=np.array([0.0, -1.0, 0.0]) if n is None else n)  # fmt: skip
                layer.install(target)
                layer.install_switch(target)
                self.crack_map_layers[view.client_id] = layer

    def _button_click(self, kind: Kind, oid: str):
        def cb(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.panels.show(event.client, kind, oid, self.view_of(event.client).epoch)

        return cb

    def _install_epoch_slider(
        self, target: viser.ViserServer | viser.ClientHandle, view: View
    ) -> None:
        epochs = self.data.epochs
        with target.gui.add_folder("Epoch", order=20):
            slider = target.gui.add_slider(
                "Acquisition", min=0, max=len(epochs) - 1, step=1, initial_value=len(epochs) - 1
            )
            view.slider = slider
            view.slider_text = target.gui.add_markdown(self._epoch_text(view.epoch))

        @slider.on_update
        def _(_: object) -> None:
            epochs = self.data.epochs  # as now: new epochs arrive while the viewer runs
            i = min(int(slider.value), len(epochs) - 1)
            self.set_epoch(None if i == len(epochs) - 1 else epochs[i], view)

    def _epoch_text(self, epoch: str | None) -> str:
        if epoch is not None or not self.data.epochs:
            return f"State at **{epoch}**"
        return f"State at **{self.data.epochs[-1]}** (latest; sensors: latest readings)"

    def set_epoch(
        self,
        epoch: str | None,
        view: View | None = None,
        *,
        panels: set[tuple[str, str]] | None = None,
    ) -> None:
        """Show every overlay (and open panel) of `view` (default: the shared one) as
        it was at `epoch`; None: the latest state. `panels`: redraw only the open
        panels of these (kind, id) (new data that leaves the others as they were)."""
        view = view or self.shared
        with self._lock:
            if epoch is not None and self.data.epochs and epoch >= self.data.epochs[-1]:
                epoch = None
            view.epoch = epoch
            data = self.data
            target = view.target
            assert target is not None
            with target.atomic():
                for cid, cov in view.cracks.items():
                    cov.update(
                        status=data.crack_status(cid, epoch), label=self._crack_label(cid, epoch)
                    )
                for pid, pov in view.pairs.items():
                    s = data.pair_state(pid, epoch)
                    if s is None:
                        continue
                    pov.update(
                        status=data.pair_status(pid, epoch),
                        label=pair_label(
                            pid, distance_mm=s.distance_mm, sigma_mm=s.distance_sigma_mm
                        ),
                        T_site_ref=s.T_site_ref,
                        T_site_moving=s.T_site_moving,
                    )
                if self.mode == "engineer":  # pairs measured for the first time
                    for pair in self.cfg.pairs:
                        new = None if pair.id in view.pairs else self._pair_overlay(pair.id, epoch)
                        if new is not None:
                            view.pairs[pair.id] = new
                            new.install(target)
                for sid, sov in view.sensors.items():
                    sov.update(
                        label=describe.sensor_text_label(data, sid, epoch),
                        status=data.sensor_status(sid, epoch),
                    )
            if view.slider_text is not None:
                view.slider_text.content = self._epoch_text(epoch)
            assert self.server is not None
            clients = self.server.get_clients()
            if view.client_id is not None:
                clients = {k: c for k, c in clients.items() if k == view.client_id}
            elif self.per_browser:
                clients = {k: c for k, c in clients.items() if k not in self.views}
            self.panels.refresh(clients, epoch, only=panels)

    def show_new_data(self, data: SiteData, changes: list[Change]) -> None:
        """Show newly read data in every view (`viewer.live` calls this): labels,
        colours, the epoch slider's range, open panels; then tell every browser what
        changed. A view at the latest state stays there; one on an earlier epoch stays
        on it."""
        # The panels that show what changed: a crack's shows its pairs' charts too.
        touched: set[tuple[str, str]] = {(c.kind, c.id) for c in changes}
        watchers = [("pair", p.id, p.crack) for p in self.cfg.pairs]
        watchers += [("sensor", s.id, s.crack) for s in self.cfg.sensors]
        touched |= {("crack", crack) for k, i, crack in watchers if crack and (k, i) in touched}
        redraw = None if any(c.kind in ("epoch", "config") for c in changes) else touched
        with self._lock:
            self.data = data
            self.panels.data = data
            for view in [self.shared, *self.views.values()]:
                if view.target is None:
                    continue
                n = len(data.epochs)
                if view.slider is not None and n > 1:
                    view.slider.max = n - 1
                    if view.epoch is None:
                        view.slider.value = n - 1
                elif view.slider is None and n > 1 and self._has_slider(view):
                    self._install_epoch_slider(view.target, view)
                self.set_epoch(view.epoch, view, panels=redraw)
            if self.public is not None:  # the labels in other languages (viewer/i18n.py)
                self.public.refresh(data)
        if changes and self.server is not None:
            self.notify(changes)

    def _has_slider(self, view: View) -> bool:
        """Whether `view` gets an epoch slider (once there are two epochs)."""
        if self.mode == "public":
            return False
        return view.client_id is not None or not self.per_browser

    def notify(self, changes: list[Change]) -> None:
        """A notification in every browser saying what changed (a few lines)."""
        assert self.server is not None
        title_key = "notify.epoch" if any(c.kind == "epoch" for c in changes) else "notify.data"
        for client in self.server.get_clients().values():
            if self.mode == "public":  # what the public page shows (no pair), in its language
                lang = self.panels.lang.get(client.client_id, i18n.DEFAULT)
                lines = [
                    t for c in changes if (t := describe.public_change_text(self.data, c, lang))
                ]
            else:
                lang, lines = i18n.DEFAULT, [c.text for c in changes]
            if not lines:
                continue
            more = len(lines) - 6
            lines = lines[:6] + ([i18n.tr(lang, "notify.more", n=more)] if more > 0 else [])
            client.add_notification(
                i18n.tr(lang, title_key), "; ".join(lines), auto_close_seconds=20.0, color="blue"
            )

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self.public is not None:
            self.public.install_for(client, self.server)
        if not self.per_browser:
            return
        with self._lock:
            view = View(target=client)
            with client.atomic():
                self._install_overlays(client, view)
            if len(self.data.epochs) > 1:
                self._install_epoch_slider(client, view)
            self._install_tools(client, view)
            assert self.server is not None
            if client.client_id in self.server.get_clients():  # not gone meanwhile
                self.views[client.client_id] = view

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self.panels.forget(client.client_id)
        if self.public is not None:
            self.public.forget(client.client_id)
        with self._lock:
            self.views.pop(client.client_id, None)


def start(
    site: SiteFolder,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    mode: Mode = "engineer",
    presenter: bool = False,
    refresh_s: float = DEFAULT_REFRESH_S,
    password: str | None = None,
) -> ViewerApp:
    """Build the viewer and start serving in the background; returns the app."""
    if password is None:  # refuse before loading the model, not after
        password = access.required_secret(mode, host)
    app = ViewerApp(site, mode=mode, presenter=presenter, refresh_s=refresh_s)
    return app.start(host=host, port=port, password=password)


def serve(
    site: SiteFolder,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    mode: Mode = "engineer",
    presenter: bool = False,
    refresh_s: float = DEFAULT_REFRESH_S,
) -> None:
    """Serve `site` until interrupted (Ctrl-C); prints the URL to open."""
    app = start(
        SiteFolder(site.root),
        host=host,
        port=port,
        mode=mode,
        presenter=presenter,
        refresh_s=refresh_s,
    )
    login = " (login: the password of $" + access.PASSWORD_ENV + ")" if app.gate else ""
    sys.stdout.write(f"Fortezza viewer ({mode} mode): {app.url}{login}\n")
    sys.stdout.flush()
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
