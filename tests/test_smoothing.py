"""Tests of the GTSAM MCP smoother and the hybrid mode check (inference/smoothing.py)."""

import itertools

import numpy as np
import pandas as pd
import pytest

from hier_intent.model import ModeChangePoint
from hier_intent.learning.experiments import mode_detection as sc
from hier_intent.inference.estimation import EstimatorConfig, estimate_track
from hier_intent.inference.imm import MotionModel, vertical_plane
from hier_intent.inference.kalman import correlated_kf_step, is_symmetric_psd
from hier_intent.inference.smoothing import (
    ChainMeasurement,
    LinearChain,
    MCPSource,
    SmootherConfig,
    hybrid_chain_map,
    hybrid_mode_check,
    mcp_position_3d,
    mcps_for,
    rts_smoother,
    smooth_mcps,
    smooth_track_mcps,
    solve_chain,
    window_chain,
)

SEED = 8


def _track(S, i):
    return {k: v[i] for k, v in S.reports.items()}


# ------------------------------------------------------------------ oracle: RTS
def _one_mode_chain(rng, kind, L=25, q=0.5):
    m = MotionModel(kind, q)
    A, Q = m.matrices(np.full(L, 1.0))
    n = m.n
    Q = Q + 1e-3 * np.eye(n)  # SPD (the singular Wiener Q regularised, as in the smoother)
    x = np.zeros(n)
    x[0] = 100.0
    if n == 6:
        x[[1, 4]] = (20.0, -5.0)
    m0 = x + rng.normal(0, 1, n)
    P0 = np.diag(rng.uniform(1.0, 20.0, n))
    xs = [x]
    for j in range(L):
        x = A[j] @ x + np.linalg.cholesky(Q[j]) @ rng.normal(size=n)
        xs.append(x)
    meas = []
    idx = [0, 1, 3, 4] if n == 6 else [0]
    for j in range(1, L + 1):
        if j == 7:
            continue  # a missing report
        H = np.zeros((len(idx), n))
        H[np.arange(len(idx)), idx] = 1.0
        R = rng.uniform(0.5, 30.0, len(idx))
        meas.append(ChainMeasurement(j, H, H @ xs[j] + np.sqrt(R) * rng.normal(size=len(idx)), R))
    return LinearChain(m0, P0, A, Q, meas)


@pytest.mark.parametrize("kind", ["cv", "cv_hold", "ct", "ch", "cd"])
def test_gtsam_chain_equals_rts(kind):
    """One mode, white measurements: GTSAM means, marginal covariances and log-evidence = RTS / KF."""
    rng = np.random.default_rng(SEED)
    ch = _one_mode_chain(rng, kind)
    sol = solve_chain(ch, marginal_at="all")
    xs, Ps, ll = rts_smoother(ch.m0, ch.P0, ch.A, ch.Q, ch.meas)
    assert np.max(np.abs(sol.x - xs)) < 1e-6
    for j, c in sol.cov.items():
        assert np.max(np.abs(c - Ps[j])) < 1e-6
    assert abs(sol.log_evidence - ll) < 1e-6


