"""Learners of the context priors (learning/context_prior.py): recovery of a known tilt, no spurious
tilt, shrinkage of rare categories, the runway confidence, and the training examples of a learned
navigation model."""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import logsumexp
from sklearn.base import clone

from hier_intent.navigation import NavigationModel
from hier_intent.priors import (LogLinearPrior, PerCategoryPrior, RunwayRulePrior, model_context_prior, tilt_log_probs,
                                tilt_rows, transition_log_likelihood)
from hier_intent.io import read_trajair
from hier_intent.model import TCPKind
from hier_intent.learning.context_prior import (LogLinearPriorLearner, PerCategoryPriorLearner, fit_runway_confidence,
                                                fit_tilt, group_means, score_test)
from hier_intent.learning.navigation_learner import NavigationModelLearner, sequence_rows

S, F = 6, 2
FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"


def _P(rng, S=S):
    P = rng.dirichlet(np.full(S, 2.0), size=S)
    P[0, 5] = 0.0  # one structural zero: A(s_0) excludes state 5
    return P / P.sum(axis=1, keepdims=True)


def _sample(rng, P, prior, X):
    """Transitions from the tilted P for contexts X: (src, dst)."""
    src = rng.integers(0, P.shape[0], len(X))
    Px = tilt_rows(P, src, prior.state_log_weights(X))
    dst = (Px.cumsum(axis=1) > rng.random(len(X))[:, None]).argmax(axis=1)
    return src, dst


def _centred(W):
    """W up to a constant per feature over the states (the unidentified direction of a destination tilt)."""
    return W - W.mean(axis=0)


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(0)
    P = _P(rng)
    W = rng.normal(0.0, 1.0, (S, F))
    truth = LogLinearPrior(["a", "b"], S, W=W)
    X = rng.normal(0.0, 1.0, (4000, F))
    src, dst = _sample(rng, P, truth, X)
    return P, W, X, src, dst


@pytest.fixture(scope="module")
def map_fit(synthetic):
    P, W, X, src, dst = synthetic
    return LogLinearPriorLearner(method="map").fit(X[:3000], src[:3000], dst[:3000], P, ["a", "b"])


def test_map_recovers_a_known_tilt(synthetic, map_fit):
    P, W, X, src, dst = synthetic
    est = map_fit.prior_
    # 3000 transitions over 6 × 2 weights: sampling error of each ≈ 0.05–0.1
    assert np.abs(_centred(map_fit.W_) - _centred(W)).max() < 0.3
    held = slice(3000, None)
    ll = transition_log_likelihood(P, src[held], dst[held], est.state_log_weights(X[held])).sum()
    ll0 = transition_log_likelihood(P, src[held], dst[held], np.zeros((1000, S))).sum()
    llt = transition_log_likelihood(P, src[held], dst[held], LogLinearPrior(["a", "b"], S, W=W).state_log_weights(
        X[held])).sum()
    assert ll > ll0 + 100  # context helps a lot (the true tilt has |W| ≈ 1)
    assert ll > llt - 15  # and comes near the true model's score
    assert map_fit.n_excluded_ == 0 and map_fit.W_sd_ is None
    assert map_fit.selected_.all() and map_fit.pvalues_.max() < 1e-10


def test_score_test_is_calibrated_under_no_tilt():
    """p-values of columns that do not tilt are uniform: ≈ 5 % below 0.05 (200 columns)."""
    rng = np.random.default_rng(8)
    P = _P(rng)
    X = rng.normal(size=(2000, 200))
    src, dst = _sample(rng, P, LogLinearPrior([], S), X[:, :0])
    with np.errstate(divide="ignore"):
        base = np.log(P[src])
    stat, df, pv = score_test(base, dst, X)
    assert np.all(df == S - 1)  # S − 1 directions: a constant over the states does not tilt
    assert 0.01 <= (pv < 0.05).mean() <= 0.10
    assert 0.35 <= (pv < 0.5).mean() <= 0.65


