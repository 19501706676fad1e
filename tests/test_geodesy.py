"""Geodetic ↔ local ENU: exact topocentric, and the linearised inverse stays exact."""

import math

import numpy as np
import pytest

from msd700d.fusion.geodesy import Datum, LocalFrame

BANDUNG = Datum(-6.8915, 107.6107, 768.0)


def test_datum_is_origin_and_metres_are_right():
    f = LocalFrame(BANDUNG)
    e, n = f.to_local(BANDUNG.lat, BANDUNG.lon, BANDUNG.alt)
    assert abs(e) < 1e-9 and abs(n) < 1e-9
    # 0.001° of latitude at 7° S is 110.6 m (WGS84 meridian arc).
    e, n = f.to_local(BANDUNG.lat + 0.001, BANDUNG.lon, BANDUNG.alt)
    assert n == pytest.approx(110.60, abs=0.01) and abs(e) < 1e-6
    e, n = f.to_local(BANDUNG.lat, BANDUNG.lon + 0.001, BANDUNG.alt)
    assert e == pytest.approx(110.53, abs=0.01)


def test_round_trip():
    f = LocalFrame(BANDUNG)
    # to_geodetic puts the point on the datum's tangent plane, to_local at the datum's
    # height: they differ by the Earth's curvature (d²/2R), which tilts e/n by ~d³/R².
    for de, dn, tol in [(0, 0, 1e-9), (100, -50, 1e-6), (-2500, 3000, 2e-3), (7000, 7000, 2e-2)]:
        lat, lon = f.to_geodetic_exact(de, dn)
        e, n = f.to_local(lat, lon)
        assert math.hypot(e - de, n - dn) < tol


def test_linearised_inverse_matches_exact_over_a_long_drive():
    f = LocalFrame(BANDUNG)
    rng = np.random.default_rng(4)
    path = np.cumsum(rng.normal(0, 2.0, (5000, 2)), axis=0)  # a few km of wandering
    worst = 0.0
    for e, n in path:
        a = f.to_geodetic(float(e), float(n))
        b = f.to_geodetic_exact(float(e), float(n))
        worst = max(worst, abs(a[0] - b[0]), abs(a[1] - b[1]))
    assert worst < 1e-10  # the pose JSON carries 1e-9°
