"""Step 2: sparse structure-from-motion with pycolmap (SIFT, matching, mapping).

Frames: the result is in COLMAP's arbitrary *SfM frame* (no scale), cameras at the
working resolution of `reconstruct.images`; `scale.py` moves it to the site frame.

Matching is chosen by the size of the set: every pair for small sets
(`exhaustive_max_images`), otherwise pairs of GPS neighbours when most photos
carry GPS (spatial), a vocabulary tree when one is given (no download at run
time), else sequential neighbours in name order (photos of a survey are taken
walking along the wall) with quadratic overlap. Exhaustive matching grows with the
square of the photo count, the others linearly (docs/bench/sfm_scaling.md). After
a non-exhaustive matching the verified pair graph is checked and any group of
photos it leaves apart is bridged to the rest (`reconstruct.pairs`).
"""

from __future__ import annotations

import logging
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from fortezza.errors import UserError
from fortezza.progress import bar
from reconstruct import pairs
from reconstruct.choices import Mapper, Matching
from reconstruct.images import Intrinsics, PhotoInfo

logger = logging.getLogger(__name__)

SFM_VERSION = "sfm-2"
"""Bumped when the model would change for the same photos and options (part of the
step's fingerprint): 2 = working intrinsics scaled per axis, as the resize is."""


@dataclass(frozen=True, kw_only=True)
class SfmConfig:
    """Options of the sparse step. pycolmap's own option objects stay pycolmap's."""

    mapper: Mapper = "incremental"
    """Incremental mapping (robust, default) or global mapping (GLOMAP; faster on
    large sets, needs good matches)."""
    matching: Matching = "auto"
    """"auto" picks by set size (see module docstring)."""
    exhaustive_max_images: int = 25
    """Largest set matched exhaustively under "auto"."""
    sequential_overlap: int = 12
    """Neighbours matched per image in sequential matching."""
    spatial_neighbours: int = 15
    """GPS neighbours matched per image in spatial matching."""
    vocab_tree_path: Path | None = None
    """A COLMAP vocabulary tree file (for very large sets); none is shipped."""
    max_num_features: int = 4096
    """SIFT features kept per image."""
    sift_first_octave: int = 0
    """COLMAP's default -1 doubles the image before the first octave (4× the pixels,
    ~3× the extraction time); on working images that are already downscaled the
    features it adds are below the resolution we trust (bench/reconstruct.py)."""
    num_threads: int = 2
    """Threads for extraction, matching and bundle adjustment."""
    min_registered_fraction: float = 0.5
    """Below this share of registered images the step fails (instead of producing
    a model of a small part of the site)."""
    seed: int = 0
    """Random seed for RANSAC and mapping (reproducible runs)."""


@dataclass(frozen=True, kw_only=True)
class SfmResult:
    reconstruction: pycolmap.Reconstruction
    """Largest model, SfM frame, working resolution."""
    matching: str
    matching_reason: str
    """Why `matching` was used (the report's line)."""
    pairs_matched: int
    """Pairs proposed by the pairing (and bridging), matched and verified."""
    pairs_verified: int
    groups_bridged: int
    """Groups of photos the verified pairs left apart, bridged to the rest (0: none)."""
    n_models: int
    unregistered: tuple[str, ...]
    seconds: dict[str, float]


def image_camera(img: pycolmap.Image) -> pycolmap.Camera:
    """The camera of a model's image (pycolmap types it optional: an image read from
    a model always has one)."""
    cam = img.camera
    if cam is None:
        raise ValueError(f"{img.name}: the model has no camera for this image")
    return cam


def choose_matching(cfg: SfmConfig, photos: tuple[PhotoInfo, ...]) -> tuple[str, str]:
    """The matching method for `photos` and why (one line for the report)."""
    n = len(photos)
    if cfg.matching != "auto":
        return cfg.matching, f"{cfg.matching} as configured ({n} photos)"
    if n <= cfg.exhaustive_max_images:
        return "exhaustive", f"{n} photos <= {cfg.exhaustive_max_images}: every pair"
    with_gps = sum(p.gps is not None for p in photos)
    many = f"{n} photos > {cfg.exhaustive_max_images} (exhaustive grows as n^2)"
    if with_gps >= 0.8 * n:
        return "spatial", (
            f"{many}; {with_gps} carry GPS: each with its {cfg.spatial_neighbours} nearest"
        )
    if cfg.vocab_tree_path is not None:
        return "vocabtree", f"{many}; GPS in only {with_gps}: the configured vocabulary tree"
    return "sequential", (
        f"{many}; GPS in only {with_gps} and no vocabulary tree: "
        f"{cfg.sequential_overlap} neighbours in name order"
    )


