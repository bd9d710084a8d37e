"""One epoch: observations → marker map → site frame → pair measures → JSON object.

`measure_epoch` never raises for bad data: an epoch without usable photos or markers
comes back as an "n.a." object whose `reason` says why.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from fortezza.config import SiteConfig
from fortezza.site import SiteFolder
from overlays.markers.choices import ReferenceMap
from overlays.markers.io import FORMAT_VERSION
from overlays.markers.maps import MarkerMap, build_map
from overlays.markers.measures import crack_frame, pair_measure, registered_pair_measure
from overlays.markers.observe import EpochObservations, ImageObservations
from overlays.markers.register import (
    Registration,
    marker_corners,
    register_epoch,
    register_reference,
)
from overlays.markers.sfm_map import compare_maps, sfm_cameras, triangulate_map

logger = logging.getLogger(__name__)

TONE_EDGE_SHIFT_PX = 0.006
"""Systematic σ of every edge's position, px, left by the camera's tone curve, where
the curve's own allowance is not known (`tone["edge_shift_sigma_px"]` of the epoch,
measured with the curve: c's σ through the edges' slope per unit c, with the shift
left over, doubled for curves outside the one-parameter family): with plain sRGB a
picture-style contrast curve shifts black/white edges by up to ~0.02 px (0.14 % size
at 25 px on the sample site), a measured curve typically leaves ~0.003 px. The shift
scales absolute distances by 2·shift/side and cancels in the changes between epochs
(same camera, same curve, same markers), so only the absolute distances carry it."""


def _edge_shift_px(tone: dict[str, dict]) -> float:
    """The tone curve's edge-shift allowance of an epoch, px (the largest over its
    cameras; TONE_EDGE_SHIFT_PX where one is not known)."""
    vals = [t.get("edge_shift_sigma_px") for t in tone.values()]
    if not vals:
        return TONE_EDGE_SHIFT_PX
    return max(TONE_EDGE_SHIFT_PX if v is None else float(v) for v in vals)


def _side_px(images: list[ImageObservations], ids: tuple[int, ...]) -> float | None:
    sides = [
        float(np.mean(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
        for im in images
        for m in ids
        if m in im.detections
        for c in [im.detections[m].corners_px]
    ]
    return float(np.median(sides)) if sides else None


def _with_tone(
    distance_mm: float, sigma_mm: float, side_px: float | None, shift_px: float
) -> float:
    if not side_px:
        return sigma_mm
    return float(np.hypot(sigma_mm, distance_mm * 2 * shift_px / side_px))


DISTANCE_GROUP_SPREAD = 1.3
"""A group of photos whose farthest/nearest camera-to-pair distance exceeds this is
split at its largest (relative) gap, recursively: the 3 / 6.5 / 9 m photos of the
study come apart, and a survey whose distances spread continuously is cut where the
gaps are widest."""


@dataclass(kw_only=True)
class SiteMap:
    """An epoch's map in the site frame (what later epochs need of the reference)."""

    T_site_marker: dict[int, np.ndarray]
    cov_site: dict[tuple[int, int], np.ndarray]
    """(12, 12) joint pose covariance per pair (ref, mov), translations in site axes."""
    source: str = "none"
    """How the reference epoch was put into the site frame (register.py)."""
    cov_all: np.ndarray | None = None
    """Joint pose covariance of every marker (order `cov_all_ids`), site axes."""
    cov_all_ids: list[int] = field(default_factory=list)


