"""CUSUM mode change points (thesis alg. 1, table 3.2), the argmax detector, and the design goals."""

import numpy as np
import pytest

from hier_intent.model import HorizontalMode, ModeChangePoint, TCPKind, VerticalMode
from hier_intent.learning.experiments import mode_detection as sc
from hier_intent.inference.estimation import EstimatorConfig
from hier_intent.inference.changepoints import (
    HORIZONTAL_CUSUM,
    VERTICAL_CUSUM,
    CusumParams,
    argmax_step,
    cusum_init,
    cusum_step,
    mcp_kind,
)

SEED = 271828


THESIS_H = CusumParams((0.7, 0.3))  # alg. 1 exactly: k_c = argmax S


def _run_cusum(mu_s_seq, params=THESIS_H, mode=0, gate=None):
    """Feed a sequence of μ_{m_s} (probability of the steady mode) to one aircraft; x(k) = [k, −k]."""
    st = cusum_init([mode], 0.0, np.zeros((1, 2)), np.zeros((1, 2, 2)))
    events = []
    for k, p in enumerate(mu_s_seq, start=1):
        m = st.mode[0]
        mu = np.zeros((1, 2))
        mu[0, m], mu[0, 1 - m] = p, 1 - p
        x = np.array([[k, -k]], float)
        P = np.eye(2)[None] * k
        st, det, ch = cusum_step(st, float(k), mu, x, P, params, gate=gate)
        if det[0]:
            events.append((k, int(ch["old_mode"][0]), int(ch["new_mode"][0]), ch["t_change"][0], ch["x"][0].copy(),
                           ch["P"][0].copy()))
    return st, events


def test_table_3_2_parameters():
    assert HORIZONTAL_CUSUM.lam == (0.7, 0.3) and VERTICAL_CUSUM.lam == (0.5, 0.6)
    assert HORIZONTAL_CUSUM.tau == pytest.approx((2.1, 0.9)) and VERTICAL_CUSUM.tau == pytest.approx((1.5, 1.8))
    with pytest.raises(ValueError):
        CusumParams((0.7, 1.2))
    with pytest.raises(ValueError):
        CusumParams((0.7, 0.3), tau=(1.0, -1.0))


def test_cusum_detects_at_the_threshold_and_dates_the_change_at_the_argmax():
    # μ_CV = 0.95 for 10 reports (S rises 0.25 per report), then 0 (S falls 0.7 per report).
    st, ev = _run_cusum([0.95] * 10 + [0.0] * 4)
    assert len(ev) == 1
    k, old, new, t_c, x_c, P_c = ev[0]
    # S − S_max after j reports of μ = 0 is −0.7 j; τ = 2.1 is crossed strictly at j = 4 (eq. 3.80:
    # at least τ/λ = 3 reports)
    assert k == 14 and (old, new) == (HorizontalMode.CV, HorizontalMode.CT)
    assert t_c == 10.0  # k_c = argmax S (eq. 3.77): the last report before the fall
    np.testing.assert_array_equal(x_c, [10.0, -10.0])  # the estimate stored at the argmax
    np.testing.assert_array_equal(P_c, np.eye(2) * 10)
    # restarted in CT at the detection (alg. 1 line 11)
    assert st.mode[0] == HorizontalMode.CT and st.S[0] == 0.0 and st.t_start[0] == 14.0


