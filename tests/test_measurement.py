"""ADS-B measurement model (docs/thesis.md §2, table 3.1): statistics with fixed seeds."""

import numpy as np
import pytest
from scipy import stats

from hier_intent.measurement import (REPORT_COLUMNS, gauss_markov, measure, measure_batch,
                                     quantize_altitude, simulate_reports)
from hier_intent.model import ADSBErrorModel, Behavior
from hier_intent.simulator.trajectory import TrueTrajectory
from hier_intent.units import FT, ft_to_m, m_to_ft

SEED = 20140601
ELEV = 1248.0 * FT  # KBTP field elevation


@pytest.fixture(scope="module")
def stationary():
    """20,000 aircraft standing at the origin for 300 reports (errors only)."""
    rng = np.random.default_rng(SEED)
    k, n = 300, 20000
    pos = np.zeros((k, n, 3))
    pos[..., 2] = np.linspace(0.0, 300.0, k)[:, None]  # a climb dithers the altitude quantizer
    vel = np.zeros((k, n, 2))
    return pos, measure_batch(rng, pos, vel, ADSBErrorModel(), elevation_m=ELEV)


def test_table_3_1_derived_parameters():
    m = ADSBErrorModel()
    # a = exp(−1/300) = 0.99667; table 3.1 prints a = 0.9966 and σ_pos = 12.26·sqrt(1 − 0.9966²)
    # = 1.01 m, i.e. it rounded a first: the driving s.d. agrees to 1.5%.
    assert m.correlation == pytest.approx(0.9966, abs=1e-4)
    assert m.position_radial_sd == pytest.approx(12.26, abs=0.01)
    assert m.position_driving_sd == pytest.approx(1.01, abs=0.015)
    assert m.velocity_radial_sd == pytest.approx(1.23, abs=0.01)
    assert m.velocity_driving_sd == pytest.approx(0.10, abs=0.005)


def test_gauss_markov_variance_and_autocorrelation():
    rng = np.random.default_rng(SEED)
    a, sd = 0.9, 2.0
    v = gauss_markov(rng, 400, (5000,), a, sd)
    assert v.shape == (400, 5000)
    # stationary from the first step: same variance at k = 0 and k = 399
    assert np.std(v[0]) == pytest.approx(sd, rel=0.03)
    assert np.std(v[-1]) == pytest.approx(sd, rel=0.03)
    r1 = np.sum(v[1:] * v[:-1]) / np.sum(v[:-1] ** 2)
    assert r1 == pytest.approx(a, abs=0.003)
    r5 = np.sum(v[5:] * v[:-5]) / np.sum(v[:-5] ** 2)
    assert r5 == pytest.approx(a**5, abs=0.006)
    w = v[1:] - a * v[:-1]  # driving noise: white with s.d. sd·sqrt(1 − a²)
    assert np.std(w) == pytest.approx(sd * np.sqrt(1 - a * a), rel=0.01)
    assert abs(np.sum(w[1:] * w[:-1]) / np.sum(w[:-1] ** 2)) < 0.005


def test_gauss_markov_shapes_seed_and_bad_arguments():
    v1 = gauss_markov(np.random.default_rng(1), 10, (3, 2), 0.5, 1.0)
    v2 = gauss_markov(np.random.default_rng(1), 10, (3, 2), 0.5, 1.0)
    assert v1.shape == (10, 3, 2) and np.array_equal(v1, v2)
    assert gauss_markov(np.random.default_rng(1), 7, 4, 0.5, 1.0).shape == (7, 4)
    assert gauss_markov(np.random.default_rng(1), 0, (2,), 0.5, 1.0).shape == (0, 2)
    for kw in ({"a": 1.0}, {"a": -1.2}, {"stationary_sd": -1.0}):
        args = {"a": 0.5, "stationary_sd": 1.0, **kw}
        with pytest.raises(ValueError):
            gauss_markov(np.random.default_rng(1), 5, (2,), **args)
    with pytest.raises(ValueError):
        gauss_markov(np.random.default_rng(1), -1, (2,), 0.5, 1.0)


