"""The predictive mixture (inference/forecast.py) and the forecast-error learner (learning/forecast_errors.py)."""

import numpy as np
import pandas as pd
import pytest
from scipy.special import logsumexp
from scipy.stats import chi2, multivariate_normal, norm
from sklearn.base import clone

from hier_intent.inference.forecast import ForecastMixture, local_axes_residuals, track_directions
from hier_intent.learning.forecast_errors import (ForecastErrorLearner, ForecastInputs, inputs_from_predictions,
                                                  load_forecast_errors, sigma_columns)

LA = np.array([10.0, 60.0, 120.0])


def _two_paths(n=1):
    """Two paths from the origin: east at 50 m/s and north at 40 m/s (climbing)."""
    east = np.stack([LA * 50.0, 0 * LA, 0 * LA], -1)
    north = np.stack([0 * LA, LA * 40.0, LA * 2.0], -1)
    means = np.broadcast_to(np.stack([east, north])[None], (n, 2, LA.size, 3)).copy()
    sig = np.broadcast_to(np.array([30.0, 10.0, 5.0]) * (1 + LA[:, None] / 60.0), (n, 2, LA.size, 3)).copy()
    return means, sig


def test_track_directions_and_local_axes():
    means, _ = _two_paths()
    d = track_directions(means)
    np.testing.assert_allclose(d[0, 0], [[1, 0]] * 3)
    np.testing.assert_allclose(d[0, 1], [[0, 1]] * 3)
    # a path standing still at first takes the direction of its first move; one never moving: east
    still = np.array([[[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 10, 0]], [[5, 5, 0]] * 4], float)
    ds = track_directions(still)
    np.testing.assert_allclose(ds[0, 0], [0, 1])
    np.testing.assert_allclose(ds[1], [[1, 0]] * 4)
    # along / cross / vertical: heading north, a point 3 m east is 3 m to the right (cross −3)
    r = local_axes_residuals(np.array([3.0, 4.0, 1.0]), np.zeros(3), np.array([0.0, 1.0]))
    np.testing.assert_allclose(r, [4.0, -3.0, 1.0])


def test_log_density_matches_scipy_oracle():
    means, sig = _two_paths()
    w = np.array([[0.3, 0.7]])
    mix = ForecastMixture(LA, means, w, sig)
    y = np.array([[[400.0, 50.0, 3.0], [1000.0, 2000.0, 90.0], [3000.0, 2000.0, 100.0]]])
    d = mix.directions[0]
    for q in range(LA.size):
        lp = []
        for c in range(2):
            u = np.array([d[c, q, 0], d[c, q, 1], 0.0])
            v = np.array([-d[c, q, 1], d[c, q, 0], 0.0])
            cov = sig[0, c, q, 0] ** 2 * np.outer(u, u) + sig[0, c, q, 1] ** 2 * np.outer(v, v) + \
                np.diag([0, 0, sig[0, c, q, 2] ** 2])
            lp.append(np.log(w[0, c]) + multivariate_normal(means[0, c, q], cov).logpdf(y[0, q]))
        assert mix.log_density(y)[0, q] == pytest.approx(logsumexp(lp), rel=1e-9)


def test_hpd_mass_is_chi2_for_one_gaussian_and_uniform_for_own_draws():
    rng = np.random.default_rng(1)
    means, sig = _two_paths(300)
    one = ForecastMixture(LA, means[:, :1], np.ones((300, 1)), sig[:, :1])
    y = one.sample(rng, 1)[:, 0]
    m = one.hpd_mass(y, rng, n_samples=1000)
    r = local_axes_residuals(y, one.means[:, 0], one.directions[:, 0]) / sig[:, 0]
    oracle = chi2(3).cdf((r ** 2).sum(-1))  # the Mahalanobis region of one Gaussian
    assert np.abs(m - oracle).max() < 0.06  # MC s.e. ≤ 0.016 per point
    mix = ForecastMixture(LA, means, np.tile([0.25, 0.75], (300, 1)), sig)
    u = mix.hpd_mass(mix.sample(rng, 1)[:, 0], rng, n_samples=300)
    for a in (0.5, 0.9):
        assert (u <= a).mean() == pytest.approx(a, abs=0.05)  # 900 draws: s.e. ≤ 0.017