def test_dated_change_time_looks_back_to_the_steady_level():
    # μ_CV steady at 0.91, then a slow decline through λ = 0.7 (a gentle turn): argmax S is the last
    # report above λ (k = 25); the dated time is the last report still at the steady level (k = 20).
    seq = [0.91] * 20 + [0.86, 0.82, 0.78, 0.74, 0.71, 0.66, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1]
    _, ev_t = _run_cusum(seq)
    assert len(ev_t) == 1 and ev_t[0][3] == 25.0  # thesis: k_c = argmax S (S still rises at μ = 0.71)
    for method in ("page", "last"):
        _, ev = _run_cusum(seq, CusumParams((0.7, 0.3), date_fraction=(0.9, None), date_method=method))
        k, old, new, t_c, x_c, _ = ev[0]
        assert len(ev) == 1 and (old, new) == (0, 1) and k == ev_t[0][0]  # detection time unchanged
        assert t_c == 20.0, method  # h = 0.7 + 0.9 (μ̄ − 0.7) ≈ 0.89 > 0.86
        np.testing.assert_array_equal(x_c, [20.0, -20.0])  # x̂ at the dated time
    # a single report back above h: "last" restarts its look-back there, Page's statistic does not
    seq2 = [0.91] * 20 + [0.86, 0.82, 0.78, 0.92, 0.72, 0.66, 0.5, 0.3, 0.2, 0.1, 0.1, 0.1]
    _, ev_l = _run_cusum(seq2, CusumParams((0.7, 0.3), date_fraction=(0.9, None), date_method="last"))
    _, ev_p = _run_cusum(seq2, CusumParams((0.7, 0.3), date_fraction=(0.9, None), date_method="page"))
    assert ev_l[0][3] == 24.0 and ev_p[0][3] == 20.0
    # detection times are those of alg. 1 in every variant
    _, ev_t = _run_cusum(seq2)
    assert ev_l[0][0] == ev_p[0][0] == ev_t[0][0]
    with pytest.raises(ValueError):
        CusumParams((0.7, 0.3), date_fraction=(1.5, None))
    with pytest.raises(ValueError):
        CusumParams((0.7, 0.3), date_fraction=(0.9, None), date_method="median")


def test_gate_vetoes_a_change_and_restarts_in_the_same_mode():
    calls = []

    def gate(d, old_mode, t_change, x_change):
        calls.append(old_mode.tolist())
        assert x_change.shape == (2, len(d)) and np.all(t_change < 22.0)
        return np.zeros(len(d), bool)

    st, ev = _run_cusum([0.95] * 10 + [0.0] * 12, gate=gate)
    assert ev == [] and st.mode[0] == 0  # vetoed: no change, still CV
    # vetoed at k = 14, restarted (S = 0), S falls 0.7 per report again: vetoed again at k = 18, 22
    assert calls == [[0], [0], [0]] and st.t_start[0] == 22.0
    _, ev = _run_cusum([0.95] * 10 + [0.0] * 12, gate=lambda d, m, t, x: np.ones(len(d), bool))
    assert ev[0][0] == 14 and ev[0][1:3] == (0, 1)  # allowed: declared at k = 14 as without a gate


def test_cusum_does_not_fire_while_the_steady_mode_is_likely_enough():
    # μ_{m_s} ≥ λ never makes S fall (eq. 3.79 discussion); μ slightly below λ takes τ/(λ − μ) reports.
    _, ev = _run_cusum([0.7] * 200)
    assert ev == []
    _, ev = _run_cusum([0.6] * 25)
    assert len(ev) == 1 and ev[0][0] in (21, 22)  # S = −0.1 k crosses −2.1 at k ≈ 21 (rounding)
    _, ev = _run_cusum([0.2] * 2 + [0.9] * 50)  # a two-report dip is not a change
    assert ev == []


def test_cusum_round_trip_and_kinds():
    # CV → CT (turn start) then CT → CV (not a TCP)
    seq = [0.95] * 5 + [0.0] * 4 + [0.95] * 5 + [0.1] * 5
    _, ev = _run_cusum(seq)
    assert [(e[1], e[2]) for e in ev] == [(0, 1), (1, 0)]
    assert mcp_kind("horizontal", 0, 1) == TCPKind.TURN_START
    assert mcp_kind("horizontal", 1, 0) is None
    assert mcp_kind("vertical", VerticalMode.CH, VerticalMode.CD) == TCPKind.CLIMB_DESCENT_START
    assert mcp_kind("vertical", VerticalMode.CD, VerticalMode.CH) == TCPKind.CLIMB_DESCENT_END
    with pytest.raises(ValueError):
        mcp_kind("diagonal", 0, 1)


