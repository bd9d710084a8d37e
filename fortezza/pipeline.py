"""`fortezza process` (every step on a site folder) and `fortezza demo`.

Each step is a function ``run(site: SiteFolder, *, force: bool, show_progress: bool)``
in its package; this module only chains them, in the order their inputs need.
"""

from __future__ import annotations

import importlib
import logging
import time
from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet, UserError
from fortezza.site import SiteFolder, writes_site

logger = logging.getLogger(__name__)

#: (step name, "module:function"), in dependency order.
STEPS: tuple[tuple[str, str], ...] = (
    ("reconstruct", "reconstruct.pipeline:run"),
    ("markers", "overlays.markers.pipeline:run"),
    ("cracks", "overlays.cracks.pipeline:run"),
    ("monitor", "overlays.monitoring.pipeline:run"),
    ("mission", "overlays.missions.pipeline:run"),
)


def _load_step(target: str):
    module, func = target.split(":")
    try:
        return getattr(importlib.import_module(module), func)
    except (ModuleNotFoundError, AttributeError):
        return None


@writes_site("process")
def process_site(
    site: SiteFolder,
    *,
    force: bool = False,
    show_progress: bool = True,
    only: list[str] | None = None,
) -> dict[str, str]:
    """Run every available step; returns {step: "done" | "not built yet" | "skipped"}."""
    site.load_config()  # fail early on a bad folder
    outcome: dict[str, str] = {}
    for name, target in STEPS:
        if only and name not in only:
            outcome[name] = "skipped"
            continue
        step = _load_step(target)
        if step is None:
            logger.warning("step %s: not built yet, skipped", name)
            outcome[name] = "not built yet"
            continue
        t0 = time.perf_counter()
        logger.info("step %s ...", name)
        try:
            step(site, force=force, show_progress=show_progress)
        except NotImplementedYet as e:
            logger.warning("step %s: %s", name, e)
            outcome[name] = "not built yet"
            continue
        outcome[name] = "done"
        logger.info("step %s done in %.1f s", name, time.perf_counter() - t0)
    return outcome


def process(
    site: Path = typer.Argument(..., help="Site folder."),
    force: bool = typer.Option(False, "--force", help="Redo every step even if unchanged."),
    only: list[str] = typer.Option(
        [], "--only", help="Run only these steps (repeatable): " + ", ".join(n for n, _ in STEPS)
    ),
) -> None:
    """Run every step on a site folder: reconstruct → markers → cracks → monitor → mission.

    Unchanged work is skipped, so running it again after adding an epoch only
    processes the new photos.
    """
    unknown = set(only) - {n for n, _ in STEPS}
    if unknown:
        raise UserError(f"--only: unknown step(s) {sorted(unknown)}")
    process_site(SiteFolder(site), force=force, only=only or None)


def demo(
    site: Path = typer.Option(Path("demo-site"), "--site", help="Where to build the sample site."),
    preset: str = typer.Option("quick", help="Sample-site preset: quick or full."),
    host: str = typer.Option("127.0.0.1", help="Address the viewer binds to."),
    port: int = typer.Option(8080, help="Viewer port."),
    serve: bool = typer.Option(
        True, help="Serve the viewer at the end (--no-serve to stop after processing)."
    ),
) -> None:
    """Build the sample site, process it and serve the viewer (prints the URL).

    A second run reuses everything already built and serves within seconds.
    """
    sample_site_run = _load_step("sample_site.generate:generate_site")
    if sample_site_run is None:
        raise NotImplementedYet("`fortezza demo` needs the sample site (issue #3), not built yet.")
    folder = SiteFolder(site)
    sample_site_run(folder.root, preset=preset, seed=0, show_progress=True)
    process_site(folder)
    if serve:
        serve_fn = _load_step("viewer.app:serve")
        if serve_fn is None:
            raise NotImplementedYet("`fortezza demo` needs the viewer (issue #7), not built yet.")
        serve_fn(folder, host=host, port=port)


def register(app: typer.Typer) -> None:
    app.command("process")(process)
    app.command("demo")(demo)
