import numpy as np

from hier_intent.dynamics import DubinsState, step
from hier_intent.model import AircraftLimits

L = AircraftLimits()


def test_random_commands_never_break_table_a1():
    rng = np.random.default_rng(7)
    n, dt = 200, 0.2
    s = DubinsState.create(rng.uniform(-1e4, 1e4, n), rng.uniform(-1e4, 1e4, n), rng.uniform(100, 1500, n),
                           rng.uniform(L.v_min, L.v_max, n), rng.uniform(0, 2 * np.pi, n))
    for _ in range(2000):
        prev = s
        s = step(s, rng.normal(0, 3, n), rng.normal(0, 0.5, n), rng.normal(0, 10, n), dt, L,
                 wind_east=5.0, wind_north=-3.0)
        air = ~s.on_ground & ~prev.on_ground
        assert np.all(s.airspeed[air] >= L.v_min - 1e-9) and np.all(s.airspeed <= L.v_max + 1e-9)
        assert np.all(np.abs(s.airspeed - prev.airspeed) <= L.accel_ground * dt + 1e-9)
        assert np.all(np.abs(s.airspeed[air] - prev.airspeed[air]) <= L.accel_air * dt + 1e-9)
        assert np.all(s.vertical_speed <= L.climb_max + 1e-9) and np.all(s.vertical_speed >= -L.descent_max - 1e-9)
        assert np.all(np.abs(s.turn_rate) <= L.turn_rate_max + 1e-9)
        assert np.all(np.abs(s.turn_rate[air] - prev.turn_rate[air]) <= L.turn_accel_max * dt + 1e-9)
        assert np.all(np.abs(s.vertical_speed[air] - prev.vertical_speed[air]) <= L.vert_accel_max * dt + 1e-9)
        assert np.all(s.alt >= 0.0)


def test_wind_drifts_ground_track():
    s = DubinsState.create(0.0, 0.0, 300.0, 50.0, 0.0)  # heading north
    for _ in range(100):
        s = step(s, 0.0, 0.0, 0.0, 0.1, L, wind_east=5.0, wind_north=0.0)
    assert s.north[0] == np.float64(s.north[0]) and abs(s.north[0] - 500.0) < 1e-6
    assert abs(s.east[0] - 50.0) < 1e-6
    assert abs(s.heading[0]) < 1e-12  # heading unchanged: ground track != heading


def test_no_vertical_motion_on_ground_below_takeoff_speed():
    s = DubinsState.create(0.0, 0.0, 0.0, 10.0, np.pi / 2, on_ground=True)
    s = step(s, 1.0, 0.0, 3.0, 0.5, L)
    assert s.on_ground[0] and s.alt[0] == 0.0 and s.vertical_speed[0] == 0.0
