"""Tests of the airport-operations simulator: guidance, operations database, data-set orchestration."""

import json
import time
from collections import Counter

import numpy as np
import pytest

import hier_intent.simulator.guidance as guidance
from hier_intent.airports import load_airport
from hier_intent.dynamics import DubinsState, step
from hier_intent.model import (CD_VERTICAL_SPEED_THRESHOLD, CT_TURN_RATE_THRESHOLD, AircraftLimits,
                               Behavior)
from hier_intent.simulator import (APPROACH_ENDS, ARRIVALS, BEHAVIORS, DEPARTURES, GuidanceSettings,
                                   OperationMix, build_plan, fly_plans, sample_sequence, simulate_dataset,
                                   simulate_operations, touchdown_checks, truth_frame, validate_sequence)
from hier_intent.simulator.guidance import (LIMIT_STAT_KEYS, flare_vertical_speed, pure_pursuit_turn_rate,
                                            touchdown_sink_rate)
from hier_intent.simulator.operations import RUNWAY_WIDTH_M, arrival_start_range, runway_coordinates
from hier_intent.simulator.traffic import THESIS_L1_M, traffic_settings
from hier_intent.units import DEG, FT, wrap_pi

SEED = 20140602
L = AircraftLimits()
S = GuidanceSettings()
EPS = 1e-9

#: One explicit chain per behavior family so that every behavior is flown at least once.
COVERAGE = [
    ("entry45", "full_stop"),
    ("left_base", "touch_and_go", "circuit", "full_stop"),
    ("right_base", "missed_approach", "circuit", "full_stop"),
    ("straight_in", "touch_and_go", "depart_straight"),
    ("teardrop", "full_stop"),
    ("right_pattern", "touch_and_go", "circuit", "missed_approach", "depart_downwind"),
    ("takeoff", "depart_left"),
    ("takeoff", "depart_right"),
    ("takeoff", "depart_downwind"),
    ("takeoff", "depart_straight"),
    ("takeoff", "circuit", "touch_and_go", "circuit", "full_stop"),
]


@pytest.fixture(scope="module")
def thesis():
    return load_airport("thesis")


