"""`fortezza init SITE --photos DIR`: a site folder from any folder of photos."""

from __future__ import annotations

import datetime as dt
import logging
import shutil
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import typer
from PIL import ExifTags, Image, UnidentifiedImageError

from fortezza.config import Camera, Site, SiteConfig, config_to_toml
from fortezza.errors import UserError
from fortezza.io import atomic_path, atomic_write_text
from fortezza.progress import track
from fortezza.site import IMAGE_SUFFIXES, SiteFolder, is_epoch_name, site_lock

logger = logging.getLogger(__name__)


SENSOR_WIDTH_MM: dict[str, float] = {
    "canon eos m": 22.3,
    "canon eos 5d mark iv": 36.0,
    "canon eos r5": 36.0,
    "nikon d850": 35.9,
    "nikon d750": 35.9,
    "sony ilce-7rm3": 35.9,
    "sony ilce-7rm4": 35.7,
    "fujifilm x-t3": 23.5,
    "dji fc6310": 13.2,
    "dji fc6310s": 13.2,
    "dji fc330": 6.17,
    "dji fc3170": 6.4,
    "dji fc7303": 6.3,
    "dji l1d-20c": 13.2,
    "apple iphone 4s": 4.54,
    "kodak z612 zoom digital camera": 5.75,
}
"""Sensor width of common cameras (EXIF "Make Model", lower case), mm, for photos
whose EXIF gives neither the focal-plane resolution nor a 35 mm-equivalent focal."""
_FULL_FRAME_DIAG_MM = float(np.hypot(36.0, 24.0))
_FOCAL_PLANE_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


@dataclass(frozen=True, kw_only=True)
class PhotoInfo:
    path: Path
    width: int
    height: int
    make_model: str
    focal_length_mm: float | None
    taken_at: dt.datetime | None
    focal_35mm: float | None = None
    """EXIF FocalLengthIn35mmFilm, mm (None when absent)."""
    focal_plane_px_per_mm: float | None = None
    """EXIF FocalPlaneXResolution in pixels per mm (None when absent)."""


def sensor_width(info: PhotoInfo) -> tuple[float | None, str]:
    """The sensor width of a photo's camera, mm, and how it was found (or why not)."""
    if info.focal_plane_px_per_mm:
        return info.width / info.focal_plane_px_per_mm, "EXIF focal-plane resolution"
    if info.focal_35mm and info.focal_length_mm:
        crop = info.focal_35mm / info.focal_length_mm
        diag = _FULL_FRAME_DIAG_MM / crop
        return (
            diag * info.width / float(np.hypot(info.width, info.height)),
            f"EXIF 35 mm-equivalent focal {info.focal_35mm:g} mm (crop {crop:.2f}, "
            "the sensor assumed to fill the image diagonal)",
        )
    w = SENSOR_WIDTH_MM.get(info.make_model.lower())
    if w is not None:
        return w, f"sensor table for {info.make_model} (fortezza.init_site.SENSOR_WIDTH_MM)"
    return None, "EXIF gives no sensor size and the camera is not in the sensor table"