def _camera_groups(
    photos: tuple[PhotoInfo, ...], intrinsics: dict[str, Intrinsics]
) -> dict[tuple, list[PhotoInfo]]:
    groups: dict[tuple, list[PhotoInfo]] = defaultdict(list)
    for p in photos:
        k = intrinsics[p.name]
        groups[(p.make_model, p.width, p.height, p.scale, k.model, k.params)].append(p)
    return groups


def _work_params(k: Intrinsics, sx: float, sy: float) -> list[float]:
    """Full-size intrinsics (COLMAP's pixel-corner convention) for the working image,
    scaled by sx along x and sy along y as the resize did (a one-focal model takes
    their mean; `pipeline._to_full_resolution` undoes exactly this)."""
    cam = pycolmap.Camera.create_from_model_name(0, k.model, 1.0, 1, 1)
    params = np.array(k.params, dtype=float)
    f_idx, c_idx = list(cam.focal_length_idxs()), list(cam.principal_point_idxs())
    if len(f_idx) == 2:
        params[f_idx[0]] *= sx
        params[f_idx[1]] *= sy
    else:
        params[f_idx] *= 0.5 * (sx + sy)
    params[c_idx[0]] *= sx
    params[c_idx[1]] *= sy
    return params.tolist()


def _write_pose_priors(db_path: Path, photos: tuple[PhotoInfo, ...]) -> int:
    db = pycolmap.Database.open(db_path)
    n = 0
    try:
        by_name = {p.name: p for p in photos}
        gps = pycolmap.GPSTransform()
        for img in db.read_all_images():
            p = by_name.get(img.name)
            if p is None or p.gps is None:
                continue
            ecef = gps.ellipsoid_to_ecef(
                np.array([[p.gps.lat_deg, p.gps.lon_deg, p.gps.alt_m or 0.0]])
            )[0]
            prior = pycolmap.PosePrior(
                position=ecef,
                coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
            )
            prior.corr_data_id = img.data_id
            db.write_pose_prior(prior)
            n += 1
    finally:
        db.close()
    return n


def extract(
    db_path: Path,
    image_dir: Path,
    photos: tuple[PhotoInfo, ...],
    intrinsics: dict[str, Intrinsics],
    cfg: SfmConfig,
) -> None:
    """SIFT on the working images, one camera per (body, size, intrinsics) group."""
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = cfg.num_threads
    opts.sift.max_num_features = cfg.max_num_features
    opts.sift.first_octave = cfg.sift_first_octave
    for (_, _, _, _, model, _), members in _camera_groups(photos, intrinsics).items():
        k = intrinsics[members[0].name]
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = model
        sx, sy = members[0].work_scale_xy
        reader.camera_params = ",".join(f"{v:.10g}" for v in _work_params(k, sx, sy))
        pycolmap.extract_features(
            db_path,
            image_dir,
            image_names=[p.name for p in members],
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=reader,
            extraction_options=opts,
            device=pycolmap.Device.cpu,
        )


