"""`fortezza process` (every step on a site folder) and `fortezza demo`.

Each step is a function ``run(site, *, config=None, force=False, show_progress=True)``
returning a result with ``report: Path`` (``reports/<step>.json``); this module only
chains them, in the order their inputs need. A step with nothing to do (no markers
declared, no close-ups, no measures) says so in one line and the chain goes on.
"""

from __future__ import annotations

import logging
import time
from enum import StrEnum
from pathlib import Path
from typing import Protocol

import typer

from fortezza.errors import UserError
from fortezza.site import SiteFolder, writes_site
from sample_site.choices import Preset

logger = logging.getLogger(__name__)


class StepName(StrEnum):
    """The steps, in dependency order (a StrEnum: typer takes lists of these)."""

    reconstruct = "reconstruct"
    markers = "markers"
    cracks = "cracks"
    crackmap = "crackmap"
    monitor = "monitor"
    mission = "mission"


class StepResult(Protocol):
    @property
    def report(self) -> Path: ...


class Step(Protocol):
    def __call__(self, site: SiteFolder, *, force: bool, show_progress: bool) -> StepResult: ...


def steps() -> dict[StepName, Step]:
    """Every step's `run`, in dependency order.

    Imported here rather than at the top: the steps pull in pycolmap, Open3D and
    OpenCV (seconds), which `fortezza --help` does not need. A missing dependency
    fails here, loudly.
    """
    from overlays.cracks.crackmap import run as crackmap
    from overlays.cracks.pipeline import run as cracks
    from overlays.markers.pipeline import run as markers
    from overlays.missions.pipeline import run as mission
    from overlays.monitoring.pipeline import run as monitor
    from reconstruct.pipeline import run as reconstruct

    return {
        StepName.reconstruct: reconstruct,
        StepName.markers: markers,
        StepName.cracks: cracks,
        StepName.crackmap: crackmap,
        StepName.monitor: monitor,
        StepName.mission: mission,
    }


@writes_site("process")
def process_site(
    site: SiteFolder,
    *,
    force: bool = False,
    show_progress: bool = True,
    only: list[StepName] | None = None,
) -> dict[StepName, Path]:
    """Run every step (or those in `only`), each with its default config.

    Returns {step: its report} of the steps run.
    """
    site.load_config()  # fail early on a bad folder
    reports: dict[StepName, Path] = {}
    for name, step in steps().items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        logger.info("step %s ...", name)
        reports[name] = step(site, force=force, show_progress=show_progress).report
        logger.info("step %s done in %.1f s", name, time.perf_counter() - t0)
    return reports


def process_sites(
    sites: list[SiteFolder],
    *,
    scheduler: str | None = None,
    ship_inputs: bool = False,
    force: bool = False,
    show_progress: bool = True,
    only: list[StepName] | None = None,
) -> dict[Path, dict[StepName, Path]]:
    """`process_site` of every site, one after another; with `scheduler` (a Dask
    address, else $FORTEZZA_SCHEDULER) the steps' independent tasks (the markers
    epochs) run on that cluster, checked before any work starts (fortezza.engine);
    `ship_inputs`: the tasks carry their input files, for workers that do not see
    the site folders.

    Returns {site root: its reports}.
    """
    from fortezza.engine import connect, scheduler_address

    address = scheduler_address(scheduler)
    if ship_inputs and address is None:
        raise UserError("--ship-inputs needs a Dask scheduler (--scheduler or $FORTEZZA_SCHEDULER)")
    for s in sites:
        s.load_config()  # every site checked before any work starts
    with connect(address, [s.root for s in sites], ship_inputs=ship_inputs):
        return {
            s.root: process_site(s, force=force, show_progress=show_progress, only=only)
            for s in sites
        }


def process(
    sites: list[Path] = typer.Argument(..., help="Site folders."),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        help="Dask scheduler (tcp://HOST:8786) to run the tasks on "
        "(default: $FORTEZZA_SCHEDULER, else here).",
        show_default=False,
    ),
    ship_inputs: bool = typer.Option(
        False,
        "--ship-inputs",
        help="Send each task the site files it reads, for Dask workers that do not see "
        "the site folders (no shared file system).",
    ),
    force: bool = typer.Option(False, "--force", help="Redo every step even if unchanged."),
    only: list[StepName] = typer.Option(
        [], "--only", help="Run only these steps (repeatable).", show_default=False
    ),
) -> None:
    """Run every step on a site folder: reconstruct → markers → cracks → crackmap → monitor → mission.

    Unchanged work is skipped, so running it again after adding an epoch only
    processes the new photos. A step with nothing to do (a site of plain photos has no
    markers, close-ups or sensors yet) says so and the run goes on.

    Examples:

        fortezza process mysite
        fortezza process mysite --only markers --only monitor   # after adding an epoch
        fortezza process mysite --force                         # redo everything
        fortezza process site1 site2 --scheduler tcp://head:8786  # on a Dask cluster
        fortezza process site1 --scheduler tcp://head:8786 --ship-inputs  # workers without the disk
    """
    process_sites(
        [SiteFolder(s) for s in sites],
        scheduler=scheduler,
        ship_inputs=ship_inputs,
        force=force,
        only=only or None,
    )


def demo(
    site: Path = typer.Option(Path("demo-site"), "--site", help="Where to build the sample site."),
    preset: Preset = typer.Option("quick", help="Sample-site preset."),
    host: str = typer.Option("127.0.0.1", help="Address the viewer binds to."),
    port: int = typer.Option(8080, help="Viewer port."),
    serve: bool = typer.Option(
        True, help="Serve the viewer at the end (--no-serve to stop after processing)."
    ),
) -> None:
    """Build the sample site, process it and serve the viewer (prints the URL).

    A second run reuses everything already built and serves within seconds.

    Examples:

        fortezza demo
        fortezza demo --site /tmp/full-site --preset full --no-serve
    """
    from sample_site.generate import generate_site
    from viewer.app import serve as serve_viewer

    folder = generate_site(site, preset=preset, seed=0, show_progress=True)
    process_site(folder)
    if serve:
        serve_viewer(folder, host=host, port=port)


def register(app: typer.Typer) -> None:
    app.command("process")(process)
    app.command("demo")(demo)
