"""The sample site's `site.toml`: what a careful user would write for this bastion
(camera calibration, markers and survey control, pairs, crack, sensors, tour)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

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
    Thresholds,
    TourStop,
    TourText,
    Translation,
)
from sample_site.camera import FOCAL_MM, SENSOR_H_MM, SENSOR_W_MM, Intrinsics
from sample_site.geometry import MarkerPose, surface_point
from sample_site.layout import ORIGIN_ALT_M, ORIGIN_LAT_DEG, ORIGIN_LON_DEG, PAIRS, Layout

DICTIONARY = "DICT_4X4_50"
"""4x4 bits: the coarsest cells of any ArUco family, so markers still decode when
they span only ~20-25 px (0.1 m at 9 m in the quick preset); 50 ids hold every id
of the reference study (3 ... 38) with a large inter-marker distance."""

ITALIAN = Translation(
    name="Bastione di esempio (generato)",
    description=(
        "Un bastione di una fortezza di mare del Cinquecento, in mattoni su una scarpa "
        "inclinata con un cordone di pietra. Una lesione attraversa tutto il muro della "
        "faccia principale: la parte verso lo spigolo si sta staccando lentamente. Sei "
        "coppie di marker quadrati incollati a cavallo della lesione, fotografate ogni "
        "mese, dicono agli ingegneri di quanti decimi di millimetro si apre, e dei "
        "sensori registrano ogni ora temperatura e movimenti. (Un sito di esempio "
        "generato: ogni numero qui ha una verità nota.)"
    ),
    tour=(
        TourText(
            title="Il bastione",
            text=(
                "Bastioni come questo sostituirono le torri medievali con l'arrivo dei "
                "cannoni: bassi, spessi e angolati, perché nessuna parte del muro sfuggisse "
                "ai cannoni dei difensori. Il suo spigolo punta verso l'approdo dal mare."
            ),
        ),
        TourText(
            title="Scarpa e cordone",
            text=(
                "Il muro in basso è inclinato all'indietro (la scarpa) per resistere alle "
                "palle di cannone e alla spinta della terra retrostante. La fascia di "
                "pietra arrotondata, il cordone, segna dove finisce la scarpa e comincia "
                "il muro verticale."
            ),
        ),
        TourText(
            title="La lesione",
            text=(
                "Una lesione attraversa il muro dal piede al parapetto. È larga pochi "
                "millimetri in basso e qualche centimetro in alto: la parte d'angolo del "
                "bastione si inclina verso l'esterno, molto lentamente."
            ),
        ),
        TourText(
            title="Misurarne il movimento",
            text=(
                "I quadrati bianchi e neri sono marker incollati a coppie a cavallo della "
                "lesione. Fotografati ogni mese da 3, 6,5 e 9 metri, danno la distanza tra "
                "i due lati a pochi decimi di millimetro."
            ),
        ),
        TourText(
            title="La sommità del muro",
            text="Dietro il parapetto il bastione è riempito di terra: un'ampia piazza per i cannoni.",
        ),
    ),
    cracks={"C1": "Lesione passante della faccia principale"},
)
"""The public texts in Italian (`[i18n.it]` of the generated site.toml)."""

DESCRIPTION = (
    "A bastion of a sixteenth-century sea fortress, in brick on a sloped scarp with a "
    "stone cordon. A crack runs through the whole wall of the main face: the part "
    "towards the salient corner is slowly pulling away. Six pairs of square markers "
    "glued across the crack, photographed every month, tell engineers by how many "
    "tenths of a millimetre it opens, and sensors record temperature and movement "
    "every hour. (A generated sample site: every number here has a known truth.)"
)


def _r(v: np.ndarray | Sequence[float], nd: int = 5) -> tuple[float, ...]:
    return tuple(round(float(x), nd) for x in np.asarray(v).ravel())


def _r3(v: np.ndarray | Sequence[float], nd: int = 5) -> tuple[float, float, float]:
    """A 3-vector rounded to `nd` decimals."""
    x, y, z = _r(v, nd)
    return (x, y, z)


def camera_entry(cam_id: str, intr: Intrinsics) -> Camera:
    return Camera(
        id=cam_id,
        make_model="Canon EOS M",
        width=intr.width,
        height=intr.height,
        sensor_width_mm=SENSOR_W_MM,
        sensor_height_mm=SENSOR_H_MM,
        focal_length_mm=FOCAL_MM,
        model="OPENCV",
        params=_r(intr.colmap_params(), 7),
    )


def build_config(
    layout: Layout,
    cameras: list[tuple[str, Intrinsics]],
    poses: list[MarkerPose],
    sensor_positions: dict[str, np.ndarray],
) -> SiteConfig:
    surveyed = {m.id for m in layout.markers if m.surveyed and m.block == "stable"}
    markers = []
    for mp in poses:
        markers.append(
            Marker(
                id=mp.id,
                size_m=mp.size_m,
                side="west" if mp.block == "stable" else "east",
                stable=mp.block == "stable",
                surveyed_corners=tuple(_r3(c, 5) for c in mp.corners_block())
                if mp.id in surveyed
                else None,
            )
        )
    pairs = tuple(Pair(id=f"{a}-{b}", markers=(a, b), crack="C1") for a, b, _ in PAIRS)
    z = np.linspace(0.0, layout.height_m, 27)
    sc, _ = layout.crack_at(z)
    poly = surface_point(layout, sc, z)
    crack = Crack(
        id="C1",
        name="Through crack of the main face",
        kind="through",
        polyline=tuple(_r3(p, 4) for p in poly),
        width_limit_mm=30.0,
    )
    sensors = (
        Sensor(
            id="TH1",
            kind="temperature_humidity",
            position=_r3(sensor_positions["TH1"], 3),
            csv="sensors/TH1.csv",
        ),
        Sensor(
            id="CM1",
            kind="crackmeter",
            position=_r3(sensor_positions["CM1"], 3),
            csv="sensors/CM1.csv",
            crack="C1",
        ),
        Sensor(
            id="TL1",
            kind="tiltmeter",
            position=_r3(sensor_positions["TL1"], 3),
            csv="sensors/TL1.csv",
        ),
    )
    c_mid = surface_point(layout, np.array(float(sc[8])), np.array(2.0))
    H = layout.height_m
    tour = (
        TourStop(
            title="The bastion",
            text=(
                "Bastions like this one replaced medieval towers when cannons arrived: low, "
                "thick and angled, so that no part of the wall was out of sight of the "
                "defenders' guns. Its salient corner points at the sea approach."
            ),
            position=(float(layout.corner_x_m) - 4.0, -19.0, 6.5),
            look_at=(float(layout.corner_x_m) - 3.0, 0.0, 3.0),
        ),
        TourStop(
            title="Scarp and cordon",
            text=(
                "The lower wall leans back (the scarp) to resist cannon balls and the push "
                "of the earth behind it. The rounded stone band, the cordon, marks where "
                "the scarp ends and the upright wall begins."
            ),
            position=(float(c_mid[0]) - 6.0, -7.0, 2.0),
            look_at=(float(c_mid[0]) - 3.0, 0.0, 2.3),
        ),
        TourStop(
            title="The crack",
            text=(
                "A crack crosses the wall from the foot to the parapet. It is a few "
                "millimetres wide at the bottom and a few centimetres at the top: the "
                "corner part of the bastion is leaning outwards very slowly."
            ),
            position=(float(c_mid[0]), -5.0, 2.2),
            look_at=(float(c_mid[0]), 0.0, 2.0),
        ),
        TourStop(
            title="Watching it move",
            text=(
                "The black-and-white squares are markers glued in pairs across the crack. "
                "Photographed every month from 3, 6.5 and 9 metres, they give the distance "
                "between the two sides to a few tenths of a millimetre."
            ),
            position=(float(c_mid[0]) + 0.6, -2.2, 1.8),
            look_at=(float(c_mid[0]), 0.0, 1.8),
        ),
        TourStop(
            title="The top of the wall",
            text="Behind the parapet the bastion is filled with earth: a wide platform for the guns.",
            position=(float(layout.corner_x_m) - 2.0, -9.0, H + 6.0),
            look_at=(float(layout.corner_x_m) - 1.0, 3.0, H),
        ),
    )
    return SiteConfig(
        site=Site(
            name="Sample bastion (generated)",
            description=DESCRIPTION,
            origin=GeodeticOrigin(
                lat_deg=ORIGIN_LAT_DEG, lon_deg=ORIGIN_LON_DEG, alt_m=ORIGIN_ALT_M
            ),
            reference_epoch=layout.reference_epoch,
        ),
        cameras=tuple(camera_entry(cid, intr) for cid, intr in cameras),
        markers=Markers(dictionary=DICTIONARY, list=tuple(markers)),
        pairs=pairs,
        cracks=(crack,),
        sensors=sensors,
        thresholds=Thresholds(
            opening_watch_mm=0.5,
            opening_alert_mm=1.0,
            rotation_alert_deg=0.1,
            width_alert_mm=0.3,
            seasonal_sigma=3.0,
        ),
        tour=tour,
        i18n={"it": ITALIAN},
    )