def test_sample_weights_joint_and_quantiles():
    rng = np.random.default_rng(2)
    means, sig = _two_paths(1)
    mix = ForecastMixture(LA, means, np.array([[0.2, 0.8]]), sig * 1e-3)
    s = mix.sample(rng, 4000, joint=True)[0]  # (S, Q, 3)
    on_east = np.abs(s[:, :, 1]).max(1) < 1.0  # the whole draw on the east path
    on_north = np.abs(s[:, :, 0]).max(1) < 1.0
    assert (on_east | on_north).all()
    assert on_east.mean() == pytest.approx(0.2, abs=0.02)
    one = ForecastMixture(LA, means[:, :1], np.ones((1, 1)), sig[:, :1])
    q = one.marginal_quantiles([0.1, 0.5, 0.9], rng, n_samples=20000)  # (3, 1, Q, 3)
    sd_e = sig[0, 0, :, 0]  # heading east: along-track is east
    np.testing.assert_allclose(q[2, 0, :, 0] - means[0, 0, :, 0], norm.ppf(0.9) * sd_e, rtol=0.05)
    with pytest.raises(ValueError, match="sum to 1"):
        ForecastMixture(LA, means, np.array([[0.5, 0.6]]), sig)
    with pytest.raises(ValueError, match="levels"):
        one.marginal_quantiles([1.0], rng)


def _synthetic(n, rng, growth=(20.0, 8.0, 3.0)):
    """Windows of two paths (kind 0 and 1, weights w), the truth drawn from the weighted path with
    σ_a = 10 + growth_a t/60, … (kind 1: twice as large)."""
    means, _ = _two_paths(n)
    w = np.column_stack([np.full(n, 0.6), np.full(n, 0.4)])
    kind = np.tile([0, 1], (n, 1))
    base = np.array([10.0, 10.0, 5.0]) + np.outer(LA / 60.0, growth)  # (Q, 3)
    true_sig = np.stack([base, 2 * base])  # (K, Q, 3)
    mix = ForecastMixture(LA, means, w, true_sig[kind])
    y = mix.sample(rng, 1, joint=False)[:, 0]
    return ForecastInputs(LA, means, w, kind), y, true_sig


