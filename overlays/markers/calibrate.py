"""Camera calibration from ChArUco board photos (`fortezza calibrate`).

OpenCV's CharucoDetector finds the board's chessboard corners (interpolated from the
ArUco markers, refined to sub-pixel on the saddle points) and `calibrateCamera`
estimates the intrinsics and distortion. The result is a JSON file a `site.toml`
camera names with `calibration = "calibration/canon.json"`:

```json
{"model": "OPENCV", "width": 5184, "height": 3456,
 "params": [fx, fy, cx, cy, k1, k2, p1, p2],      # COLMAP convention (cx + 0.5)
 "camera_matrix": [[...]], "dist_coeffs": [k1, k2, p1, p2, k3],  # OpenCV convention
 "rms_px": 0.31, "n_images": 4, "n_corners": 96, "std_params": [...],
 "board": {"squares_x": 5, "squares_y": 7, "square_m": 0.04, "marker_m": 0.02,
           "dictionary": "DICT_6X6_250"}, "images": [{"name", "n_corners", "rms_px"}]}
```

`params` is in COLMAP's convention (centre of the top-left pixel at (0.5, 0.5)), so
it can be copied into `site.toml`'s `params` or given to pycolmap as is;
`camera_matrix` / `dist_coeffs` are OpenCV's (centre of the top-left pixel at 0, 0).
k3 is held at zero so that the result is exactly COLMAP's OPENCV model.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.errors import UserError
from fortezza.io import atomic_path, atomic_write_json, read_json
from fortezza.progress import track
from fortezza.site import IMAGE_SUFFIXES
from reconstruct.detect import ResponseEstimate, aruco_dictionary, search_response
from reconstruct.edges import EDGE_OFFSET_FLOOR_PX, fit_edge_line, undistort_px
from reconstruct.tone import Response, linear_lut, robust_mean, write_curve

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class BoardConfig:
    """The ChArUco board that was photographed."""

    squares_x: int = 5
    """Number of chessboard squares along x (columns)."""
    squares_y: int = 7
    """Number of squares along y (rows)."""
    square_m: float = 0.04
    """Side of a chessboard square, metres."""
    marker_m: float = 0.02
    """Side of an ArUco marker inside a white square, metres."""
    dictionary: str = "DICT_6X6_250"
    """ArUco dictionary of the board's markers."""
    legacy: bool = False
    """Board generated with OpenCV < 4.6 (legacy layout, for an even number of rows)."""


@dataclass(frozen=True, kw_only=True)
class CameraCalibration:
    """Intrinsics and distortion at full resolution."""

    width: int
    height: int
    camera_matrix: np.ndarray
    """(3, 3) OpenCV convention (centre of the top-left pixel = (0, 0))."""
    dist_coeffs: np.ndarray
    """(5,) k1, k2, p1, p2, k3 (OpenCV)."""
    rms_px: float | None = None
    """RMS reprojection error of the board corners, pixels."""
    source: str = ""
    """Where it came from (file, site.toml params, EXIF...)."""

    @property
    def colmap_params(self) -> list[float]:
        K, d = self.camera_matrix, self.dist_coeffs
        return [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, d[0], d[1], d[2], d[3]]

    def scaled_to(self, width: int, height: int) -> CameraCalibration:
        """The same camera for photos resampled to (width, height) (same aspect)."""
        if (width, height) == (self.width, self.height):
            return self
        s = width / self.width
        if abs(height / self.height - s) > 0.01:
            raise UserError(
                f"photo size {width}×{height} does not match the calibration "
                f"{self.width}×{self.height} (different aspect ratio: rotated or cropped?)"
            )
        K = self.camera_matrix.copy()
        # OpenCV pixel centres: x' + 0.5 = s (x + 0.5)
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = s * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = s * (K[1, 2] + 0.5) - 0.5
        return CameraCalibration(
            width=width,
            height=height,
            camera_matrix=K,
            dist_coeffs=self.dist_coeffs,
            rms_px=self.rms_px,
            source=f"{self.source} (scaled ×{s:.4g})",
        )


