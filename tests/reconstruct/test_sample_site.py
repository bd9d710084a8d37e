"""The step on the quick sample site, against its ground truth (processed_site fixture)."""

from __future__ import annotations

import json

import numpy as np
import pycolmap
import trimesh

from sample_site.evaluate_reconstruct import evaluate


def test_every_reference_photo_registers(processed_site):
    r = processed_site.read_report("reconstruct")
    assert r["images_registered"] == r["images_total"], r["images_unregistered"]
    assert r["mean_reprojection_px"] < 1.0
    assert r["scale_source"] == "markers+survey"


def test_accuracy_against_ground_truth(processed_site):
    acc = evaluate(processed_site)
    assert acc["scale_error_pct"] < 0.1
    assert acc["camera_position_error_median_m"] < 0.02
    assert acc["mesh_full_surface_error_median_m"] < 0.005
    assert acc["mesh_full_surface_error_p95_m"] < 0.02


def test_model_files_follow_the_contract(processed_site):
    m = processed_site.model_dir
    t = json.loads((m / "transform.json").read_text())
    assert set(t) >= {"scale", "R", "t", "source"}
    rec = pycolmap.Reconstruction(m / "sparse")
    epoch = processed_site.reference_epoch()
    for i in rec.reg_image_ids():
        assert (processed_site.photos_dir / epoch / rec.image(i).name).is_file()
    glb = trimesh.load(m / "mesh.glb", force="mesh")
    assert 0 < len(glb.faces) <= 300_000 * 1.05
    assert np.isfinite(glb.vertices).all()