def test_score_test_is_within_source_states():
    """The labels' transition law Q differs from P (labels are observations) and the context only
    goes with the source state: no tilt within a row, so nothing may enter. Centred over all
    transitions the same column rejects "no tilt" (p ≈ 1e-13); centred per source state it does not."""
    rng = np.random.default_rng(0)
    M = 3000
    P = rng.dirichlet(np.full(S, 2.0), size=S)
    Q = 0.5 * P + 0.5 * rng.dirichlet(np.full(S, 2.0), size=S)
    src = rng.integers(0, S, M)
    X = (src / S - 0.5)[:, None] + 0.1 * rng.normal(size=(M, 1))
    dst = (Q[src].cumsum(axis=1) > rng.random(M)[:, None]).argmax(axis=1)
    base = np.log(P[src])
    assert score_test(base, dst, X - X.mean())[2][0] < 1e-8
    assert score_test(base, dst, X, groups=src)[2][0] > 0.05
    np.testing.assert_allclose(group_means(X, src)[:, 0], [X[src == i, 0].mean() for i in src])
    fit = LogLinearPriorLearner().fit(X, src, dst, P)
    assert not fit.selected_.any() and np.all(fit.W_ == 0)


def test_no_context_dependence_learns_no_tilt():
    rng = np.random.default_rng(1)
    P = _P(rng)
    X = rng.normal(0.0, 1.0, (3000, F))
    src, dst = _sample(rng, P, LogLinearPrior(["a", "b"], S), X)
    fit = LogLinearPriorLearner().fit(X[:2000], src[:2000], dst[:2000], P)
    assert np.abs(fit.W_).max() < 0.2  # sampling noise of each weight ≈ 0.06 on 2000 transitions
    h = slice(2000, None)
    ll = transition_log_likelihood(P, src[h], dst[h], fit.prior_.state_log_weights(X[h])).sum()
    ll0 = transition_log_likelihood(P, src[h], dst[h], np.zeros((1000, S))).sum()
    assert abs(ll - ll0) < 0.01 * abs(ll0)


def test_svi_agrees_with_map_and_reports_sd(synthetic, map_fit):
    P, W, X, src, dst = synthetic
    svi = LogLinearPriorLearner(method="svi", svi_steps=150, n_samples=100, rng=3).fit(
        X[:3000], src[:3000], dst[:3000], P, ["a", "b"])
    assert np.abs(_centred(svi.W_) - _centred(map_fit.W_)).max() < 0.15
    assert svi.W_sd_.shape == (S, F) and np.all(svi.W_sd_ > 0)
    assert set(svi.prior_.sd) == {"W"}
    assert svi.n_iter_ == len(svi.loss_history_) == 150  # the SVI steps' −ELBO, not the MAP start's losses
    assert map_fit.n_iter_ == len(map_fit.loss_history_) and map_fit.loss_history_[-1] < map_fit.loss_history_[0]


