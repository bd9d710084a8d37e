from __future__ import annotations

from pathlib import Path

import pytest

from fortezza.config import (
    Camera,
    Crack,
    GeodeticOrigin,
    Marker,
    Markers,
    Pair,
    Sensor,
    Site,
    SiteConfig,
    TourStop,
    config_to_toml,
    load_config,
    save_config,
)
from fortezza.errors import UserError


def _full_config() -> SiteConfig:
    return SiteConfig(
        site=Site(
            name="Bastione",
            description="A bastion",
            origin=GeodeticOrigin(lat_deg=43.55, lon_deg=10.30, alt_m=5.0),
            reference_epoch="2026-01-15",
        ),
        cameras=(
            Camera(
                id="eosm",
                make_model="Canon EOS M",
                width=5184,
                height=3456,
                sensor_width_mm=22.3,
                sensor_height_mm=14.9,
                focal_length_mm=24.0,
                params=(5579.0, 5579.0, 2592.0, 1728.0, -0.1, 0.05, 0.0, 0.0),
            ),
        ),
        markers=Markers(
            dictionary="DICT_4X4_50",
            list=(Marker(id=27, size_m=0.1, side="west"), Marker(id=20, size_m=0.1, side="east")),
        ),
        pairs=(Pair(id="27-20", markers=(27, 20), crack="C1"),),
        cracks=(Crack(id="C1", name="Main crack", polyline=((0, 0, 0), (0, 0, 3.0))),),
        sensors=(
            Sensor(
                id="TH1", kind="temperature_humidity", position=(1, 0, 2), csv="sensors/TH1.csv"
            ),
        ),
        tour=(
            TourStop(title="Front", text="The bastion", position=(0, -10, 2), look_at=(0, 0, 2)),
        ),
    )


def test_round_trip(tmp_path: Path) -> None:
    cfg = _full_config()
    save_config(cfg, tmp_path / "site.toml")
    again = load_config(tmp_path / "site.toml")
    assert again == cfg
    assert config_to_toml(again) == config_to_toml(cfg)


def test_minimal_config(tmp_path: Path) -> None:
    (tmp_path / "site.toml").write_text('[site]\nname = "x"\n')
    cfg = load_config(tmp_path / "site.toml")
    assert cfg.site.name == "x" and cfg.markers.list == () and cfg.thresholds.opening_alert_mm > 0


@pytest.mark.parametrize(
    ("toml", "field"),
    [
        ('[site]\nname = "x"\n[[cameras]]\nid = "c"\nwidth = -5\nheight = 10\n', "cameras.0.width"),
        ('[site]\nname = "x"\ncolour = "red"\n', "site.colour"),
        (
            '[site]\nname = "x"\n[markers]\nlist = [{id = 1, size_m = "big"}]\n',
            "markers.list.0.size_m",
        ),
        ('[site]\nname = "x"\nreference_epoch = "yesterday"\n', "site.reference_epoch"),
        (
            '[site]\nname = "x"\n[markers]\nlist = [{id = 1, size_m = 0.1}]\n'
            '[[pairs]]\nid = "p"\nmarkers = [1, 9]\ncrack = "C1"\n',
            "pairs.0.markers",
        ),
        ("[thresholds]\nopening_alert_mm = 1\n", "site"),
    ],
)
def test_malformed_config_names_the_field(tmp_path: Path, toml: str, field: str) -> None:
    (tmp_path / "site.toml").write_text(toml)
    with pytest.raises(UserError) as e:
        load_config(tmp_path / "site.toml")
    assert field in str(e.value)


def test_not_toml(tmp_path: Path) -> None:
    (tmp_path / "site.toml").write_text("[site\nname=")
    with pytest.raises(UserError, match="not valid TOML"):
        load_config(tmp_path / "site.toml")