def _rotate_cov(cov: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Pose covariance blocks [δrot (body), t (map)] → translations in site axes."""
    k = cov.shape[0] // 6
    G = np.zeros_like(cov)
    for i in range(k):
        G[6 * i : 6 * i + 3, 6 * i : 6 * i + 3] = np.eye(3)
        G[6 * i + 3 : 6 * i + 6, 6 * i + 3 : 6 * i + 6] = R
    return G @ cov @ G.T


def na_epoch(epoch: str, obs: EpochObservations | None, reason: str, n_images: int) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "epoch": epoch,
        "status": "n.a.",
        "reason": reason,
        "n_images": n_images,
        "n_images_used": 0,
        "markers": [],
        "pairs": [],
        "unknown_ids": sorted(obs.unknown_ids) if obs else [],
        "single_view_ids": [],
        "warnings": list(obs.warnings) if obs else [],
        "registration": {},
    }


def distance_groups(values: list[tuple[float, str]]) -> list[list[tuple[float, str]]]:
    values = sorted(values)
    if len(values) < 2 or values[-1][0] <= values[0][0] * DISTANCE_GROUP_SPREAD:
        return [values] if values else []
    logs = np.log([v[0] for v in values])
    cut = int(np.argmax(np.diff(logs))) + 1
    return distance_groups(values[:cut]) + distance_groups(values[cut:])


def by_distance(
    images: list[ImageObservations],
    mmap: MarkerMap,
    pair: tuple[int, int],
    sizes: dict,
    shift_px: float = TONE_EDGE_SHIFT_PX,
) -> list[dict]:
    """The pair distance from each distance group of photos separately."""
    a, b = pair
    per_image = [
        (0.5 * (mmap.depth_m[(im.name, a)] + mmap.depth_m[(im.name, b)]), im.name)
        for im in images
        if (im.name, a) in mmap.depth_m and (im.name, b) in mmap.depth_m
    ]
    out = []
    byname = {im.name: im for im in images}
    for g in distance_groups(per_image):
        sub = [
            ImageObservations(
                name=n,
                calib=byname[n].calib,
                detections={k: byname[n].detections[k] for k in (a, b)},
            )
            for _, n in g
        ]
        m = build_map(sub, sizes, gauge_preference=[a], min_images=1, init=mmap, sigma0=mmap.sigma0)
        entry = {"distance_m": round(float(np.median([d for d, _ in g])), 2), "n_images": len(g)}
        if m is None or a not in m.T_map_marker or b not in m.T_map_marker:
            entry |= {"distance_mm": None, "distance_sigma_mm": None}
        else:
            ca, cb = m.T_map_marker[a][:3, 3], m.T_map_marker[b][:3, 3]
            u = (cb - ca) / np.linalg.norm(cb - ca)
            C = m.marker_cov([a, b])
            Jd = np.r_[np.zeros(3), -u, np.zeros(3), u]
            dist_mm = float(np.linalg.norm(cb - ca) * 1e3)
            entry |= {
                "distance_mm": dist_mm,
                "distance_sigma_mm": _with_tone(
                    dist_mm,
                    float(np.sqrt(max(Jd @ C @ Jd, 0)) * 1e3),
                    _side_px(sub, (a, b)),
                    shift_px,
                ),
            }
        out.append(entry)
    return out


def measure_epoch(
    site: SiteFolder,
    cfg: SiteConfig,
    obs: EpochObservations,
    *,
    reference: SiteMap | None,
    is_reference: bool,
    ref_source: str | None = None,
    reference_map: ReferenceMap = "markers",
) -> tuple[dict, SiteMap | None]:
    """JSON object of markers/<epoch>.json, and the site-frame map (None if n.a.).

    reference_map: for the reference epoch, "markers" uses the marker-only map (the
    same estimator as every later epoch) and "sfm" the triangulation from the SfM
    poses of model/sparse (`sfm_map.py`); either way, when the photos are in
    model/sparse the other one is computed too and written as a cross-check
    ("sfm_triangulation"). docs/markers.md has the measurements behind the default.
    """
    epoch = obs.epoch
    if obs.n_images == 0:
        return na_epoch(epoch, obs, "no photos in this epoch", 0), None
    if not obs.images:
        return na_epoch(epoch, obs, "no usable photo shows a declared marker", obs.n_images), None
    sizes = {m.id: m.size_m for m in cfg.markers.list}
    counts: dict[int, int] = {}
    for im in obs.images:
        for mid in im.detections:
            counts[mid] = counts.get(mid, 0) + 1
    single = sorted(m for m, c in counts.items() if c == 1)
    images = [
        ImageObservations(
            name=im.name,
            calib=im.calib,
            detections={k: d for k, d in im.detections.items() if counts[k] >= 2},
        )
        for im in obs.images
    ]
    images = [im for im in images if im.detections]
    warnings = list(obs.warnings)
    shift_px = _edge_shift_px(obs.tone)
    if single:
        warnings.append(f"markers {single} seen in one photo only: not mapped")
    stable = [m.id for m in cfg.markers.list if m.stable]
    mmap = build_map(images, sizes, gauge_preference=stable)
    if mmap is None or len(mmap.T_map_marker) < 1:
        out = na_epoch(epoch, obs, "no marker seen in two or more photos", obs.n_images)
        out["single_view_ids"] = single
        out["warnings"] = warnings
        return out, None
    warnings += mmap.dropped
    sfm_check = None
    if is_reference:
        mmap, sfm_check = _reference_map(site, cfg, images, sizes, mmap, reference_map)
        if sfm_check is not None and reference_map == "sfm" and not sfm_check["used"]:
            warnings.append("no photo registered in model/sparse: marker-only map used")
    if is_reference or reference is None:
        reg = register_reference(site, cfg, mmap, epoch)
    else:
        reg = register_epoch(mmap, reference.T_site_marker, sizes, set(stable))
    warnings += reg.warnings
    R = reg.T_site_map[:3, :3]
    T_site = {m: reg.T_site_map @ T for m, T in mmap.T_map_marker.items()}
    all_ids = sorted(T_site)
    C_all = _rotate_cov(mmap.marker_cov(all_ids), R)
    markers_json = []
    for mid in sorted(T_site):
        T = T_site[mid]
        C = _rotate_cov(mmap.marker_cov([mid]), R)
        markers_json.append(
            {
                "id": mid,
                "size_m": sizes[mid],
                "corners_site_m": marker_corners(T, sizes[mid]),
                "center_site_m": T[:3, 3],
                "T_site_marker": T,
                "center_cov_mm2": C[3:, 3:] * 1e6,
                "n_images": mmap.n_images.get(mid, 0),
                "reproj_px": mmap.reproj_px.get(mid),
            }
        )
    pairs_json, cov_site = [], {}
    for p in cfg.pairs:
        a, b = p.markers
        entry: dict = {"id": p.id, "crack": p.crack, "markers": [a, b]}
        if a not in T_site or b not in T_site:
            missing = [m for m in (a, b) if m not in T_site]
            pairs_json.append(_null_pair(entry, f"marker(s) {missing} not mapped in this epoch"))
            continue
        C = _rotate_cov(mmap.marker_cov([a, b]), R)
        cov_site[(a, b)] = C
        have_ref = (
            reference is not None
            and not is_reference
            and a in reference.T_site_marker
            and b in reference.T_site_marker
            and (a, b) in reference.cov_site
        )
        T0a = reference.T_site_marker[a] if have_ref else T_site[a]
        T0b = reference.T_site_marker[b] if have_ref else T_site[b]
        crack = next((c for c in cfg.cracks if c.id == p.crack), None)
        # the polyline is in the site frame: meaningless when the map is not in it
        site_frame_known = (ref_source or reg.source) != "none"
        frame = crack_frame(T0a, T0b, crack.polyline if crack and site_frame_known else ())
        stable_used = []
        if (
            have_ref
            and reg.source in ("stable markers", "consensus")
            and reference.cov_all is not None
        ):
            stable_used = [m for m in reg.markers if m in reference.cov_all_ids]
        if a in stable_used:
            ids = sorted(set(stable_used) | {a, b})
            idx = np.concatenate([np.arange(6) + 6 * reference.cov_all_ids.index(m) for m in ids])
            pm = registered_pair_measure(
                (a, b),
                stable_used,
                sizes,
                mmap.T_map_marker,
                mmap.marker_cov(ids),
                reference.T_site_marker,
                reference.cov_all[np.ix_(idx, idx)],
                frame,
            )
            entry["relative_to"] = "stable block"
        else:
            pm = pair_measure(
                T_site[a],
                T_site[b],
                C,
                T0a,
                T0b,
                reference.cov_site[(a, b)] if have_ref else None,
                frame,
                T0a,
            )
            entry["relative_to"] = "reference marker"
        null_delta = not (have_ref or is_reference)
        entry |= {
            "distance_mm": pm.distance_mm,
            "distance_sigma_mm": _with_tone(
                pm.distance_mm, pm.distance_sigma_mm, _side_px(images, (a, b)), shift_px
            ),
            "delta_distance_mm": None if null_delta else pm.delta_distance_mm,
            "delta_distance_sigma_mm": None if null_delta else pm.delta_distance_sigma_mm,
            "opening_mm": None if null_delta else float(pm.displacement_mm[0]),
            "sliding_mm": None if null_delta else float(pm.displacement_mm[1]),
            "out_of_plane_mm": None if null_delta else float(pm.displacement_mm[2]),
            "displacement_sigma_mm": None if null_delta else pm.displacement_sigma_mm,
            "rotation_deg": None if null_delta else pm.rotation_deg,
            "rotation_sigma_deg": None if null_delta else pm.rotation_sigma_deg,
            "crack_frame": {"opening": frame.o, "sliding": frame.s, "normal": frame.n},
            "by_distance": by_distance(images, mmap, (a, b), sizes, shift_px),
            "pose_cov": C,
            "reason": None if not null_delta else "reference epoch not available",
        }
        pairs_json.append(entry)
    out = {
        "format_version": FORMAT_VERSION,
        "epoch": epoch,
        "status": "ok",
        "reason": None,
        "n_images": obs.n_images,
        "n_images_used": len(mmap.T_cam_map),
        "markers": markers_json,
        "pairs": pairs_json,
        "unknown_ids": sorted(obs.unknown_ids),
        "single_view_ids": single,
        "warnings": warnings,
        "registration": _reg_json(reg),
        "sigma0": mmap.sigma0,
        "gauge_marker": mmap.gauge_id,
        "camera_sources": sorted({im.calib.source for im in images}),
        "pose_cov_all": {"ids": all_ids, "cov": C_all},
    }
    if sfm_check is not None:
        out["sfm_triangulation"] = sfm_check
    return out, SiteMap(
        T_site_marker=T_site,
        cov_site=cov_site,
        source=reg.source,
        cov_all=C_all,
        cov_all_ids=all_ids,
    )


def _reference_map(
    site: SiteFolder,
    cfg: SiteConfig,
    images: list[ImageObservations],
    sizes: dict[int, float],
    mmap: MarkerMap,
    method: ReferenceMap,
) -> tuple[MarkerMap, dict | None]:
    """The reference epoch's map by `method`, and the SfM cross-check (None without
    model/sparse)."""
    T_cam_site = sfm_cameras(site.model_dir / "sparse")
    tri = triangulate_map(images, sizes, T_cam_site) if T_cam_site else None
    if tri is None:
        return mmap, ({"used": False} if T_cam_site else None)
    sfm, scale = tri
    pairs = [(p.id, *p.markers) for p in cfg.pairs]
    check = compare_maps(sfm, mmap, pairs, scale) | {"used": method == "sfm"}
    return (sfm if method == "sfm" else mmap), check


def _null_pair(entry: dict, reason: str) -> dict:
    keys = [
        "distance_mm",
        "distance_sigma_mm",
        "delta_distance_mm",
        "delta_distance_sigma_mm",
        "opening_mm",
        "sliding_mm",
        "out_of_plane_mm",
        "displacement_sigma_mm",
        "rotation_deg",
        "rotation_sigma_deg",
    ]
    return entry | dict.fromkeys(keys) | {"by_distance": [], "reason": reason}


def _reg_json(reg: Registration) -> dict:
    return {
        "source": reg.source,
        "markers": reg.markers,
        "residual_mm": reg.residual_mm,
        "scale_ratio": reg.scale_ratio,
        "T_site_map": reg.T_site_map,
    }


def site_map_from_json(data: dict) -> SiteMap | None:
    """The reference epoch's SiteMap back from its JSON (when it was not recomputed)."""
    if data.get("status") != "ok":
        return None
    T = {int(m["id"]): np.asarray(m["T_site_marker"], float) for m in data["markers"]}
    cov = {
        (int(p["markers"][0]), int(p["markers"][1])): np.asarray(p["pose_cov"], float)
        for p in data["pairs"]
        if p.get("pose_cov") is not None
    }
    allc = data.get("pose_cov_all") or {}
    return SiteMap(
        T_site_marker=T,
        cov_site=cov,
        source=(data.get("registration") or {}).get("source", "none"),
        cov_all=np.asarray(allc["cov"], float) if allc.get("cov") is not None else None,
        cov_all_ids=[int(i) for i in allc.get("ids", [])],
    )