def test_gtsam_chain_equals_augmented_rts_for_differenced_factors():
    """Binary (differenced ADS-B) factors: GTSAM = RTS on the lag-augmented state [x_j, x_{j−1}]."""
    rng = np.random.default_rng(SEED + 1)
    n, L = 6, 30
    m = MotionModel("ct", 1.0)
    A, Q = m.matrices(np.full(L, 1.0))
    Q = Q + 1e-4 * np.eye(n)
    idx = [0, 1, 3, 4]
    H = np.zeros((4, n))
    H[np.arange(4), idx] = 1.0
    Mc = np.full(4, 0.9966)
    x = np.array([0.0, 25.0, 0.3, 0.0, 3.0, -0.2])
    m0, P0 = x + rng.normal(0, 1, n), np.diag([150.0, 1.5, 1.0, 150.0, 1.5, 1.0])
    xs = [x]
    for j in range(L):
        x = A[j] @ x + np.linalg.cholesky(Q[j]) @ rng.normal(size=n)
        xs.append(x)
    meas = []
    for j in range(1, L + 1):
        Re = rng.uniform(0.01, 2.0, 4)
        y = H @ xs[j] - Mc * (H @ xs[j - 1]) + np.sqrt(Re) * rng.normal(size=4)
        meas.append(ChainMeasurement(j, H, y, Re, -Mc[:, None] * H))
    sol = solve_chain(LinearChain(m0, P0, A, Q, meas), marginal_at="all")
    # augmented z_j = [x_j, x_{j−1}]; z_0 = [x_0, u], u ~ N(0, I) never measured
    Aa = np.zeros((L, 2 * n, 2 * n))
    Aa[:, :n, :n] = A
    Aa[:, n:, :n] = np.eye(n)
    Qa = np.zeros((L, 2 * n, 2 * n))
    Qa[:, :n, :n] = Q
    za = np.concatenate([m0, np.zeros(n)])
    Pa = np.zeros((2 * n, 2 * n))
    Pa[:n, :n], Pa[n:, n:] = P0, np.eye(n)
    ma = [ChainMeasurement(mz.j, np.hstack([mz.H, mz.H_prev]), mz.y, mz.R) for mz in meas]
    zs, Zs, ll = rts_smoother(za, Pa, Aa, Qa, ma)
    assert np.max(np.abs(sol.x - zs[:, :n])) < 1e-6
    for j in range(L + 1):
        assert np.max(np.abs(sol.cov[j] - Zs[j][:n, :n])) < 1e-6
    assert abs(sol.log_evidence - ll) < 1e-6


def test_dense_oracle_and_regularisation_effect():
    """The smoother's ε (1e-4) against the exact ε = 0 posterior (dense joint Gaussian, singular Q)."""
    rng = np.random.default_rng(SEED + 2)
    S = sc.turn_scenario(rng, 1, 3.0)
    est = sc.run(S).track(0)
    cfg = SmootherConfig(velocity_white_var=None)
    ch, t = window_chain(_track(S, 0), est, "horizontal", 0.0, 19.0, 0, cfg)
    sol = solve_chain(ch, marginal_at=(len(t) - 1,))
    L, n = ch.L, ch.n
    A = ch.A
    Q0 = ch.Q - cfg.regularization * np.eye(n)  # the IMM's exact (singular) Q
    # joint prior of x_0..x_L: Σ_{j,i} = A_j Σ_{j−1,i} (i < j), Σ_jj = A Σ A' + Q
    N = (L + 1) * n
    mu = np.zeros(N)
    Sg = np.zeros((N, N))
    mu[:n], Sg[:n, :n] = ch.m0, ch.P0
    for j in range(1, L + 1):
        a, b = (j - 1) * n, j * n
        mu[b:b + n] = A[j - 1] @ mu[a:a + n]
        Sg[b:b + n, :b] = A[j - 1] @ Sg[a:a + n, :b]
        Sg[:b, b:b + n] = Sg[b:b + n, :b].T
        Sg[b:b + n, b:b + n] = A[j - 1] @ Sg[a:a + n, a:a + n] @ A[j - 1].T + Q0[j - 1]
    Hb, yb, Rb = [], [], []
    for mz in ch.meas:
        row = np.zeros((len(mz.y), N))
        row[:, mz.j * n:(mz.j + 1) * n] = mz.H
        if mz.H_prev is not None:
            row[:, (mz.j - 1) * n:mz.j * n] = mz.H_prev
        Hb.append(row)
        yb.append(mz.y)
        Rb.append(mz.R)
    Hb, yb, Rb = np.vstack(Hb), np.concatenate(yb), np.concatenate(Rb)
    Sy = Hb @ Sg @ Hb.T + np.diag(Rb)
    post = mu + Sg @ Hb.T @ np.linalg.solve(Sy, yb - Hb @ mu)
    exact = post.reshape(L + 1, n)
    pos, vel = [0, 3], [1, 4]
    assert np.max(np.abs(sol.x[:, pos] - exact[:, pos])) < 0.01  # m
    assert np.max(np.abs(sol.x[:, vel] - exact[:, vel])) < 0.01  # m/s
    Pexact = (Sg - Sg @ Hb.T @ np.linalg.solve(Sy, Hb @ Sg))[L * n:, L * n:]
    sd_g, sd_e = np.sqrt(np.diag(sol.cov[L])[pos]), np.sqrt(np.diag(Pexact)[pos])
    assert np.max(np.abs(sd_g - sd_e)) < 0.01