def test_learner_recovers_sigma_and_needs_no_scale_for_gaussian_errors(tmp_path):
    rng = np.random.default_rng(3)
    X, y, true_sig = _synthetic(2000, rng)
    lr = ForecastErrorLearner(kinds=("a", "b"), max_calibration_windows=400, n_samples=100, random_state=0)
    assert clone(lr).get_params() == lr.get_params()
    lr.fit(X, y, groups=np.arange(2000) // 10)
    np.testing.assert_allclose(lr.sigma_raw_, true_sig, rtol=0.08)
    np.testing.assert_allclose(lr.scale_, 1.0, atol=0.12)
    assert np.all(np.diff(lr.sigma_, axis=1) >= 0)  # grows with look-ahead
    # interpolation / extrapolation in look-ahead
    s = lr.sigma_at([60.0, 90.0, 240.0])
    np.testing.assert_allclose(s[:, 0], lr.sigma_[:, 1])
    np.testing.assert_allclose(s[:, 1], 0.5 * (lr.sigma_[:, 1] + lr.sigma_[:, 2]))
    assert np.all(s[:, 2] > lr.sigma_[:, 2])
    rows = pd.DataFrame({"source": ["a", "b", "b"], "lookahead_s": [60.0, 90.0, 240.0]})
    cols = sigma_columns(rows, lr)
    np.testing.assert_allclose(cols[["sigma_along_m", "sigma_cross_m", "sigma_vertical_m"]].to_numpy(),
                               [s[0, 0], s[1, 1], s[1, 2]])
    with pytest.raises(ValueError, match="not in the forecast errors"):
        sigma_columns(rows.assign(source="c"), lr)
    lr.save(tmp_path / "fe.json")
    back = load_forecast_errors(tmp_path / "fe.json")
    np.testing.assert_allclose(back.mixture(X).log_density(y), lr.mixture(X).log_density(y))
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not a forecast-errors file"):
        load_forecast_errors(tmp_path / "bad.json")


def test_learner_scale_widens_heavy_tailed_errors_and_blend_share():
    rng = np.random.default_rng(4)
    X, y, _ = _synthetic(1000, rng)
    # heavy tails: a tenth of the truths 4× further off their path
    off = rng.random(1000) < 0.1
    y_heavy = y.copy()
    y_heavy[off] = X.means[off, 0] + 4 * (y[off] - X.means[off, 0])
    lr = ForecastErrorLearner(kinds=("a", "b"), max_calibration_windows=400, n_samples=100).fit(X, y_heavy)
    cov = np.asarray(lr.coverage_crossfit_["after"])
    assert np.all(np.abs(cov - 0.9) < 0.03)
    # blend: a third kind whose share the EM learns; the truth never follows it → share ≈ 0
    far = X.means[:, :1] + 5000.0
    Xb = ForecastInputs(LA, np.concatenate([X.means, far], 1), np.column_stack([X.weights, np.ones(1000)]),
                        np.column_stack([X.kind, np.full(1000, 2)]))
    lb = ForecastErrorLearner(kinds=("a", "b", "dr"), blend_kind="dr", calibrate=None).fit(Xb, y)
    assert np.all(lb.blend_share_ < 0.01)
    with pytest.raises(ValueError, match="y must be"):
        lr.fit(X, y[:10])


def test_inputs_from_predictions_normalises_and_orders():
    rows = pd.DataFrame({"window": [0] * 4 + [1] * 2, "path": [0, 0, 1, 1, 0, 0],
                         "lookahead_s": [10.0, 20.0] * 3, "east_m": np.arange(6.0), "north_m": 0.0, "alt_m": 0.0,
                         "path_probability": [0.2, 0.2, 0.6, 0.6, 0.9, 0.9],
                         "source": ["intent"] * 4 + ["mode_only"] * 2})
    X = inputs_from_predictions(rows, 2)
    np.testing.assert_allclose(X.weights, [[0.75, 0.25], [1.0, 0.0]])
    np.testing.assert_allclose(X.means[0, 0, :, 0], [2.0, 3.0])  # most probable first
    np.testing.assert_array_equal(X.kind, [[0, 0], [1, -1]])
    with pytest.raises(ValueError, match="not in"):
        inputs_from_predictions(rows.assign(source="x"), 2)
    with pytest.raises(ValueError, match="no path"):
        inputs_from_predictions(rows, 3)


def test_crossfit_share_recovers_dead_reckoning_when_the_truth_is_straight():
    """Synthetic windows whose truth is the straight line plus Gaussian noise, the paths 400 m off it:
    the cross-fitted dead-reckoning share goes to the top of the grid; with truth on the paths, to the bottom."""
    from hier_intent.learning.forecast_errors import BLEND_GRID

    rng = np.random.default_rng(7)
    n = 600
    means, _ = _two_paths(n)
    cv = means[:, :1] + np.array([0.0, 400.0, 0.0])  # the straight line, 400 m north of the east path
    X = ForecastInputs(LA, np.concatenate([means, cv], 1), np.column_stack([np.full(n, 0.6), np.full(n, 0.4),
                                                                             np.ones(n)]), np.tile([0, 1, 2], (n, 1)))
    sd = np.array([20.0, 15.0, 5.0])
    y_cv = cv[:, 0] + rng.normal(0, 1, (n, LA.size, 3)) * sd
    groups = np.arange(n) // 10  # 60 "flights"
    lr = ForecastErrorLearner(kinds=("a", "b", "cv"), blend_kind="cv", calibrate=None).fit(X, y_cv, groups)
    assert np.all(lr.blend_share_ >= 0.99) and lr.share_crossfit_["grid"] == BLEND_GRID.tolist()
    np.testing.assert_allclose(lr.sigma_[2], np.broadcast_to(sd, (LA.size, 3)), rtol=0.15)
    y_path = means[:, 0] + rng.normal(0, 1, (n, LA.size, 3)) * sd
    lp = ForecastErrorLearner(kinds=("a", "b", "cv"), blend_kind="cv", calibrate=None).fit(X, y_path, groups)
    assert np.all(lp.blend_share_ <= 0.01)
    # the in-sample EM alternative is still there
    le = ForecastErrorLearner(kinds=("a", "b", "cv"), blend_kind="cv", blend_fit="em", calibrate=None).fit(X, y_cv)
    assert np.all(le.blend_share_ > 0.95) and le.share_crossfit_ == {}
