"""Development runs of the CPU PatchMatch MVS on Sceaux, one `MvsConfig` variant per
call, scored on the development half of the OpenMVS comparison (parameters are
chosen there; the held-out half and the whole are printed for the report only).

    python -m bench.mvs_dev size=800 fusion_neighbours=6 --sceaux-site SITE

The arguments are `MvsConfig` fields as KEY=VALUE (plus size, the dense long side, and
method=sgbm for the SGBM preview through the same comparison); --held-out adds the
held-out half and the whole to the line (for the report, never for choosing). Depth maps are cached per (size, depth-map options) in the temporary folder,
so variants of the fusion and mesh options reuse them. Prints one line "RESULT {...}".
"""

from __future__ import annotations

import ast
import hashlib
import json
import logging
import pickle
import resource
import sys
import tempfile
import time
from pathlib import Path

import open3d  # noqa: F401  (before pycolmap/cv2, see reconstruct/pipeline.py)
import pycolmap

from bench.reconstruct import compare_openmvs
from reconstruct import mvs
from reconstruct.dense import run_dense
from reconstruct.dense_types import DenseConfig, MvsConfig
from reconstruct.export import write_ply
from reconstruct.mesh import MeshConfig, run_mesh

FUSION_KEYS = {
    "fusion_neighbours",
    "fusion_min_views",
    "fusion_depth_rel",
    "fusion_normal_deg",
    "fusion_reproj_px",
    "mesh_cell_px",
    "trim_cell",
}


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    given = {
        k: ast.literal_eval(v)
        for k, v in (a.split("=", 1) for a in sys.argv[1:] if "=" in a and not a.startswith("-"))
    }
    over = dict(given)
    size = int(over.pop("size", 600))
    method = str(over.pop("method", "patchmatch"))  # sgbm: the baseline, same comparison
    site = Path(sys.argv[sys.argv.index("--sceaux-site") + 1])
    sparse, images = site / "model" / "sparse", site / "model" / "work" / "images"
    cache = Path(tempfile.gettempdir()) / "fortezza-mvs-dev"
    cache.mkdir(exist_ok=True)
    code = b"".join(Path(m.__file__).read_bytes() for m in (mvs, mvs.kern) if m.__file__)
    key = json.dumps(
        [
            size,
            str(site),
            {k: v for k, v in over.items() if k not in FUSION_KEYS},
            hashlib.md5(code).hexdigest(),
        ],
        sort_keys=True,
    )
    f = cache / f"{hashlib.md5(key.encode()).hexdigest()[:12]}.pkl"
    compute = mvs.depth_maps

    def cached(*a, **k):  # type: ignore[no-untyped-def]
        if f.exists():
            return pickle.loads(f.read_bytes())
        r = compute(*a, **k)
        f.write_bytes(pickle.dumps(r))
        return r

    mvs.depth_maps = cached  # type: ignore[assignment]
    cfg = DenseConfig(method=method, max_size_px=size, mvs=MvsConfig(**over))  # type: ignore[arg-type]
    t0, c0 = time.perf_counter(), time.process_time()
    d = run_dense(pycolmap.Reconstruction(sparse), images, cfg, show_progress=False)
    t1, c1 = time.perf_counter(), time.process_time()
    m = run_mesh(d.vertices, d.faces, d.colors, d.voxel_m, MeshConfig())
    t2, c2 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        ply = Path(tmp) / "mesh.ply"
        write_ply(ply, m.full_vertices, m.full_faces, m.full_colors)
        c = compare_openmvs(ply, sparse)
    r: dict[str, object] = {
        **given,
        "dense_s": t1 - t0,
        "mesh_s": t2 - t1,
        "dense_cpu_s": c1 - c0,
        "mesh_cpu_s": c2 - c1,
        "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "faces": len(m.full_faces),
        "points": d.n_points,
    }
    # the held-out half only with --held-out (parameters are chosen on the dev half)
    parts = ("dev_", "dev_icp_") + (("test_", "", "icp_") if "--held-out" in sys.argv else ())
    for part in parts:
        r[part or "all"] = (
            " / ".join(f"{c[f'{part}precision_{k}']:.1f}" for k in (1, 2, 4))
            + " | "
            + " / ".join(f"{c[f'{part}completeness_{k}']:.1f}" for k in (1, 2, 4))
        )
    print("RESULT", json.dumps(r))


if __name__ == "__main__":
    main()