def match(db_path: Path, method: str, photos: tuple[PhotoInfo, ...], cfg: SfmConfig) -> None:
    mopts, verify = _matching_options(cfg)
    dev = pycolmap.Device.cpu
    if method == "exhaustive":
        pycolmap.match_exhaustive(db_path, mopts, verification_options=verify, device=dev)
    elif method == "sequential":
        seq = pycolmap.SequentialPairingOptions()
        seq.overlap = cfg.sequential_overlap
        pycolmap.match_sequential(db_path, mopts, seq, verify, device=dev)
    elif method == "spatial":
        if _write_pose_priors(db_path, photos) < 3:
            raise UserError("spatial matching needs GPS in at least 3 photos; use --matching")
        proposed = pairs.proposed_pairs(db_path, cfg.spatial_neighbours)
        alone = {p.name for p in photos} - {n for pair in proposed for n in pair}
        logger.info(
            "spatial matching: %d pairs for %d photos%s", len(proposed), len(photos),
            f"; {len(alone)} without GPS, left to the bridging" if alone else "",
        )  # fmt: skip
        spatial = pairs.spatial_options(cfg.spatial_neighbours)
        pycolmap.match_spatial(db_path, mopts, spatial, verify, device=dev)
    elif method == "vocabtree":
        if cfg.vocab_tree_path is None or not Path(cfg.vocab_tree_path).is_file():
            raise UserError(
                "vocabulary-tree matching needs a COLMAP vocabulary tree file "
                "(SfmConfig.vocab_tree_path); none is shipped with Fortezza"
            )
        vocab = pycolmap.VocabTreePairingOptions()
        vocab.vocab_tree_path = str(cfg.vocab_tree_path)
        pycolmap.match_vocabtree(db_path, mopts, vocab, verify, device=dev)
    else:
        raise UserError(f"unknown matching method {method!r}")


def _matching_options(
    cfg: SfmConfig,
) -> tuple[pycolmap.FeatureMatchingOptions, pycolmap.TwoViewGeometryOptions]:
    mopts = pycolmap.FeatureMatchingOptions()
    mopts.num_threads = cfg.num_threads
    verify = pycolmap.TwoViewGeometryOptions()
    verify.ransac.random_seed = cfg.seed
    return mopts, verify


def _gps_ecef(photos: tuple[PhotoInfo, ...]) -> dict[str, np.ndarray]:
    """Photo name -> ECEF position (metres) of its GPS fix."""
    gps = pycolmap.GPSTransform()
    fixes = [p for p in photos if p.gps is not None]
    if not fixes:
        return {}
    lla = np.array([[p.gps.lat_deg, p.gps.lon_deg, p.gps.alt_m or 0.0] for p in fixes if p.gps])
    return dict(zip((p.name for p in fixes), gps.ellipsoid_to_ecef(lla), strict=True))


