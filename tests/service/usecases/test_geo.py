"""CRS handling (:mod:`service.usecases.geo`): frames, round trips, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import CRS, Geod

from planner.errors import InvalidInput
from service.usecases.geo import (
    GeoFrame,
    PointCRS,
    choose_frame,
    crs_name,
    height_factor,
    parse_crs,
    reprojection,
)

# (crs, a point in it near which the map lies, the frame it gets)
FRAMES = [
    ("EPSG:4326", (-84.25, 36.6), "EPSG:32616"),  # geographic: the UTM zone of the centre
    ("EPSG:4258", (13.4, 52.5), "EPSG:32633"),  # ETRS89, geographic
    ("EPSG:32614", (500_000.0, 4_000_000.0), "EPSG:32614"),  # UTM is kept
    ("EPSG:27700", (400_000.0, 300_000.0), "EPSG:27700"),  # a national grid is kept
    ("EPSG:2277", (2_300_000.0, 13_000_000.0), "EPSG:32614"),  # feet: to metres
    ("EPSG:3857", (-9_378_000.0, 4_383_000.0), "EPSG:32616"),  # Web Mercator: 25 % off
]


@pytest.mark.parametrize(("crs", "centre", "frame"), FRAMES)
def test_the_frame_of_a_map(crs: str, centre: tuple[float, float], frame: str) -> None:
    assert crs_name(choose_frame(parse_crs(crs), centre)) == frame


def test_a_named_frame_wins() -> None:
    chosen = choose_frame(parse_crs("EPSG:4326"), (-84.25, 36.6), "EPSG:32617")
    assert crs_name(chosen) == "EPSG:32617"


@pytest.mark.parametrize(("crs", "frame", "near"), [
    ("EPSG:4326", "EPSG:32616", (-84.25, 36.6)),
    ("EPSG:32615", "EPSG:32616", (-84.25, 36.6)),
    ("EPSG:27700", "EPSG:32630", (-1.5, 52.5)),
    ("EPSG:4326", "EPSG:27700", (-1.5, 52.5)),
])
def test_points_go_to_the_frame_and_back(crs: str, frame: str, near: tuple[float, float]
                                         ) -> None:
    rng = np.random.default_rng(0)
    lonlat = np.array(near) + rng.uniform(-0.05, 0.05, size=(50, 2))
    points = reprojection("EPSG:4326", crs).forward(lonlat)
    view = PointCRS(crs, frame, (0.0, 0.0))
    in_frame = np.array(view.to_frame(points.tolist()))
    # an independent check: the frame point's own lon/lat is the one we started from
    back_lonlat = reprojection(frame, "EPSG:4326").forward(in_frame)
    np.testing.assert_allclose(back_lonlat, lonlat, atol=1e-9)
    xyz = np.column_stack([in_frame, rng.uniform(0, 100, size=50)])
    answered = np.array(view.from_frame(xyz.tolist()))
    # a datum shift (OSGB36 to WGS 84) is not inverted to the micrometre: 1 cm
    tolerance = 1e-6 if CRS(crs).datum == CRS(frame).datum else 1e-2
    np.testing.assert_allclose(answered[:, :2], points, rtol=0, atol=tolerance)
    np.testing.assert_array_equal(answered[:, 2], xyz[:, 2])  # heights untouched


def test_lon_lat_is_x_y_and_frame_metres_are_ground_metres() -> None:
    view = PointCRS("EPSG:4326", "EPSG:32616", (0.0, 0.0))
    a, b = view.to_frame([[-84.3, 36.5], [-84.2, 36.6, 999.0]])
    geod = Geod(ellps="WGS84")
    _, _, ground = geod.inv(-84.3, 36.5, -84.2, 36.6)
    planar = float(np.hypot(b[0] - a[0], b[1] - a[1]))
    assert abs(planar / ground - 1) < 1e-3  # UTM's scale near the zone's middle


def test_impossible_points_go_outside_the_map() -> None:
    view = PointCRS("EPSG:4326", "EPSG:32616", (-1e7, -1e7))
    assert view.to_frame([[-84.3, 95.0]]) == [[-1e7, -1e7]]


def test_request_crs_of_a_map() -> None:
    geo = GeoFrame("EPSG:4326", "EPSG:32616")
    assert PointCRS.of(geo, None, [0, 0], [1, 1]) is None
    assert PointCRS.of(geo, "EPSG:32616", [0, 0], [1, 1]) is None  # the frame itself
    view = PointCRS.of(geo, "epsg:4326", [0, 0], [10, 10])
    assert view is not None and view.crs == "EPSG:4326" and view.outside[0] < -100
    with pytest.raises(InvalidInput, match="no CRS"):
        PointCRS.of(None, "EPSG:4326", [0, 0], [1, 1])
    with pytest.raises(InvalidInput, match="EPSG:12345678"):
        PointCRS.of(geo, "EPSG:12345678", [0, 0], [1, 1])


@pytest.mark.parametrize("bad", ["EPSG:999999", "not a crs", "+proj=nonsense"])
def test_an_unknown_crs_is_named(bad: str) -> None:
    with pytest.raises(InvalidInput) as info:
        parse_crs(bad)
    assert bad in info.value.message and info.value.detail["crs"] == bad


@pytest.mark.parametrize("bad", ["EPSG:4978", "EPSG:5703"])  # geocentric, vertical only
def test_a_crs_without_a_metric_frame_is_refused(bad: str) -> None:
    with pytest.raises(InvalidInput, match="metric map frame"):
        choose_frame(parse_crs(bad), (0.0, 0.0))


def test_a_frame_must_be_metric() -> None:
    with pytest.raises(InvalidInput, match="projected CRS in metres"):
        choose_frame(parse_crs("EPSG:4326"), (-84.25, 36.6), "EPSG:4326")


def test_heights_in_feet() -> None:
    us_foot = 1200 / 3937
    assert height_factor(CRS("EPSG:2277+6360")) == pytest.approx(us_foot)  # ftUS vertical
    assert height_factor(None, "ft") == pytest.approx(0.3048)
    assert height_factor(None, "US survey foot") == pytest.approx(us_foot)
    assert height_factor(None, "metre") == height_factor(None, None) == 1.0
    with pytest.raises(InvalidInput, match="length unit"):
        height_factor(None, "kelvin")