def read_photo_info(path: Path) -> PhotoInfo:
    """Size and the EXIF fields init needs; raises `UserError` if not an image."""
    try:
        with Image.open(path) as im:
            im.verify()
        with Image.open(path) as im:
            width, height = im.size
            exif = im.getexif()
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise UserError(f"{path}: not a readable image ({e})") from None
    sub = exif.get_ifd(ExifTags.IFD.Exif) if exif else {}
    make = str(exif.get(ExifTags.Base.Make, "")).strip("\x00 ")
    model = str(exif.get(ExifTags.Base.Model, "")).strip("\x00 ")
    focal = sub.get(ExifTags.Base.FocalLength)
    taken = sub.get(ExifTags.Base.DateTimeOriginal) or exif.get(ExifTags.Base.DateTime)
    taken_at = None
    if taken:
        try:
            taken_at = dt.datetime.strptime(str(taken).strip("\x00 "), "%Y:%m:%d %H:%M:%S")
        except ValueError:
            taken_at = None
    f35 = sub.get(ExifTags.Base.FocalLengthIn35mmFilm)
    fpx = sub.get(ExifTags.Base.FocalPlaneXResolution)
    unit = _FOCAL_PLANE_UNIT_MM.get(int(sub.get(ExifTags.Base.FocalPlaneResolutionUnit, 2) or 2))
    px_per_mm = float(fpx) / unit if fpx and unit and float(fpx) > 0 else None
    mm = (
        model if model.lower().startswith(make.lower()) else " ".join(s for s in (make, model) if s)
    )
    return PhotoInfo(
        path=path,
        width=width,
        height=height,
        make_model=mm,
        focal_length_mm=float(focal) if focal else None,
        taken_at=taken_at,
        focal_35mm=float(f35) if f35 else None,
        focal_plane_px_per_mm=px_per_mm,
    )


def init_site(
    site_dir: Path,
    photos: Path,
    *,
    epoch: str | None = None,
    name: str | None = None,
    show_progress: bool = True,
) -> SiteFolder:
    """Create `site_dir` with a `site.toml` and the readable photos of `photos`
    copied into `photos/<epoch>/`. Unreadable files are reported and skipped.

    The epoch defaults to the earliest EXIF date of the photos, else today.
    Adding a new epoch to an existing site folder is allowed (while no other command
    writes to it: `site_lock`); replacing an existing epoch is not.
    """
    with site_lock(site_dir, "init"):
        return _init_site(site_dir, photos, epoch=epoch, name=name, show_progress=show_progress)


def _init_site(
    site_dir: Path, photos: Path, *, epoch: str | None, name: str | None, show_progress: bool
) -> SiteFolder:
    site = SiteFolder(site_dir)
    if not photos.is_dir():
        raise UserError(f"{photos}: not a folder of photos")
    if epoch is not None and not is_epoch_name(epoch):
        raise UserError(f"--epoch {epoch!r}: expected an ISO date such as 2026-03-01")
    candidates = sorted(p for p in photos.rglob("*") if p.is_file() and not p.name.startswith("."))
    infos: list[PhotoInfo] = []
    skipped: list[str] = []
    for p in track(candidates, "Checking photos", show=show_progress):
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            skipped.append(f"{p.name} (not an image file)")
            continue
        try:
            infos.append(read_photo_info(p))
        except UserError as e:
            skipped.append(f"{p.name} ({e})")
    for s in skipped:
        logger.warning("skipped %s", s)
    if not infos:
        raise UserError(f"{photos}: no readable photos found")
    if epoch is None:
        dates = [i.taken_at.date() for i in infos if i.taken_at]
        epoch = min(dates).isoformat() if dates else dt.date.today().isoformat()
        logger.info("epoch %s (%s)", epoch, "from EXIF" if dates else "today: no EXIF date")

    target = site.photos_dir / epoch
    if target.exists():
        raise UserError(f"{target} already exists; choose another --epoch")

    if site.config_path.exists():
        cfg = site.load_config()
    else:
        cameras, assumed = _cameras(infos)
        cfg = SiteConfig(
            site=Site(name=name or site.root.resolve().name, reference_epoch=epoch),
            cameras=cameras,
        )

    with atomic_path(target) as tmp:
        tmp.mkdir(parents=True)
        for info in track(infos, "Copying photos", show=show_progress):
            rel = info.path.relative_to(photos)
            dst = tmp / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(info.path, dst)
    seen: list[SeenMarkers] = []
    if not site.config_path.exists():
        seen = scan_markers([i.path for i in infos], show_progress=show_progress)
        if seen:  # the dictionary of the most markers seen
            fams = Counter(m.dictionary for m in seen)
            cfg = replace(cfg, markers=replace(cfg.markers, dictionary=fams.most_common(1)[0][0]))
        atomic_write_text(site.config_path, site_toml(cfg, assumed, seen))
    site.write_report(
        "init",
        {
            "epoch": epoch,
            "photos_copied": len(infos),
            "skipped": skipped,
            "cameras": [c.id for c in cfg.cameras],
            "markers_seen": [
                {"dictionary": m.dictionary, "id": m.id, "photos": m.n_photos, "side_px": m.side_px}
                for m in seen
            ],
        },
    )
    logger.info("%s: %d photos in %s (%d skipped)", site.root, len(infos), target, len(skipped))
    return site


