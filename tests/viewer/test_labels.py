"""Label layout: boxes that would overlap in the opening view are moved apart, the
least they can, and the rest stay where they were."""

from __future__ import annotations

import itertools
import math

import numpy as np

from viewer.labels import Callout, LabelStyle, _box, layout_labels, project_px
from viewer.scene import CameraPose

CAM = CameraPose(position=(0.0, -10.0, 1.5), look_at=(0.0, 0.0, 1.5), fov_rad=math.radians(50))


def _screen_boxes(callouts, moved, style=LabelStyle()):
    """Project each (possibly moved) label with CAM, as the browser would."""
    return [
        _box(project_px(CAM, moved.get(c.key, c.position_site_m), style)[0], c, style)
        for c in callouts
    ]


def test_crowded_labels_are_spread_without_overlap_and_the_first_stays():
    # A crack label, a pair label and two sensors within 10 cm of each other on a
    # wall 10 m away: at ~53 px per metre their boxes would all cover each other.
    pts = [(0, 0, 1.5), (0.05, 0, 1.45), (-0.05, 0, 1.52), (0.02, 0, 1.5)]
    texts = [
        "C1 · opening +6.10 mm · beyond its limit",
        "27-20 · 553.2 ± 0.1 mm",
        "CM1 · 5.18 mm",
        "TH1 · 17.9 °C · 73 %",
    ]
    callouts = [
        Callout(key=f"/o/{i}", position_site_m=np.array(p, float), text=t)
        for i, (p, t) in enumerate(zip(pts, texts, strict=True))
    ]
    moved = layout_labels(callouts, CAM)
    assert "/o/0" not in moved  # the first keeps its place
    assert set(moved) == {"/o/1", "/o/2", "/o/3"}
    boxes = _screen_boxes(callouts, moved)
    for a, b in itertools.combinations(boxes, 2):
        assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)
    # moved in the plane facing the camera: same depth, a few label heights away
    for k, p in moved.items():
        i = int(k.rsplit("/", 1)[1])
        assert abs(p[1] - pts[i][1]) < 1e-9
        assert np.linalg.norm(p - np.array(pts[i], float)) < 1.5


def test_labels_apart_or_behind_the_camera_stay_put():
    callouts = [
        Callout(key="a", position_site_m=np.array([-3.0, 0, 1.5]), text="left"),
        Callout(key="b", position_site_m=np.array([3.0, 0, 1.5]), text="right"),
        Callout(key="c", position_site_m=np.array([3.0, -20.0, 1.5]), text="behind"),
        Callout(key="d", position_site_m=np.array([3.0, -20.0, 1.5]), text="behind too"),
    ]
    assert layout_labels(callouts, CAM) == {}
