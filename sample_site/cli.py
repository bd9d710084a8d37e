"""`fortezza sample-site`, `fortezza evaluate`."""

from __future__ import annotations

from pathlib import Path

import typer

from sample_site.choices import Preset


def sample_site(
    out: Path = typer.Argument(
        ..., help="Folder to write the site into (new, empty, or an older sample site)."
    ),
    preset: Preset = typer.Option(
        "quick",
        help="quick: reduced resolution (same field of view), 3 epochs, ~3 min on 2 cores (tests, demo). "
        "full: the study's 5184x3456 photos and 12 monthly epochs (benchmarks). "
        "large: the bastion continued by 100 m of curtain wall and two more bastions, a "
        "402-photo drone survey at 829x553 (scaling of the reconstruction).",
    ),
    seed: int = typer.Option(
        0, help="Random seed: same seed, same site; another seed, another crack, layout and motion."
    ),
    ideal: bool = typer.Option(
        False,
        "--ideal",
        help="Render without blur, noise, vignetting or JPEG (PNG photos), for debugging.",
    ),
) -> None:
    """Generate a cracked bastion with markers, sensors, a year of photos and ground truth.

    Writes a complete site folder (docs/site-folder.md): `site.toml` (camera
    calibration, ArUco markers with survey control, pairs across the crack, sensors,
    a guided tour), `photos/<epoch>/` (a drone-like survey at the reference epoch and,
    at every epoch, six photos from each of 3, 6.5 and 9 m), `sensors/*.csv` (hourly),
    `closeups/` when the fine-crack renderer is present, and `ground_truth/` (true
    meshes, camera poses, marker corners, pair openings per epoch; read only by
    `fortezza evaluate`). A contact sheet of rendered views is in
    `reports/sample_site.png`. Running it again with the same options returns at once.

    Example: `fortezza sample-site demo-site --preset quick --seed 0`
    """
    from sample_site.generate import generate_site

    site = generate_site(out, preset=preset, seed=seed, ideal=ideal, show_progress=True)
    typer.echo(str(site.root))


def evaluate(
    site: Path = typer.Argument(
        ..., help="A sample site folder (with ground_truth/), after `fortezza process`."
    ),
) -> None:
    """Compare every output with the sample site's ground truth (reports/accuracy.json).

    Runs each topic's evaluation that is available (reconstruction: model accuracy
    and camera poses; markers: pair distances and openings per epoch; cracks: fine
    crack widths), prints a table of the headline errors and writes them all to
    `SITE/reports/accuracy.json`.

    Example: `fortezza sample-site s && fortezza process s && fortezza evaluate s`
    """
    from sample_site.evaluate import evaluate_site, print_table

    result = evaluate_site(site)
    print_table(result)


def register(app: typer.Typer) -> None:
    app.command("sample-site")(sample_site)
    app.command("evaluate")(evaluate)
