"""Exact inference on the DBN: forward algorithm == brute force == Pyro enumeration."""

import numpy as np
import pytest

from hier_intent.dbn import DBNParameters, mcp_log_likelihood, product_log_likelihood, sample_events
from hier_intent.inference.dbn_exact import (
    DBNPosterior,
    brute_force_posterior,
    enumerate_posterior,
    exact_posterior,
    exact_posterior_batch,
    total_variation,
)

SEED = 20261212


def tiny_params(**kw) -> DBNParameters:
    """S = 4: three TCP states of different kinds and one goal; asymmetric chains."""
    P = np.array([[0.1, 0.6, 0.3, 0.0],
                  [0.0, 0.2, 0.5, 0.3],
                  [0.3, 0.0, 0.2, 0.5],
                  [0.5, 0.5, 0.0, 0.0]])
    mean = np.array([[0, 0, 100], [1000, 0, 200], [1000, 1000, 300], [0, 1000, 0]], float)
    cov = np.stack([np.diag([200.0 ** 2, 200.0 ** 2, 50.0 ** 2])] * 3 + [np.diag([30.0 ** 2, 30.0 ** 2, 8.0 ** 2])])
    args = dict(behavior_prior=np.array([0.6, 0.4]), behavior_transition=np.array([[0.9, 0.1], [0.2, 0.8]]),
                nav_start=np.array([0.5, 0.3, 0.2, 0.0]), nav_transition=P, nav_mean=mean, nav_cov=cov,
                nav_kind=np.array([0, 1, 2, 3]), goal_index=np.array([3]),
                noncomplying_log_density=-np.log(np.pi * 5000.0 ** 2 * 1500.0),
                airspace_radius_m=5000.0, airspace_ceiling_m=1500.0)
    args.update(kw)
    return DBNParameters(**args)


def two_goal_params() -> DBNParameters:
    """S = 4 with two goals (states 2, 3) and two TCP states of the same kind."""
    P = np.array([[0.2, 0.5, 0.3, 0.0],
                  [0.4, 0.0, 0.0, 0.6],
                  [0.0, 1.0, 0.0, 0.0],
                  [1.0, 0.0, 0.0, 0.0]])
    mean = np.array([[0, 0, 100], [800, 0, 150], [-900, 0, 0], [900, 0, 0]], float)
    cov = np.stack([np.diag([300.0 ** 2, 300.0 ** 2, 60.0 ** 2])] * 2 + [np.diag([30.0 ** 2, 30.0 ** 2, 8.0 ** 2])] * 2)
    return DBNParameters(behavior_prior=np.array([0.7, 0.3]), behavior_transition=np.array([[0.95, 0.05], [0.1, 0.9]]),
                         nav_start=np.array([0.6, 0.4, 0.0, 0.0]), nav_transition=P, nav_mean=mean, nav_cov=cov,
                         nav_kind=np.array([0, 0, 3, 3]), goal_index=np.array([2, 3]),
                         noncomplying_log_density=-np.log(np.pi * 5000.0 ** 2 * 1500.0),
                         airspace_radius_m=5000.0, airspace_ceiling_m=1500.0)


def _events(params, n, T, seed=SEED):
    return sample_events(params, n, T, np.random.default_rng(seed))


def _assert_close(a: DBNPosterior, b: DBNPosterior, atol):
    for name in ("behavior", "previous", "next", "goal"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol, err_msg=name)


@pytest.mark.parametrize("make", [tiny_params, two_goal_params])
def test_exact_equals_brute_force(make):
    params = make()
    ev = _events(params, 4, 5)
    for i in range(4):
        a = exact_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        b = brute_force_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        _assert_close(a, b, 1e-10)
        np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=0, atol=1e-9)


def test_exact_on_unfitting_mcps_equals_brute_force():
    """MCPs far from every state (complying likelihood underflows in linear space)."""
    params = tiny_params()
    pos = np.array([[0, 0, 100], [40000.0, 0, 200], [1000, 0, 200], [1000, 1000, 300]], float)
    cov = np.broadcast_to(np.diag([25.0, 25.0, 9.0]), (4, 3, 3))
    kind = np.array([0, 1, 1, 2])
    a = exact_posterior(params, pos, cov, kind)
    b = brute_force_posterior(params, pos, cov, kind)
    _assert_close(a, b, 1e-10)
    assert a.behavior[1, 1] > 0.999  # the far MCP is non-complying
    assert np.all(np.isfinite(a.log_evidence))