def test_cusum_batched_equals_per_aircraft():
    rng = np.random.default_rng(SEED)
    B, K = 6, 300
    mu1 = np.clip(0.5 + 0.5 * np.sin(np.arange(K)[None] / rng.uniform(5, 30, (B, 1))) + rng.normal(0, .2, (B, K)),
                  0, 1)
    x = rng.normal(size=(B, K, 2))
    st = cusum_init(np.zeros(B, np.int8), 0.0, np.zeros((B, 2)), np.zeros((B, 2, 2)))
    singles = [cusum_init([0], 0.0, np.zeros((1, 2)), np.zeros((1, 2, 2))) for _ in range(B)]
    n_det = np.zeros(B, int)
    for k in range(K):
        mu = np.stack([1 - mu1[:, k], mu1[:, k]], -1)
        P = np.eye(2)[None] * (1 + x[:, k, :1, None] ** 2)
        st, det, ch = cusum_step(st, float(k), mu, x[:, k], P, VERTICAL_CUSUM)
        for i in range(B):
            singles[i], d1, c1 = cusum_step(singles[i], float(k), mu[i:i + 1], x[i:i + 1, k], P[i:i + 1],
                                            VERTICAL_CUSUM)
            assert d1[0] == det[i]
            if d1[0]:
                j = int(np.flatnonzero(np.flatnonzero(det) == i)[0])
                assert c1["t_change"][0] == ch["t_change"][j]
                np.testing.assert_array_equal(c1["x"][0], ch["x"][j])
        n_det += det
    assert n_det.sum() > 10  # the test exercised detections


def test_argmax_detector():
    mode, changed = argmax_step(np.array([0, 0, 1], np.int8), np.array([[0.6, 0.4], [0.3, 0.7], [0.2, 0.8]]))
    assert mode.tolist() == [0, 1, 1] and changed.tolist() == [False, True, False]


def test_estimator_mcps_carry_the_state_at_the_change():
    rng = np.random.default_rng(SEED + 1)
    s = sc.turn_scenario(rng, 10, 3.0, 50.0)
    r = sc.run(s)
    starts = [m for lst in r.mcps for m in lst if m.kind == TCPKind.TURN_START]
    assert len(starts) == 10
    for i, lst in enumerate(r.mcps):
        for m in lst:
            assert isinstance(m, ModeChangePoint) and m.flight_id == str(i)
            k = int(np.flatnonzero(s.t == m.t_change)[0])
            plane_x = r.x_h if m.plane == "horizontal" else r.x_v
            plane_P = r.P_h if m.plane == "horizontal" else r.P_v
            np.testing.assert_array_equal(m.state, plane_x[i, k])  # x̂(k_c) exactly
            np.testing.assert_array_equal(m.covariance, plane_P[i, k])
            assert m.t_detect >= m.t_change + 3
    ends = [m for lst in r.mcps for m in lst if m.plane == "horizontal" and m.new_mode == HorizontalMode.CV]
    assert ends and all(m.kind is None for m in ends)
    am = r.track(0).argmax_mcps("horizontal")
    assert am and all(m.t_change == m.t_detect for m in am)


# ------------------------------------------------------------------------------ design goals (small MC)
# Tolerances: with n runs the binomial s.e. is sqrt(p (1 − p) / n); the tuned values give P ≈ 1.00 at
# 3 °/s and ≈ 0.00 at 1 °/s (docs/estimation.md), so the bounds below leave > 3 s.e. of room.
N_MC = 60


def test_turn_detection_probabilities_at_50_kt():
    p = {}
    for rate in (1.0, 1.5, 2.5, 3.0):
        rng = np.random.default_rng(SEED + int(rate * 10))
        s = sc.turn_scenario(rng, N_MC, rate, 50.0)
        d = sc.maneuver_detection(sc.run(s, store_covariances=False), s)
        p[rate] = d["p_detect_start"]
        assert d["false_detection_rate"] <= 0.05, (rate, d)
    assert p[3.0] >= 0.93
    assert p[1.0] <= 0.05
    assert p[1.5] < 0.5 < p[2.5]  # the 50% point lies in (1.5, 2.5) °/s