def from_colmap(
    model: str, params: tuple[float, ...] | list[float], width: int, height: int, source: str
) -> CameraCalibration:
    """OpenCV matrices from COLMAP camera parameters (principal point −0.5)."""
    p = list(params)
    d = np.zeros(5)
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    elif model == "PINHOLE":
        fx, fy, cx, cy = p[:4]
    elif model == "SIMPLE_RADIAL":
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        d[0] = p[3]
    elif model == "RADIAL":
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        d[0], d[1] = p[3], p[4]
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]
        d[:4] = p[4:8]
    else:
        raise UserError(f"camera model {model!r} is not supported for marker measurement")
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])
    return CameraCalibration(
        width=width, height=height, camera_matrix=K, dist_coeffs=d, source=source
    )


def load_calibration(path: Path) -> CameraCalibration:
    """Read a JSON written by `fortezza calibrate` (or `save_calibration`)."""
    try:
        data = read_json(path)
        return CameraCalibration(
            width=int(data["width"]),
            height=int(data["height"]),
            camera_matrix=np.asarray(data["camera_matrix"], float).reshape(3, 3),
            dist_coeffs=np.asarray(data["dist_coeffs"], float).ravel()[:5],
            rms_px=data.get("rms_px"),
            source=str(path),
        )
    except FileNotFoundError:
        raise UserError(f"{path}: calibration file not found (see `fortezza calibrate`)") from None
    except (KeyError, ValueError, TypeError) as e:
        raise UserError(f"{path}: not a Fortezza calibration file ({e})") from None


def _board(cfg: BoardConfig) -> cv2.aruco.CharucoBoard:
    if cfg.marker_m >= cfg.square_m:
        raise UserError("--marker must be smaller than --square (the marker sits in a square)")
    board = cv2.aruco.CharucoBoard(
        (cfg.squares_x, cfg.squares_y), cfg.square_m, cfg.marker_m, aruco_dictionary(cfg.dictionary)
    )
    board.setLegacyPattern(cfg.legacy)
    return board


def _images(photos: Path | list[Path]) -> list[Path]:
    if isinstance(photos, list):
        return sorted(photos)
    if photos.is_file():
        return [photos]
    if not photos.is_dir():
        raise UserError(f"{photos}: no such file or folder of board photos")
    return sorted(
        p for p in photos.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )


