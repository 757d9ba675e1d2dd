"""IMM (hier_intent.inference.imm) and the estimator (hier_intent.inference.estimation): oracles, consistency,
bad input."""

import numpy as np
import pandas as pd
import pytest

from hier_intent.model import ADSBErrorModel
from hier_intent.inference import kalman as kf
from hier_intent.learning.experiments import mode_detection as sc
from hier_intent.inference.estimation import (
    EstimatorConfig,
    FleetEstimator,
    HorizontalMeasurement,
    ReportStatus,
    estimate_track,
    estimate_tracks,
)
from hier_intent.inference.imm import (
    C_POS,
    C_POS_VEL,
    ModeChain,
    MotionModel,
    PlaneModel,
    horizontal_plane,
    imm_combine,
    imm_mix,
    imm_mode_update,
    imm_step_correlated,
    imm_step_quantized,
    imm_step_reference,
    imm_step_standard,
)

SEED = 314159
A_GM = float(np.exp(-1.0 / 300.0))
M4 = np.full(4, A_GM)
N4 = np.array([1.01**2, 0.1**2, 1.01**2, 0.1**2])
R4 = np.array([0.0, 0.6**2, 0.0, 0.6**2])


def _track(rng, K=81, B=1):
    """CV–CT–CV at 60 kt, 3 °/s, K = 3 phase + 1 reports."""
    s = sc.turn_scenario(rng, B, 3.0, 60.0, phase_s=(K - 1) / 3)
    assert len(s.t) == K
    r = s.reports
    y = np.stack([r["east_m"], r["v_east_mps"], r["north_m"], r["v_north_mps"]], axis=-1)  # (B, K, 4)
    return s, y