def test_graph_reproduces_the_correlated_noise_filter():
    """One mode and the filter's own measurement model: the smoothed last state is the filter's
    estimate (the differenced factors are the thesis's Petovello model)."""
    rng = np.random.default_rng(SEED + 3)
    S = sc.steady_scenario(rng, 1, 40)
    cfg = SmootherConfig(velocity_white_var=None)
    est = sc.run(S).track(0)
    ch, t = window_chain(_track(S, 0), est, "horizontal", 5.0, 40.0, 0, cfg)
    sol = solve_chain(ch, marginal_at=(ch.L,))
    hm = cfg.estimator.h_meas
    rep = _track(S, 0)
    y = np.column_stack([rep["east_m"], rep["v_east_mps"], rep["north_m"], rep["v_north_mps"]])
    C = hm.C
    x, P = ch.m0, ch.P0
    for j in range(1, ch.L + 1):
        k = int(t[j])
        M, N, R = hm.noise(1.0)
        r = correlated_kf_step(x, P, y[k], y[k - 1], ch.A[j - 1], ch.Q[j - 1], C, M, N, R)
        x, P = r.x, r.P
    assert np.max(np.abs(sol.x[-1] - x)) < 1e-6
    assert np.max(np.abs(sol.cov[ch.L] - P)) < 1e-6


# ------------------------------------------------------------------ MCP smoothing on turn scenarios
def _turn_start_errors(S, cfg):
    be = sc.run(S)
    T1 = S.change_times[0]
    out = []
    for i in range(S.n_runs):
        est = be.track(i)
        for s in smooth_track_mcps(_track(S, i), est, cfg):
            f = s.filtered
            if f.plane == "horizontal" and f.new_mode == 1 and abs(f.t_change - T1) <= 10:
                p = np.array([S.east[i, int(T1)], S.north[i, int(T1)]])
                out.append((np.hypot(*(f.state[[0, 3]] - p)), np.hypot(*(s.mcp.state[[0, 3]] - p)),
                            f.t_change - T1, s.mcp.t_change - T1, s))
    return out


@pytest.fixture(scope="module")
def turn_mc():
    S = sc.turn_scenario(np.random.default_rng(SEED + 4), 25, 2.5)
    return S, _turn_start_errors(S, SmootherConfig())


def test_smoothed_turn_start_position_beats_filtered(turn_mc):
    """Seeded Monte Carlo, 2.5 °/s turns: smoothed turn-start positions have a lower RMS error (the
    measured ratio is ≈ 0.55 against the dated CUSUM change time; the ADS-B position bias, ≈ 17 m
    RMS radially, is the floor)."""
    _, rec = turn_mc
    assert len(rec) >= 20
    ef = np.sqrt(np.mean([r[0] ** 2 for r in rec]))
    es = np.sqrt(np.mean([r[1] ** 2 for r in rec]))
    assert es < 0.75 * ef
    assert es > 10.0  # cannot beat the Gauss–Markov position bias


def test_change_time_refinement_reduces_error(turn_mc):
    _, rec = turn_mc
    tf = np.sqrt(np.mean([r[2] ** 2 for r in rec]))
    ts = np.sqrt(np.mean([r[3] ** 2 for r in rec]))
    assert tf > 0.5  # the CUSUM's k_c lags (docs/thesis.md §4)
    assert ts < 0.5 * tf
    s = rec[0][4]
    assert s.posterior.shape == s.t_candidates.shape == s.log_evidence.shape
    assert abs(s.posterior.sum() - 1.0) < 1e-12
    assert s.mcp.t_change == s.t_candidates[np.argmax(s.posterior)]


