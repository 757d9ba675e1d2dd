"""Closed-form trajectory generation (thesis §5.4.2) and the propagation baselines (§5.4.1)."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.model import HorizontalMode, NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.units import DEG
from hier_intent.inference.baselines import mode_only, state_only
from hier_intent.inference.matching import Kinematics, ModelArrays
from hier_intent.inference.search import SearchParams, search_paths, uninformed_search
from hier_intent.inference.trajectory import TrajectoryParams, build_trajectories, combine_paths, turn_to

STD = 3.0 * DEG


def chain_model(points, sd_h=100.0, sd_v=10.0, kinds=None):
    """States at ``points`` (k, 3) in a chain 0 → 1 → … → k−1 (last absorbing)."""
    pts = np.asarray(points, float)
    k = len(pts)
    kinds = kinds or [TCPKind.TURN_START] * k
    states = [NavigationState(i, kinds[i], pts[i], sd_h ** 2, sd_v ** 2, f"s{i}") for i in range(k)]
    P = np.zeros((k, k))
    for i in range(k - 1):
        P[i, i + 1] = 1.0
    P[k - 1, k - 1] = 1.0
    return NavigationModel(states, sp.csr_array(P), np.full(k, 1.0 / k), sp.identity(k, format="csr"), "thesis")


def kin_of(pos, vel, turn_rate=0.0, mode_h=HorizontalMode.CV, mode_v=0):
    pos = np.atleast_2d(np.asarray(pos, float))
    vel = np.atleast_2d(np.asarray(vel, float))
    n = len(pos)
    V = np.hypot(vel[:, 0], vel[:, 1])
    return Kinematics(pos, vel, V, np.arctan2(vel[:, 0], vel[:, 1]) % (2 * np.pi), np.full(n, float(turn_rate)),
                      np.arctan2(vel[:, 2], V), np.full(n, int(mode_h), np.int8), np.full(n, int(mode_v), np.int8))


def one_path(model, kin, first=0):
    ma = ModelArrays.from_model(model)
    p1 = np.zeros((len(kin), model.n_states))
    p1[:, first] = 1.0
    ps = uninformed_search(ma, p1, kin.position, TrajectoryParams().speed(kin.speed),
                           SearchParams(p_min=0.5, t_max=1e5))
    return ma, ps, build_trajectories(ma, ps, kin)


# ---------------------------------------------------------------- single-leg geometry
def test_turn_to_radius_tangency_and_end_point():
    V = 40.0
    A = np.array([[0.0, 0.0]])
    B = np.array([[3000.0, 2000.0]])  # ahead-right, outside the circle
    leg = turn_to(A, np.array([0.0]), B, np.array([STD]), np.array([V]), 6 * DEG)
    assert leg["sigma"][0] == 1.0 and leg["feasible"][0] and not leg["raised"][0]
    r = leg["r"][0]
    assert r == pytest.approx(V / STD)  # eq. 5.39
    c, T = leg["c"][0], leg["T"][0]
    assert np.linalg.norm(A[0] - c) == pytest.approx(r)
    assert np.linalg.norm(T - c) == pytest.approx(r)
    # tangent: the straight leg T→B is perpendicular to the radius at T and has heading ψ_T
    tb = B[0] - T
    assert abs(np.dot(tb, T - c)) < 1e-6 * np.linalg.norm(tb) * r
    assert np.arctan2(tb[0], tb[1]) % (2 * np.pi) == pytest.approx(leg["psi_T"][0])
    # times: arc r θ1 / V and straight |T B| / V (eqs. 5.43–5.45)
    assert leg["tau_s"][0] == pytest.approx(np.linalg.norm(tb) / V)
    assert leg["tau_a"][0] * leg["omega"][0] * r == pytest.approx(r * (leg["psi_T"][0] - 0.0))


def test_turn_direction_follows_relative_bearing():
    V = np.full(2, 40.0)
    A = np.zeros((2, 2))
    B = np.array([[-2000.0, 500.0], [2000.0, -500.0]])  # left-behind, right-behind of a north heading
    leg = turn_to(A, np.zeros(2), B, np.full(2, STD), V, 6 * DEG)
    assert leg["sigma"].tolist() == [-1.0, 1.0]


def test_raised_turn_rate_inside_circle_and_skip_above_6_deg_s():
    V = 40.0
    r_std = V / STD  # 764 m
    A = np.zeros((2, 2))
    # inside the standard circle: 1 km away 60° right → r' = d / (2 sin Δψ) = 577 m (3.97 °/s)
    d = 1000.0
    B_in = np.array([d * np.sin(60 * DEG), d * np.cos(60 * DEG)])
    # far inside: 100 m away 80° right → needs V / (d / (2 sin 80°)) ≈ 45 °/s
    B_skip = np.array([100 * np.sin(80 * DEG), 100 * np.cos(80 * DEG)])
    leg = turn_to(A, np.zeros(2), np.stack([B_in, B_skip]), np.full(2, STD), np.full(2, V), 6 * DEG)
    assert np.linalg.norm(B_in - (A[0] + [r_std, 0])) < r_std  # really inside
    assert leg["raised"][0] and leg["feasible"][0]
    r_req = d / (2 * np.sin(60 * DEG))
    assert leg["r"][0] == pytest.approx(r_req)
    assert leg["omega"][0] == pytest.approx(V / r_req)
    assert STD < leg["omega"][0] <= 6 * DEG
    assert leg["tau_s"][0] == 0.0
    assert np.allclose(leg["T"][0], B_in)
    assert not leg["feasible"][1]


# ---------------------------------------------------------------- whole paths
SQUARE = [[0.0, 3000.0, 300.0], [3000.0, 3000.0, 300.0], [3000.0, 0.0, 200.0], [0.0, -200.0, 0.0]]


def test_trajectory_starts_at_estimate_passes_through_means_and_is_continuous():
    m = chain_model(SQUARE)
    kin = kin_of([200.0, 0.0, 350.0], [0.0, 40.0, 1.0])  # north at 40 m/s, state 0 200 m left of track
    ma, ps, tr = one_path(m, kin)
    assert ps.length[0] == 4
    p0 = tr.positions([0.0])[0, 0]
    assert np.allclose(p0, kin.position[0])  # t = 0 is the current estimate
    assert not tr.skipped.any()
    # every state's mean is reached at its arrival time (first state: not aligned, course corrected)
    for i in range(4):
        t_i = tr.knot_t[0, i + 1]
        assert np.allclose(tr.positions([t_i])[0, 0], ma.means[i], atol=1e-6)
    # continuity at every segment join and constant speed everywhere
    joins = np.unique(tr.t0[0])
    eps = 1e-4
    before, after = tr.positions(joins - eps)[0], tr.positions(joins + eps)[0]
    assert np.all(np.linalg.norm(before - after, axis=1) < 2 * eps * 60)
    # the last state is absorbing on the ground (z = 0): a full stop, the roll-out V²/(2a) long, then held
    t_stop = tr.end_time[0] + 40.0 / (2.0 * TrajectoryParams().rollout_decel)
    t = np.linspace(0.0, t_stop, 4001)
    P = tr.positions(t)[0]
    v_h = np.hypot(*np.diff(P[:, :2], axis=0).T) / np.diff(t)
    assert np.allclose(v_h, 40.0, rtol=1e-3)
    P_end = tr.positions([t_stop, t_stop + 100.0])[0]
    assert np.allclose(P_end[0], P_end[1])
    d_stop = 40.0 ** 2 / (2 * TrajectoryParams().rollout_decel)
    assert np.linalg.norm(P_end[0, :2] - ma.means[3, :2]) == pytest.approx(d_stop)
    # airborne absorbing state: straight and level at V beyond the last state
    air = [list(p) for p in SQUARE]
    air[3][2] = 300.0
    ma2, ps2, tr2 = one_path(chain_model(air), kin)
    t = np.linspace(tr2.end_time[0], tr2.end_time[0] + 300.0, 301)
    P = tr2.positions(t)[0]
    assert np.allclose(np.hypot(*np.diff(P[:, :2], axis=0).T) / np.diff(t), 40.0, rtol=1e-6)
    assert np.allclose(P[:, 2], 300.0)


def test_turn_radius_equals_v_over_standard_rate_along_path():
    m = chain_model(SQUARE)
    kin = kin_of([200.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    k = 2  # the leg s0 → s1: a 90° right turn at standard rate
    assert tr.sigma[0, k] == 1.0
    assert tr.omega[0, k] == pytest.approx(STD)
    assert tr.r[0, k] == pytest.approx(40.0 / STD)
    ts = tr.t0[0, k] + np.linspace(0, tr.tau_a[0, k], 50)
    P = tr.positions(ts)[0, :, :2]
    assert np.allclose(np.linalg.norm(P - tr.c[0, k], axis=1), 40.0 / STD)
    # heading turns at ψ̇ = 3 °/s: curvature from three points
    a, b, c = P[10], P[25], P[40]
    u, w = b - a, c - a
    R = np.linalg.norm(a - b) * np.linalg.norm(b - c) * np.linalg.norm(a - c) / (
        2 * abs(u[0] * w[1] - u[1] * w[0]))
    assert R == pytest.approx(40.0 / STD, rel=1e-6)


def test_infeasible_state_is_skipped():
    # s1 sits 150 m to the right of s0's exit heading: > 6 °/s needed → skipped, s2 still reached
    pts = [[0.0, 2000.0, 300.0], [150.0, 2060.0, 300.0], [0.0, 6000.0, 300.0]]
    m = chain_model(pts)
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    assert tr.skipped[0].tolist() == [False, True, False]
    t2 = tr.knot_t[0, 3]
    assert np.allclose(tr.positions([t2])[0, 0], ma.means[2], atol=1e-6)
    # the skipped leg takes no time
    assert tr.knot_t[0, 2] == tr.knot_t[0, 1]


def test_vertical_constant_speed_between_states_and_startup_rule():
    m = chain_model(SQUARE)
    kin = kin_of([200.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    # between s1 (300 m) and s2 (200 m): constant vertical speed (eq. 5.50)
    t1, t2 = tr.knot_t[0, 2], tr.knot_t[0, 3]
    z = tr.positions(np.linspace(t1, t2, 11))[0, :, 2]
    assert np.allclose(np.diff(z), (200.0 - 300.0) / 10)
    # start-up: climbing toward a higher first state keeps ż until its altitude is reached
    kin2 = kin_of([200.0, 0.0, 200.0], [0.0, 40.0, 2.0])
    ma, ps, tr2 = one_path(m, kin2)
    assert tr2.reach_t[0] == pytest.approx(50.0)
    z = tr2.positions([10.0, 40.0, 60.0])[0, :, 2]
    assert np.allclose(z, [220.0, 280.0, 300.0])
    # moving away from it (descending toward a higher state): constant rate to arrive on time
    kin3 = kin_of([200.0, 0.0, 200.0], [0.0, 40.0, -2.0])
    ma, ps, tr3 = one_path(m, kin3)
    tf = tr3.knot_t[0, 1]
    assert np.isinf(tr3.reach_t[0])
    assert tr3.positions([0.5 * tf])[0, 0, 2] == pytest.approx(250.0)


def test_startup_ct_toward_keeps_current_turn_rate():
    # turning right at 4 °/s; the first state ahead-right: keep 4 °/s until aligned
    m = chain_model([[3000.0, 3000.0, 300.0], [6000.0, 3000.0, 300.0]])
    rate = 4.0 * DEG
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0], turn_rate=rate, mode_h=HorizontalMode.CT)
    ma, ps, tr = one_path(m, kin)
    assert tr.omega[0, 1] == pytest.approx(rate)
    assert tr.r[0, 1] == pytest.approx(40.0 / rate)
    assert tr.tau_a[0, 0] == 0.0  # no divergence phase
    # mode-only at the start agrees with the intent trajectory during the turn
    t = np.array([1.0, 5.0])
    assert np.allclose(tr.positions(t)[0], mode_only(kin, t)[0], atol=1e-6)


def test_startup_ct_away_keeps_turning_to_divergence_then_corrects():
    m = chain_model([[300.0, 5000.0, 300.0], [300.0, 9000.0, 300.0]])  # slightly right
    rate = -3.0 * DEG  # turning left: away from the state
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0], turn_rate=rate, mode_h=HorizontalMode.CT)
    ma, ps, tr = one_path(m, kin)
    dpsi0 = np.arctan2(300.0, 5000.0)
    assert tr.tau_a[0, 0] == pytest.approx((15 * DEG - dpsi0) / (3 * DEG))
    assert tr.sigma[0, 0] == -1.0
    assert tr.sigma[0, 1] == 1.0  # the course correction turns right
    assert np.allclose(tr.positions([tr.knot_t[0, 1]])[0, 0], ma.means[0], atol=1e-6)


def test_startup_cv_aligned_flies_to_closest_approach():
    m = chain_model([[50.0, 4000.0, 300.0], [3000.0, 8000.0, 300.0]], sd_h=100.0)  # 50 m off track
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    assert tr.tau_s[0, 0] == pytest.approx(4000.0 / 40.0)
    assert np.allclose(tr.reach_point[0, 0, :2], [0.0, 4000.0])
    P = tr.positions([50.0, 100.0])[0]
    assert np.allclose(P[:, :2], [[0.0, 2000.0], [0.0, 4000.0]])
    # vertically the state's altitude is reached at J
    m3 = chain_model([[50.0, 4000.0, 400.0], [3000.0, 8000.0, 400.0]], sd_h=100.0)
    ma, ps, tr3 = one_path(m3, kin)
    assert np.allclose(tr3.positions([50.0, 100.0])[0, :, 2], [350.0, 400.0])


def test_zero_speed_uses_the_minimum_speed():
    m = chain_model(SQUARE)
    kin = kin_of([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    assert tr.V[0] == pytest.approx(TrajectoryParams().min_speed)
    assert np.all(np.isfinite(tr.positions(np.arange(0, 300, 10.0))))


def test_combine_weighted_mean_and_most_likely():
    # two branches from one state: the most likely *first segment* wins, not the path probability
    pts = np.array([[0.0, 2000.0, 300.0], [2000.0, 4000.0, 300.0], [-2000.0, 4000.0, 300.0],
                    [0.0, -3000.0, 300.0]])
    states = [NavigationState(i, TCPKind.TURN_START, pts[i], 1e4, 100.0, f"s{i}") for i in range(4)]
    P = np.zeros((4, 4))
    P[0, 1], P[0, 2] = 0.7, 0.3
    P[1, 1] = P[2, 2] = P[3, 3] = 1.0
    m = NavigationModel(states, sp.csr_array(P), np.full(4, 0.25), sp.identity(4, format="csr"), "thesis")
    ma = ModelArrays.from_model(m)
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    p1 = np.array([[0.6, 0.0, 0.0, 0.4]])
    ps = uninformed_search(ma, p1, kin.position, kin.speed, SearchParams(p_min=0.1, t_max=1e4))
    assert len(ps) == 3
    tr = build_trajectories(ma, ps, kin)
    la = np.array([40.0, 120.0])
    pos = tr.positions(la)
    ts = combine_paths(ps, pos, tr.within_path(la), la)
    w = ps.probability
    assert np.allclose(ts.mean[0], (w[:, None, None] * pos).sum(0) / w.sum())
    # path via s3 has P = 0.4 < 0.42 = P(s0 s1) but its first segment p = 0.4 < 0.6: s0 wins
    best = ts.most_likely_path[0]
    assert ps.states[best, 0] == 0 and ps.states[best, 1] == 1


def test_combine_residual_candidate_weights():
    """The no-intent propagation joins the mean with the residual probability 1 − Σ P(n)
    (uninformed aircraft only); the most likely path is unchanged."""
    pts = np.array([[0.0, 2000.0, 300.0], [2000.0, 4000.0, 300.0], [-2000.0, 4000.0, 300.0],
                    [0.0, -3000.0, 300.0]])
    states = [NavigationState(i, TCPKind.TURN_START, pts[i], 1e4, 100.0, f"s{i}") for i in range(4)]
    P = np.zeros((4, 4))
    P[0, 1], P[0, 2] = 0.7, 0.3
    P[1, 1] = P[2, 2] = P[3, 3] = 1.0
    m = NavigationModel(states, sp.csr_array(P), np.full(4, 0.25), sp.identity(4, format="csr"), "thesis")
    ma = ModelArrays.from_model(m)
    kin = kin_of([[0.0, 0.0, 300.0]] * 2, [[0.0, 40.0, 0.0]] * 2)
    p1 = np.array([[0.6, 0.0, 0.0, 0.4]] * 2)
    ps = uninformed_search(ma, p1, kin.position, kin.speed, SearchParams(p_min=0.2, t_max=1e4))
    w = ps.probability
    assert w.sum() == pytest.approx(2 * (0.42 + 0.4))  # P(s0 s2) = 0.18 < p_min is cut off
    ps.informed = np.array([False, True])
    tr = build_trajectories(ma, ps, kin)
    la = np.array([40.0, 120.0])
    pos = tr.positions(la)
    x0 = mode_only(kin, la)
    ts = combine_paths(ps, pos, tr.within_path(la), la, residual=x0, residual_window_s=None)
    for i in range(2):
        rows = np.arange(ps.offsets[i], ps.offsets[i + 1])
        num = (w[rows, None, None] * pos[rows]).sum(0)
        r = 0.0 if i == 1 else 1.0 - w[rows].sum()
        assert np.allclose(ts.mean[i], (num + r * x0[i]) / (w[rows].sum() + r))
    plain = combine_paths(ps, pos, tr.within_path(la), la)
    np.testing.assert_array_equal(ts.most_likely_path, plain.most_likely_path)
    assert np.allclose(ts.mean[1], plain.mean[1]) and not np.allclose(ts.mean[0], plain.mean[0])
    # the default window (40 s, TrajectoryParams.residual_window_s): the candidate at t ≤ 40 s only
    assert TrajectoryParams().residual_window_s == 40.0
    win = combine_paths(ps, pos, tr.within_path(la), la, residual=x0)
    np.testing.assert_allclose(win.mean[:, 0], ts.mean[:, 0])
    np.testing.assert_allclose(win.mean[:, 1], plain.mean[:, 1])
    assert not np.allclose(win.mean[0, 1], ts.mean[0, 1])
    short = combine_paths(ps, pos, tr.within_path(la), la, residual=x0, residual_window_s=30.0)
    np.testing.assert_allclose(short.mean, plain.mean)
    with pytest.raises(ValueError, match="residual_window_s"):
        TrajectoryParams(residual_window_s=-1.0)


def test_informed_path_rolls_out_at_a_ground_goal():
    """An informed path that ends at its goal on the ground (a runway threshold, not absorbing in
    the chain) stops there after the roll-out; the same path uninformed flies on."""
    pts = [[0.0, 3000.0, 300.0], [3000.0, 3000.0, 150.0], [3000.0, 0.0, 0.0], [0.0, -3000.0, 300.0]]
    kinds = [TCPKind.TURN_START] * 2 + [TCPKind.GOAL, TCPKind.TURN_START]
    states = [NavigationState(i, kinds[i], np.array(pts[i]), 1e4, 100.0, f"s{i}") for i in range(4)]
    P = np.zeros((4, 4))
    P[0, 1] = P[1, 2] = P[2, 3] = 1.0
    P[3, 3] = 1.0
    m = NavigationModel(states, sp.csr_array(P), np.full(4, 0.25), sp.identity(4, format="csr"), "thesis")
    ma = ModelArrays.from_model(m)
    kin = kin_of([[200.0, 0.0, 350.0]] * 2, [[0.0, 40.0, 0.0]] * 2)
    p1 = np.array([[1.0, 0.0, 0.0, 0.0]] * 2)
    ps = search_paths(ma, p1, kin.position, kin.speed, SearchParams(p_min=0.5, t_max=1e4), goal=np.array([2, -1]))
    assert ps.informed.tolist() == [True, False]
    tr = build_trajectories(ma, ps, kin)
    r_inf, r_uni = ps.offsets[0], ps.offsets[1]
    assert ps.last_state()[r_inf] == 2 and ps.length[r_uni] == 4
    t_stop = tr.end_time[r_inf] + 40.0 / (2 * TrajectoryParams().rollout_decel)
    P_end = tr.positions([t_stop, t_stop + 200.0])
    assert np.allclose(P_end[r_inf, 0], P_end[r_inf, 1])  # held after the roll-out
    assert not np.allclose(P_end[r_uni, 0], P_end[r_uni, 1])


def test_continued_paths_cover_t_max():
    """A ring without absorbing states: paths cut off by p_min continue along the chain, so each
    trajectory reaches its last state no earlier than t_max and is continuous throughout."""
    k = 6
    ang = np.arange(k) * 2 * np.pi / k
    pts = np.column_stack([3000 * np.sin(ang), 3000 * np.cos(ang), np.full(k, 300.0)])
    states = [NavigationState(i, TCPKind.TURN_START, pts[i], 1e4, 100.0, f"s{i}") for i in range(k)]
    P = np.zeros((k, k))
    for i in range(k):
        P[i, (i + 1) % k], P[i, (i + 2) % k] = 0.55, 0.45
    m = NavigationModel(states, sp.csr_array(P), np.full(k, 1 / k), sp.identity(k, format="csr"), "thesis")
    ma = ModelArrays.from_model(m)
    kin = kin_of([[0.0, -3500.0, 300.0], [500.0, 0.0, 300.0]], [[40.0, 0.0, 0.0], [0.0, 50.0, 0.0]])
    p1 = np.array([[0.5, 0.3, 0.2, 0, 0, 0], [0.1, 0.6, 0.3, 0, 0, 0]], float)
    t_max = 300.0
    bare = search_paths(ma, p1, kin.position, kin.speed, SearchParams(p_min=0.2, t_max=t_max, continue_chain=False))
    ps = search_paths(ma, p1, kin.position, kin.speed, SearchParams(p_min=0.2, t_max=t_max))
    tb = build_trajectories(ma, bare, kin)
    tr = build_trajectories(ma, ps, kin)
    assert np.sum(tb.end_time < t_max) >= 4  # most bare paths end early (p_min cut-offs)
    assert not tr.skipped.any()
    assert np.all(tr.end_time >= t_max) and tr.within_path(np.array([t_max])).all()
    np.testing.assert_allclose(tr.searched_end_time, tb.end_time, rtol=1e-12)  # arrival at the searched end
    np.testing.assert_allclose(tb.searched_end_time, tb.end_time)
    for r in range(len(ps)):
        joins = np.unique(tr.t0[r][np.isfinite(tr.t0[r])])
        before, after = tr.positions(joins - 1e-4)[r], tr.positions(joins + 1e-4)[r]
        assert np.all(np.linalg.norm(before - after, axis=1) < 2e-4 * 60)  # ≤ the distance flown in 2e-4 s


def test_state_only_and_mode_only_baselines():
    kin = kin_of([[0.0, 0.0, 100.0], [0.0, 0.0, 100.0]], [[0.0, 40.0, 2.0], [0.0, 40.0, 2.0]],
                 turn_rate=STD, mode_h=HorizontalMode.CT, mode_v=1)
    kin.mode_h[1] = HorizontalMode.CV
    kin.mode_v[1] = 0
    t = np.array([0.0, 30.0, 60.0])
    so = state_only(kin, t)
    assert np.allclose(so[0, :, 1], 40 * t) and np.allclose(so[0, :, 2], 100 + 2 * t)
    mo = mode_only(kin, t)
    r = 40.0 / STD
    # CT: on the circle of radius V/ψ̇ centred to the right (east) of the start
    assert np.allclose(np.hypot(mo[0, :, 0] - r, mo[0, :, 1]), r)
    assert np.allclose(mo[0, :, 2], 100 + 2 * t)
    # CV/CH: straight, level
    assert np.allclose(mo[1, :, :2], so[1, :, :2]) and np.allclose(mo[1, :, 2], 100.0)


def test_startup_state_just_passed_counts_as_reached():
    # 150 m behind the aircraft (σ_h = 100 m): reached already, no loop back; the next leg starts here
    m = chain_model([[0.0, -150.0, 300.0], [0.0, 6000.0, 300.0]], sd_h=100.0)
    kin = kin_of([0.0, 0.0, 300.0], [0.0, 40.0, 0.0])
    ma, ps, tr = one_path(m, kin)
    assert tr.knot_t[0, 1] == 0.0 and np.allclose(tr.reach_point[0, 0, :2], [0.0, 0.0])
    assert tr.end_time[0] == pytest.approx(6000.0 / 40.0)
    assert np.allclose(tr.positions([100.0])[0, 0], [0.0, 4000.0, 300.0])
    # far behind (10 σ): not "just passed" — the trajectory turns back to it
    m2 = chain_model([[0.0, -1000.0, 300.0], [0.0, 6000.0, 300.0]], sd_h=100.0)
    ma, ps, tr2 = one_path(m2, kin)
    assert tr2.sigma[0, 1] != 0 and tr2.knot_t[0, 1] > 1000.0 / 40.0


# ---------------------------------------------------------------- leaving aircraft (exit_radius_m)
def test_leaving_aircraft_fly_on_instead_of_turning_back():
    """Beyond exit_radius_m, moving away from the field: no state is flown, the current track goes on
    (straight, level); inbound, or with exit_radius_m=None (thesis §5.4.2), the path turns back."""
    model = chain_model([[1000.0, 0.0, 300.0], [-1000.0, 0.0, 300.0]])
    V = 50.0
    la = np.array([0.0, 60.0, 120.0])
    kin = kin_of([[5000.0, 0.0, 600.0]] * 2, [[V, 0.0, 0.0], [-V, 0.0, 0.0]])  # outbound, inbound
    ma, ps, tr = one_path(model, kin)
    pos = tr.positions(la)
    out = ps.aircraft == 0
    expected = np.array([[5000.0 + V * t, 0.0, 600.0] for t in la])
    np.testing.assert_allclose(pos[out][0], expected, atol=1e-6)
    assert not tr.within_path(la)[out][0, 1:].any() and tr.end_time[out][0] == 0.0
    off = build_trajectories(ma, ps, kin, TrajectoryParams(exit_radius_m=None))
    p_off = off.positions(la)
    assert np.linalg.norm(p_off[out][0, 2] - expected[2]) > 1000.0  # the thesis legs turn back to s_1
    np.testing.assert_allclose(pos[~out], p_off[~out])  # inbound: unchanged
    # inside the radius, or moving across it (radial share < exit_cos), the path is flown
    near = build_trajectories(ma, ps, kin, TrajectoryParams(exit_radius_m=6000.0))
    np.testing.assert_allclose(near.positions(la), p_off)
    kin_x = kin_of([[5000.0, 0.0, 600.0]], [[0.6 * V, 0.8 * V, 0.0]])
    ma, ps_x, tr_x = one_path(model, kin_x)
    off_x = build_trajectories(ma, ps_x, kin_x, TrajectoryParams(exit_radius_m=None))
    np.testing.assert_allclose(tr_x.positions(la), off_x.positions(la))
    with pytest.raises(ValueError, match="exit_cos"):
        TrajectoryParams(exit_cos=1.5)
    with pytest.raises(ValueError, match="exit_radius_m"):
        TrajectoryParams(exit_radius_m=-1.0)