def test_single_mode_imm_is_the_plain_filter():
    rng = np.random.default_rng(SEED)
    _, y = _track(rng)
    y = y[0]
    ct = MotionModel("ct", 0.8)
    A, Q = ct.matrices(1.0)
    one = PlaneModel((ct,), ModeChain(np.array([[1.0]])), ("CT",))
    Ai, Qi = one.transition(1.0)
    x = np.array([y[0, 0], y[0, 1], 0.0, y[0, 2], y[0, 3], 0.0])
    P = np.diag([150.0, 1.5, 1.0, 150.0, 1.5, 1.0])
    lm, xm, Pm = np.zeros((1, 1)), x[None, None], P[None, None]
    for k in range(1, len(y)):
        res = imm_step_correlated(lm, xm, Pm, one.chain.P, Ai, Qi, y[k][None], y[k - 1][None], C_POS_VEL, M4, N4, R4)
        lm, xm, Pm = res.log_mu, res.x, res.P
        ref = kf.correlated_kf_step(x, P, y[k], y[k - 1], A, Q, C_POS_VEL, M4, N4, R4)
        x, P = ref.x, ref.P
        np.testing.assert_allclose(res.x_comb[0], x, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(res.P_comb[0], P, rtol=1e-12, atol=1e-9)
        assert res.log_mu[0, 0] == 0.0


def test_two_identical_modes_are_the_plain_filter():
    # Mixing identical estimates changes nothing; the combined estimate is the single filter's.
    rng = np.random.default_rng(SEED + 1)
    _, y = _track(rng)
    y = y[0]
    A1, Q1 = MotionModel("cv", 0.25).matrices(1.0)
    A, Q = np.stack([A1, A1]), np.stack([Q1, Q1])
    Pi = np.array([[0.8, 0.2], [0.4, 0.6]])
    x = np.array([y[0, 0], y[0, 1], 0.0, y[0, 2], y[0, 3], 0.0])
    P = np.diag([150.0, 1.5, 1.0, 150.0, 1.5, 1.0])
    lm, xm, Pm = np.log([[0.3, 0.7]]), np.stack([x, x])[None], np.stack([P, P])[None]
    for k in range(1, len(y)):
        res = imm_step_correlated(lm, xm, Pm, Pi, A, Q, y[k][None], y[k - 1][None], C_POS_VEL, M4, N4, R4)
        lm, xm, Pm = res.log_mu, res.x, res.P
        ref = kf.correlated_kf_step(x, P, y[k], y[k - 1], A1, Q1, C_POS_VEL, M4, N4, R4)
        x, P = ref.x, ref.P
    np.testing.assert_allclose(res.x_comb[0], x, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(res.P_comb[0], P, rtol=1e-12, atol=1e-9)
    # equal likelihoods → μ follows the chain: stationary distribution of Π
    np.testing.assert_allclose(np.exp(lm[0]), ModeChain(Pi).stationary(), rtol=1e-9)


def test_mixing_and_combination_match_the_formulas_for_two_and_three_modes():
    rng = np.random.default_rng(SEED + 2)
    for r in (2, 3):
        B, n = 4, 3
        mu = rng.dirichlet(np.ones(r), size=B)
        Pi = rng.dirichlet(np.ones(r), size=r)  # rows sum to 1
        x = rng.normal(size=(B, r, n))
        L = rng.normal(size=(B, r, n, n))
        P = L @ np.swapaxes(L, -1, -2)
        x0, P0, log_c = imm_mix(np.log(mu), x, P, Pi)
        for b in range(B):
            c = mu[b] @ Pi  # c_j = Σ_i π_ij μ_i
            np.testing.assert_allclose(np.exp(log_c[b]), c, rtol=1e-12)
            w = Pi * mu[b][:, None] / c[None, :]  # eq. 3.19
            for j in range(r):
                xj = w[:, j] @ x[b]
                Pj = sum(w[i, j] * (P[b, i] + np.outer(x[b, i] - xj, x[b, i] - xj)) for i in range(r))
                np.testing.assert_allclose(x0[b, j], xj, rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(P0[b, j], Pj, rtol=1e-11, atol=1e-12)
        xc, Pc = imm_combine(np.log(mu), x, P)
        for b in range(B):
            xe = mu[b] @ x[b]
            Pe = sum(mu[b, j] * (P[b, j] + np.outer(x[b, j] - xe, x[b, j] - xe)) for j in range(r))
            np.testing.assert_allclose(xc[b], xe, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Pc[b], Pe, rtol=1e-11, atol=1e-12)
        lm, ln = imm_mode_update(np.log(mu), np.log(rng.uniform(0.1, 1, (B, r))))
        np.testing.assert_allclose(np.exp(lm).sum(axis=1), 1.0, rtol=1e-12)


def test_log_space_mode_update_survives_huge_likelihood_ratios():
    lm, ln = imm_mode_update(np.log([[0.5, 0.5]]), np.array([[-2000.0, -10.0]]))
    assert np.all(np.isfinite(lm)) and lm[0, 1] == 0.0 and lm[0, 0] == pytest.approx(-1990.0)


def test_transition_convention_with_an_asymmetric_matrix():
    # P[i, j] = p(next = j | now = i): from CV (0) the chain almost surely stays, from CT it leaves.
    Pi = np.array([[0.99, 0.01], [0.7, 0.3]])
    chain = ModeChain(Pi)
    np.testing.assert_allclose(chain.power(2.0), Pi @ Pi, rtol=1e-12)
    np.testing.assert_allclose(chain.power(0.5) @ chain.power(0.5), Pi, rtol=1e-12)
    np.testing.assert_allclose(chain.stationary() @ Pi, chain.stationary(), rtol=1e-12)
    with pytest.raises(ValueError, match="rows must sum to 1"):
        ModeChain(Pi.T)
    # One report without information: the IMM's μ must be μ(k−1) Π, not Π μ.
    cfg = EstimatorConfig.thesis(horizontal=horizontal_plane(P=Pi), mu0_h=(0.2, 0.8))
    est = FleetEstimator(cfg)
    est.update(["a"], 0.0, [0.0], [0.0], [300.0], [25.0], [0.0])
    out = est.update(["a"], 1.0, [np.nan], [np.nan], [np.nan], [np.nan], [np.nan])
    assert out.status[0] == ReportStatus.PREDICTED
    np.testing.assert_allclose(out.mu_h[0], np.array([0.2, 0.8]) @ Pi, rtol=1e-12)
    assert not np.allclose(out.mu_h[0], Pi @ np.array([0.2, 0.8]))


def test_fleet_batched_equals_per_aircraft_including_irregular_steps():
    rng = np.random.default_rng(SEED + 3)
    s, _ = _track(rng, K=61, B=5)
    r = s.reports
    t = np.tile(s.t, (5, 1)).astype(float)
    t[2] = t[2] * 1.3  # another report rate
    t[4, 10:] += 0.25  # an irregular step
    fleet = FleetEstimator()
    singles = [FleetEstimator() for _ in range(5)]
    ids = [f"f{i}" for i in range(5)]
    for k in range(61):
        cols = [r[c][:, k] for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")]
        ub = fleet.update(ids, t[:, k], *cols)
        for i in range(5):
            u1 = singles[i].update([ids[i]], t[i, k], *[c[i:i + 1] for c in cols])
            np.testing.assert_allclose(ub.x_h[i], u1.x_h[0], rtol=1e-11, atol=1e-8)
            np.testing.assert_allclose(ub.P_h[i], u1.P_h[0], rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(ub.mu_h[i], u1.mu_h[0], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(ub.x_v[i], u1.x_v[0], rtol=1e-11, atol=1e-8)
            np.testing.assert_allclose(ub.mu_v[i], u1.mu_v[0], rtol=1e-9, atol=1e-12)
            assert ub.mode_h[i] == u1.mode_h[0] and ub.mode_v[i] == u1.mode_v[0]
    # offline lockstep batch = the same arithmetic
    b = estimate_tracks(t, r["east_m"], r["north_m"], r["alt_m"], r["v_east_mps"], r["v_north_mps"], flight_ids=ids)
    np.testing.assert_allclose(b.x_h[:, -1], ub.x_h, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(b.P_h[:, -1], ub.P_h, rtol=1e-12, atol=1e-9)


def test_standard_imm_step_matches_a_reference_loop():
    # The white-noise position-only IMM (the filterpy comparison problem) against a dense loop.
    rng = np.random.default_rng(SEED + 4)
    pm = horizontal_plane()
    A, Q = pm.transition(1.0)
    B = 3
    x = rng.normal(size=(B, 2, 6))
    L = rng.normal(size=(B, 2, 6, 6))
    P = L @ np.swapaxes(L, -1, -2) + np.eye(6)
    mu = rng.dirichlet([1, 1], size=B)
    y = rng.normal(size=(B, 2))
    R = np.array([25.0, 25.0])
    res = imm_step_standard(np.log(mu), x, P, pm.chain.P, A, Q, y, C_POS, R)
    for b in range(B):
        x0, P0, log_c = imm_mix(np.log(mu[b:b + 1]), x[b:b + 1], P[b:b + 1], pm.chain.P)
        lls, xs, Ps = [], [], []
        for j in range(2):
            xp = A[j] @ x0[0, j]
            Pp = A[j] @ P0[0, j] @ A[j].T + Q[j]
            S = C_POS @ Pp @ C_POS.T + np.diag(R)
            K = Pp @ C_POS.T @ np.linalg.inv(S)
            nu = y[b] - C_POS @ xp
            xs.append(xp + K @ nu)
            Ps.append(Pp - K @ S @ K.T)
            lls.append(-0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(S)[1] + 2 * np.log(2 * np.pi)))
        w = np.exp(np.array(lls) + log_c[0])
        w /= w.sum()
        np.testing.assert_allclose(np.exp(res.log_mu[b]), w, rtol=1e-10)
        np.testing.assert_allclose(res.x[b], np.array(xs), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(res.P[b], np.array(Ps), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("form", ["standard", "joseph"])
def test_covariances_stay_symmetric_psd_over_10000_mixed_cycles(form):
    # Turns of alternating direction every 20 s (the modes mix all the time) for 10,000 reports.
    rng = np.random.default_rng(SEED + 5)
    K = 10_000
    t = np.arange(K, dtype=float)
    w = np.where((t // 20) % 3 == 1, 3.0, 0.0) * np.where((t // 60) % 2 == 0, 1, -1) * np.pi / 180
    kin = sc.kinematics(t, np.array([30.0]), np.array([0.3]), w[None], np.zeros((1, K)),
                        0.8 * np.sin(t / 40.0)[None])
    pos = np.stack([kin["east"].T, kin["north"].T, kin["alt"].T], -1)
    vel = np.stack([kin["v_east"].T, kin["v_north"].T], -1)
    from hier_intent.measurement import measure_batch
    rep = measure_batch(rng, pos, vel, ADSBErrorModel())
    cfg = EstimatorConfig.thesis(covariance_form=form)
    est = FleetEstimator(cfg, capacity=1)
    worst = np.inf
    for k in range(K):
        est.update(["a"], t[k], rep["east_m"][k], rep["north_m"][k], rep["alt_m"][k], rep["v_east_mps"][k],
                   rep["v_north_mps"][k])
        if k % 10 == 0 or k == K - 1:
            a = est._a
            mats = [a["Ph"][j, :, :, 0] for j in range(2)] + [a["Ph_c"][..., 0]] + \
                   [a["Pv"][j, :, :, 0] for j in range(2)] + [a["Pv_c"][..., 0]]
            for Pm in mats:
                assert np.all(np.isfinite(Pm))
                assert np.array_equal(Pm, Pm.T) or np.allclose(Pm, Pm.T, rtol=1e-14, atol=0)
                ev = np.linalg.eigvalsh(Pm)
                worst = min(worst, ev[0] / ev[-1])
    assert worst > -1e-12
    st = est.state("a")
    assert 10.0 < np.sqrt(st["P_h"][0, 0]) < 15.0  # bounded, no drift to 0 or blow-up


def test_steady_state_position_sd_velocity_bounds_and_nees():
    rng = np.random.default_rng(SEED + 6)
    s = sc.steady_scenario(rng, 30, 900, 0.0)
    r = sc.run(s)
    ps = sc.position_sd(r, s, start_s=300)
    assert ps["filter_sd_m"] == pytest.approx(12.3, abs=0.3)  # thesis fig. 3-5
    assert ps["rms_error_m"] == pytest.approx(12.3, abs=1.2)  # 30 runs of a 300 s correlated error
    assert ps["velocity_inside_3sigma"] >= 0.98  # thesis fig. 3-7, ≈ 99%
    ne = sc.nees(r, s, start_s=300)
    assert ne["fraction_inside_single"] >= 0.90
    assert 2.0 < ne["mean_nees"] < 4.5  # conservative (artificial velocity noise), not inconsistent


def test_position_only_source_estimates_velocity():
    rng = np.random.default_rng(SEED + 7)
    model = ADSBErrorModel(has_velocity=False)
    s = sc.turn_scenario(rng, 20, 3.0, 60.0, model=model)
    assert np.all(np.isnan(s.reports["v_east_mps"]))
    r = sc.run(s, EstimatorConfig.thesis(model))
    ev = np.hypot(r.x_h[:, 10:, 1] - s.v_east[:, 10:], r.x_h[:, 10:, 4] - s.v_north[:, 10:])
    assert np.sqrt(np.mean(ev**2)) < 2.0
    assert np.all(np.isfinite(r.x_h)) and np.all(np.isfinite(r.P_h))
    d = sc.maneuver_detection(r, s)
    assert d["p_detect_start"] >= 0.9 and d["false_detection_rate"] <= 0.1


def test_white_position_noise_configuration_is_the_standard_filter():
    cfg = EstimatorConfig.thesis(h_meas=HorizontalMeasurement.position_white(15.0))
    M, N, R = cfg.h_meas.noise(1.0)
    assert np.all(M == 0) and np.all(N == 0) and np.allclose(R, 225.0)
    with pytest.raises(ValueError):
        HorizontalMeasurement.position_white(0.0)


# ------------------------------------------------------------------------------ time handling, bad input
def _fleet_with_history(n=5, cfg=None):
    est = FleetEstimator(cfg)
    for k in range(n):
        est.update(["a"], float(k), [25.0 * k], [0.0], [300.0], [25.0], [0.0])
    return est


def _assert_unchanged(before, after):
    for key in ("x_h", "P_h", "mu_h", "x_v", "P_v", "mu_v", "t"):
        np.testing.assert_array_equal(before[key], after[key])


def test_out_of_order_and_duplicate_reports_are_rejected_and_counted():
    est = _fleet_with_history()
    before = est.state("a")
    out = est.update(["a"], 2.5, [60.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REJECT_OUT_OF_ORDER
    out = est.update(["a"], 4.0, [100.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REJECT_DUPLICATE
    out = est.update(["a"], np.nan, [125.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REJECT_BAD_TIME
    _assert_unchanged(before, est.state("a"))
    np.testing.assert_array_equal(out.x_h[0], before["x_h"])  # rejected row carries the estimate
    assert est.counts["REJECT_OUT_OF_ORDER"] == 1 and est.counts["REJECT_DUPLICATE"] == 1
    assert est.counts["REJECT_BAD_TIME"] == 1
    out = est.update(["a"], 5.0, [125.0], [0.0], [300.0], [25.0], [0.0])  # and it carries on
    assert out.status[0] == ReportStatus.UPDATED and np.all(np.isfinite(out.x_h))


def test_nan_reports_predict_only_and_the_next_report_is_a_reference():
    est = _fleet_with_history()
    x4 = est.state("a")["x_h"]
    out = est.update(["a"], 5.0, [np.nan], [np.nan], [np.nan], [np.nan], [np.nan])
    assert out.status[0] == ReportStatus.PREDICTED
    assert out.x_h[0, 0] == pytest.approx(x4[0] + x4[1], abs=1e-6)  # predicted one step
    # horizontal plane: the next report has no finite predecessor → reference only (predict)
    out = est.update(["a"], 6.0, [150.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.UPDATED  # the altitude was used
    assert out.x_h[0, 0] == pytest.approx(x4[0] + 2 * x4[1], abs=1e-6)
    out = est.update(["a"], 7.0, [175.0], [0.0], [300.0], [np.nan], [0.0])  # velocity east missing
    assert out.status[0] == ReportStatus.UPDATED
    st = est.state("a")
    assert all(np.all(np.isfinite(v)) for v in st.values() if isinstance(v, np.ndarray))
    assert est.counts["PREDICTED"] == 1


def test_position_jump_is_an_outlier_then_a_reinitialisation():
    est = _fleet_with_history()
    before = est.state("a")
    # 50 km away one second later: > 250 kt implied
    for k in range(3):
        out = est.update(["a"], 5.0 + k, [50_000.0 + 25 * k], [0.0], [300.0], [25.0], [0.0])
        assert out.status[0] == ReportStatus.REJECT_OUTLIER
        _assert_unchanged(before, est.state("a"))
    out = est.update(["a"], 8.0, [50_075.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REINIT_JUMP
    assert out.x_h[0, 0] == 50_075.0
    # a single glitch between good reports is dropped and tracking continues
    out = est.update(["a"], 9.0, [0.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REJECT_OUTLIER
    out = est.update(["a"], 10.0, [50_125.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.UPDATED
    # an altitude jump (10,000 ft in 1 s) too
    out = est.update(["a"], 11.0, [50_150.0], [0.0], [3300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.REJECT_OUTLIER
    assert est.counts["REJECT_OUTLIER"] == 5 and est.counts["REINIT_JUMP"] == 1


def test_gap_reinitialises_from_the_first_report_after_it():
    cfg = EstimatorConfig.thesis(max_gap_s=10.0)
    est = _fleet_with_history(cfg=cfg)
    out = est.update(["a"], 4.0 + 10.0, [350.0], [0.0], [300.0], [25.0], [0.0])
    assert out.status[0] == ReportStatus.UPDATED
    out = est.update(["a"], 14.0 + 10.5, [612.0], [40.0], [310.0], [25.0], [1.0])
    assert out.status[0] == ReportStatus.REINIT_GAP
    np.testing.assert_array_equal(out.x_h[0], [612.0, 25.0, 0.0, 40.0, 1.0, 0.0])
    assert est.state("a")["mode_h"] == 0


def test_fleet_appearing_leaving_and_bad_calls():
    est = FleetEstimator(capacity=2)
    out = est.update(["a", "b"], 0.0, [0, 1000], [0, 0], [300, 300], [25, 0], [0, 25])
    assert out.status.tolist() == [ReportStatus.INITIALISED] * 2
    out = est.update(["c", "a", "d"], [0.5, 1.0, 0.5], [5, 25, 9], [0, 0, 0], [300, 300, np.nan],
                     [25, 25, 0], [0, 0, 0])
    assert out.status.tolist() == [ReportStatus.INITIALISED, ReportStatus.UPDATED, ReportStatus.REJECT_NO_POSITION]
    assert np.all(np.isnan(out.x_h[2])) and "d" in est  # known, but without a state yet
    assert len(est) == 4
    est.remove(["b"])
    assert "b" not in est
    gone = est.prune(t_now=100.0, max_age_s=50.0)
    assert sorted(gone) == ["a", "c", "d"] and len(est) == 0
    out = est.update(["e"], 200.0, [0.0], [0.0], [300.0], [25.0], [0.0])  # a slot is reused
    assert out.status[0] == ReportStatus.INITIALISED
    with pytest.raises(ValueError, match="distinct"):
        est.update(["x", "x"], 1.0, [0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="shape"):
        est.update(["x", "y"], 1.0, [0, 0, 0], [0, 0], [0, 0])
    with pytest.raises(KeyError):
        est.remove(["nobody"])


def test_estimate_track_from_a_table_and_from_arrays():
    rng = np.random.default_rng(SEED + 8)
    s, _ = _track(rng, K=46, B=1)
    r = s.reports
    df = pd.DataFrame({"flight_id": "N123", "t": s.t, "east_m": r["east_m"][0], "north_m": r["north_m"][0],
                       "alt_m": r["alt_m"][0], "v_east_mps": r["v_east_mps"][0], "v_north_mps": r["v_north_mps"][0]})
    a = estimate_track(df)
    b = estimate_track(t=s.t, east=r["east_m"][0], north=r["north_m"][0], alt=r["alt_m"][0],
                       v_east=r["v_east_mps"][0], v_north=r["v_north_mps"][0], flight_id="N123")
    np.testing.assert_array_equal(a.x_h, b.x_h)
    assert a.flight_id == "N123" and len(a) == 46 and a.counts["UPDATED"] == 45
    assert a.position.shape == (46, 3) and a.velocity.shape == (46, 3)
    assert all(m.flight_id == "N123" for m in a.mcps)
    with pytest.raises(ValueError, match="flights"):
        estimate_track(pd.concat([df, df.assign(flight_id="N9")]))
    with pytest.raises(ValueError, match="missing column"):
        estimate_track(df.drop(columns="alt_m"))
    from hier_intent.io import Track
    tr = Track("N123", s.t, r["east_m"][0], r["north_m"][0], r["alt_m"][0], r["v_east_mps"][0], r["v_north_mps"][0])
    d = estimate_track(tr)
    np.testing.assert_array_equal(d.x_h, a.x_h)
    assert d.flight_id == "N123"
    ts = pd.Series(pd.to_datetime(s.t, unit="s", utc=True))
    c = estimate_track(df.assign(t=ts))
    np.testing.assert_allclose(c.x_h, a.x_h, rtol=1e-9, atol=1e-6)


def test_quantized_vertical_imm_step_wrapper():
    from hier_intent.inference.imm import vertical_plane
    pm = vertical_plane()
    A, Q = pm.transition(1.0)
    res = imm_step_quantized(np.log([[0.5, 0.5]]), np.array([[[300.0, 0.0], [300.0, 0.0]]]),
                             np.tile(np.diag([5.0, 1.0]), (1, 2, 1, 1)), pm.chain.P, A, Q, np.array([304.8]),
                             np.array([1.0, 0.0]), 2.0, 7.62, 8)
    assert res.x_comb.shape == (1, 2) and np.all(np.isfinite(res.P_comb))
    assert 300.0 < res.x_comb[0, 0] < 304.8


def test_standard_imm_small_batch_path_equals_the_batch_last_core():
    rng = np.random.default_rng(SEED + 9)
    pm = horizontal_plane()
    A, Q = pm.transition(1.0)
    B = 20  # > 16 filters: batch-last core; one aircraft at a time: the small-batch path
    x = rng.normal(size=(B, 2, 6)) * 5
    L = rng.normal(size=(B, 2, 6, 6))
    P = L @ np.swapaxes(L, -1, -2) + np.eye(6)
    lm = np.log(rng.dirichlet([1, 1], size=B))
    R = np.array([30.0, 30.0])
    for _ in range(5):
        y = rng.normal(size=(B, 2)) * 10
        big = imm_step_standard(lm, x, P, pm.chain.P, A, Q, y, C_POS, R)
        for i in range(0, B, 3):
            one = imm_step_standard(lm[i:i + 1], x[i:i + 1], P[i:i + 1], pm.chain.P, A, Q, y[i:i + 1], C_POS, R)
            for a, b in ((big.x_comb[i], one.x_comb[0]), (big.P_comb[i], one.P_comb[0]), (big.log_mu[i], one.log_mu[0]),
                         (big.P[i], one.P[0])):
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
        lm, x, P = big.log_mu, big.x, big.P


def test_agrees_with_filterpy_imm():
    fp = pytest.importorskip("filterpy.kalman")
    pm = horizontal_plane()
    A, Q = pm.transition(1.0)

    def kf(j):
        f = fp.KalmanFilter(6, 2)
        f.F, f.Q, f.H, f.R, f.P = A[j].copy(), Q[j].copy(), C_POS.copy(), np.eye(2) * 100.0, np.eye(6) * 100.0
        return f

    imm = fp.IMMEstimator([kf(0), kf(1)], np.array([0.5, 0.5]), pm.chain.P)  # same convention M[i, j]
    lm, x, P = np.log([[0.5, 0.5]]), np.zeros((1, 2, 6)), np.tile(np.eye(6) * 100.0, (1, 2, 1, 1))
    rng = np.random.default_rng(SEED + 10)
    for k in range(300):
        z = np.array([25.0 * k + rng.normal(0, 10), 200 * np.sin(k / 30) + rng.normal(0, 10)])
        imm.predict()
        imm.update(z)
        res = imm_step_standard(lm, x, P, pm.chain.P, A, Q, z[None], C_POS, np.array([100.0, 100.0]))
        lm, x, P = res.log_mu, res.x, res.P
        np.testing.assert_allclose(res.x_comb[0], imm.x.ravel(), rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(res.P_comb[0], imm.P, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(np.exp(lm[0]), imm.mu, rtol=1e-9, atol=1e-12)


def test_fuzzed_report_stream_never_crashes_or_poisons_the_state():
    # 8 aircraft, 400 calls of random subsets with NaN / inf values, jumps, stale and repeated times.
    rng = np.random.default_rng(SEED + 11)
    est = FleetEstimator(capacity=2)
    ids = [f"a{i}" for i in range(8)]
    t = np.zeros(8)
    pos = rng.uniform(-5000, 5000, (8, 2))
    for _ in range(400):
        sub = rng.choice(8, size=rng.integers(1, 9), replace=False)
        t[sub] += rng.choice([1.0, 0.0, -2.0, 0.5, 15.0], size=len(sub), p=[0.75, 0.05, 0.05, 0.1, 0.05])
        pos[sub] += rng.normal(0, 30, (len(sub), 2))
        cols = [pos[sub, 0].copy(), pos[sub, 1].copy(), rng.uniform(200, 400, len(sub)),
                rng.normal(0, 30, len(sub)), rng.normal(0, 30, len(sub))]
        for c in cols:
            c[rng.random(len(sub)) < 0.05] = np.nan
            c[rng.random(len(sub)) < 0.01] = np.inf
        cols[0][rng.random(len(sub)) < 0.03] += 1e6
        tt = t[sub].copy()
        tt[rng.random(len(sub)) < 0.01] = np.nan
        out = est.update([ids[i] for i in sub], tt, *cols)
        ok = np.isin(out.status, [s.value for s in (ReportStatus.UPDATED, ReportStatus.PREDICTED,
                                                    ReportStatus.INITIALISED, ReportStatus.REINIT_GAP,
                                                    ReportStatus.REINIT_JUMP)])
        assert np.all(np.isfinite(out.x_h[ok])) and np.all(np.isfinite(out.P_h[ok]))
    for f in est.flight_ids:
        st = est.state(f)
        if st["initialised"]:
            for k in ("x_h", "P_h", "x_v", "P_v", "P_h_modes", "P_v_modes"):
                assert np.all(np.isfinite(st[k])), (f, k)
            assert kf.is_symmetric_psd(st["P_h_modes"], rtol=1e-9) and kf.is_symmetric_psd(st["P_v_modes"], rtol=1e-9)
    assert sum(est.counts.values()) > 1000 and est.counts["REJECT_OUTLIER"] > 0


def test_single_aircraft_step_equals_the_batch_last_core_for_any_selection_order():
    # imm_step_standard with one aircraft (a layout adapter of the fast step) must equal the batch-last
    # core for any selection order, mask a NaN component and survive a mode with c_j = 0.
    from hier_intent.inference import imm as imm_mod
    rng = np.random.default_rng(SEED + 12)
    pm = horizontal_plane(P=np.array([[0.97, 0.03], [0.2, 0.8]]))
    A, Q = pm.transition(1.0)
    for rows in ([0, 3], [3, 0], [5, 1], [1, 2]):
        C = np.zeros((2, 6))
        C[[0, 1], rows] = 1.0
        x = rng.normal(size=(1, 2, 6)) * 5
        L = rng.normal(size=(1, 2, 6, 6))
        P = L @ np.swapaxes(L, -1, -2) + np.eye(6)
        lm = np.log(rng.dirichlet([1, 1], size=1))
        R = np.array([30.0, 12.0])
        for _ in range(4):
            y = rng.normal(size=(1, 2)) * 10
            one = imm_step_standard(lm, x, P, pm.chain.P, A, Q, y, C, R)
            xb, Pb = (np.ascontiguousarray(np.moveaxis(a, 0, -1)) for a in (x, P))
            ref = imm_mod.imm_cycle_standard_bl(np.ascontiguousarray(lm.T), xb, Pb, pm.chain.P, A, Q,
                                                np.ascontiguousarray(y.T), np.array(rows), R)
            for a, b in ((one.x_comb[0], ref.x_comb[:, 0]), (one.P_comb[0], ref.P_comb[..., 0]),
                         (one.log_mu[0], ref.log_mu[:, 0]), (one.P[0], ref.P[..., 0]),
                         (one.loglik[0], ref.loglik[:, 0]), (one.log_norm, ref.log_norm)):
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
            assert np.array_equal(one.P_comb[0], one.P_comb[0].T) and np.array_equal(one.P[0, 1], one.P[0, 1].T)
            lm, x, P = one.log_mu, one.x, one.P
    # a NaN component (masked), a mode with c_j = 0 (Π with a zero column is rejected by ModeChain,
    # so pass Π directly)
    y = np.array([[np.nan, 1.0]])
    res = imm_step_standard(lm, x, P, pm.chain.P, A, Q, y, C_POS, np.array([30.0, 30.0]))
    assert np.all(np.isfinite(res.x_comb))
    Pi0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    res = imm_step_standard(np.log([[0.5, 0.5]]), x, P, Pi0, A, Q, np.zeros((1, 2)), C_POS, np.array([30.0, 30.0]))
    assert np.exp(res.log_mu[0, 1]) == 0.0 and np.all(np.isfinite(res.x_comb))
    ref = imm_step_reference(np.log([0.5, 0.5]), x[0], P[0], Pi0, _std_filter(A, Q, np.zeros(2), C_POS, [30.0, 30.0]))
    np.testing.assert_allclose(res.x_comb[0], ref.x_comb, rtol=1e-10, atol=1e-10)
    assert np.exp(ref.log_mu[1]) == 0.0


# ------------------------------------------------------------------ the fast step against the reference step
def _std_filter(A, Q, y, C, R):
    """Mode filter j of :func:`imm_step_reference`: the standard predict + update (kalman.kf_*)."""
    def f(j, x0, P0):
        xp, Pp = kf.kf_predict(x0, P0, A[j], Q[j])
        u = kf.kf_update(xp, Pp, y, C, np.asarray(R, float))
        return u.x, u.P, float(u.loglik)
    return f


def _random_imm_state(rng, B, r, n):
    x = rng.normal(size=(B, r, n)) * 20
    L = rng.normal(size=(B, r, n, n))
    P = L @ np.swapaxes(L, -1, -2) + 0.5 * np.eye(n)
    return np.log(rng.dirichlet(np.ones(r), size=B)), x, P


def _assert_step_equal(fast, b, ref):
    for name in ("log_mu", "x", "P", "x_comb", "P_comb", "loglik"):
        a, e = getattr(fast, name)[b], getattr(ref, name)
        np.testing.assert_allclose(a, e, rtol=1e-10, atol=1e-10 * max(1.0, float(np.abs(e).max())), err_msg=name)
    np.testing.assert_allclose(fast.log_norm[b], ref.log_norm, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("r", [2, 3])
def test_fast_standard_step_equals_the_reference_step_on_random_batches(r):
    rng = np.random.default_rng(SEED + 20 + r)
    pm = horizontal_plane() if r == 2 else PlaneModel(
        (MotionModel("cv", 0.3), MotionModel("ct", 1.0), MotionModel("ct", 4.0)),
        ModeChain(np.array([[0.8, 0.15, 0.05], [0.1, 0.7, 0.2], [0.3, 0.3, 0.4]])))
    A, Q = pm.transition(1.0)
    for B in (1, 7, 60):
        lm, x, P = _random_imm_state(rng, B, r, 6)
        y = rng.normal(size=(B, 2)) * 30
        R = np.array([40.0, 25.0])
        fast = imm_step_standard(lm, x, P, pm.chain.P, A, Q, y, C_POS, R)
        for b in range(B):
            ref = imm_step_reference(lm[b], x[b], P[b], pm.chain.P, _std_filter(A, Q, y[b], C_POS, R))
            _assert_step_equal(fast, b, ref)


def test_fast_correlated_and_quantized_steps_equal_the_reference_step():
    from hier_intent.inference.imm import vertical_plane
    rng = np.random.default_rng(SEED + 30)
    pm = horizontal_plane()
    dt = rng.uniform(0.5, 2.0, 9)  # per-aircraft steps: per-aircraft A, Q, Π, M
    A, Q = pm.transition(dt)
    Pi = pm.chain.power(dt)
    lm, x, P = _random_imm_state(rng, 9, 2, 6)
    y, yp = rng.normal(size=(2, 9, 4)) * 30
    y[3, 1] = np.nan  # a masked component
    M = np.tile(M4, (9, 1)) ** dt[:, None]
    fast = imm_step_correlated(lm, x, P, Pi, A, Q, y, yp, C_POS_VEL, M, N4, R4)
    for b in range(9):
        def f(j, x0, P0, b=b):
            u = kf.correlated_kf_step(x0, P0, y[b], yp[b], A[b, j], Q[b, j], C_POS_VEL, M[b], N4, R4)
            return u.x, u.P, float(u.loglik)
        _assert_step_equal(fast, b, imm_step_reference(lm[b], x[b], P[b], Pi[b], f))
    vp = vertical_plane()
    Av, Qv = vp.transition(1.0)
    lm, x, P = _random_imm_state(rng, 6, 2, 2)
    x[..., 0] += 300.0
    zq = np.round((x[:, 0, 0] + rng.normal(0, 5, 6)) / 7.62) * 7.62
    zq[2] = np.nan  # no report: prediction only
    c = np.array([1.0, 0.0])
    fast = imm_step_quantized(lm, x, P, vp.chain.P, Av, Qv, zq, c, 2.0, 7.62, 8)
    for b in range(6):
        def f(j, x0, P0, b=b):
            xp, Pp = kf.kf_predict(x0, P0, Av[j], Qv[j])
            u = kf.quantized_kf_update(xp, Pp, zq[b], c, 2.0, 7.62, 8)
            return u.x, u.P, float(u.loglik)
        _assert_step_equal(fast, b, imm_step_reference(lm[b], x[b], P[b], vp.chain.P, f))


def test_single_mode_reference_step_is_the_plain_filter():
    rng = np.random.default_rng(SEED + 31)
    _, y = _track(rng)
    y = y[0]
    ct = MotionModel("ct", 0.8)
    A, Q = ct.matrices(1.0)
    x = np.array([y[0, 0], y[0, 1], 0.0, y[0, 2], y[0, 3], 0.0])
    P = np.diag([150.0, 1.5, 1.0, 150.0, 1.5, 1.0])
    lm, xm, Pm = np.zeros(1), x[None], P[None]
    for k in range(1, len(y)):
        def f(j, x0, P0, k=k):
            u = kf.correlated_kf_step(x0, P0, y[k], y[k - 1], A, Q, C_POS_VEL, M4, N4, R4)
            return u.x, u.P, float(u.loglik)
        res = imm_step_reference(lm, xm, Pm, np.ones((1, 1)), f)
        lm, xm, Pm = res.log_mu, res.x, res.P
        # the oracle: the thesis's literal A⁻¹ form (CT's A is invertible)
        ref = kf.correlated_kf_update_petovello(A @ x, A @ P @ A.T + Q, y[k], y[k - 1], A, Q, C_POS_VEL, M4, N4, R4)
        x, P = ref.x, ref.P
        np.testing.assert_allclose(res.x_comb, x, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(res.P_comb, P, rtol=1e-9, atol=1e-7)
        assert res.log_mu[0] == 0.0 and res.log_norm == pytest.approx(float(ref.loglik), rel=1e-9, abs=1e-9)