def bridge_groups(
    db_path: Path, work_dir: Path, photos: tuple[PhotoInfo, ...], cfg: SfmConfig
) -> tuple[pairs.PairGraph, int]:
    """The verified pair graph, with every group it leaves apart matched against its
    nearest photos elsewhere; returns the graph after bridging and how many groups
    were apart. A group still apart afterwards is left to the mapper (it will be a
    separate model, reported as pieces)."""
    graph = pairs.verified_graph(db_path)
    apart = len(graph.components) - 1
    if apart <= 0:
        return graph, 0
    links = pairs.bridge_pairs(
        graph.components, _gps_ecef(photos), per_image=max(3, cfg.spatial_neighbours // 3)
    )
    logger.warning(
        "the matched pairs leave %d group(s) of photos apart from the main one of %d "
        "(sizes %s): matching %d bridging pairs",
        apart,
        len(graph.components[0]),
        ", ".join(str(len(g)) for g in graph.components[1:6]) + (" ..." if apart > 5 else ""),
        len(links),
    )
    mopts, verify = _matching_options(cfg)
    pairs.match_listed(db_path, links, work_dir / "bridge_pairs.txt", mopts, verify)
    after = pairs.verified_graph(db_path)
    if len(after.components) > 1:
        logger.warning(
            "%d group(s) of photos still share no verified pair with the rest "
            "(smallest first: %s): they cannot join the model",
            len(after.components) - 1,
            ", ".join(after.components[-1][:5]),
        )
    return after, apart


def _matched_pairs(db_path: Path) -> int:
    db = pycolmap.Database.open(db_path)
    try:
        return db.num_matched_image_pairs()
    finally:
        db.close()


def map_images(
    db_path: Path,
    image_dir: Path,
    out_dir: Path,
    photos: tuple[PhotoInfo, ...],
    *,
    fixed_intrinsics: bool,
    cfg: SfmConfig,
    show_progress: bool,
) -> dict[int, pycolmap.Reconstruction]:
    out_dir.mkdir(parents=True, exist_ok=True)
    min_size = max(2, min(10, len(photos) // 2))
    if cfg.mapper == "global":
        gopts = pycolmap.GlobalPipelineOptions()
        gopts.num_threads = cfg.num_threads
        gopts.random_seed = cfg.seed
        gopts.min_model_size = min_size
        return pycolmap.global_mapping(db_path, image_dir, out_dir, gopts)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = cfg.num_threads
    opts.random_seed = cfg.seed
    opts.min_model_size = min_size
    opts.extract_colors = True
    if fixed_intrinsics:
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.mapper.abs_pose_refine_focal_length = False
        opts.mapper.abs_pose_refine_extra_params = False
    with bar("registering images", total=len(photos), show=show_progress) as advance:
        return pycolmap.incremental_mapping(
            db_path,
            image_dir,
            out_dir,
            opts,
            initial_image_pair_callback=lambda: advance(2),
            next_image_callback=lambda: advance(1),
        )


def run_sfm(
    work_dir: Path,
    image_dir: Path,
    photos: tuple[PhotoInfo, ...],
    intrinsics: dict[str, Intrinsics],
    cfg: SfmConfig,
    *,
    show_progress: bool = True,
    timer=None,
) -> SfmResult:
    """Features → matches → mapping; returns the largest model or raises UserError."""
    import contextlib
    import time

    seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def timed(name: str):
        t0 = time.perf_counter()
        yield
        seconds[name] = time.perf_counter() - t0

    if len(photos) < 3:
        raise UserError(
            f"only {len(photos)} usable photo(s): structure-from-motion needs at least 3 "
            "overlapping photos of the structure (better 20+, each seen in 3+ photos)"
        )
    # COLMAP's own INFO lines (per image, per pair) only when debugging
    pycolmap.logging.minloglevel = 0 if logger.isEnabledFor(logging.DEBUG) else 2
    db_path = work_dir / "database.db"
    if db_path.exists():
        db_path.unlink()
    sparse_tmp = work_dir / "sparse_sfm"
    shutil.rmtree(sparse_tmp, ignore_errors=True)
    pycolmap.set_random_seed(cfg.seed)
    method, reason = choose_matching(cfg, photos)
    logger.info("matching: %s (%s)", method, reason)
    with bar("features + matching", total=None, show=show_progress):
        with timed("features"):
            extract(db_path, image_dir, photos, intrinsics, cfg)
        with timed("matching"):
            match(db_path, method, photos, cfg)
            graph, apart = (
                (pairs.verified_graph(db_path), 0)
                if method == "exhaustive"
                else bridge_groups(db_path, work_dir, photos, cfg)
            )
    if graph.n_pairs == 0:
        raise UserError(
            "no two photos share enough features (no overlap): take photos with ~60-80 % "
            "overlap, each part of the wall seen from 3+ positions"
        )
    fixed = all(k.fixed for k in intrinsics.values())
    with timed("mapping"):
        models = map_images(
            db_path,
            image_dir,
            sparse_tmp,
            photos,
            fixed_intrinsics=fixed,
            cfg=cfg,
            show_progress=show_progress,
        )
    if not models:
        raise UserError(
            f"structure-from-motion could not start a model from {len(photos)} photos "
            "(too little overlap or too little parallax between them): add photos taken "
            "from positions a step or two apart"
        )
    ranked = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    best = ranked[0]
    registered = {best.image(i).name for i in best.reg_image_ids()}
    unregistered = tuple(sorted(p.name for p in photos if p.name not in registered))
    if len(ranked) > 1:
        pieces = ", ".join(str(r.num_reg_images()) for r in ranked)
        logger.warning(
            "the model broke into %d pieces (%s images); keeping the largest", len(ranked), pieces
        )
    if len(registered) < 3 or len(registered) < cfg.min_registered_fraction * len(photos):
        raise UserError(
            f"only {len(registered)} of {len(photos)} photos registered"
            + (f" (the model broke into {len(ranked)} pieces)" if len(ranked) > 1 else "")
            + f"; not registered: {', '.join(unregistered[:20])}"
            + (" ..." if len(unregistered) > 20 else "")
            + ". Add photos that bridge the gaps between the groups"
        )
    if unregistered:
        logger.warning("not registered: %s", ", ".join(unregistered))
    return SfmResult(
        reconstruction=best,
        matching=method,
        matching_reason=reason,
        pairs_matched=_matched_pairs(db_path),
        pairs_verified=graph.n_pairs,
        groups_bridged=apart,
        n_models=len(ranked),
        unregistered=unregistered,
        seconds=seconds,
    )