def test_turn_start_time_and_end_detection_for_a_standard_rate_turn():
    rng = np.random.default_rng(SEED + 2)
    s = sc.turn_scenario(rng, N_MC, 3.0, 50.0)
    d = sc.maneuver_detection(sc.run(s, store_covariances=False), s)
    assert d["start_time_abs_error_s"] < 2.5
    assert d["detect_delay_s"] <= 10.0  # "within 10 reports"
    assert d["p_detect_end"] >= 0.9 and abs(d["end_time_error_s"]) < 3.0


def test_climb_detection():
    for vs, lo, hi in ((100.0, 0.0, 0.1), (300.0, 0.95, 1.0), (500.0, 0.95, 1.0)):
        rng = np.random.default_rng(SEED + int(vs))
        s = sc.climb_scenario(rng, N_MC, vs)
        d = sc.maneuver_detection(sc.run(s, store_covariances=False), s)
        assert lo <= d["p_detect_start"] <= hi, (vs, d)
        assert d["false_detection_rate"] <= 0.05, (vs, d)
    rng = np.random.default_rng(SEED + 200)
    s = sc.climb_scenario(rng, 100, 200.0)
    d = sc.maneuver_detection(sc.run(s, store_covariances=False), s)
    assert d["p_detect_start"] >= 0.93  # goal ≥ 0.97 at 200 runs; 100 runs, ~2 s.e. of room


def test_steady_state_false_positives_cusum_vs_argmax():
    # Turn rates / vertical speeds where the argmax criterion flips most (fig. 3-19).
    rng = np.random.default_rng(SEED + 3)
    s = sc.steady_scenario(rng, 4, 2000, turn_rate_deg_s=[0.0, 1.75, 2.0, 3.0], vertical_speed_fpm=[0, 200, 300, 0])
    r = sc.run(s, store_covariances=False)
    h = sc.per_run_rates(r, s, "horizontal", warmup_s=60)
    v = sc.per_run_rates(r, s, "vertical", warmup_s=60)
    assert np.all(h["cusum"] < 0.03) and np.all(v["cusum"] < 0.03)
    assert h["argmax"].max() > 0.2 and v["argmax"].max() > 0.2
    assert h["cusum"].max() < h["argmax"].max() / 10


def test_small_accelerations_do_not_look_like_turns():
    # |V̇| ≤ 1 kt/s in the air (table A.1): no CV→CT in 200 s of constant acceleration.
    rng = np.random.default_rng(SEED + 4)
    s = sc.steady_scenario(rng, 10, 200, accel_kt_s=1.0)
    r = sc.run(s, store_covariances=False)
    assert np.all(np.isnan(sc.time_to_first_detection(r, "horizontal", HorizontalMode.CT)))


def test_two_knots_per_second_is_not_a_turn_for_25_s_thanks_to_the_turn_gate():
    # Thesis goal (fig. 3-11): 2 kt/s longitudinal acceleration must not look like a turn for > 25 s.
    rng = np.random.default_rng(SEED + 5)
    s = sc.steady_scenario(rng, 20, 120, accel_kt_s=2.0)
    r = sc.run(s, store_covariances=False)
    tt = sc.time_to_first_detection(r, "horizontal", HorizontalMode.CT)
    assert np.all(np.isnan(tt) | (tt > 25.0)), tt
    # without the gate the linear CT model takes the acceleration for a turn within ~10 s
    r0 = sc.run(s, EstimatorConfig.thesis(min_turn_rate_rad_s=None), store_covariances=False)
    t0 = sc.time_to_first_detection(r0, "horizontal", HorizontalMode.CT)
    assert np.all(t0 < 25.0)
    # and the gate does not cost turn detections or start-time accuracy near the threshold (2 °/s)
    s = sc.turn_scenario(np.random.default_rng(SEED + 6), N_MC, 2.0, 50.0)
    d = sc.maneuver_detection(sc.run(s, store_covariances=False), s)
    d0 = sc.maneuver_detection(sc.run(s, EstimatorConfig.thesis(min_turn_rate_rad_s=None),
                                      store_covariances=False), s)
    assert d["p_detect_start"] >= d0["p_detect_start"] - 0.02 and d["p_detect_start"] >= 0.9
    assert d["start_time_abs_error_s"] < 2.5  # dated change time (thesis's argmax S: ≈ 4 s here)
