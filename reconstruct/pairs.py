"""Which image pairs the sparse step matches, and whether they hold the set together.

The pairs come from pycolmap's own pair generators (exhaustive, sequential, spatial
from the photos' GPS priors), so the pairs counted and checked here are the pairs
COLMAP matches. After matching, the *verified* pair graph (pairs with a two-view
geometry) is checked for connectivity: a survey whose GPS has a gap, or a strip
whose neighbours do not overlap, falls apart into groups that no mapper can join.
Each group other than the largest is then bridged by matching its photos against
their nearest photos in the rest of the set (by GPS, else by name order).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PairGraph:
    """The verified pair graph of a matched database."""

    names: tuple[str, ...]
    """Every image of the database, in name order."""
    components: tuple[tuple[str, ...], ...]
    """Connected groups of images (largest first); one group when the set holds together."""
    n_pairs: int
    """Verified pairs (edges)."""


def components(nodes: Sequence[str], edges: Iterable[tuple[str, str]]) -> list[list[str]]:
    """Connected components of an undirected graph, largest first (union-find)."""
    parent = {n: n for n in nodes}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for a, b in edges:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[str, list[str]] = {}
    for n in nodes:
        groups.setdefault(root(n), []).append(n)
    return sorted(groups.values(), key=lambda g: (-len(g), g[0]))


def spatial_options(neighbours: int) -> pycolmap.SpatialPairingOptions:
    """The spatial pairing the sparse step uses: `neighbours` nearest GPS positions
    (3D: a drone's rows at several heights stay apart)."""
    spatial = pycolmap.SpatialPairingOptions()
    spatial.ignore_z = False
    spatial.max_num_neighbors = neighbours
    return spatial


def proposed_pairs(db_path: Path, neighbours: int) -> list[tuple[str, str]]:
    """The pairs (image names, each once) that `spatial_options(neighbours)` proposes
    on this database (its pose priors written): what COLMAP's spatial matcher
    matches. Photos without a prior are in none."""
    db = pycolmap.Database.open(db_path)
    try:
        by_id = {img.image_id: img.name for img in db.read_all_images()}
        found = pycolmap.SpatialPairGenerator(spatial_options(neighbours), db).all_pairs()
    finally:
        db.close()
    return sorted({tuple(sorted((by_id[i], by_id[j]))) for i, j in found})  # type: ignore[misc]


def verified_graph(db_path: Path) -> PairGraph:
    """The database's verified pairs (two-view geometries with inliers) as a graph."""
    db = pycolmap.Database.open(db_path)
    try:
        by_id = {img.image_id: img.name for img in db.read_all_images()}
        pair_ids, geoms = db.read_two_view_geometries()
    finally:
        db.close()
    edges = []
    for pid, g in zip(pair_ids, geoms, strict=True):
        if len(g.inlier_matches) == 0:
            continue
        i, j = pycolmap.pair_id_to_image_pair(pid)
        edges.append((by_id[i], by_id[j]))
    names = tuple(sorted(by_id.values()))
    groups = components(names, edges)
    return PairGraph(names=names, components=tuple(tuple(g) for g in groups), n_pairs=len(edges))


def bridge_pairs(
    groups: Sequence[Sequence[str]],
    positions: dict[str, np.ndarray],
    *,
    per_image: int,
) -> list[tuple[str, str]]:
    """Pairs joining each group but the first (largest) to the rest: the group's
    `per_image` x min(size, 5) closest pairs to photos outside it, by position
    (metres, any frame) where both photos have one, else by distance in name order
    (after every positioned pair), so a large group is joined where it meets the rest."""
    order = {n: k for k, n in enumerate(sorted(n for g in groups for n in g))}

    def dist(a: str, b: str) -> float:
        if a in positions and b in positions:
            return float(np.linalg.norm(positions[a] - positions[b]))
        return 1e9 + abs(order[a] - order[b])

    out: set[tuple[str, str]] = set()
    for group in groups[1:]:
        inside = set(group)
        others = [n for n in order if n not in inside]
        cand = sorted(((dist(a, b), a, b) for a in group for b in others), key=lambda c: c[0])
        for _, a, b in cand[: per_image * min(len(group), 5)]:
            out.add((a, b) if a < b else (b, a))
    return sorted(out)


def match_listed(
    db_path: Path,
    pairs: Sequence[tuple[str, str]],
    list_path: Path,
    matching: pycolmap.FeatureMatchingOptions,
    verification: pycolmap.TwoViewGeometryOptions,
) -> None:
    """Match and verify exactly `pairs` (image names); pairs already matched are skipped
    by COLMAP."""
    list_path.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    imported = pycolmap.ImportedPairingOptions()
    imported.match_list_path = str(list_path)
    pycolmap.match_image_pairs(
        db_path, matching, imported, verification, device=pycolmap.Device.cpu
    )
