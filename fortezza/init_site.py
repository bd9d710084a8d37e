"""`fortezza init SITE --photos DIR`: a site folder from any folder of photos."""

from __future__ import annotations

import datetime as dt
import logging
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import typer
from PIL import ExifTags, Image, UnidentifiedImageError

from fortezza.config import Camera, Site, SiteConfig
from fortezza.errors import UserError
from fortezza.io import atomic_path
from fortezza.progress import track
from fortezza.site import IMAGE_SUFFIXES, SiteFolder, is_epoch_name, site_lock

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PhotoInfo:
    path: Path
    width: int
    height: int
    make_model: str
    focal_length_mm: float | None
    taken_at: dt.datetime | None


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
    return PhotoInfo(
        path=path,
        width=width,
        height=height,
        make_model=" ".join(s for s in (make, model) if s),
        focal_length_mm=float(focal) if focal else None,
        taken_at=taken_at,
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
        groups = Counter((i.make_model, i.width, i.height, i.focal_length_mm) for i in infos)
        cameras = tuple(
            Camera(
                id=f"cam{k}",
                make_model=mm,
                width=w,
                height=h,
                focal_length_mm=f,
            )
            for k, ((mm, w, h, f), _) in enumerate(groups.most_common())
        )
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
    if not site.config_path.exists():
        site.save_config(cfg)
    site.write_report(
        "init",
        {
            "epoch": epoch,
            "photos_copied": len(infos),
            "skipped": skipped,
            "cameras": [c.id for c in cfg.cameras],
        },
    )
    logger.info("%s: %d photos in %s (%d skipped)", site.root, len(infos), target, len(skipped))
    return site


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
