"""`fortezza calibrate`, `fortezza markers`."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from overlays.markers.choices import ReferenceMap

logger = logging.getLogger(__name__)


def calibrate(
    photos: Path = typer.Argument(..., help="Folder (or one file) of ChArUco board photos."),
    out: Path = typer.Option(
        Path("calibration.json"), "--out", "-o", help="Calibration JSON to write."
    ),
    squares_x: int | None = typer.Option(
        None, help="Chessboard squares along x (columns) [default: 5].", show_default=False
    ),
    squares_y: int | None = typer.Option(
        None, help="Chessboard squares along y (rows) [default: 7].", show_default=False
    ),
    square: float | None = typer.Option(
        None, help="Square side, metres [default: 0.04].", show_default=False
    ),
    marker: float | None = typer.Option(
        None, help="ArUco marker side, metres [default: 0.02].", show_default=False
    ),
    dictionary: str | None = typer.Option(
        None, help="ArUco dictionary of the board [default: DICT_6X6_250].", show_default=False
    ),
    legacy: bool | None = typer.Option(
        None,
        "--legacy",
        help="Board made with OpenCV < 4.6 (legacy layout).",
        show_default=False,
    ),
    free_aspect: bool = typer.Option(
        False, help="Estimate fx and fy separately (default: square pixels)."
    ),
) -> None:
    """Estimate camera intrinsics and distortion from photos of a ChArUco board.

    Photograph the board flat, from 10–30 angles (tilted 30–45° in every direction,
    filling the frame, corners of the image included), with the same camera, lens,
    focal length and focus as the site photos. Writes a JSON with COLMAP-convention
    `params` (OPENCV model) and OpenCV's camera matrix, and the camera's response
    measured on the board's black/white squares as a curve file (canon.response.txt
    beside canon.json; shoot the board in the site photos' picture style, some photos
    a little out of focus); name them in site.toml:

        [[cameras]]  ...  calibration = "calibration/canon.json"
        response = "calibration/canon.response.txt"

    Example: fortezza calibrate board_photos/ --out SITE/calibration/canon.json
    --squares-x 5 --squares-y 7 --square 0.04 --marker 0.02 --dictionary DICT_6X6_250
    """
    from fortezza.options import override
    from fortezza.progress import _console
    from overlays.markers.calibrate import (
        BoardConfig,
        calibrate_charuco,
        save_calibration,
        save_response_curve,
    )

    board = override(
        BoardConfig(),
        squares_x=squares_x,
        squares_y=squares_y,
        square_m=square,
        marker_m=marker,
        dictionary=dictionary,
        legacy=legacy,
    )
    cal, report = calibrate_charuco(photos, board, free_aspect=free_aspect)
    curve = save_response_curve(out, report)
    save_calibration(out, cal, report)
    K = cal.camera_matrix
    std = list(report["std_params"])
    if std[0] == 0:  # square pixels: fx is tied to fy
        std[0] = std[1]
    _console.print(
        f"{report['n_images']} photos, {report['n_corners']} corners, RMS {cal.rms_px:.3f} px\n"
        f"fx {K[0, 0]:.2f} ± {std[0]:.2f}  fy {K[1, 1]:.2f} ± {std[1]:.2f}  "
        f"cx {K[0, 2]:.2f} ± {std[2]:.2f}  cy {K[1, 2]:.2f} ± {std[3]:.2f} (OpenCV px)\n"
        f"k1 {cal.dist_coeffs[0]:.4f}  k2 {cal.dist_coeffs[1]:.4f}  "
        f"p1 {cal.dist_coeffs[2]:.5f}  p2 {cal.dist_coeffs[3]:.5f}\nwritten {out}"
    )
    rep = report.get("response") or {}
    if curve is not None:
        _console.print(
            f"response measured on the board's squares: {rep['label']} "
            f"(edge shift left {rep['edge_shift_px']:+.3f} ± {rep['edge_shift_se_px']:.3f} px, "
            f"{rep['n_edges']} sides); written {curve}: name it in the camera's entry, "
            f'response = "calibration/{curve.name}" (path from the site folder)'
        )
    else:
        _console.print("response: not measured on the board (see the warning above)")


def markers(
    site: Path = typer.Argument(..., help="Site folder."),
    force: bool = typer.Option(False, "--force", help="Redo every epoch, even unchanged ones."),
    reference_map: ReferenceMap | None = typer.Option(
        None,
        help="Reference epoch's map: 'markers' (marker-only bundle adjustment, as every "
        "later epoch) or 'sfm' (triangulated from the SfM poses of model/sparse) "
        "[default: markers].",
        show_default=False,
    ),
) -> None:
    """Marker map of every epoch, pair distances, crack opening and rotation.

    For each photos/EPOCH/: detects the site.toml markers (edge-fitted sub-pixel
    corners), builds a marker-only bundle-adjusted map with the cameras' calibration,
    registers it into the site frame (surveyed markers or model/sparse for the
    reference epoch, the stable markers for later ones), and measures every pair:
    distance, its change, opening / sliding / out-of-plane, relative rotation, each
    with its 1σ uncertainty, plus the distance from the near, middle and far photos
    separately. The camera's tone curve (sRGB plus its picture style's contrast) is
    measured on the markers' borders so that edges are fitted in linear light.
    When the reference photos are in model/sparse, the reference map is also
    triangulated from the SfM poses and compared (a cross-check in its JSON).
    Writes SITE/markers/EPOCH.json and SITE/reports/markers.json; epochs whose
    inputs did not change are skipped.

    Examples:

        fortezza markers demo-site
        fortezza markers mysite --force --reference-map sfm   # cross-check the reference map
    """
    from fortezza.options import override
    from fortezza.progress import _console
    from fortezza.site import SiteFolder
    from overlays.markers.io import load_all
    from overlays.markers.pipeline import MarkersConfig, run

    folder = SiteFolder(site)
    config = override(MarkersConfig(), reference_map=reference_map)
    result = run(folder, config=config, force=force)
    if result.nothing_to_do:
        _console.print(f"markers: {result.nothing_to_do}")
        return
    for e in load_all(folder):
        if e.epoch not in result.epochs:
            continue
        if e.status != "ok":
            _console.print(f"{e.epoch}: n.a. — {e.reason}")
            continue
        parts = []
        for p in e.pairs:
            if p.distance_mm is None:
                parts.append(f"{p.id} n.a.")
                continue
            op = "" if p.opening_mm is None else f", opening {p.opening_mm:+.2f}"
            parts.append(f"{p.id} {p.distance_mm:.2f} ± {p.distance_sigma_mm:.2f} mm{op}")
        _console.print(f"{e.epoch}: {e.n_images_used}/{e.n_images} photos; " + "; ".join(parts))


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
    app.command("markers")(markers)
