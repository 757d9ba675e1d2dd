import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hier_intent import units as u


def test_constants():
    assert u.ft_to_m(1000) == pytest.approx(304.8)
    assert u.kt_to_mps(100) == pytest.approx(51.4444, rel=1e-5)
    assert u.fpm_to_mps(500) == pytest.approx(2.54)
    assert u.NM == 1852.0


@given(st.floats(-1e5, 1e5, allow_nan=False))
def test_round_trips(x):
    for f, g in [(u.ft_to_m, u.m_to_ft), (u.kt_to_mps, u.mps_to_kt), (u.fpm_to_mps, u.mps_to_fpm),
                 (u.deg_to_rad, u.rad_to_deg)]:
        assert g(f(x)) == pytest.approx(x, rel=1e-12, abs=1e-9)


def test_heading_convention_clockwise_from_north():
    assert u.heading_from_velocity(0.0, 1.0) == pytest.approx(0.0)
    assert u.heading_from_velocity(1.0, 0.0) == pytest.approx(np.pi / 2)
    assert u.heading_from_velocity(0.0, -1.0) == pytest.approx(np.pi)
    assert u.heading_from_velocity(-1.0, 0.0) == pytest.approx(3 * np.pi / 2)
    ve, vn = u.velocity_from_heading(10.0, u.deg_to_rad(90.0))
    assert (ve, vn) == (pytest.approx(10.0), pytest.approx(0.0, abs=1e-12))


@given(st.floats(-50, 50, allow_nan=False), st.floats(-50, 50, allow_nan=False))
def test_heading_velocity_round_trip(ve, vn):
    speed = np.hypot(ve, vn)
    if speed < 1e-6:
        return
    e, n = u.velocity_from_heading(speed, u.heading_from_velocity(ve, vn))
    assert e == pytest.approx(ve, abs=1e-9) and n == pytest.approx(vn, abs=1e-9)


def test_wrap():
    a = np.array([-7.0, -np.pi, 0.0, np.pi, 7.0])
    w = u.wrap_pi(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert np.all((u.wrap_2pi(a) >= 0) & (u.wrap_2pi(a) < 2 * np.pi))


@settings(max_examples=50)
@given(st.floats(-20000, 20000), st.floats(-20000, 20000), st.floats(-100, 3000))
def test_enu_geodetic_round_trip(e, n, up):
    frame = u.LocalFrame(40.776589, -79.951020, 380.0)
    lat, lon, h = frame.to_geodetic(e, n, up)
    e2, n2, u2 = frame.to_enu(lat, lon, h)
    assert np.allclose([e2, n2, u2], [e, n, up], atol=1e-6)


def test_enu_known_distance():
    # 1 arc-minute of latitude is about one nautical mile (1,852 m; WGS-84 gives ~1,853 m at 40° N).
    frame = u.LocalFrame(40.0, -80.0, 0.0)
    e, n, _ = frame.to_enu(40.0 + 1 / 60, -80.0, 0.0)
    assert abs(float(e)) < 1e-6
    assert float(n) == pytest.approx(1852.0, rel=2e-3)
