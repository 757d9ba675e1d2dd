"""The DBN with context as an observed covariate (hier_intent.dbn, issue #16): exact inference
equals brute-force enumeration of an independently built tilted model, Pyro enumeration agrees,
the goal prior is the prior's, a batch never mixes flights, SMC / SVI approach exact."""

import numpy as np
import pytest

from hier_intent.dbn import DBNParameters, context_parameters, flight_context_rows, sample_events
from hier_intent.inference.dbn_approx import smc_posterior, svi_posterior, svi_posteriors
from hier_intent.inference.dbn_exact import (
    brute_force_posterior,
    enumerate_posterior,
    exact_posterior,
    exact_posterior_batch,
    total_variation,
)
from hier_intent.dbn import product_log_likelihood
from hier_intent.priors import FunctionPrior, NoContext
from test_dbn_exact import two_goal_params  # S = 4, goals 2 and 3, non-absorbing goal rows

SEED = 20261220



W_STATE = np.array([0.8, -0.5, 0.3, 0.0])
V_GOAL = np.array([1.5, -1.5])


def linear_prior(params) -> FunctionPrior:
    """A log-linear tilt of every factor by one feature x: w = x W, v = x V, u = 0.7 x."""
    return FunctionPrior(["x"], params.n_states, params.n_goals, states=lambda X: X[:, :1] * W_STATE,
                         goals=lambda X: X[:, :1] * V_GOAL, behavior=lambda X: 0.7 * X[:, 0])


def explicit_tilt(params: DBNParameters, x: float) -> DBNParameters:
    """The tilted model built independently of hier_intent.dbn: explicit loops, value iteration for
    the first-passage goal probabilities, the h-transform written out."""
    import dataclasses

    S, goals = params.n_states, list(params.goal_index)
    w, v = x * W_STATE, x * V_GOAL
    Pw = np.zeros((S, S))
    for i in range(S):
        row = [params.nav_transition[i, j] * np.exp(w[j]) for j in range(S)]
        Pw[i] = np.array(row) / sum(row)
    h = np.zeros((S, len(goals)))
    for _ in range(5000):  # first passage: goals absorbing
        new = np.zeros_like(h)
        for s in range(S):
            if s in goals:
                new[s, goals.index(s)] = 1.0
            else:
                new[s] = sum(Pw[s, j] * h[j] for j in range(S))
        h = new
    H = np.array([sum(h[s, g] * np.exp(v[g]) for g in range(len(goals))) + (1 - h[s].sum()) for s in range(S)])
    Px = np.zeros((S, S))
    for i in range(S):
        row = Pw[i] * H
        Px[i] = row / row.sum()
    start = params.nav_start * np.exp(w) * H
    re = params.nav_reentry * np.exp(w) * H
    pc = 1.0 / (1.0 + np.exp(-(np.log(params.behavior_prior[0] / params.behavior_prior[1]) + 0.7 * x)))
    return dataclasses.replace(params, nav_transition=Px, nav_start=start / start.sum(), nav_reentry=re / re.sum(),
                               behavior_prior=np.array([pc, 1 - pc]))


@pytest.fixture(scope="module")
def setting():
    params = two_goal_params()
    return params, linear_prior(params), sample_events(params, 3, 4, np.random.default_rng(SEED))