def _cameras(infos: list[PhotoInfo]) -> tuple[tuple[Camera, ...], list[str]]:
    """One camera per distinct (make/model, size, focal), its sensor width from EXIF
    where it can be found, and what was assumed (said in the log and in site.toml)."""
    groups: dict[tuple, list[PhotoInfo]] = {}
    for i in infos:
        groups.setdefault((i.make_model, i.width, i.height, i.focal_length_mm), []).append(i)
    cams, assumed = [], []
    for k, ((mm, w, h, f), members) in enumerate(sorted(groups.items(), key=lambda g: -len(g[1]))):
        sw, how = sensor_width(members[0])
        cid = f"cam{k}"
        if sw is not None and f:
            note = f"{cid} ({mm or 'no EXIF make/model'}): sensor {sw:.2f} mm wide from {how}; focal {f:g} mm nominal — uncalibrated, run `fortezza calibrate` for mm accuracy"
        elif f:
            note = f"{cid} ({mm or 'no EXIF make/model'}): {how}: add sensor_width_mm (or run `fortezza calibrate`) before `fortezza markers`"
        else:
            note = f"{cid} ({mm or 'no EXIF make/model'}): no EXIF focal length: intrinsics left to structure-from-motion; markers need `fortezza calibrate`"
        logger.info("%s", note)
        assumed.append(note)
        cams.append(
            Camera(
                id=cid,
                make_model=mm,
                width=w,
                height=h,
                focal_length_mm=f,
                sensor_width_mm=round(sw, 3) if sw and f else None,
                sensor_height_mm=round(sw * h / w, 3) if sw and f else None,
            )
        )
    return tuple(cams), assumed


@dataclass(frozen=True, kw_only=True)
class SeenMarkers:
    """An ArUco marker id found in the photos by `scan_markers`."""

    dictionary: str
    id: int
    n_photos: int
    side_px: float
    """Median side length, pixels of the full-size photo."""


SCAN_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000")
_SCAN_LONG_SIDE_PX = 2400


def scan_markers(paths: list[Path], *, show_progress: bool = False) -> list[SeenMarkers]:
    """ArUco markers visible in the photos (ids seen in ≥ 1 photo, each dictionary
    family tried; photos scanned at ≤ 2400 px on the long side, so markers under
    ~15 px there are missed). The dictionary is named by the smallest predefined
    one holding every id seen (DICT_4X4_50 rather than _1000)."""
    import cv2

    found: dict[tuple[str, int], list[float]] = {}
    for p in track(paths, "Looking for markers", show=show_progress):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        s = min(1.0, _SCAN_LONG_SIDE_PX / max(img.shape))
        small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else img
        for name in SCAN_DICTIONARIES:
            det = cv2.aruco.ArucoDetector(
                cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
            )
            corners, ids, _ = det.detectMarkers(small)
            if ids is None:
                continue
            for c, i in zip(corners, ids.ravel(), strict=True):
                c = c.reshape(4, 2) / s
                side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
                found.setdefault((name, int(i)), []).append(side)
    out = []
    for family in SCAN_DICTIONARIES:
        seen_ids = sorted(i for n, i in found if n == family)
        if not seen_ids:
            continue
        stem = family.rsplit("_", 1)[0]
        size = next(n for n in (50, 100, 250, 1000) if max(seen_ids) < n)
        out += [
            SeenMarkers(
                dictionary=f"{stem}_{size}",
                id=i,
                n_photos=len(found[(family, i)]),
                side_px=round(float(np.median(found[(family, i)])), 1),
            )
            for i in seen_ids
        ]
    return out


