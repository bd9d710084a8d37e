"""`fortezza cracks SITE` and `fortezza cracks measure PHOTO ...`."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from fortezza.errors import UserError

logger = logging.getLogger(__name__)


def cracks(
    target: list[str] = typer.Argument(
        ...,
        help="SITE (a site folder), `map SITE` for the façade crack map, or `measure PHOTO` "
        "for a single close-up.",
    ),
    force: bool = typer.Option(False, "--force", help="SITE: redo every close-up, even unchanged."),
    marker_size_mm: float | None = typer.Option(
        None,
        "--marker-size-mm",
        help="measure: side of the ArUco marker's black square, or with --chessboard of one "
        "chessboard square, mm.",
    ),
    chessboard: bool = typer.Option(
        False, "--chessboard", help="measure: the reference is a 3×3 chessboard (Kye et al.)."
    ),
    dictionary: str = typer.Option("DICT_4X4_50", help="measure: ArUco dictionary."),
    limit_mm: float = typer.Option(0.3, help="measure: width that raises an alert, mm."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="measure: folder for the JSON record and overlay PNG."
    ),
) -> None:
    """Fine crack widths (0.1–1 mm) from close-ups beside a marker of known size.

    **fortezza cracks SITE** measures every photo under SITE/closeups/EPOCH/: it finds
    the site.toml marker in the photo (its sub-pixel corners give the wall plane's
    scale, even in an oblique photo), segments the crack (ridge filter, hysteresis,
    skeleton), and fits the blurred-bar model across it every 0.25 mm, so widths of
    1–3 pixels are measured to a few per cent. Writes
    SITE/cracks/EPOCH/PHOTO.json (width profile in mm, max and where, mean, whether it
    exceeds the crack's width_limit_mm or thresholds.width_alert_mm), PHOTO.png (the
    overlay) and SITE/reports/cracks.json. Unchanged photos are skipped.

    **fortezza cracks map SITE** maps the cracks of the whole façade: it segments the
    reference epoch's photos, casts their crack centre lines onto the model through the
    SfM poses, keeps what at least three photos agree on, and writes the polylines (site
    frame, with an approximate width from the photos' pixel footprint) to
    SITE/cracks/map.json; the viewer shows them as a layer (docs/cracks.md). Photos
    without a pose, unreadable or saturated are skipped with a warning.

    **fortezza cracks measure PHOTO --marker-size-mm 40** measures one close-up and
    prints its widths (add --chessboard and --marker-size-mm 20 for a 3×3 chessboard
    of 20 mm squares; --out DIR to keep the JSON and overlay).

    A photo without the marker, with the marker too small (< 40 px) or too oblique
    (> 60°), saturated, or without a visible crack is reported as such, with no width.

    Examples: `fortezza cracks demo-site` · `fortezza cracks map demo-site` ·
    `fortezza cracks measure IMG_0042.JPG --marker-size-mm 20 --chessboard`
    """
    if target and target[0] == "measure":
        if len(target) != 2:
            raise UserError("usage: fortezza cracks measure PHOTO --marker-size-mm SIZE")
        _measure_one(Path(target[1]), marker_size_mm, chessboard, dictionary, limit_mm, out)
        return
    if target and target[0] == "map":
        if len(target) != 2:
            raise UserError("usage: fortezza cracks map SITE")
        from fortezza.site import SiteFolder
        from overlays.cracks.crackmap import run as run_map

        r = run_map(SiteFolder(Path(target[1])), force=force)
        logger.info("crack map: %d crack(s), %.2f m; %d of %d photos skipped (reports/crackmap.json)",
                    r.n_cracks, r.length_m, r.n_skipped, r.n_photos)  # fmt: skip
        return
    if len(target) != 1:
        raise UserError("usage: fortezza cracks SITE  (or: fortezza cracks measure PHOTO ...)")
    from fortezza.site import SiteFolder
    from overlays.cracks.pipeline import run

    res = run(SiteFolder(Path(target[0])), force=force)
    logger.info(
        "cracks: %d close-ups, %d measured, %d failed, %d unchanged",
        res.n_photos, res.n_ok, res.n_failed, res.n_skipped,
    )  # fmt: skip


def _measure_one(
    photo: Path,
    marker_size_mm: float | None,
    chessboard: bool,
    dictionary: str,
    limit_mm: float,
    out: Path | None,
) -> None:
    import dataclasses

    import cv2

    from fortezza.io import atomic_write_bytes
    from fortezza.progress import _console
    from overlays.cracks.io import write_record
    from overlays.cracks.measure import measure_photo
    from overlays.cracks.pipeline import _overlay_png, record

    if marker_size_mm is None or marker_size_mm <= 0:
        raise UserError("--marker-size-mm is required (the marker's black square, or one "
                        "chessboard square with --chessboard, in mm)")  # fmt: skip
    image = cv2.imread(str(photo), cv2.IMREAD_COLOR)
    if image is None:
        raise UserError(f"{photo}: not a readable image")
    m = measure_photo(
        image, marker_size_mm=marker_size_mm, chessboard=chessboard, dictionary=dictionary
    )
    rec = record(m, photo=str(photo), epoch="", crack=None, limit_mm=limit_mm, overlay=None)
    if out is not None:
        png = out / f"{photo.stem}.png"
        rec = dataclasses.replace(rec, overlay=str(png))
        atomic_write_bytes(png, _overlay_png(image, m, limit_mm))
        write_record(out / f"{photo.stem}.json", rec)
    mx = m.max_station()
    flag = "EXCEEDS" if rec.exceeds_limit else "within"
    _console.print(
        f"{photo}: GSD {m.gsd_mm_per_px:.4f} mm/px ({m.reference.kind}, "
        f"{m.reference.obliquity_deg:.0f}° oblique), crack {m.stations[-1].s_mm:.1f} mm long, "
        f"{len(m.stations)} stations\nmax width {mx.width_mm:.3f} ± {mx.sigma_mm:.3f} mm "
        f"at px ({mx.x_px:.0f}, {mx.y_px:.0f}), mean "
        f"{rec.mean_width_mm:.3f} mm: {flag} the {limit_mm:g} mm limit",
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.command("cracks")(cracks)