def test_position_and_velocity_95_percent_bounds(stationary):
    _, out = stationary
    for k in (0, 150, 299):  # independent across aircraft, stationary in time
        r = np.hypot(out["east_m"][k], out["north_m"][k])
        assert np.quantile(r, 0.95) == pytest.approx(30.0, abs=0.8)
        v = np.hypot(out["v_east_mps"][k], out["v_north_mps"][k])
        assert np.quantile(v, 0.95) == pytest.approx(3.0, abs=0.08)
    # each axis is zero-mean normal with σ_rad (12.26 m)
    assert np.mean(out["east_m"][0]) == pytest.approx(0.0, abs=0.3)
    assert np.std(out["north_m"][-1]) == pytest.approx(12.26, rel=0.02)


def test_lag1_autocorrelation_matches_300s_time_constant(stationary):
    _, out = stationary
    a = ADSBErrorModel().correlation
    for c in ("east_m", "north_m", "v_east_mps", "v_north_mps"):
        e = out[c]
        r1 = np.sum(e[1:] * e[:-1]) / np.sum(e[:-1] ** 2)
        assert r1 == pytest.approx(a, abs=5e-4), c
        assert 1 - r1 == pytest.approx(1 - a, rel=0.15), c  # τ within 15%: not τ = 100 or 1000 s
    # driving noise σ_pos = σ_rad sqrt(1 − a²) ≈ 1.0 m (table 3.1: 1.01 m)
    w = out["east_m"][1:] - a * out["east_m"][:-1]
    assert np.std(w) == pytest.approx(ADSBErrorModel().position_driving_sd, rel=0.01)
    assert np.std(w) == pytest.approx(1.01, abs=0.02)


def test_altitude_bias_is_laplace_18m(stationary):
    pos, out = stationary
    err = out["alt_m"] - pos[..., 2]
    bias = err.mean(axis=0)  # per-flight bias estimate (noise and dithered quantization average out)
    b_mle = np.mean(np.abs(bias - np.median(bias)))  # Laplace scale MLE
    assert b_mle == pytest.approx(18.0, abs=0.6)
    assert abs(np.median(bias)) < 0.6
    ks = stats.kstest(bias, stats.laplace(loc=0.0, scale=18.0).cdf)
    assert ks.pvalue > 0.01
    # not a normal with the same variance
    assert stats.kstest(bias, stats.norm(0.0, 18.0 * np.sqrt(2)).cdf).pvalue < 1e-6
    # within a flight the residual (white noise + quantization) has variance R_v + q²/12
    resid = err - bias[None, :]
    assert np.var(resid) == pytest.approx(2.0 + (25 * FT) ** 2 / 12.0, rel=0.05)


def test_reported_altitude_is_on_the_25ft_msl_grid(stationary):
    _, out = stationary
    ft_msl = m_to_ft(out["alt_m"][:, :500] + ELEV)
    assert np.allclose(ft_msl / 25.0, np.round(ft_msl / 25.0), atol=1e-6)


def test_quantization_error_uniform_within_half_quantum():
    rng = np.random.default_rng(SEED)
    x = rng.uniform(-500.0, 3000.0, 200000)
    q = quantize_altitude(x, elevation_m=ELEV)
    e_ft = m_to_ft(q - x)
    assert e_ft.min() >= -12.5 - 1e-9 and e_ft.max() < 12.5 + 1e-9
    assert stats.kstest(e_ft, stats.uniform(-12.5, 25.0).cdf).pvalue > 0.01
    # midpoint rounding: exactly half a step rounds up
    assert m_to_ft(quantize_altitude(ft_to_m(12.5))) == pytest.approx(25.0)
    assert m_to_ft(quantize_altitude(ft_to_m(37.4))) == pytest.approx(25.0)
    assert m_to_ft(quantize_altitude(ft_to_m(-12.5))) == pytest.approx(0.0)
    # the grid is in feet MSL: with a 1,248 ft field, 0 ft above the field reports 1,250 ft MSL
    assert m_to_ft(quantize_altitude(0.0, elevation_m=ELEV)) == pytest.approx(2.0)


def test_other_nac_values_and_position_only():
    rng = np.random.default_rng(SEED)
    n = 20000
    pos, vel = np.zeros((2, n, 3)), np.zeros((2, n, 2))
    m = ADSBErrorModel(nacp=8, nacv=1)
    out = measure_batch(rng, pos, vel, m)
    assert np.quantile(np.hypot(out["east_m"][0], out["north_m"][0]), 0.95) == pytest.approx(92.6, rel=0.03)
    assert np.quantile(np.hypot(out["v_east_mps"][0], out["v_north_mps"][0]), 0.95) == pytest.approx(10.0, rel=0.03)
    po = measure_batch(rng, pos, vel, ADSBErrorModel(has_velocity=False))
    assert np.all(np.isnan(po["v_east_mps"])) and np.all(np.isnan(po["v_north_mps"]))
    assert np.quantile(np.hypot(po["east_m"][0], po["north_m"][0]), 0.95) == pytest.approx(30.0, rel=0.03)