def site_toml(cfg: SiteConfig, assumed: list[str], seen: list[SeenMarkers]) -> str:
    """site.toml as written by init: the configuration, then commented examples of
    what a user adds next (markers, pairs, cracks, sensors), filled from what the
    photos showed. Tables are arrays of tables, so `[[pairs]]` blocks can be appended."""
    lines = [config_to_toml(cfg).rstrip(), ""]
    if assumed:
        lines += ["# Cameras, as `fortezza init` found them:"]
        lines += [f"#   {a}" for a in assumed]
        lines += [
            "# A calibration (`fortezza calibrate board_photos/ --out calibration/cam0.json`,",
            '# then calibration = "calibration/cam0.json" in the [[cameras]] entry) is better.',
            '# response = "srgb" | "linear" | "gamma 2.2" | "<curve file>" declares how the',
            "# photos' values relate to light (default: measured on the markers).",
            "",
        ]
    if seen:
        lines += ["# Markers seen in the photos (id: photos, median side in px):"]
        for m in seen:
            lines.append(f"#   {m.dictionary} {m.id}: {m.n_photos} photos, {m.side_px:g} px")
    else:
        lines += ["# No ArUco markers were seen in these photos."]
    ex_ids = [m.id for m in seen if m.dictionary == cfg.markers.dictionary][:2] or [27, 20]
    while len(ex_ids) < 2:
        ex_ids.append(ex_ids[0] + 1)
    a, b = ex_ids
    lines += [
        "#",
        "# Declare the markers (side of the black square in metres, as printed), the",
        "# pairs glued across a crack, the cracks and any sensors; e.g. (the [markers]",
        f"# table above names the dictionary: {cfg.markers.dictionary}):",
        "#",
        "# [[markers.list]]",
        f"# id = {a}",
        "# size_m = 0.1",
        "# stable = true          # on the part of the wall assumed not to move",
        "#",
        "# [[markers.list]]",
        f"# id = {b}",
        "# size_m = 0.1",
        "#",
        "# [[pairs]]",
        f'# id = "{a}-{b}"',
        f"# markers = [{a}, {b}]   # reference marker, moving marker",
        '# crack = "C1"            # optional: gives the opening/sliding directions',
        "#",
        "# [[cracks]]",
        '# id = "C1"',
        '# name = "north wall, through crack"',
        "# polyline = [[0.15, 0.0, 1.0], [0.15, 0.0, 2.0]]   # metres, site frame",
        "#",
        "# [[sensors]]",
        '# id = "CM1"',
        '# kind = "crackmeter"',
        "# position = [0.15, -0.02, 1.5]   # metres, site frame",
        '# csv = "sensors/CM1.csv"          # time,opening [mm]',
        '# crack = "C1"',
        "#",
        "# docs/site-folder.md describes every field.",
    ]
    return "\n".join(lines) + "\n"


def init(
    site: Path = typer.Argument(..., help="Site folder to create (or to add an epoch to)."),
    photos: Path = typer.Option(..., "--photos", help="Folder of photos of one acquisition."),
    epoch: str | None = typer.Option(
        None, "--epoch", help="Acquisition date YYYY-MM-DD (default: from the photos' EXIF)."
    ),
    name: str | None = typer.Option(None, "--name", help="Site name (default: the folder's name)."),
) -> None:
    """Create a site folder from a folder of photos (no markers needed).

    Photos are checked (non-images and corrupt files are reported and skipped),
    copied to SITE/photos/EPOCH/, and a site.toml is written with one camera per
    distinct EXIF camera. Edit site.toml to add markers, pairs, cracks and sensors
    (see docs/site-folder.md). Run it again with another --epoch to add an acquisition.
    """
    init_site(site, photos, epoch=epoch, name=name)


def register(app: typer.Typer) -> None:
    app.command("init")(init)