def test_no_context_is_the_same_model(setting):
    params, _, ev = setting
    assert params.with_context(None, [1.0]) is params
    assert params.with_context(NoContext(params.n_states, params.n_goals, ["x"]), [1.0]) is params
    a = exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0])
    b = exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0],
                        prior=NoContext(params.n_states, params.n_goals, ["x"]), context=[2.0])
    for name in ("behavior", "previous", "next", "goal", "log_evidence"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("x", [-1.3, 0.9])
def test_tilted_parameters_equal_the_explicit_model(setting, x):
    params, prior, _ = setting
    got, want = params.with_context(prior, [x]), explicit_tilt(params, x)
    for name in ("nav_transition", "nav_start", "nav_reentry", "behavior_prior"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(getattr(got, name).sum(axis=-1), 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("x", [-1.3, 0.9])
def test_exact_with_context_equals_brute_force(setting, x):
    params, prior, ev = setting
    oracle = explicit_tilt(params, x)
    for i in range(3):
        a = exact_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i], prior=prior, context=[x])
        b = brute_force_posterior(oracle, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        for name in ("behavior", "previous", "next", "goal"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10, err_msg=name)
        np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.goal.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_pyro_enumeration_with_context_equals_exact(setting):
    params, prior, ev = setting
    a = exact_posterior(params, ev["pos"][1], ev["cov"][1], ev["kind"][1], prior=prior, context=[1.1])
    b = enumerate_posterior(params, ev["pos"][1], ev["cov"][1], ev["kind"][1], prior=prior, context=[1.1])
    for name in ("behavior", "previous", "next", "goal"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-8, err_msg=name)


@pytest.mark.parametrize("x", [-2.0, 0.0, 1.0])
def test_goal_prior_is_the_priors(setting, x):
    """A complying flight's prior goal distribution is P'(g) e^{v_g(x)} / Z (P' the state-tilted chain)."""
    params, prior, _ = setting
    only_states = FunctionPrior(["x"], params.n_states, params.n_goals, states=lambda X: X[:, :1] * W_STATE)
    p0 = params.with_context(only_states, [x])
    base = p0.nav_start @ p0.goal_table()[:params.n_states]  # P'(g), "none" last
    want = base * np.exp(np.r_[x * V_GOAL, 0.0])
    px = params.with_context(prior, [x])
    got = px.nav_start @ px.goal_table()[:params.n_states]
    np.testing.assert_allclose(got, want / want.sum(), rtol=0, atol=1e-12)


def test_batch_never_mixes_flights(setting):
    params, prior, ev = setting
    X = np.array([[-1.0], [0.5], [2.0]])
    ll = np.stack([product_log_likelihood(params, ev["pos"][i], ev["cov"][i], ev["kind"][i]) for i in range(3)])
    filt, logev = exact_posterior_batch(params, ll, np.array([4, 2, 3]), prior=prior, context=X)
    for i, n in enumerate([4, 2, 3]):
        f1, e1 = exact_posterior_batch(params.with_context(prior, X[i]), ll[i:i + 1, :n])
        np.testing.assert_allclose(filt[i, :n], f1[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(logev[i, :n], e1[0], rtol=0, atol=1e-12)
        assert np.all(filt[i, n:] == 0)
    per = context_parameters(params, prior, X)
    assert [p.nav_start.tolist() for p in per] == [params.with_context(prior, x).nav_start.tolist() for x in X]


def _events_by_flight(ev, T):
    return {f"f{i}": (ev["pos"][i, :T], ev["cov"][i, :T], ev["kind"][i, :T], np.arange(float(T))) for i in range(3)}


CTX = {"f0": [-1.5], "f1": [0.4], "f2": [1.8]}


def test_smc_with_context_approaches_exact(setting):
    params, prior, ev = setting
    rng = np.random.default_rng(SEED)
    for f, (pos, cov, kind, t) in _events_by_flight(ev, 4).items():
        ex = exact_posterior(params, pos, cov, kind, t, prior=prior, context=CTX[f])
        ex0 = exact_posterior(params, pos, cov, kind, t)
        smc = smc_posterior(params, pos, cov, kind, t, 4000, rng, estimate="rao-blackwell", prior=prior,
                            context=CTX[f])
        # Rao–Blackwellised SMC at 4000 particles: TV ≲ 1/sqrt(N) per marginal (0.016); 0.03 is 2x that
        assert total_variation(smc, ex)["mean"] < 0.03
        # the context matters: exact with context differs from exact without it by more than the tolerance
        assert total_variation(ex, ex0)["goal"] > 0.05


def test_svi_batch_keeps_each_flights_chain(setting):
    """A batched fit with per-flight chains equals each flight's fit alone (Adam is element-wise)."""
    params, prior, ev = setting
    events = _events_by_flight(ev, 2)
    svi = svi_posteriors(params, events, guide="structured", n_steps=5, prior=prior, context=CTX)
    for f in ("f0", "f2"):
        one = svi_posterior(params, *events[f], guide="structured", n_steps=5, prior=prior, context=CTX[f])
        for name in ("behavior", "next", "goal"):
            np.testing.assert_allclose(getattr(one, name), getattr(svi[f], name), rtol=0, atol=1e-9)


@pytest.mark.slow
def test_svi_with_context_approaches_exact(setting):
    params, prior, ev = setting
    events = _events_by_flight(ev, 4)
    svi = svi_posteriors(params, events, guide="structured", n_steps=150, prior=prior, context=CTX)
    for f, e in events.items():
        ex = exact_posterior(params, *e, prior=prior, context=CTX[f])
        assert total_variation(svi[f], ex)["mean"] < 0.02  # structured guide: optimisation error only (0.003-0.007)


def test_sampling_with_context_follows_the_prior(setting):
    params, _, _ = setting
    strong = FunctionPrior(["x"], params.n_states, params.n_goals, behavior=lambda X: 30.0 * X[:, 0])
    X = np.array([[1.0]] * 40 + [[-1.0]] * 40)
    ev = sample_events(params, 80, 2, np.random.default_rng(SEED), prior=strong, context=X)
    assert np.all(ev["behavior"][:40, 0] == 0) and np.all(ev["behavior"][40:, 0] == 1)


def test_context_rows_by_flight_id():
    import pandas as pd

    df = pd.DataFrame({"a": [1.0, 2.0], "b": [3.0, 4.0]}, index=["f2", "f1"])
    np.testing.assert_array_equal(flight_context_rows(df, ["f1", "f2"]), [[2.0, 4.0], [1.0, 3.0]])
    np.testing.assert_array_equal(flight_context_rows({"f1": [5.0]}, ["f1"]), [[5.0]])
    with pytest.raises(ValueError, match="no context for 1 flight"):
        flight_context_rows(df, ["f1", "f9"])


def test_full_flights_follow_the_behaviour_tilt(setting):
    from hier_intent.dbn import FullModelOptions, sample_flights

    params, _, _ = setting
    strong = FunctionPrior(["x"], params.n_states, params.n_goals, behavior=lambda X: 40.0 * X[:, 0])
    X = np.array([[1.0], [-1.0], [1.0], [-1.0]])
    _, truth = sample_flights(params, 4, np.random.default_rng(SEED), max_events=3, prior=strong, context=X,
                              options=FullModelOptions(min_events=1))
    first = truth.groupby("flight_id", sort=True)["behavior"].first()
    assert list(first) == ["complying", "non-complying", "complying", "non-complying"]


def test_context_columns_are_selected_by_name():
    import pandas as pd

    df = pd.DataFrame({"b": [3.0, 4.0], "a": [1.0, 2.0]}, index=["f1", "f2"])
    np.testing.assert_array_equal(flight_context_rows(df, ["f2"], ["a", "b"]), [[2.0, 4.0]])
    with pytest.raises(ValueError, match="lacks the prior's feature"):
        flight_context_rows(df, ["f1"], ["a", "wind_e"])


def test_absorption_probabilities_stay_probabilities_and_goal_tilts_stay_finite():
    """First-passage probabilities of random sparse chains lie in [0, 1] (the linear solve's
    round-off is projected back), so any goal tilt gives finite destination log-weights."""
    from hier_intent.dbn import absorption_probabilities, context_state_log_weights
    from hier_intent.priors import FunctionPrior

    rng = np.random.default_rng(16)
    for _ in range(200):
        S, G = 14, 3
        P = rng.random((S, S)) * (rng.random((S, S)) < 0.3)
        P[np.arange(S), rng.integers(0, S, S)] += 1e-3
        P /= P.sum(axis=1, keepdims=True)
        goals = rng.choice(S, G, replace=False)
        h = absorption_probabilities(P, goals)
        assert (h >= 0).all() and (h.sum(axis=1) <= 1 + 1e-12).all()
        prior = FunctionPrior(["x"], S, G, goals=lambda X: X * np.array([1.0, -2.0, 0.5]))
        assert np.isfinite(context_state_log_weights(P, goals, prior, [[1.3]])).all()