@pytest.fixture(scope="module")
def small_tilt():
    """400 examples of K = 4 outcomes (one impossible for the first 50) tilted by 2 features."""
    rng = np.random.default_rng(11)
    M, K = 400, 4
    base = np.log(rng.dirichlet(np.ones(K), size=M))
    base[:50, 3] = -np.inf
    X = rng.normal(size=(M, 2))
    W = np.array([[0.8, 0.0], [0.0, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    lp = tilt_log_probs(base, X @ W.T)
    y = (np.exp(lp).cumsum(axis=1) > rng.random(M)[:, None]).argmax(axis=1)
    return base, y, X


def _map_objective(base, y, X, sigma0):
    """−log p(y | W) + Σ_f ‖W_f‖ / σ0: the non-centred prior with τ profiled out (module docstring)."""
    def obj(v):
        W = v.reshape(base.shape[1], X.shape[1])
        logits = base + X @ W.T
        nll = -(logits[np.arange(len(y)), y] - logsumexp(logits, axis=1)).sum()
        return nll + np.linalg.norm(W, axis=0).sum() / sigma0
    return obj


def _hessian(base, y, X, W, sigma0):
    """Analytic Hessian of :func:`_map_objective` at W (all columns of W non-zero), (K·F, K·F)."""
    K, F = W.shape
    logits = base + X @ W.T
    p = np.exp(logits - logsumexp(logits, axis=1, keepdims=True))
    cov = np.einsum("mk,kl->mkl", p, np.eye(K)) - np.einsum("mk,ml->mkl", p, p)  # (M, K, K)
    H = np.einsum("mf,mg,mkl->kflg", X, X, cov).reshape(K * F, K * F)
    for f in range(F):
        n = np.linalg.norm(W[:, f])
        u = W[:, f] / n
        idx = np.arange(K) * F + f
        H[np.ix_(idx, idx)] += (np.eye(K) - np.outer(u, u)) / (sigma0 * n)
    return H


def test_map_is_the_group_lasso_optimum(small_tilt):
    """Oracle: the Pyro MAP over (τ, Z) is the minimiser of −log-lik + Σ_f ‖W_f‖/σ0 (a derivative-free
    search from elsewhere agrees), and τ_f² = σ0 ‖W_f‖ there."""
    base, y, X = small_tilt
    sigma0 = 0.3
    fit = fit_tilt(base, y, X, method="map", sigma0=sigma0, select_alpha=None)
    obj = _map_objective(base, y, X, sigma0)
    ref = minimize(obj, np.full(fit["W"].size, 0.1), method="Powell", options={"xtol": 1e-8, "ftol": 1e-12,
                                                                               "maxiter": 50000})
    assert obj(fit["W"].ravel()) <= ref.fun + 1e-6
    np.testing.assert_allclose(fit["W"], ref.x.reshape(fit["W"].shape), atol=1e-4)
    np.testing.assert_allclose(fit["tau"] ** 2, sigma0 * np.linalg.norm(fit["W"], axis=0), rtol=1e-3)
    assert fit["W_sd"] is None and fit["selected"].all()


@pytest.mark.slow
def test_svi_sd_is_the_mean_field_posterior_sd(small_tilt):
    """Oracle: SVI's recorded W_sd matches the mean-field Gaussian sd 1/√H_ii of the MAP objective
    (H its Hessian at the MAP) and its mean lies within 1.5 posterior sd of the MAP; the defaults
    (1000 Adam steps) are needed: 150 steps leave the sd at about half (init_scale 0.01)."""
    base, y, X = small_tilt
    sigma0 = 0.3
    m = fit_tilt(base, y, X, method="map", sigma0=sigma0, select_alpha=None)
    v = fit_tilt(base, y, X, method="svi", sigma0=sigma0, select_alpha=None, n_samples=400, seed=1)
    mf_sd = 1.0 / np.sqrt(np.diag(_hessian(base, y, X, m["W"], sigma0))).reshape(m["W"].shape)
    ratio = v["W_sd"] / mf_sd
    assert 0.6 < ratio.min() and ratio.max() < 1.6 and 0.8 < np.median(ratio) < 1.25, ratio
    assert np.all(np.abs(v["W"] - m["W"]) < 1.5 * mf_sd)  # seeds 1, 2, 5: at most 0.83 sd


def test_svi_is_seeded_and_leaves_no_global_state():
    """The SVI draws come from ``seed`` only, and the fit leaves torch's global RNG, thread count and
    Pyro's parameter store as it found them."""
    import pyro
    import torch

    base = np.log(np.full((50, 3), 1 / 3))
    y, X = np.arange(50) % 3, np.random.default_rng(0).normal(size=(50, 1))
    with pyro.get_param_store().scope():
        pyro.param("user_param", torch.ones(1))
        rng_state, threads = torch.get_rng_state().clone(), torch.get_num_threads()
        fits = [fit_tilt(base, y, X, method="svi", select_alpha=None, svi_steps=20, n_samples=10, seed=s)
                for s in (3, 3, 4)]
        assert torch.equal(torch.get_rng_state(), rng_state) and torch.get_num_threads() == threads
        assert list(pyro.get_param_store().keys()) == ["user_param"]
    np.testing.assert_array_equal(fits[0]["W_sd"], fits[1]["W_sd"])
    assert not np.array_equal(fits[0]["W_sd"], fits[2]["W_sd"])


def test_features_in_their_own_units(synthetic):
    """Standardisation is internal: scaling a feature by 100 scales its weights by 1/100."""
    P, W, X, src, dst = synthetic
    n = 1500
    a = LogLinearPriorLearner().fit(X[:n], src[:n], dst[:n], P)
    b = LogLinearPriorLearner().fit(X[:n] * [100.0, 1.0] + [7.0, 0.0], src[:n], dst[:n], P)
    np.testing.assert_allclose(b.W_ * [100.0, 1.0], a.W_, atol=1e-4)
    np.testing.assert_allclose(b.prior_.x0, a.prior_.x0 * [100.0, 1.0] + [7.0, 0.0])


def test_goal_and_behaviour_factors():
    rng = np.random.default_rng(2)
    n, G = 3000, 3
    X = rng.normal(size=(n, 1))
    pg = np.array([0.5, 0.3, 0.2])
    V = np.array([[1.0], [0.0], [-1.0]])
    lp = tilt_log_probs(np.log(pg), X @ V.T)
    g = (np.exp(lp).cumsum(axis=1) > rng.random(n)[:, None]).argmax(axis=1)
    p = 0.7
    y = rng.random(n) < 1 / (1 + np.exp(-(np.log(p / (1 - p)) + 1.5 * X[:, 0])))
    P = _P(rng)
    src, dst = _sample(rng, P, LogLinearPrior(["h"], S), X)
    fit = LogLinearPriorLearner().fit(X, src, dst, P, ["h"], goals=(X, g, pg), behavior=(X, y, p))
    assert np.abs(_centred(fit.V_) - _centred(V)).max() < 0.2
    assert fit.a_[0] == pytest.approx(1.5, abs=0.25)
    assert fit.prior_.n_goals == G


def test_goal_factor_per_example_base_recovers_a_known_tilt_and_refuses_noise():
    """Goal examples with their own context-free goal law (the first-passage law from where a leg
    starts): sampled from base · e^{V x}, V is recovered (up to its constant per feature) and W
    kept; with V = 0 the score test keeps the goal factor exactly context-free."""
    rng = np.random.default_rng(5)
    n, G = 3000, 4
    X = rng.normal(size=(n, 1))
    base = rng.dirichlet(np.ones(G), n)
    base[: n // 3, 3] = 0.0  # goal 3 unreachable from a third of the starts
    base /= base.sum(axis=1, keepdims=True)
    P = _P(rng)
    src, dst = _sample(rng, P, LogLinearPrior(["h"], S), X)
    for V in (np.array([[0.8], [0.0], [-0.8], [0.4]]), np.zeros((G, 1))):
        with np.errstate(divide="ignore"):
            lp = tilt_log_probs(np.log(base), X @ V.T)
        g = (np.exp(lp).cumsum(axis=1) > rng.random(n)[:, None]).argmax(axis=1)
        fit = LogLinearPriorLearner().fit(X, src, dst, P, ["h"], n_goals=G)
        W = fit.W_.copy()
        fit.fit_goals(X, g, base)
        np.testing.assert_array_equal(fit.prior_.W, W)
        assert fit.prior_.n_goals == G and fit.n_goal_examples_ == n
        if V.any():
            assert fit.goal_selected_.all()
            assert np.abs(_centred(fit.V_) - _centred(V)).max() < 0.15
        else:
            assert not fit.goal_selected_.any() and not fit.prior_.V.any()
    with pytest.raises(ValueError, match="fit the transitions first"):
        LogLinearPriorLearner().fit_goals(X, g, base)
    with pytest.raises(ValueError, match="per-example goal_prob"):
        fit.fit_goals(X, g, base[:10])


def test_per_category_shrinks_a_rare_category():
    rng = np.random.default_rng(4)
    P = _P(rng)
    table = np.zeros((3, S))
    table[1, 2] = table[2, 2] = 2.0  # categories 1 and 2 prefer state 2; 0 is context-free
    truth = PerCategoryPrior(["day"], S, categories=[0, 1, 2], state_table=table)
    codes = np.r_[np.zeros(1500), np.ones(1500), np.full(3, 2.0)][:, None]
    src, dst = _sample(rng, P, truth, codes)
    fit = PerCategoryPriorLearner().fit(codes, src, dst, P, ["day"])
    learned = fit.prior_.state_table
    assert np.abs(_centred(learned[1:2].T).T - _centred(table[1:2].T).T).max() < 0.3  # well populated
    # 3 examples of a category with the same true tilt: shrunk toward the context-free model
    assert np.abs(learned[2]).max() < 0.5 and np.abs(learned[2]).max() < 0.25 * np.abs(learned[1]).max()
    assert np.abs(learned[0]).max() < 0.15
    np.testing.assert_array_equal(fit.counts_, [1500, 1500, 3])
    assert np.all(fit.prior_.state_log_weights([[9.0]]) == 0)  # unseen category
    # above, the score test alone keeps the rare category out (exactly 0); with every category
    # entering, the shared scale τ still shrinks it: a weak prior (σ0 = 30) lets it follow its 3
    # examples, the default keeps it well below the populated category's tilt
    shrunk = PerCategoryPriorLearner(select_alpha=None).fit(codes, src, dst, P, ["day"]).table_
    loose = PerCategoryPriorLearner(select_alpha=None, sigma0=30.0).fit(codes, src, dst, P, ["day"]).table_
    assert np.abs(shrunk[2]).max() < 0.25 * np.abs(shrunk[1]).max()
    assert np.abs(shrunk[2]).max() < 0.3 * np.abs(loose[2]).max()
    np.testing.assert_allclose(shrunk[1], loose[1], atol=0.05)  # 1500 examples: the prior hardly matters


def test_runway_confidence_is_recovered():
    rng = np.random.default_rng(5)
    labels = np.array(["09", "27", "", "09", "27", ""], dtype=object)
    P = rng.dirichlet(np.full(6, 2.0), size=6)
    truth = RunwayRulePrior(labels, {"09": [1.0, 0.0], "27": [-1.0, 0.0]}, confidence=0.8)
    wind = rng.normal(0.0, 4.0, (3000, 2))
    src, dst = _sample(rng, P, truth, wind)
    fitted = fit_runway_confidence(RunwayRulePrior(labels, truth.params_dict()["runway_directions"], 0.5),
                                   wind, src, dst, P)
    assert fitted.confidence == pytest.approx(0.8, abs=0.03)
    assert fitted.runways == truth.runways and list(fitted.state_runways) == list(labels)


def test_sklearn_contract(map_fit):
    L = LogLinearPriorLearner(method="svi", sigma0=0.5, rng=7)
    c = clone(L)
    assert c.get_params() == L.get_params() and not hasattr(c, "prior_")
    assert clone(PerCategoryPriorLearner(sigma0=2.0)).get_params()["sigma0"] == 2.0
    assert L.set_params(lr=0.1) is L and L.lr == 0.1
    assert clone(map_fit).get_params() == map_fit.get_params()


def test_bad_input_is_one_line():
    P = np.eye(3)
    with pytest.raises(ValueError, match="same non-zero length"):
        LogLinearPriorLearner().fit(np.zeros((3, 1)), [0, 1], [0, 1], P)
    with pytest.raises(ValueError, match="state indices"):
        LogLinearPriorLearner().fit(np.zeros((2, 1)), [0, 3], [0, 1], P)
    with pytest.raises(ValueError, match="no training transition"):
        LogLinearPriorLearner().fit(np.zeros((2, 1)), [0, 1], [1, 2], P)
    with pytest.raises(ValueError, match="method"):
        fit_tilt(np.zeros((2, 2)), [0, 1], np.zeros((2, 1)), method="nuts")
    X, src = np.array([[0.0], [1.0]]), [0, 1]
    with pytest.raises(ValueError, match="P\\(g\\) > 0"):  # a goal reached that P(g) rules out: NaN fit before
        LogLinearPriorLearner().fit(X, src, src, P, goals=(X, [0, 1], [1.0, 0.0]))
    with pytest.raises(ValueError, match="p_complying"):
        LogLinearPriorLearner().fit(X, src, src, P, behavior=(X, [True, False], 1.0))


@pytest.fixture(scope="module")
def learned():
    """A small model learned on the committed TrajAir fixture (5 flights with METAR wind)."""
    reports = read_trajair(FIXTURE)
    L = NavigationModelLearner("KBTP", rng=0, preset="thesis", n_init=2, n_jobs=1, k_max=6,
                               n_clusters={k: 3 for k in TCPKind if k != TCPKind.GOAL}).fit(reports)
    return reports, L


def test_transition_examples_per_flight_and_per_report(learned):
    reports, L = learned
    flights = sorted(set(reports["flight_id"].astype(str)))
    Xf = np.arange(len(flights), dtype=float)[:, None] * [1.0, -1.0]
    src, dst, X = L.transition_examples(Xf, flight_ids=flights)
    assert len(src) == sum(len(s) - 1 for s in L.sequences_)
    np.testing.assert_array_equal(src, np.concatenate([s[:-1] for s in L.sequences_]))
    np.testing.assert_array_equal(dst, np.concatenate([s[1:] for s in L.sequences_]))
    # a per-report context constant within each flight gives the per-flight rows
    per_report = np.array([flights.index(f) for f in reports["flight_id"].astype(str)], float)[:, None] * [1.0, -1.0]
    src2, dst2, X2 = L.transition_examples(per_report, reports=reports)
    np.testing.assert_array_equal(src2, src)
    np.testing.assert_array_equal(X2, X)
    # per report: the report at the source MCP's detection (t itself as the context)
    _, _, Xt = L.transition_examples(reports["t"].to_numpy(float), reports=reports)
    rows, _ = sequence_rows(L.sequence_table_, L.model_)
    t_det = L.sequence_table_.frame["t_detect"].to_numpy()[np.concatenate([r[:-1] for r in rows])]
    assert np.all(Xt[:, 0] <= t_det) and np.all(t_det - Xt[:, 0] < 5.0)  # the last report at or before it
    with pytest.raises(ValueError, match="no context row"):
        L.transition_examples(Xf[1:], flight_ids=flights[1:])
    with pytest.raises(ValueError, match="flight_ids"):
        L.transition_examples(Xf)


def test_learned_prior_recorded_in_the_model_file(learned, tmp_path):
    reports, L = learned
    flights = sorted(set(reports["flight_id"].astype(str)))
    Xf = np.random.default_rng(6).normal(size=(len(flights), 2))
    src, dst, X = L.transition_examples(Xf, flight_ids=flights)
    G = len(L.model_.goal_states)
    fit = LogLinearPriorLearner().fit(X, src, dst, L.model_.transitions, ["wind_east_ms", "wind_north_ms"], n_goals=G)
    assert fit.prior_.n_goals == G and np.all(fit.prior_.goal_log_weights(X) == 0)
    enc = {"features": ["wind_east_mps", "wind_north_mps"], "per": "flight"}
    L.set_context_prior(fit.prior_, enc)
    back = NavigationModel.load(L.model_.save(tmp_path / "model.json"))
    prior, enc_back = model_context_prior(back)
    assert enc_back == enc
    np.testing.assert_array_equal(prior.state_log_weights(X), fit.prior_.state_log_weights(X))