def test_pyro_enumeration_equals_exact():
    params = two_goal_params()
    ev = _events(params, 2, 4, seed=SEED + 1)
    for i in range(2):
        a = exact_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        c = enumerate_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        _assert_close(a, c, 1e-10)
        tv = total_variation(a, c)
        assert tv["mean"] < 1e-10


def test_probabilities_sum_to_one():
    params = two_goal_params()
    ev = _events(params, 6, 8)
    for i in range(6):
        a = exact_posterior(params, ev["pos"][i], ev["cov"][i], ev["kind"][i])
        np.testing.assert_allclose(a.behavior.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(a.goal.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(a.previous.sum(axis=1), a.behavior[:, 0], atol=1e-12)
        # next: the predictive complying mass p_C β_CC + p_N β_NC
        B = params.behavior_transition
        np.testing.assert_allclose(a.next.sum(axis=1), a.behavior @ B[:, 0], atol=1e-12)
        for arr in (a.behavior, a.previous, a.next, a.goal):
            assert np.all(arr >= 0)


def test_transition_convention_is_row_to_column():
    """P[i, j] = p(next = j | now = i): pinned with a chain that only moves 0 → 1 → 2."""
    P = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    params = tiny_params(nav_transition=P, nav_kind=np.array([0, 0, 0, 3]),
                         nav_start=np.array([1.0, 0.0, 0.0, 0.0]),
                         behavior_prior=np.array([1.0, 0.0]),
                         behavior_transition=np.array([[1.0 - 1e-9, 1e-9], [0.5, 0.5]]))
    # an MCP of kind 0 halfway between states 0 and 1 (equal Gaussian likelihoods)
    pos = np.array([[0.0, 0.0, 100.0], [500.0, 0.0, 150.0]])
    cov = np.broadcast_to(np.eye(3), (2, 3, 3))
    a = exact_posterior(params, pos, cov, [0, 0])
    assert a.previous[0, 0] == pytest.approx(1.0, abs=1e-12)
    # from state 0 the chain must be in state 1 (the transposed convention would keep it at 0)
    assert a.previous[1, 1] == pytest.approx(1.0, abs=1e-8)
    assert a.next[1, 2] == pytest.approx(1.0, abs=1e-8)
    # goal absorption: 0 → 1 → 2 → goal 3
    np.testing.assert_allclose(params.goal_absorption[:, 0], 1.0)


def test_goal_absorption_solves_the_linear_system():
    params = two_goal_params()
    h = params.goal_absorption
    P = params.nav_transition
    # h[s] = Σ_j P[s, j] h[j] on transient states, e_g on goals
    np.testing.assert_allclose(h[:2], P[:2] @ h, atol=1e-12)
    np.testing.assert_array_equal(h[2:], np.eye(2))
    # by hand: from 1 the goal is 3 w.p. 0.6, else back to 0; from 0 → 2 w.p. 0.3 …
    # h0 = 0.2 h0 + 0.5 h1 + 0.3 e2, h1 = 0.4 h0 + 0.6 e3
    M = np.array([[0.8, -0.5], [-0.4, 1.0]])
    np.testing.assert_allclose(h[:2], np.linalg.solve(M, np.array([[0.3, 0.0], [0.0, 0.6]])), atol=1e-12)


def test_unreachable_goal_mass_is_none():
    P = np.array([[0.5, 0.5, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 1.0, 0.0]])
    params = tiny_params(nav_transition=P)
    h = params.goal_absorption
    np.testing.assert_array_equal(h[:2, 0], 0.0)
    np.testing.assert_allclose(h[2:, 0], 1.0)
    np.testing.assert_allclose(params.goal_table()[:2, -1], 1.0)


def test_batch_equals_single_flights():
    params = two_goal_params()
    ev = _events(params, 5, 7)
    lengths = np.array([7, 3, 5, 1, 7])
    ll = np.stack([product_log_likelihood(params, ev["pos"][i], ev["cov"][i], ev["kind"][i]) for i in range(5)])
    filt, logev = exact_posterior_batch(params, ll, lengths)
    for i in range(5):
        n = lengths[i]
        a = exact_posterior(params, ev["pos"][i, :n], ev["cov"][i, :n], ev["kind"][i, :n])
        np.testing.assert_allclose(filt[i, :n, :-1], a.previous, atol=1e-14)
        np.testing.assert_allclose(logev[i, :n], a.log_evidence, atol=1e-12)
        assert np.all(filt[i, n:] == 0)


def test_mcp_log_likelihood_matches_scipy():
    from scipy.stats import multivariate_normal

    params = tiny_params()
    rng = np.random.default_rng(SEED)
    pos = rng.normal(500.0, 400.0, (3, 3))
    A = rng.normal(size=(3, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2) * 100.0 + np.eye(3)
    kind = np.array([0, 2, 3])
    lc, lnc = mcp_log_likelihood(params, pos, cov, kind)
    for t in range(3):
        for s in range(4):
            if params.nav_kind[s] == kind[t]:
                ref = multivariate_normal(params.nav_mean[s], params.nav_cov[s] + cov[t]).logpdf(pos[t])
                assert lc[t, s] == pytest.approx(ref, rel=1e-12)
            else:
                assert lc[t, s] == -np.inf
    np.testing.assert_allclose(lnc, params.noncomplying_log_density + np.log(0.25))


@pytest.mark.parametrize("bad", ["nan", "shape_pos", "shape_cov", "kind", "kind_len"])
def test_bad_mcp_input_raises(bad):
    params = tiny_params()
    pos = np.zeros((2, 3))
    cov = np.broadcast_to(np.eye(3), (2, 3, 3)).copy()
    kind = np.array([0, 1])
    if bad == "nan":
        pos[1, 0] = np.nan
    elif bad == "shape_pos":
        pos = np.zeros((2, 2))
    elif bad == "shape_cov":
        cov = np.zeros((2, 2, 2))
    elif bad == "kind":
        kind = np.array(["CT->CV", "CV->CT"])
    elif bad == "kind_len":
        kind = np.array([0])
    with pytest.raises(ValueError):
        exact_posterior(params, pos, cov, kind)


@pytest.mark.parametrize("field,value", [
    ("nav_transition", np.full((4, 4), 0.3)),
    ("behavior_transition", np.array([[0.9, 0.2], [0.1, 0.9]])),
    ("behavior_prior", np.array([0.5, 0.6])),
    ("nav_start", np.array([1.0, 0.0, 0.0])),
    ("nav_cov", -np.stack([np.eye(3)] * 4)),
    ("nav_kind", np.array([0, 1, 2, 7])),
    ("goal_index", np.array([0])),
    ("nav_mean", np.full((4, 3), np.nan)),
])
def test_bad_parameters_raise(field, value):
    with pytest.raises(ValueError):
        tiny_params(**{field: value})


def test_impossible_event_raises():
    """Complying forever, starting in state 0, and an MCP of kind 1: zero probability."""
    params = tiny_params(behavior_prior=np.array([1.0, 0.0]), nav_start=np.array([1.0, 0.0, 0.0, 0.0]),
                         behavior_transition=np.array([[1.0, 0.0], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="impossible"):
        exact_posterior(params, np.zeros((1, 3)), np.eye(3)[None], [1])


def test_total_variation():
    params = two_goal_params()
    ev = _events(params, 1, 4)
    a = exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0])
    assert total_variation(a, a)["mean"] == 0.0
    b = exact_posterior(params.with_behavior(stickiness=0.6), ev["pos"][0], ev["cov"][0], ev["kind"][0])
    tv = total_variation(a, b)
    assert 0 < tv["behavior"] <= 1 and 0 <= tv["mean"] <= 1
    manual = 0.5 * np.abs(a.behavior - b.behavior).sum(axis=1).mean()
    assert tv["behavior"] == pytest.approx(manual)


def test_row_at_report_times():
    params = tiny_params()
    ev = _events(params, 1, 3)
    a = exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0], t=[10.0, 20.0, 20.0])
    np.testing.assert_array_equal(a.row_at([5.0, 10.0, 15.0, 20.0, 99.0]), [-1, 0, 0, 2, 2])
    with pytest.raises(ValueError):
        exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0], t=[10.0, 5.0, 20.0])


def test_exact_matches_extended_precision_forward():
    """The scaled forward pass equals a long-double recursion on the same likelihoods (to 1e-15)."""
    params = two_goal_params()
    ev = _events(params, 3, 12)
    pos = ev["pos"].copy()
    pos[:, 4] += 30000.0  # far MCPs: log-likelihoods of −10³ … −10⁴
    for i in range(3):
        a = exact_posterior(params, pos[i], ev["cov"][i], ev["kind"][i])
        ll = product_log_likelihood(params, pos[i], ev["cov"][i], ev["kind"][i]).astype(np.longdouble)
        A = params.product_transition().astype(np.longdouble)
        b = params.product_initial().astype(np.longdouble)
        for t in range(ll.shape[0]):
            u = (b if t == 0 else b @ A) * np.exp(ll[t] - ll[t].max())
            b = u / u.sum()
            np.testing.assert_allclose(a.previous[t], b[:-1].astype(float), rtol=0, atol=1e-15)