def calibrate_charuco(
    photos: Path | list[Path],
    board_cfg: BoardConfig = BoardConfig(),
    *,
    min_corners: int = 6,
    free_aspect: bool = False,
    measure_response: bool = True,
    show_progress: bool = True,
) -> tuple[CameraCalibration, dict[str, Any]]:
    """Calibrate from photos of a ChArUco board; returns the calibration and a report
    (per-image corner counts and errors, parameter standard deviations, and the camera
    response measured on the board's squares: `measure_board_response`)."""
    paths = _images(photos)
    if not paths:
        raise UserError(f"{photos}: no images found")
    board = _board(board_cfg)
    det = cv2.aruco.CharucoDetector(board)
    obj_pts: list[np.ndarray] = []
    img_pts: list[np.ndarray] = []
    used: list[str] = []
    skipped: list[tuple[str, str]] = []
    views: list[BoardView] = []
    size: tuple[int, int] | None = None
    for p in track(paths, "ChArUco corners", show=show_progress):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            skipped.append((p.name, "not a readable image"))
            continue
        ch_corners, ch_ids, _, _ = det.detectBoard(img)
        n = 0 if ch_ids is None else len(ch_ids)
        if n < min_corners:
            skipped.append((p.name, f"{n} board corners (< {min_corners})"))
            continue
        wh = (img.shape[1], img.shape[0])
        if size is None:
            size = wh
        elif wh != size:
            skipped.append((p.name, f"size {wh} differs from {size}"))
            continue
        # opencv stubs: detectedCorners is typed Sequence[MatLike]; a ChArUco board
        # takes its corners as one (N, 1, 2) array
        o, i = board.matchImagePoints(ch_corners, ch_ids)  # type: ignore[call-overload]
        views.append((img, ch_corners.reshape(-1, 2).astype(np.float64), ch_ids.ravel()))
        obj_pts.append(o.reshape(-1, 3).astype(np.float32))
        img_pts.append(i.reshape(-1, 2).astype(np.float32))
        used.append(p.name)
    for name, why in skipped:
        logger.warning("calibration: %s skipped: %s", name, why)
    if len(used) < 3 or size is None:
        raise UserError(
            f"only {len(used)} photo(s) show the board well enough (need ≥ 3, from "
            "different angles); check --squares/--square/--marker/--dictionary"
        )
    # k3 fixed: COLMAP's OPENCV model has no k3. Square pixels (fx = fy): with the few
    # photos a site calibration usually has, a free aspect ratio trades off against
    # the principal point and distortion (4 tutorial photos: fx 326 ± 74 px free,
    # 466 ± 7 px with square pixels; the shipped calibration says 453).
    flags = cv2.CALIB_FIX_K3 | (0 if free_aspect else cv2.CALIB_FIX_ASPECT_RATIO)
    K0 = np.eye(3)
    # dist in: zeros, which is what OpenCV starts from without CALIB_USE_INTRINSIC_GUESS
    rms, K, dist, rvecs, tvecs, std_int, _, per_view = cv2.calibrateCameraExtended(
        obj_pts, img_pts, size, K0, np.zeros(5), flags=flags
    )
    std = np.asarray(std_int, float).ravel()
    if std[1] > 0.02 * K[1, 1] or std[3] > 0.05 * size[1]:
        logger.warning(
            "calibration poorly constrained (fy %.0f ± %.0f px, cy %.0f ± %.0f px): add "
            "photos with the board tilted 30–45° in several directions and filling the frame",
            K[1, 1],
            std[1],
            K[1, 2],
            std[3],
        )
    dist = np.asarray(dist, float).ravel()
    dist = np.r_[dist, np.zeros(max(0, 5 - len(dist)))][:5]
    cal = CameraCalibration(
        width=int(size[0]),
        height=int(size[1]),
        camera_matrix=np.asarray(K, float),
        dist_coeffs=dist,
        rms_px=float(rms),
        source="fortezza calibrate",
    )
    report = {
        "n_images": len(used),
        "n_corners": int(sum(len(p) for p in img_pts)),
        "std_params": std[:8].tolist(),
        "std_params_names": ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
        "images": [
            {"name": n, "n_corners": len(ip), "rms_px": float(e)}
            for n, ip, e in zip(used, img_pts, np.asarray(per_view).ravel(), strict=True)
        ],
        "skipped": [{"name": n, "reason": r} for n, r in skipped],
        "response": measure_board_response(views, board, np.asarray(K, float), dist)[1]
        if measure_response
        else None,
        "board": {
            "squares_x": board_cfg.squares_x,
            "squares_y": board_cfg.squares_y,
            "square_m": board_cfg.square_m,
            "marker_m": board_cfg.marker_m,
            "dictionary": board_cfg.dictionary,
        },
    }
    return cal, report


def save_calibration(path: Path, cal: CameraCalibration, report: dict[str, Any]) -> None:
    atomic_write_json(
        path,
        {
            "model": "OPENCV",
            "width": cal.width,
            "height": cal.height,
            "params": cal.colmap_params,
            "camera_matrix": cal.camera_matrix,
            "dist_coeffs": cal.dist_coeffs,
            "rms_px": cal.rms_px,
            **report,
        },
    )


