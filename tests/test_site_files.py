"""One owner per site-folder file: every parse of a file (JSON, CSV, TOML) in the
packages happens in the module that owns it, so a format change is made in one place.

A new `json.loads` / `csv.reader` / ... outside the owners below fails this test: read
the file with its owner's loader (`overlays.markers.io.load_epoch`, ...), or, for a
new file, give it a typed record and a write/load pair in the producing step's
`io.py` and add it here with the file it owns.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fortezza", "reconstruct", "overlays", "viewer", "sample_site", "bench", "publish")

#: Calls that parse a file's content.
PARSERS = {
    "json.load",
    "json.loads",
    "read_json",
    "read_json_object",
    "read_versioned_json",
    "csv.reader",
    "csv.DictReader",
    "tomllib.load",
    "tomllib.loads",
    "np.loadtxt",
    "np.genfromtxt",
    "pd.read_csv",
}

#: module → what it owns (the only modules allowed to parse).
OWNERS = {
    "fortezza/formats.py": "versioned site files: the JSON parse and format_version check",
    "fortezza/io.py": "read_json itself and .fortezza/cache.json (StepCache)",
    "fortezza/site.py": "reports/<step>.json (SiteFolder.read_report)",
    "fortezza/config.py": "site.toml",
    "overlays/markers/io.py": "markers/<epoch>.json (write_epoch / read_epoch)",
    "overlays/cracks/io.py": "cracks/<epoch>/<stem>.json (write_record / read_record)",
    "overlays/cracks/crackmap.py": "cracks/map.json and cracks/map/<epoch>/*.npz "
    "(write_map / read_map, write_view / read_view)",
    "overlays/markers/calibrate.py": "calibration JSON written by `fortezza calibrate`",
    "overlays/monitoring/sensors.py": "sensors/<id>.csv (read_sensor_csv / write_sensor_csv)",
    "overlays/monitoring/store.py": "a JSON column of the store (not a file)",
    "reconstruct/export.py": "the JSON chunk of a GLB in memory (not a site file)",
    "reconstruct/io.py": "model/ sidecars (transform.json, work/images.json, work/sfm.json, "
    "dense.json, texture.json): written by reconstruct.pipeline, read here",
    "reconstruct/import_model.py": "model/import.json (write_import_info / load_import_info) "
    "and the user's --gcps / --transform files",
    "publish/io.py": "lod/lod.json (write_lod_index / load_lod_index)",
    "publish/georef.py": "georef.json of an export folder (write_transform / load_transform)",
    "overlays/cracks/single.py": "its shipped crack-profile calibration (package data)",
    "bench/markers.py": "its own resumable rows_*.json in its work folder (not a site file)",
    "bench/reconstruct.py": "reference data of /work/shared/data (not a site file)",
    "bench/sfm_scaling.py": "its own resumable <method>-<N>.json in its work folder (not a site file)",
    "sample_site/generate.py": "ground_truth/manifest.json (idempotence)",
    "sample_site/reinspect.py": "ground_truth/manifest.json (only sample_site reads it)",
    "sample_site/closeups.py": "ground_truth/closeups.json (idempotence)",
    "sample_site/texture.py": "its own texture cache (atlas.json)",
    "sample_site/evaluate_cracks.py": "ground_truth/ (only the evaluation reads it)",
    "sample_site/evaluate_crackmap.py": "ground_truth/ (only the evaluation reads it)",
    "sample_site/evaluate_markers.py": "ground_truth/ (only the evaluation reads it)",
    "sample_site/evaluate_monitoring.py": "ground_truth/ (only the evaluation reads it)",
    "sample_site/evaluate_reconstruct.py": "ground_truth/ (only the evaluation reads it)",
}


def _name(node: ast.expr) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_name(node.value)}.{node.attr}"
    return ""


def parse_calls() -> list[tuple[str, int, str]]:
    """(module, line, call) of every parser call in the packages."""
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call):
                    name = _name(node.func)
                    if name in PARSERS or name.split(".")[-1] in PARSERS:
                        out.append((rel, node.lineno, name))
    return out


def test_every_site_file_is_parsed_by_its_owner() -> None:
    calls = parse_calls()
    assert calls, "the scan found no parser call at all: is ROOT right?"
    strays = [f"{m}:{line}: {name}" for m, line, name in calls if m not in OWNERS]
    assert not strays, (
        "parsed outside the file's owner (use the owner's loader, see this test's doc):\n"
        + "\n".join(strays)
    )


def test_the_step_files_carry_a_checked_format_version() -> None:
    for module in ("overlays/markers/io.py", "overlays/cracks/io.py"):
        text = (ROOT / module).read_text(encoding="utf-8")
        assert "read_versioned_json(" in text and "FORMAT_KEY: FORMAT_VERSION" in text, module


def test_owners_are_real_modules() -> None:
    for module in OWNERS:
        assert (ROOT / module).is_file(), module
