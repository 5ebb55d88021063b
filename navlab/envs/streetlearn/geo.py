"""Geodesy on a spherical Earth: great-circle distances, initial bearings, angle differences.

Bearings follow the compass: 0 degrees is north and angles grow clockwise (90 is east). Every
function broadcasts over NumPy arrays; 0-d inputs give NumPy float scalars.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

# IUGG mean Earth radius R1 = (2a + b) / 3. The official StreetLearn engine uses 6371 km; the
# two differ by 1.4 parts per million, far below the spacing of panoramas.
EARTH_RADIUS_M = 6_371_008.8


def haversine_m(
    lat1: npt.ArrayLike,
    lng1: npt.ArrayLike,
    lat2: npt.ArrayLike,
    lng2: npt.ArrayLike,
    radius_m: float = EARTH_RADIUS_M,
) -> np.ndarray:
    """Great-circle distance between two points given in degrees, by the haversine formula.

    Args:
        lat1: latitude of the first point(s) in degrees.
        lng1: longitude of the first point(s) in degrees.
        lat2: latitude of the second point(s) in degrees.
        lng2: longitude of the second point(s) in degrees.
        radius_m: sphere radius in metres (default: the mean Earth radius, 6,371,008.8 m).

    Returns:
        The distance in metres, broadcast over the inputs.
    """
    phi1, lam1, phi2, lam2 = (
        np.radians(np.asarray(a, np.float64)) for a in (lat1, lng1, lat2, lng2)
    )
    h = (
        np.sin((phi2 - phi1) / 2) ** 2
        + np.cos(phi1) * np.cos(phi2) * np.sin((lam2 - lam1) / 2) ** 2
    )
    # Rounding can push h a hair above 1 for antipodal points; arcsin would return NaN there.
    return 2 * radius_m * np.arcsin(np.sqrt(np.minimum(h, 1.0)))


def bearing_deg(
    lat1: npt.ArrayLike, lng1: npt.ArrayLike, lat2: npt.ArrayLike, lng2: npt.ArrayLike
) -> np.ndarray:
    """Initial bearing (forward azimuth) of the great circle from point 1 towards point 2.

    Args:
        lat1: latitude of the start point(s) in degrees.
        lng1: longitude of the start point(s) in degrees.
        lat2: latitude of the destination(s) in degrees.
        lng2: longitude of the destination(s) in degrees.

    Returns:
        Degrees clockwise from north in [0, 360), broadcast over the inputs; 0 when the points
        coincide.
    """
    phi1, lam1, phi2, lam2 = (
        np.radians(np.asarray(a, np.float64)) for a in (lat1, lng1, lat2, lng2)
    )
    dlam = lam2 - lam1
    east = np.sin(dlam) * np.cos(phi2)
    north = np.cos(phi1) * np.sin(phi2) - np.sin(phi1) * np.cos(phi2) * np.cos(dlam)
    return _wrap_360(np.degrees(np.arctan2(east, north)))


def angle_diff_deg(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """The signed smallest rotation from angle ``b`` to angle ``a``, i.e. ``a - b`` wrapped.

    Args:
        a: angle(s) in degrees.
        b: angle(s) in degrees.

    Returns:
        ``a - b`` wrapped into (-180, 180] degrees; positive means ``a`` lies clockwise of ``b``
        for compass bearings. Exactly opposite angles give +180.
    """
    d = _wrap_360(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    return np.where(d > 180.0, d - 360.0, d)[()]


def _wrap_360(deg: np.ndarray) -> np.ndarray:
    d = np.mod(deg, 360.0)
    # np.mod maps a tiny negative angle to exactly 360.0 after rounding; keep the range half-open.
    return np.where(d >= 360.0, 0.0, d)[()]