BoardView = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(grey uint8 photo, its ChArUco corners (N, 2) px, their ids (N,))."""


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _board_edges(board: cv2.aruco.CharucoBoard) -> list[tuple[int, int, np.ndarray]]:
    """Every side shared by a black and a white chessboard square between two inner
    corners: (corner id a, corner id b, unit board-plane direction from the side
    into its black square)."""
    P = np.asarray(board.getChessboardCorners(), float)[:, :2]
    sq = float(board.getSquareLength())
    # the markers sit in the white squares
    white = {
        tuple(np.floor(np.asarray(c, float)[:, :2].mean(0) / sq).astype(int))
        for c in board.getObjPoints()
    }
    out = []
    for a in range(len(P)):
        for b in range(a + 1, len(P)):
            d = P[b] - P[a]
            if abs(np.linalg.norm(d) - sq) > 1e-6 * sq:
                continue
            n = np.array([-d[1], d[0]]) / sq
            m = (P[a] + P[b]) / 2
            side = [tuple(np.floor((m + k * 0.5 * sq * n) / sq).astype(int)) for k in (1, -1)]
            w = [s_ in white for s_ in side]
            if w[0] != w[1]:
                out.append((a, b, n if w[1] else -n))
    return out


def board_edge_shifts(
    views: list[BoardView],
    board: cv2.aruco.CharucoBoard,
    K: np.ndarray,
    dist: np.ndarray,
    *,
    floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> Callable[[Response, int | None], dict[Hashable, tuple[float, float]]]:
    """Edge shifts of a ChArUco board's black squares, for `reconstruct.detect.search_response`.

    The chessboard corners are saddle points, located by their symmetry whatever the
    response; the sides between them are black/white steps, which a wrong response
    moves into the black (or the white) by a fraction of the blur. Each side is
    fitted as a blurred step in the linear light of a candidate response (as the
    markers' sides are) and its shift measured from the line through its two saddle
    corners, positive into the black. Photos at several distances and focus give
    several blur levels."""
    edges = _board_edges(board)
    Pb = np.asarray(board.getChessboardCorners(), float)[:, :2]
    margin_frac = (board.getSquareLength() - board.getMarkerLength()) / 2 / board.getSquareLength()
    jobs = []
    for v, (_, corners, ids) in enumerate(views):
        und = dict(
            zip(ids.ravel().tolist(), undistort_px(corners.reshape(-1, 2), K, dist), strict=True)
        )
        if len(und) < 3:
            continue
        # board → image handedness, from three corners
        k3 = list(und)[:3]
        cb = _cross2(Pb[k3[1]] - Pb[k3[0]], Pb[k3[2]] - Pb[k3[0]])
        ci = _cross2(und[k3[1]] - und[k3[0]], und[k3[2]] - und[k3[0]])
        flip = float(np.sign(cb * ci)) or 1.0
        for a, b, n_black in edges:
            if a not in und or b not in und:
                continue
            pa, pb = und[a], und[b]
            L = float(np.linalg.norm(pb - pa))
            hw = min(0.6 * margin_frac * L, 8.0)
            if hw < 2.5:
                continue
            t = (pb - pa) / L
            n_img = np.array([-t[1], t[0]])
            # the black side: the same turn from a→b as on the board
            db = Pb[b] - Pb[a]
            if np.sign(_cross2(db, n_black)) * flip != np.sign(_cross2(t, n_img)):
                n_img = -n_img
            jobs.append((v, a, b, pa, pb, (pa + pb) / 2 + n_img * 0.25 * L, hw))

    def shifts(resp: Response, n: int | None = None) -> dict[Hashable, tuple[float, float]]:
        lut = linear_lut(resp)
        out: dict[Hashable, tuple[float, float]] = {}
        lin, lin_v = np.zeros((0, 0), np.float32), -1
        for v, a, b, pa, pb, inside, hw in jobs:
            if v != lin_v:  # one photo in linear light at a time (jobs are by photo)
                lin, lin_v = lut[views[v][0]], v
            r = fit_edge_line(lin, pa, pb, inside, hw, K, dist, floor_px=floor_px)
            if isinstance(r, str):
                continue
            line, cov = r[0], r[1]
            m = (pa + pb) / 2
            th = float(np.arctan2(line[1], line[0]))
            g = np.array([np.array([-np.sin(th), np.cos(th)]) @ m, -1.0])
            # n points away from the black: a side moved into the black has n·m > d
            out[(v, a, b)] = (float(line[:2] @ m - line[2]), float(g @ cov @ g))
        return out

    return shifts


def measure_board_response(
    views: list[BoardView],
    board: cv2.aruco.CharucoBoard,
    K: np.ndarray,
    dist: np.ndarray,
    *,
    min_edges: int = 12,
) -> tuple[ResponseEstimate, dict[str, Any]]:
    """The camera response measured on the board's squares (`board_edge_shifts`),
    and its report (what `fortezza calibrate` writes; warnings logged)."""
    shifts = board_edge_shifts(views, board, K, dist)
    est = search_response(shifts, min_samples=min_edges)
    at_srgb = list(shifts(Response(), None).values())
    spread = float(np.ptp([t[1] for t in est.tried])) if est.tried else 0.0
    # a shift that no curve of the family moves much is not the response's doing
    # (sharpened photos, a print whose squares are not the design's size)
    insensitive = est.measured and abs(est.edge_shift_px) > max(spread, 3 * est.edge_shift_se_px)
    rep: dict[str, Any] = {
        **est.response.to_json(),
        "measured": est.measured and not insensitive,
        "n_edges": est.n_samples,
        "edge_shift_px": est.edge_shift_px,
        "edge_shift_se_px": est.edge_shift_se_px,
        "srgb_edge_shift_px": robust_mean(at_srgb)[0] if at_srgb else None,
        "contrast_sigma": est.contrast_sigma if np.isfinite(est.contrast_sigma) else None,
        "at_bound": est.at_bound,
        "fits": est.fits,
        "tried": [list(t) for t in est.tried],
    }
    if insensitive:
        logger.warning(
            "calibration: the board's black squares look %s by %.3f ± %.3f px per side "
            "whatever the response (the curves tried move them by %.3f px at most): "
            "sharpened photos or a print not to the board's design; the response was not "
            "measured from the board (declare `response` in site.toml or let the markers "
            "measure it)",
            "small" if est.edge_shift_px > 0 else "large",
            abs(est.edge_shift_px),
            est.edge_shift_se_px,
            spread,
        )
    elif not est.measured:
        logger.warning(
            "calibration: the board's squares could not measure the camera response "
            "(%d black/white sides fitted, need %d; squares of ≥ 20 px with their white "
            "margins ≥ 4 px needed): declare `response` in site.toml or let the markers "
            "measure it",
            est.n_samples,
            min_edges,
        )
    elif est.at_bound or not est.fits:
        logger.warning(
            "calibration: no response of the family (sRGB or a power law, with a contrast "
            "term) fits the board (%s leaves %+.3f ± %.3f px of edge shift%s): shoot the "
            "board and the site with a neutral picture style, or as RAW converted to "
            'linear TIFF and declare response = "linear"',
            est.response.label,
            est.edge_shift_px,
            est.edge_shift_se_px,
            ", contrast on its bound" if est.at_bound else "",
        )
    return est, rep


def save_response_curve(path: Path, report: dict[str, Any]) -> Path | None:
    """The response of a calibration report (`report["response"]`) as a curve file
    that site.toml's camera `response` names: `path` with the suffix ".response.txt"
    (None, nothing written, when the board did not measure it)."""
    rep = report.get("response")
    if not rep or not rep.get("measured"):
        return None
    out = path.with_name(path.stem + ".response.txt")
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        write_curve(tmp, Response(gamma=rep["gamma"], contrast=float(rep["contrast"])))
    rep["curve_file"] = out.name
    return out