def test_evidence_refinement_of_turns(turn_mc):
    """horizontal_method="evidence" (log p(y | τ) of the CV/CT graphs) also beats the filtered turn
    starts; the default "rate" score is at least as good on these turns."""
    S, rec = turn_mc
    rec_e = _turn_start_errors(S, SmootherConfig(horizontal_method="evidence"))
    assert len(rec_e) == len(rec)
    ef = np.sqrt(np.mean([r[0] ** 2 for r in rec_e]))
    ee = np.sqrt(np.mean([r[1] ** 2 for r in rec_e]))
    er = np.sqrt(np.mean([r[1] ** 2 for r in rec]))
    assert ee < 0.85 * ef and er < 1.05 * ee
    s = rec_e[0][4]
    assert abs(s.posterior.sum() - 1.0) < 1e-12 and s.mcp.t_change == s.t_candidates[np.argmax(s.posterior)]


def test_no_refinement_keeps_change_time(turn_mc):
    S, _ = turn_mc
    est = sc.run(S).track(0)
    cfg = SmootherConfig(refine_change_time=False)
    for s in smooth_track_mcps(_track(S, 0), est, cfg):
        assert s.mcp.t_change == s.filtered.t_change
        assert len(s.t_candidates) == 1


def test_covariances_symmetric_psd_and_marginals(turn_mc):
    _, rec = turn_mc
    covs = np.array([r[4].mcp.covariance for r in rec])
    assert is_symmetric_psd(covs)
    assert np.all(np.linalg.eigvalsh(covs) > 0)
    # the smoothed position variance is close to the filter's (bias dominated) and finite
    assert np.all(np.isfinite(covs))
    assert np.all(np.sqrt(covs[:, 0, 0]) < 15.0)


def test_marginals_and_qr_route_agree():
    from hier_intent.inference import smoothing as sm

    rng = np.random.default_rng(SEED + 5)
    ch = _one_mode_chain(rng, "ct")
    X, xr, factors, logc = sm.chain_factors(ch)
    import gtsam

    g = gtsam.GaussianFactorGraph()
    for f in factors:
        g.push_back(f)
    sol = g.optimize()
    mg = gtsam.Marginals(g, sol)
    for j in (0, 10, ch.L):
        assert np.max(np.abs(mg.marginalCovariance(X[j]) - sm.marginal_qr(g, X, j))) < 1e-8


# ------------------------------------------------------------------ API and bad input
def test_api_types_order_and_sources():
    S = sc.turn_scenario(np.random.default_rng(SEED + 6), 1, 3.0)
    est = sc.run(S).track(0)
    df = pd.DataFrame(_track(S, 0))
    out = smooth_mcps(df, est)
    assert len(out) == len(est.mcps) >= 2
    for a, b in zip(out, est.mcps):
        assert isinstance(a, ModeChangePoint)
        assert (a.flight_id, a.plane, a.kind, a.new_mode, a.t_detect) == (b.flight_id, b.plane, b.kind, b.new_mode,
                                                                          b.t_detect)
        assert a.state.shape == b.state.shape and a.covariance.shape == b.covariance.shape
    assert mcps_for("filtered", df, est) == list(est.mcps)
    assert [m.t_change for m in mcps_for(MCPSource.SMOOTHED, df, est)] == [m.t_change for m in out]
    p = mcp_position_3d(out[0], est)
    assert p.shape == (3,) and np.all(np.isfinite(p))
    with pytest.raises(ValueError):
        MCPSource("best")