@pytest.fixture(scope="module")
def ops(thesis):
    return simulate_operations(thesis, 100, np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def coverage(thesis):
    return simulate_operations(thesis, len(COVERAGE), np.random.default_rng(SEED + 1), sequences=COVERAGE)


# --------------------------------------------------------------------------- property checks


def _check_limits_stats(trs):
    """The integrator's sub-step limit maxima against table A.1."""
    bound = {"airspeed_max": L.v_max, "accel_max_air": L.accel_air, "accel_max_ground": L.accel_ground,
             "climb_max": L.climb_max, "descent_max": L.descent_max, "vert_accel_max": L.vert_accel_max,
             "turn_rate_max": L.turn_rate_max, "turn_accel_max": L.turn_accel_max,
             "vertical_speed_on_ground_slow": 0.0}
    assert set(bound) | {"airspeed_min_air"} == set(LIMIT_STAT_KEYS)
    for tr in trs:
        m = tr.extra["limit_max"]
        assert m["airspeed_min_air"] >= L.v_min - EPS, tr.flight_id
        for k, b in bound.items():
            assert m[k] <= b + EPS, (tr.flight_id, k, m[k], b)


def _check_limits_truth(trs):
    """Table A.1 from the recorded 1 s truth alone (rates bounded by limit × 1 s)."""
    T = 1.0
    for tr in trs:
        assert np.allclose(np.diff(tr.t), T)
        air = ~tr.on_ground
        assert np.all(tr.airspeed <= L.v_max + EPS) and np.all(tr.airspeed[air] >= L.v_min - EPS)
        assert np.all(tr.v_up <= L.climb_max + EPS) and np.all(tr.v_up >= -L.descent_max - EPS)
        assert np.all(np.abs(tr.turn_rate) <= L.turn_rate_max + EPS)
        assert np.all(tr.v_up[tr.on_ground] == 0.0) and np.all(tr.alt >= 0.0)
        both_air = air[1:] & air[:-1]
        dv = np.abs(np.diff(tr.airspeed))
        assert np.all(dv[both_air] <= L.accel_air * T + EPS)
        assert np.all(dv <= L.accel_ground * T + EPS)
        assert np.all(np.abs(np.diff(tr.v_up)) <= L.vert_accel_max * T + EPS)
        assert np.all(np.abs(np.diff(tr.turn_rate)) <= L.turn_accel_max * T + EPS)


def _expected_touchdowns(tr):
    return sum(b in ("full_stop", "touch_and_go") for b in tr.extra["behaviors"])


def _check_landings(trs, airport, into_wind=True):
    n_td = 0
    for tr in trs:
        end = airport.runway_end(tr.runway)
        if into_wind:
            assert airport.runway_for_wind(*tr.wind).name == tr.runway, tr.flight_id
        checks = touchdown_checks(tr, airport)
        assert len(checks) == _expected_touchdowns(tr), (tr.flight_id, tr.operation, len(checks))
        for c in checks:
            n_td += 1
            assert c["on_runway"] and c["in_touchdown_zone"], (tr.flight_id, c)
            assert c["into_wind"] == into_wind or not into_wind
            # Flare: contact sink small enough that zeroing it respects |z̈| ≤ z̈max.
            assert 0.0 <= c["sink_mps"] <= L.vert_accel_max * S.dt + EPS, (tr.flight_id, c)
            assert abs(c["turn_rate"]) < 2.0 * DEG
        for lo in tr.extra["liftoffs"]:
            a, x = runway_coordinates(end, [lo["east"]], [lo["north"]])
            assert 0.0 <= a[0] <= end.length and abs(x[0]) <= 0.5 * RUNWAY_WIDTH_M, (tr.flight_id, lo)
            assert lo["airspeed"] >= L.v_takeoff - EPS
        if tr.extra["behaviors"][-1] == "full_stop":
            a, x = runway_coordinates(end, tr.east[-1:], tr.north[-1:])
            assert tr.on_ground[-1] and tr.airspeed[-1] == 0.0, tr.flight_id
            assert 0.0 <= a[0] <= end.length and abs(x[0]) <= 0.5 * RUNWAY_WIDTH_M
            assert tr.goal == tr.runway
        else:
            assert tr.goal is None
            assert not tr.on_ground[-1]
            assert np.hypot(tr.east[-1], tr.north[-1]) > airport.airspace_radius_m - 100.0
        assert not tr.extra["truncated"]
    return n_td


def _check_labels(trs, airport):
    ids = [tr.flight_id for tr in trs]
    assert len(set(ids)) == len(ids)
    for tr in trs:
        assert tr.behavior is Behavior.COMPLYING
        assert tr.operation == "+".join(tr.extra["behaviors"])
        validate_sequence(tr.extra["behaviors"])
        first = tr.extra["behaviors"][0]
        if first == "takeoff":
            assert tr.on_ground[0] and tr.airspeed[0] == 0.0
        else:  # arrivals: airborne, at or above pattern altitude, a few NM out
            assert not tr.on_ground[0] and tr.alt[0] >= airport.pattern_altitude_m - EPS
            lo, hi = arrival_start_range(airport)
            assert lo - 2.0 * RUNWAY_WIDTH_M <= np.hypot(tr.east[0], tr.north[0]) <= hi + airport.runway_ends[0].length


def test_limits_never_exceeded(ops):
    _check_limits_stats(ops)
    _check_limits_truth(ops)


def test_limits_at_every_substep(thesis, monkeypatch):
    """Independent check: wrap dynamics.step and test every sub-step transition it produces."""
    worst = Counter()

    def checked_step(s, a, tr, vs, dt, limits, we, wn, h):
        new = step(s, a, tr, vs, dt, limits, we, wn, h)
        air = ~s.on_ground & ~new.on_ground
        worst["dv_air"] = max(worst["dv_air"], np.max(np.abs(new.airspeed - s.airspeed)[air] / dt, initial=0))
        worst["dv"] = max(worst["dv"], np.max(np.abs(new.airspeed - s.airspeed) / dt))
        worst["dvs"] = max(worst["dvs"], np.max(np.abs(new.vertical_speed - s.vertical_speed) / dt))
        worst["dtr"] = max(worst["dtr"], np.max(np.abs(new.turn_rate - s.turn_rate) / dt))
        worst["vmin_air"] = min(worst.get("vmin_air", np.inf), np.min(new.airspeed[~new.on_ground], initial=np.inf))
        return new

    monkeypatch.setattr(guidance, "step", checked_step)
    rng = np.random.default_rng(SEED + 2)
    plans = [build_plan(thesis, seq, rng, flight_id=f"ops-{k:04d}") for k, seq in enumerate(COVERAGE)]
    trs = fly_plans(plans, airspace_radius_m=thesis.airspace_radius_m)
    assert sum(len(t.extra["touchdowns"]) for t in trs) >= 8
    assert worst["dv_air"] <= L.accel_air + EPS
    assert worst["dv"] <= L.accel_ground + EPS
    assert worst["dvs"] <= L.vert_accel_max + EPS
    assert worst["dtr"] <= L.turn_accel_max + EPS
    assert worst["vmin_air"] >= L.v_min - EPS


def test_landings_on_runway_in_use_into_wind(ops, thesis):
    n = _check_landings(ops, thesis)
    assert n >= 60
    assert len({tr.runway for tr in ops}) == 2  # winds from both sides use both ends


@pytest.mark.parametrize("name", ["KBTP", "YJLC"])
def test_landings_other_airports(name):
    ap = load_airport(name)
    trs = simulate_operations(ap, 25, np.random.default_rng(SEED + 3))
    _check_limits_stats(trs)
    assert _check_landings(trs, ap) >= 10


def test_given_runway_is_used_even_downwind(thesis):
    # Wind from the west (blowing east): into-wind is 27; force 09 (a tailwind landing).
    trs = simulate_operations(thesis, 3, np.random.default_rng(SEED + 4), wind=(4.0, 0.0), runway="09",
                              sequences=[("entry45", "full_stop"), ("takeoff", "depart_straight"),
                                         ("straight_in", "full_stop")])
    assert thesis.runway_for_wind(4.0, 0.0).name == "27"
    assert all(tr.runway == "09" for tr in trs)
    _check_landings(trs, thesis, into_wind=False)


def test_labels_and_goals(ops, coverage, thesis):
    _check_labels(ops, thesis)
    _check_labels(coverage, thesis)
    goals = Counter(tr.goal for tr in ops)
    assert goals[None] > 0 and sum(v for k, v in goals.items() if k is not None) > 0


def test_every_behavior_exercised(ops, coverage, thesis):
    flown = Counter(b for tr in coverage for b in tr.extra["behaviors"])
    assert set(flown) == set(BEHAVIORS)
    sampled = Counter(b for tr in ops for b in tr.extra["behaviors"])
    assert set(sampled) == set(BEHAVIORS), set(BEHAVIORS) - set(sampled)
    _check_landings(coverage, thesis)
    _check_limits_stats(coverage)


def _by(coverage, seq):
    return coverage[COVERAGE.index(seq)]


def _local(tr, thesis, side_of_published=True):
    end = thesis.runway_end(tr.runway)
    a, x = runway_coordinates(end, tr.east, tr.north)
    side = 1.0 if end.pattern_side == "right" else -1.0  # +: toward the published pattern side
    return end, a, side * x


def test_behavior_geometry(coverage, thesis):
    pa = thesis.pattern_altitude_m
    # Teardrop: overflies the runway above pattern altitude before joining the pattern.
    tr = _by(coverage, ("teardrop", "full_stop"))
    end, a, y = _local(tr, thesis)
    over = (np.abs(y) < 300.0) & (a > 0) & (a < end.length) & ~tr.on_ground
    assert over.any() and tr.alt[over].max() > pa + 300.0 * FT
    # Right pattern: the downwind (at pattern altitude, abeam the runway) is on the other side.
    for seq, sign in ((("right_pattern", "touch_and_go", "circuit", "missed_approach", "depart_downwind"), -1.0),
                      (("entry45", "full_stop"), 1.0)):
        tr = _by(coverage, seq)
        end, a, y = _local(tr, thesis)
        downwind = (a > 0) & (a < end.length) & (np.abs(tr.alt - pa) < 100.0 * FT) & (np.abs(y) > 500.0)
        assert downwind.sum() > 10 and np.all(np.sign(y[downwind]) == sign), seq
    # Base entries from the pattern side / the other side, straight-in from the extended final.
    for seq, sign in ((("left_base", "touch_and_go", "circuit", "full_stop"), 1.0),
                      (("right_base", "missed_approach", "circuit", "full_stop"), -1.0)):
        tr = _by(coverage, seq)
        end, a, y = _local(tr, thesis)
        k = np.argmax(a > -0.9 * thesis.pattern_offset_m)  # before turning final the first time
        assert np.sign(np.median(y[max(k - 40, 0):max(k - 20, 1)])) == sign, seq
    tr = _by(coverage, ("straight_in", "touch_and_go", "depart_straight"))
    end, a, y = _local(tr, thesis)
    k_td = int(tr.extra["touchdowns"][0]["t"])
    assert np.all(np.abs(wrap_pi(tr.heading[k_td - 60:k_td] - end.heading)) < 25.0 * DEG)
    # Missed approach: descends low over the runway, never touches, climbs away.
    tr = _by(coverage, ("right_base", "missed_approach", "circuit", "full_stop"))
    end, a, y = _local(tr, thesis)
    first_td = tr.extra["touchdowns"][0]["t"]
    k = tr.t < first_td
    low = k & (a > -200.0) & (a < end.length)
    assert low.any() and 0.0 < tr.alt[low].min() < 300.0 * FT
    # Touch-and-go: a touchdown followed by a lift-off a few seconds later.
    tr = _by(coverage, ("left_base", "touch_and_go", "circuit", "full_stop"))
    td, lo = tr.extra["touchdowns"][0]["t"], tr.extra["liftoffs"][0]["t"]
    assert 0.0 < lo - td < 40.0
    # Departures: leave the airspace on runway heading, 45° left, 45° right, or out of the downwind.
    for seq, rel in ((("takeoff", "depart_straight"), 0.0), (("takeoff", "depart_left"), -45.0),
                     (("takeoff", "depart_right"), 45.0)):
        tr = _by(coverage, seq)
        end = thesis.runway_end(tr.runway)
        track = np.arctan2(tr.v_east[-30:], tr.v_north[-30:])
        assert np.all(np.abs(wrap_pi(track - end.heading - rel * DEG)) < 15.0 * DEG), seq
    tr = _by(coverage, ("takeoff", "depart_downwind"))
    end = thesis.runway_end(tr.runway)
    track = np.arctan2(tr.v_east[-30:], tr.v_north[-30:])
    out = np.arctan2(*(-end.direction + end.pattern_normal))
    assert np.all(np.abs(wrap_pi(track - out)) < 20.0 * DEG)


def test_wind_makes_track_differ_from_heading(thesis):
    tr = simulate_operations(thesis, 1, np.random.default_rng(SEED + 5), wind=(0.0, 8.0),
                             sequences=[("entry45", "full_stop")])[0]
    air = tr.alt > 50.0
    track = np.arctan2(tr.v_east, tr.v_north)
    crab = np.abs(wrap_pi(track - tr.heading))[air]
    assert np.median(crab) > 3.0 * DEG  # 8 m/s wind at 40–60 m/s airspeed: crab of 5–11°
    gs = np.hypot(tr.v_east, tr.v_north)
    assert np.max(np.abs(gs - tr.airspeed)[air]) > 5.0


def test_determinism(thesis):
    a = truth_frame(simulate_operations(thesis, 6, np.random.default_rng(SEED)))
    b = truth_frame(simulate_operations(thesis, 6, np.random.default_rng(SEED)))
    c = truth_frame(simulate_operations(thesis, 6, np.random.default_rng(SEED + 1)))
    assert a.equals(b)
    assert not a.equals(c)


def test_modes_labelled_by_rule(ops):
    truth = truth_frame(ops)
    ct = np.abs(truth["turn_rate_radps"].to_numpy()) > CT_TURN_RATE_THRESHOLD
    cd = np.abs(truth["v_up_mps"].to_numpy()) > CD_VERTICAL_SPEED_THRESHOLD
    assert np.array_equal(truth["mode_h"].to_numpy() == "CT", ct)
    assert np.array_equal(truth["mode_v"].to_numpy() == "CD", cd)
    # Airport operations turn and climb/descend a fair share of the time, not always.
    assert 0.1 < ct.mean() < 0.6 and 0.2 < cd.mean() < 0.8
    assert (truth["behavior"] == "complying").all()
    assert set(truth["goal"]) <= {"none", "09", "27"}


def test_sequence_grammar():
    rng = np.random.default_rng(SEED)
    seqs = [sample_sequence(rng) for _ in range(400)]
    for s in seqs:
        assert validate_sequence(s) == s
        assert s.count("circuit") <= OperationMix().max_circuits
    firsts = Counter(s[0] for s in seqs)
    assert set(firsts) == set(ARRIVALS) | {"takeoff"}
    assert set(b for s in seqs for b in s) == set(BEHAVIORS)
    for bad in [(), ("full_stop",), ("entry45",), ("entry45", "circuit", "full_stop"),
                ("takeoff", "full_stop"), ("entry45", "full_stop", "circuit"), ("takeoff", "fly_away"),
                ("straight_in", "touch_and_go")]:
        with pytest.raises(ValueError):
            validate_sequence(bad)
    assert set(APPROACH_ENDS) | set(DEPARTURES) < set(BEHAVIORS)


def test_operation_mix_validation():
    with pytest.raises(ValueError):
        OperationMix(arrival_weights=(1.0, 0.0))
    with pytest.raises(ValueError):
        OperationMix(p_departure=1.5)


def test_flare_profile_respects_vertical_acceleration():
    h = np.linspace(0.0, 40.0, 4001)
    prof = flare_vertical_speed(h, S, L)
    c = touchdown_sink_rate(S, L)
    assert prof[0] == pytest.approx(-c)
    assert c < L.vert_accel_max * S.dt
    # Along the profile, dż/dt = (dż/dh) ż ≤ 2 a_f + c / τ_f < z̈max (at the branch crossover).
    dzdh = np.gradient(prof, h)
    bound = 2.0 * S.flare_decel + c / S.flare_tau
    assert bound < L.vert_accel_max
    assert np.max(np.abs(dzdh * prof)) <= bound * 1.001
    assert np.max(np.abs(dzdh * prof)) > 0.95 * bound


def test_pure_pursuit_converges_to_line():
    # Aircraft 200 m right of a northbound line x = 0, heading north: the L1 law brings it on.
    s = DubinsState.create(200.0, 0.0, 300.0, 40.0, 0.0)
    l1 = 20.0 * 40.0
    for _ in range(int(200 / S.dt)):
        ref = np.array([0.0, s.north[0] + np.sqrt(max(l1**2 - s.east[0] ** 2, 0.0))])
        eta = wrap_pi(np.arctan2(ref[0] - s.east, ref[1] - s.north) - s.heading)
        s = step(s, 0.0, pure_pursuit_turn_rate(s.airspeed, eta, l1), 0.0, S.dt, L)
    assert abs(s.east[0]) < 2.0 and abs(wrap_pi(s.heading[0])) < 1.0 * DEG
    assert pure_pursuit_turn_rate(40.0, np.pi * 0.99, 800.0) == pytest.approx(2 * 40.0 / 800.0)


def test_guidance_settings_validation():
    with pytest.raises(ValueError):
        GuidanceSettings(dt=0.3)  # not a divisor of 1 s
    with pytest.raises(ValueError):
        GuidanceSettings(dt=2.0)


def test_plan_validation(thesis):
    with pytest.raises(ValueError):
        build_plan(thesis, ("entry45",), np.random.default_rng(0))
    with pytest.raises(KeyError):
        build_plan(thesis, ("entry45", "full_stop"), np.random.default_rng(0), runway="18")
    p = build_plan(thesis, ("takeoff", "depart_left"), np.random.default_rng(0))
    with pytest.raises(ValueError):
        fly_plans([p, p])  # duplicate flight ids


def test_simulate_dataset(thesis):
    ds = simulate_dataset(thesis, 4, 3, np.random.default_rng(SEED))
    ids = ds.reports["flight_id"].unique()
    assert len(ids) == 7 and sum(i.startswith("ops-") for i in ids) == 4 and sum(i.startswith("rnd-") for i in ids) == 3
    assert list(ds.reports.columns[:7]) == ["flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]
    assert len(ds.reports) == len(ds.truth) == ds.meta["n_reports"]
    assert (ds.reports["flight_id"].to_numpy() == ds.truth["flight_id"].to_numpy()).all()
    beh = ds.truth.groupby("flight_id")["behavior"].first()
    assert all(beh[i] == ("complying" if i.startswith("ops-") else "non-complying") for i in ids)
    m = ds.meta
    assert m["airport"] == "thesis" and m["n_ops"] == 4 and m["n_random"] == 3 and m["n_flights"] == 7
    assert m["error_model"]["nacp"] == 9 and "package_version" in m and m["truncated_flights"] == []
    json.dumps(m)
    # Reports are the truth seen through the error model: errors of the order of table 3.1.
    err = np.hypot(ds.reports["east_m"] - ds.truth["east_m"], ds.reports["north_m"] - ds.truth["north_m"])
    assert 1.0 < np.median(err) < 60.0
    ds2 = simulate_dataset(thesis, 4, 3, np.random.default_rng(SEED), traffic="windy")
    assert ds.reports.equals(ds2.reports) and ds.truth.equals(ds2.truth)
    # the keyword defaults and traffic="windy" reproduce the earlier default traffic bit for bit
    # (digests of the simulator's output at this seed before the named traffics existed)
    assert _digest(ds2.reports) == WINDY_REPORTS_SHA256 and _digest(ds2.truth) == WINDY_TRUTH_SHA256
    assert ds2.meta["traffic"] == "windy" and ds.meta["traffic"] is None
    with pytest.raises(ValueError):
        simulate_dataset(thesis, -1, 0, np.random.default_rng(0))


#: SHA-256 of the numeric columns of ``simulate_dataset(thesis, 4, 3, default_rng(SEED))`` as
#: simulated before the ``thesis`` traffic existed (the ``windy`` traffic must stay bit-identical).
WINDY_REPORTS_SHA256 = "aae5c3e79ff95a5fca75efbba128e494bc8a6180ddc9022674369190f2436d19"
WINDY_TRUTH_SHA256 = "9e69c949761112c66cd284ccc032da89c137a3ea16d99bbec20c9c1b64c6f115"


def _digest(frame):
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(frame.select_dtypes("number").to_numpy(float)).tobytes()).hexdigest()


def test_thesis_traffic(thesis):
    """Appendix A as written: runway 09, left traffic, no wind, one pilot, a constant look-ahead;
    flights of one chain differ only in where their waypoints lie."""
    tr = traffic_settings("thesis", thesis)
    assert tr.runway == "09" and tr.wind == (0.0, 0.0) and tr.settings.l1_distance_m == THESIS_L1_M
    assert tr.displacement.offset_log_sd == 0.0 and tr.displacement.pattern_altitude_sd_m == 0.0
    kw = dict(displacement=tr.displacement, pilot_model=tr.pilot_model, wind=tr.wind, runway=tr.runway)
    seq = ("entry45", "touch_and_go", "circuit", "full_stop")
    a = build_plan(thesis, seq, np.random.default_rng(1), **kw)
    b = build_plan(thesis, seq, np.random.default_rng(2), **kw)
    assert np.array_equal(a.speeds, b.speeds) and a.l1_time_s == b.l1_time_s and a.extra["pilot"] == b.extra["pilot"]
    assert a.wind == b.wind == (0.0, 0.0) and a.runway == b.runway == "09" and a.extra["pattern_side"] == "left"
    assert not np.allclose(a.waypoints, b.waypoints)
    ds = simulate_dataset(thesis, 8, 0, np.random.default_rng(SEED + 9), traffic="thesis")
    assert set(ds.meta["runways_in_use"]) == {"09"} and ds.meta["traffic"] == "thesis"
    assert ds.meta["simulator"]["guidance"]["l1_distance_m"] == THESIS_L1_M
    trs = ds.trajectories
    assert all(t.wind == (0.0, 0.0) for t in trs)
    _check_limits_stats(trs)
    _check_landings(trs, thesis, into_wind=False)
    with pytest.raises(ValueError, match="unknown traffic"):
        traffic_settings("calm", thesis)
    with pytest.raises(ValueError, match="l1_distance_m"):
        GuidanceSettings(l1_distance_m=10.0)


def test_constant_lookahead_distance():
    """With ``l1_distance_m`` the commanded turn rate toward a point abeam is 2 V / L1 whatever the pilot's T_L1."""
    plan = lambda T: guidance.FlightPlan(  # noqa: E731
        flight_id="x", waypoints=np.array([[0.0, 0.0, 300.0], [0.0, 20000.0, 300.0]]), speeds=np.array([50.0, 50.0]),
        ground=np.array([False, False]), start_heading=np.pi / 2, start_airspeed=50.0, start_on_ground=False,
        wind=(0.0, 0.0), l1_time_s=T, touchdown_speed=28.0, taxi_speed=5.0, brake_decel=1.0, takeoff_climb_rate=3.0)
    def rate(T, settings):
        st = DubinsState.create(np.zeros(1), np.zeros(1), np.full(1, 300.0), np.full(1, 50.0), np.full(1, np.pi / 2))
        _, tr_cmd, _, _ = guidance._commands(st, guidance._Batch([plan(T)]), settings, L)
        return float(tr_cmd[0])

    S1 = GuidanceSettings(l1_distance_m=900.0)
    assert rate(18.0, S1) == rate(26.0, S1) == pytest.approx(-2.0 * 50.0 / 900.0)
    assert rate(18.0, S) == pytest.approx(-2.0 / 18.0) and rate(26.0, S) == pytest.approx(-2.0 / 26.0)


@pytest.mark.slow
def test_many_flights_all_properties():
    """A few hundred flights per airport: limits, landings, labels, behaviors, timing."""
    for k, name in enumerate(("thesis", "KBTP", "YJLC")):
        ap = load_airport(name)
        t0 = time.perf_counter()
        trs = simulate_operations(ap, 500, np.random.default_rng(SEED + 10 + k))
        assert time.perf_counter() - t0 < 60.0
        _check_limits_stats(trs)
        _check_limits_truth(trs)
        _check_labels(trs, ap)
        assert _check_landings(trs, ap) > 350
        assert set(b for tr in trs for b in tr.extra["behaviors"]) == set(BEHAVIORS)


@pytest.mark.slow
def test_dataset_50_50_under_a_minute(thesis):
    t0 = time.perf_counter()
    ds = simulate_dataset(thesis, 50, 50, np.random.default_rng(SEED))
    assert time.perf_counter() - t0 < 60.0
    assert ds.meta["n_flights"] == 100