def test_measure_batch_adds_errors_to_the_truth_and_checks_shapes():
    rng = np.random.default_rng(SEED)
    k, n = 50, 3
    pos = np.stack(np.meshgrid(np.arange(k), np.arange(n), indexing="ij"), -1).astype(float)
    pos = np.concatenate([pos * 100.0, np.full((k, n, 1), 300.0)], axis=-1)
    vel = np.full((k, n, 2), 40.0)
    out = measure_batch(rng, pos, vel)
    assert set(out) == {"east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"}
    assert all(v.shape == (k, n) for v in out.values())
    assert np.all(np.abs(out["east_m"] - pos[..., 0]) < 80.0)  # 6.5 σ
    assert np.all(np.abs(out["v_north_mps"] - 40.0) < 8.0)
    with pytest.raises(ValueError, match="shape"):
        measure_batch(rng, pos[..., :2], vel)
    with pytest.raises(ValueError, match="shape"):
        measure_batch(rng, pos, vel[:-1])
    bad = pos.copy()
    bad[3, 1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        measure_batch(rng, bad, vel)


def test_measure_single_flight_equals_batch_of_one():
    pos = np.column_stack([np.arange(20.0), np.zeros(20), np.full(20, 100.0)])
    vel = np.ones((20, 2))
    a = measure(np.random.default_rng(5), pos, vel)
    b = measure_batch(np.random.default_rng(5), pos[:, None], vel[:, None])
    assert a["east_m"].shape == (20,)
    for c in a:
        assert np.array_equal(a[c], b[c][:, 0])


def _traj(fid, k, t0=0.0, east0=0.0):
    t = t0 + np.arange(k, dtype=float)
    z = np.zeros(k)
    return TrueTrajectory(fid, t, east0 + 50.0 * np.arange(k), z.copy(), np.full(k, 300.0),
                          np.full(k, 50.0), z.copy(), z.copy(), np.full(k, 50.0), np.full(k, np.pi / 2),
                          z.copy(), np.zeros(k, bool), Behavior.NON_COMPLYING)


def test_simulate_reports_schema_and_vectorised_equivalence():
    trs = [_traj("a", 30), _traj("b", 10, t0=100.0, east0=5000.0), _traj("c", 25)]
    df = simulate_reports(trs, np.random.default_rng(3), elevation_m=ELEV)
    assert list(df.columns) == list(REPORT_COLUMNS)
    assert list(df.groupby("flight_id", sort=False).size()) == [30, 10, 25]
    assert list(df["flight_id"].unique()) == ["a", "b", "c"]
    b = df[df["flight_id"] == "b"]
    assert np.array_equal(b["t"].to_numpy(), 100.0 + np.arange(10))
    assert np.all(np.abs(b["east_m"].to_numpy() - (5000.0 + 50.0 * np.arange(10))) < 80.0)
    # same draws as one padded measure_batch call
    pos = np.zeros((30, 3, 3))
    vel = np.zeros((30, 3, 2))
    for j, tr in enumerate(trs):
        pos[: len(tr), j] = np.column_stack([tr.east, tr.north, tr.alt])
        vel[: len(tr), j] = np.column_stack([tr.v_east, tr.v_north])
    ref = measure_batch(np.random.default_rng(3), pos, vel, elevation_m=ELEV)
    assert np.array_equal(b["north_m"].to_numpy(), ref["north_m"][:10, 1])
    assert np.array_equal(df.loc[df.flight_id == "c", "alt_m"].to_numpy(), ref["alt_m"][:25, 2])


def test_simulate_reports_rejects_bad_input():
    bad = _traj("x", 5)
    bad.t = np.array([0.0, 1.0, 2.0, 4.0, 5.0])
    with pytest.raises(ValueError, match="spaced"):
        simulate_reports([bad], np.random.default_rng(0))
    empty = simulate_reports([], np.random.default_rng(0))
    assert list(empty.columns) == list(REPORT_COLUMNS) and len(empty) == 0