def test_bad_input_errors():
    S = sc.turn_scenario(np.random.default_rng(SEED + 7), 1, 3.0)
    rep = _track(S, 0)
    est = sc.run(S).track(0)
    with pytest.raises(ValueError, match="shape"):
        smooth_mcps({k: v[:-1] for k, v in rep.items()}, est)
    est_nocov = sc.run(S, store_covariances=False).track(0)
    with pytest.raises(ValueError, match="covariances"):
        smooth_mcps(rep, est_nocov)
    for bad in (dict(lag_s=-1.0), dict(estimate="median"), dict(regularization=0.0),
                dict(refine_planes=("up",)), dict(min_window_steps=0), dict(vertical_method="kalman"),
                dict(rate_model="ca"), dict(rate_q=0.0), dict(rate_q=()), dict(rate_q=(1e-3, np.nan)),
                dict(rate_acc_sd=0.0), dict(horizontal_method="argmax"), dict(turn_rate_q=-1.0)):
        with pytest.raises(ValueError):
            SmootherConfig(**bad)


def test_duplicate_and_nan_reports_handled_as_the_estimator():
    """Duplicate-time rows are rejected by the estimator and skipped by the smoother (the result is
    unchanged); NaN reports/components give no factor and the result stays finite and close."""
    S = sc.turn_scenario(np.random.default_rng(SEED + 8), 1, 3.0)
    rep = pd.DataFrame(_track(S, 0))
    rep["t"] = S.t
    est = estimate_track(rep)
    clean = smooth_mcps(rep, est)
    dup = pd.concat([rep.iloc[:15], rep.iloc[[14]], rep.iloc[15:24], rep.iloc[[23, 23]], rep.iloc[24:]],
                    ignore_index=True)
    est_d = estimate_track(dup)
    assert est_d.counts["REJECT_DUPLICATE"] == 3
    out_d = smooth_mcps(dup, est_d)
    assert len(out_d) == len(clean)
    for a, b in zip(out_d, clean):
        assert a.t_change == b.t_change
        assert np.allclose(a.state, b.state, atol=1e-9) and np.allclose(a.covariance, b.covariance, atol=1e-9)
    nan = rep.copy()
    nan.loc[12, ["east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]] = np.nan  # a pure prediction
    nan.loc[22, ["v_east_mps"]] = np.nan
    nan.loc[25, ["alt_m"]] = np.nan
    est_n = estimate_track(nan)
    assert est_n.counts["PREDICTED"] == 1
    out_n = smooth_mcps(nan, est_n)
    assert len(out_n) == len(est_n.mcps)
    for a in out_n:
        assert np.all(np.isfinite(a.state)) and np.all(np.isfinite(a.covariance))
    a = [m for m in out_n if m.plane == "horizontal" and m.new_mode == 1][0]
    b = [m for m in clean if m.plane == "horizontal" and m.new_mode == 1][0]
    assert abs(a.t_change - b.t_change) <= 1.0 and np.hypot(*(a.state[[0, 3]] - b.state[[0, 3]])) < 10.0


def test_short_window_left_filtered():
    S = sc.turn_scenario(np.random.default_rng(SEED + 9), 1, 3.0)
    est = sc.run(S).track(0)
    m = est.mcps[0]
    from hier_intent.inference.smoothing import smooth_mcp

    s = smooth_mcp(_track(S, 0), est, m, SmootherConfig(min_window_steps=500))
    assert not s.smoothed and s.mcp is m


def test_vertical_options_not_refined_and_evidence():
    """refine_planes without "vertical": vertical MCPs smoothed at k_c; vertical_method="evidence":
    candidates scored by the CH/CD graph's evidence."""
    S = sc.climb_scenario(np.random.default_rng(SEED + 10), 2, 500.0)
    be = sc.run(S)
    h_only = SmootherConfig(refine_planes=("horizontal",))
    for i in range(2):
        est = be.track(i)
        for s in smooth_track_mcps(_track(S, i), est, h_only):
            if s.mcp.plane == "vertical":
                assert s.mcp.t_change == s.filtered.t_change and s.smoothed
                assert s.mcp.state.shape == (2,) and is_symmetric_psd(s.mcp.covariance[None])
    for cfg in (SmootherConfig(vertical_method="evidence"), SmootherConfig(),
                SmootherConfig(rate_model="cd", rate_q=0.1), SmootherConfig(estimate="mean")):
        s = [s for s in smooth_track_mcps(_track(S, 0), be.track(0), cfg) if s.mcp.plane == "vertical"][0]
        assert len(s.t_candidates) > 1 and abs(s.posterior.sum() - 1.0) < 1e-12
        assert np.all(np.isfinite(s.log_evidence)) and is_symmetric_psd(s.mcp.covariance[None])
        if cfg.estimate == "map":
            assert s.mcp.t_change == s.t_candidates[np.argmax(s.posterior)]


def test_threshold_side_probabilities():
    """log P(|ż| > 200 ft/min) and log P(|ż| ≤ 200 ft/min) of a Gaussian ż: exact, and finite far in the tails."""
    from scipy.stats import norm

    from hier_intent.model import CD_VERTICAL_SPEED_THRESHOLD as thr
    from hier_intent.inference.smoothing import log_new_side

    m = np.array([-5.0, -1.2, -1.0, 0.0, 0.4, 1.0, 3.0, 50.0])
    sd = np.array([0.1, 0.3, 0.2, 0.05, 1.0, 0.01, 0.1, 0.1])
    l_cd, l_ch = log_new_side(m, sd, 1)
    p_cd = norm.cdf((-thr - m) / sd) + norm.sf((thr - m) / sd)
    assert np.allclose(np.exp(l_cd), p_cd, atol=1e-14) and np.allclose(np.exp(l_ch), 1 - p_cd, atol=1e-14)
    assert np.all(np.isfinite(l_cd)) and np.all(np.isfinite(l_ch)) and l_ch[-1] < -1e4 and l_cd[3] < -100
    l_new, l_old = log_new_side(m, sd, 0)  # new mode CH: the roles swap
    assert np.array_equal(l_new, l_ch) and np.array_equal(l_old, l_cd)


@pytest.fixture(scope="module")
def climb_mc():
    """Climb/descent change-time and 3-D position errors, filtered vs smoothed (300 and 500 ft/min)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_mcp_smoothing", Path(__file__).resolve().parents[1] / "benchmarks" / "mcp_smoothing.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    match_records, true_changes = bench.match_records, bench.true_changes
    rng = np.random.default_rng(SEED + 11)
    recs = []
    for v in (300.0, 500.0):
        S = sc.climb_scenario(rng, 12, v)
        be = sc.run(S)
        for i in range(S.n_runs):
            est = be.track(i)
            ch = true_changes(S.t, S.turn_rate[i], S.v_up[i], "interval")
            pos = np.column_stack([S.east[i], S.north[i], S.alt[i]])
            r, _ = match_records(smooth_track_mcps(_track(S, i), est), ch, pos, 10.0, "c", est,
                                 np.column_stack([S.v_east[i], S.v_north[i]]))
            recs += [x for x in r if x["plane"] == "vertical"]
    return recs


def test_vertical_rate_refinement_reduces_errors(climb_mc):
    """Seeded Monte Carlo: the rate-threshold refinement lowers the vertical change-time RMS error
    (measured ≈ 0.7 × filtered) and with it the along-track part of the 3-D MCP position error; the
    altitude error (the per-flight Laplace bias, ≈ 25 m RMS) is unchanged."""
    rec = climb_mc
    assert len(rec) >= 40
    r = lambda k: np.sqrt(np.mean([x[k] ** 2 for x in rec]))  # noqa: E731
    assert r("dt_f") > 1.0  # the CUSUM dates vertical changes late
    assert r("dt_s") < 0.85 * r("dt_f")
    assert r("along_s") < 0.85 * r("along_f")
    assert r("pos3_s") < 0.9 * r("pos3_f")
    assert abs(r("up_s") - r("up_f")) < 0.1 * r("up_f")


def test_bad_reports_in_a_vertical_window():
    """Duplicate-time rows and NaN altitudes inside a climb's window, as the estimator handles them."""
    S = sc.climb_scenario(np.random.default_rng(SEED + 12), 1, 500.0)
    rep = pd.DataFrame(_track(S, 0))
    rep["t"] = S.t
    est = estimate_track(rep)
    clean = [m for m in smooth_mcps(rep, est) if m.plane == "vertical"]
    dup = pd.concat([rep.iloc[:18], rep.iloc[[17]], rep.iloc[18:26], rep.iloc[[25, 25]], rep.iloc[26:]],
                    ignore_index=True)
    est_d = estimate_track(dup)
    assert est_d.counts["REJECT_DUPLICATE"] == 3
    out_d = [m for m in smooth_mcps(dup, est_d) if m.plane == "vertical"]
    assert len(out_d) == len(clean) >= 1
    for a, b in zip(out_d, clean):
        assert a.t_change == b.t_change
        assert np.allclose(a.state, b.state, atol=1e-9) and np.allclose(a.covariance, b.covariance, atol=1e-9)
    nan = rep.copy()
    nan.loc[[19, 21, 24], "alt_m"] = np.nan
    est_n = estimate_track(nan)
    out_n = [m for m in smooth_mcps(nan, est_n) if m.plane == "vertical"]
    assert len(out_n) == len(clean)
    for a, b in zip(out_n, clean):
        assert np.all(np.isfinite(a.state)) and np.all(np.isfinite(a.covariance))
        assert abs(a.t_change - b.t_change) <= 2.0 and abs(a.state[0] - b.state[0]) < 10.0


# ------------------------------------------------------------------ exact hybrid check
def _brute_force_modes(m0, P0, A, Q, meas, Pi, p_first):
    """Enumerate every mode sequence: exact log p(M, y) by the Kalman filter."""
    L = A.shape[0]
    seqs = list(itertools.product(range(A.shape[1]), repeat=L))
    lj = []
    for s in seqs:
        idx = np.array(s)
        _, _, ll = rts_smoother(m0, P0, A[np.arange(L), idx], Q[np.arange(L), idx], meas)
        lp = np.log(p_first[s[0]]) + sum(np.log(Pi[j, s[j - 1], s[j]]) for j in range(1, L))
        lj.append(ll + lp)
    lj = np.array(lj)
    post = np.exp(lj - lj.max())
    post /= post.sum()
    marg = np.array([[post[[k for k, s in enumerate(seqs) if s[j] == m]].sum() for m in range(2)] for j in range(L)])
    return np.array(seqs[int(np.argmax(lj))]), marg


def test_hybrid_exact_equals_brute_force_and_pruned():
    rng = np.random.default_rng(SEED + 11)
    pm = vertical_plane()
    L = 8
    A, Q = pm.transition(np.ones(L))
    Q = Q + 1e-4 * np.eye(2)
    z = 600 + np.concatenate([np.zeros(4), 2.0 * np.arange(1, L - 3)]) + rng.normal(0, 2.6, L)
    meas = [ChainMeasurement(j, np.array([[1.0, 0.0]]), np.array([z[j - 1]]), np.array([6.84])) for j in range(1, L + 1)]
    m0, P0 = np.array([600.0, 0.0]), np.diag([6.84, 0.5])
    Pi = pm.chain.power(np.ones(L))
    p_first = np.array([0.8, 0.2])
    modes, marg, pruned = hybrid_chain_map(m0, P0, A, Q, meas, Pi, p_first, marginals=True)
    bf_modes, bf_marg = _brute_force_modes(m0, P0, A, Q, meas, Pi, p_first)
    assert not pruned
    assert np.array_equal(modes, bf_modes)
    assert np.max(np.abs(marg - bf_marg)) < 1e-4
    pm_modes, _, pr = hybrid_chain_map(m0, P0, A, Q, meas, Pi, p_first, max_leaves=2 ** L)
    assert pr and np.array_equal(pm_modes, bf_modes)
    with pytest.raises(ValueError, match="max_leaves"):
        hybrid_chain_map(m0, P0, np.repeat(A, 4, 0), np.repeat(Q, 4, 0), meas, np.repeat(Pi, 4, 0), p_first,
                         exact_steps=12)


def test_hybrid_mode_check_on_a_turn():
    """30-step window around a 3 °/s turn start: the hybrid MAP modes are right on ≥ 90% of steps."""
    S = sc.turn_scenario(np.random.default_rng(SEED + 12), 1, 3.0)
    est = sc.run(S).track(0)
    hc = hybrid_mode_check(_track(S, 0), est, "horizontal", 10.0, 40.0, max_leaves=32)
    m_h, _ = S.true_modes()
    truth = m_h[0, 10:40]
    assert hc.hybrid.shape == hc.argmax.shape == hc.cusum.shape == truth.shape
    assert np.mean(hc.hybrid == truth) >= 0.9
    assert hc.pruned
    assert set(np.unique(hc.cusum)) <= {0, 1}


def test_estimator_config_roundtrip():
    """The smoother works with a non-default estimator configuration (position-only ADS-B)."""
    from hier_intent.model import ADSBErrorModel

    model = ADSBErrorModel(has_velocity=False)
    S = sc.turn_scenario(np.random.default_rng(SEED + 13), 1, 5.0, model=model)
    cfg_e = EstimatorConfig.thesis(model)
    est = sc.run(S, config=cfg_e, position_only=True).track(0)
    rep = {k: v[0] for k, v in S.reports.items() if not k.startswith("v_")}
    out = smooth_mcps(rep, est, SmootherConfig(estimator=cfg_e))
    assert len(out) == len(est.mcps)
    assert all(np.all(np.isfinite(m.state)) for m in out)


def test_smoothed_mcp_table_for_learning():
    """The learning switch: same rows and goal events, TCP rows smoothed (horizontal change times
    refined within the search range), the source recorded; a missing flight is an error."""
    from hier_intent.airports import load_airport
    from hier_intent.simulator.core import simulate_dataset
    from hier_intent.inference.extraction import estimator_config_for, extract_mcps
    from hier_intent.inference.smoothing import smoothed_mcp_table

    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 2, 1, np.random.default_rng(SEED + 14))
    cfg = estimator_config_for(ds.reports)
    tab = extract_mcps(ds.reports, ap, config=cfg)
    sm_cfg = SmootherConfig(estimator=cfg)
    out = smoothed_mcp_table(tab, ds.reports, sm_cfg)
    assert len(out.frame) == len(tab.frame) and out.config["mcp_source"] == "smoothed"
    f, s = tab.frame, out.frame
    assert list(s.columns) == list(f.columns)
    key = ["flight_id", "kind", "t_detect"]
    m = f.merge(s, on=key, suffixes=("_f", "_s"))
    assert len(m) == len(f)
    goal = m["kind"] == "goal"
    assert np.allclose(m.loc[goal, "east_m_f"], m.loc[goal, "east_m_s"])
    tcp = ~goal
    dt = (m.loc[tcp, "t_change_s"] - m.loc[tcp, "t_change_f"]).to_numpy()
    assert np.all(dt >= -sm_cfg.search_before_s) and np.all(dt <= sm_cfg.search_after_s)
    vert = m["kind"].isin(["CH->CD", "CD->CH"])
    assert vert.sum() >= 4 and np.any(m.loc[vert, "t_change_s"] != m.loc[vert, "t_change_f"])  # refined by default
    assert np.any(m.loc[tcp, "east_m_s"] != m.loc[tcp, "east_m_f"])
    assert np.all(np.isfinite(s[["east_m", "north_m", "alt_m", "sd_h_m", "sd_v_m"]].to_numpy()))
    for fid, g in s.groupby("flight_id", sort=False):
        assert np.all(np.diff(g["t_change"].to_numpy()) >= 0)
    with pytest.raises(ValueError, match="not in the data"):
        smoothed_mcp_table(tab, ds.reports[ds.reports["flight_id"] != ds.reports["flight_id"].iloc[0]], sm_cfg)
