"""Geodesy helpers against hand-computed values and an independent vector formula."""

import math

import numpy as np
import pytest

from navlab.envs.streetlearn.geo import EARTH_RADIUS_M, angle_diff_deg, bearing_deg, haversine_m


def _unit_vector(lat: float, lng: float) -> np.ndarray:
    phi, lam = math.radians(lat), math.radians(lng)
    return np.array([math.cos(phi) * math.cos(lam), math.cos(phi) * math.sin(lam), math.sin(phi)])


def _vector_distance_m(lat1: float, lng1: float, lat2: float, lng2: float) -> float:
    """Central angle from the cross and dot products of unit vectors: no haversine involved."""
    a, b = _unit_vector(lat1, lng1), _unit_vector(lat2, lng2)
    return EARTH_RADIUS_M * math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


def test_one_degree_of_latitude_or_equatorial_longitude_is_111_195_m():
    one_degree = 6_371_008.8 * math.pi / 180  # 111,195.08 m
    assert haversine_m(0.0, 0.0, 1.0, 0.0) == pytest.approx(one_degree, rel=1e-12)
    assert haversine_m(45.0, 7.0, 46.0, 7.0) == pytest.approx(one_degree, rel=1e-12)
    assert haversine_m(0.0, 0.0, 0.0, 1.0) == pytest.approx(111_195.08, abs=0.01)


def test_new_york_to_los_angeles_is_about_3936_km():
    d = haversine_m(40.7128, -74.0060, 34.0522, -118.2437)
    assert d == pytest.approx(3_936e3, rel=0.005)


@pytest.mark.parametrize(
    "points",
    [(40.7069, -74.0113, 40.7359, -73.9911), (-33.9, 151.2, 51.5, -0.1), (10.0, 20.0, 10.0, 20.0)],
)
def test_haversine_matches_the_vector_formula_and_is_symmetric(points):
    lat1, lng1, lat2, lng2 = points
    expected = _vector_distance_m(*points)
    assert haversine_m(*points) == pytest.approx(expected, rel=1e-9, abs=1e-6)
    assert haversine_m(lat2, lng2, lat1, lng1) == pytest.approx(expected, rel=1e-9, abs=1e-6)


def test_antipodal_points_are_half_a_circumference_apart_not_nan():
    assert haversine_m(0.0, 0.0, 0.0, 180.0) == pytest.approx(math.pi * EARTH_RADIUS_M)
    assert haversine_m(45.0, 10.0, -45.0, -170.0) == pytest.approx(math.pi * EARTH_RADIUS_M)


def test_haversine_broadcasts_over_arrays():
    lats = np.array([[0.0], [1.0], [2.0]])
    d = haversine_m(0.0, 0.0, lats, np.array([0.0, 0.0]))
    assert d.shape == (3, 2)
    np.testing.assert_allclose(d[:, 0], [0.0, 111_195.08, 222_390.16], atol=0.01)
    assert haversine_m(0.0, 0.0, 2.0, 0.0, radius_m=1.0) == pytest.approx(math.radians(2.0))


@pytest.mark.parametrize(
    ("lat2", "lng2", "expected"),
    [(1.0, 0.0, 0.0), (0.0, 1.0, 90.0), (-1.0, 0.0, 180.0), (0.0, -1.0, 270.0)],
)
def test_bearing_due_north_east_south_west(lat2, lng2, expected):
    assert bearing_deg(0.0, 0.0, lat2, lng2) == pytest.approx(expected, abs=1e-9)


def test_bearing_along_a_parallel_starts_poleward_of_east():
    # atan2(sin 10 cos 40, cos 40 sin 40 (1 - cos 10)) = atan2(0.1330222, 0.0074807), by hand.
    assert bearing_deg(40.0, 0.0, 40.0, 10.0) == pytest.approx(86.7813, abs=1e-4)
    assert bearing_deg(40.0, 10.0, 40.0, 0.0) == pytest.approx(360.0 - 86.7813, abs=1e-4)


def test_bearing_stays_below_360_and_is_zero_for_coincident_points():
    b = bearing_deg(0.0, 0.0, np.array([1.0, 1.0, 0.0]), np.array([-1e-15, -1e-3, 0.0]))
    assert np.all((b >= 0.0) & (b < 360.0))
    # From the equator the formula reduces to atan2(sin(dlng) cos(lat2), sin(lat2)).
    west = math.atan2(
        math.sin(math.radians(1e-3)) * math.cos(math.radians(1.0)), math.sin(math.radians(1.0))
    )
    assert b[1] == pytest.approx(360.0 - math.degrees(west), abs=1e-9)
    assert b[2] == 0.0


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        (10.0, 350.0, 20.0),
        (350.0, 10.0, -20.0),
        (180.0, 0.0, 180.0),
        (0.0, 180.0, 180.0),
        (-180.0, 0.0, 180.0),
        (720.5, 0.0, 0.5),
        (-359.0, 0.0, 1.0),
        (90.0, 90.0, 0.0),
    ],
)
def test_angle_diff_wraps_into_minus_180_exclusive_to_180_inclusive(a, b, expected):
    assert angle_diff_deg(a, b) == pytest.approx(expected, abs=1e-12)


def test_angle_diff_broadcasts_and_stays_in_range():
    a = np.linspace(-1000.0, 1000.0, 2001)
    d = angle_diff_deg(a, np.array([[0.0], [-1e-14], [33.3]]))
    assert d.shape == (3, 2001)
    assert np.all((d > -180.0) & (d <= 180.0))
    np.testing.assert_allclose(np.cos(np.radians(d[2])), np.cos(np.radians(a - 33.3)), atol=1e-9)
