"""`fortezza`: the one command. Each package registers its own subcommands.

Typical use, on your own photos:

    fortezza init mysite --photos ~/photos/2026-03-01 --epoch 2026-03-01
    fortezza process mysite        # reconstruct, markers, cracks, monitor
    fortezza view mysite           # open the printed URL

or on the generated sample site: ``fortezza demo``.
"""

from __future__ import annotations

import logging
import os
import sys

import typer
from rich.console import Console
from rich.logging import RichHandler
from rich.markup import escape

from fortezza.errors import UserError

app = typer.Typer(
    name="fortezza",
    help=(
        "3D documentation and structural monitoring of architectural heritage.\n\n"
        "A *site folder* holds a site's configuration (site.toml), its photos by "
        "acquisition epoch (photos/YYYY-MM-DD/) and what each step writes. Steps "
        "read and write that folder, skip unchanged work, and can be re-run after "
        "an interruption.\n\n"
        "Start with `fortezza demo` (sample site, processed, in the viewer), or "
        "`fortezza init SITE --photos DIR` for your own photos, then "
        "`fortezza process SITE` and `fortezza view SITE`."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)

_err = Console(stderr=True)


@app.callback()
def _main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Show debug messages."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only warnings and errors."),
) -> None:
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(
        level=level,
        format="%(message)s",
        datefmt="[%X]",
        handlers=[RichHandler(console=_err, show_path=verbose, markup=False)],
        force=True,
    )
    for noisy in ("PIL", "matplotlib", "websockets", "asyncio", "httpx", "trimesh"):
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING))


def _register_all() -> None:
    # Each package adds its commands; imports inside them are lazy so that
    # `fortezza --help` stays fast.
    from fortezza import init_site, pipeline
    from overlays import cli as overlays_cli
    from publish import cli as publish_cli
    from reconstruct import cli as reconstruct_cli
    from sample_site import cli as sample_site_cli
    from viewer import cli as viewer_cli

    init_site.register(app)
    sample_site_cli.register(app)
    reconstruct_cli.register(app)
    overlays_cli.register(app)
    viewer_cli.register(app)
    publish_cli.register(app)
    pipeline.register(app)


_register_all()


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status.

    Usage errors (unknown command or option, a bad value) are click's: the usage, the
    "did you mean", status 2. A `UserError` from a step is one line, status 2; Ctrl-C
    (which typer turns into status 130) says what was kept; anything else is a bug.
    """
    try:
        app(args=argv, standalone_mode=True)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 0 if e.code is None else 1
        if code == 130:
            _err.print("[yellow]interrupted[/]: finished outputs are kept; run again to resume.")
        return code
    except UserError as e:
        _err.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        return 2
    except Exception as e:
        if os.environ.get("FORTEZZA_DEBUG"):
            raise
        _err.print(
            f"[bold red]internal error:[/] {type(e).__name__}: {escape(str(e))}\n"
            "This is a bug in Fortezza; set FORTEZZA_DEBUG=1 for the traceback and report it."
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
