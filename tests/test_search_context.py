"""Search with a per-aircraft context tilt (inference/search.py ``log_w``, issue #16).

Oracle: aircraft i's result with ``log_w[i]`` equals the search of a model whose transition
matrix is explicitly replaced by that aircraft's P_x, one aircraft at a time, whichever aircraft
share the batch; ``log_w=None`` and a zero tilt give today's search bit for bit."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.inference.matching import ModelArrays
from hier_intent.inference.search import (
    ChainTilt,
    SearchParams,
    best_path_products,
    goal_best_probability,
    goal_reach_probability,
    search_paths,
)
from hier_intent.navigation import NavigationModel
from test_search import random_model  # the same random sparse models (tests/test_search.py)

SEED = 20261221
FIELDS = ("aircraft", "states", "length", "stop", "offsets", "n_tested", "n_added", "informed", "goal", "n_searched")


def explicit_model(m: NavigationModel, w) -> ModelArrays:
    """``m`` with P replaced by P_x[i, j] = P[i, j] e^{w_j} / Σ_k P[i, k] e^{w_k}, built entry by entry."""
    P = m.transitions.toarray()
    Px = np.zeros_like(P)
    for i in range(P.shape[0]):
        row = [P[i, j] * np.exp(w[j]) for j in range(P.shape[1])]
        Px[i] = np.array(row) / sum(row)
    return ModelArrays.from_model(NavigationModel(m.states, sp.csr_array(Px), m.initial, m.observation, m.airport))


def one(ps, i: int) -> dict:
    a, b = int(ps.offsets[i]), int(ps.offsets[i + 1])
    return {"states": ps.states[a:b], "length": ps.length[a:b], "probability": ps.probability[a:b],
            "first": ps.first_probability[a:b], "distance": ps.distance_m[a:b], "stop": ps.stop[a:b],
            "n_searched": ps.n_searched[a:b], "cost": (ps.n_tested[i], ps.n_added[i]), "informed": ps.informed[i]}


def assert_same(a: dict, b: dict):
    assert a["states"].shape[0] == b["states"].shape[0]
    L = min(a["states"].shape[1], b["states"].shape[1]) if len(a["states"]) else 0
    np.testing.assert_array_equal(a["states"][:, :L], b["states"][:, :L])
    for k in ("length", "stop", "n_searched", "cost", "informed"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in ("probability", "first", "distance"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=0, err_msg=k)


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(SEED)
    m = random_model(rng, S=12, n_goal=2)
    ma = ModelArrays.from_model(m)
    N = 6
    p1 = rng.dirichlet(np.full(ma.n_states, 0.5), size=N)
    pos = rng.uniform(-4000, 4000, (N, 3))
    V = rng.uniform(30, 60, N)
    w = rng.normal(0.0, 1.2, (N, ma.n_states))
    goal = np.array([10, -1, 11, 10, -1, 11])
    return m, ma, p1, pos, V, w, goal


PARAMS = [SearchParams(p_min=0.02, t_max=400.0), SearchParams(p_min=0.01, t_max=600.0, continuation="most_likely"),
          SearchParams(p_min=0.02, t_max=400.0, continuation_revisit=True, condition_on_goal=False),
          SearchParams(p_min=0.03, continue_chain=False)]


@pytest.mark.parametrize("params", PARAMS)
def test_none_and_zero_tilt_are_todays_search(batch, params):
    _, ma, p1, pos, V, _, goal = batch
    base = search_paths(ma, p1, pos, V, params, goal=goal)
    for lw in (None, np.zeros_like(p1)):
        got = search_paths(ma, p1, pos, V, params, goal=goal, log_w=lw)
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(got, f), getattr(base, f), err_msg=f)
        for f in ("probability", "first_probability", "distance_m"):
            np.testing.assert_array_equal(getattr(got, f), getattr(base, f), err_msg=f)


@pytest.mark.parametrize("params", PARAMS)
def test_untilted_aircraft_are_bit_identical_beside_tilted_ones(batch, params):
    """A batch mixing aircraft with and without a context: the untilted ones get exactly the
    context-free search's paths (bit for bit), the tilted ones exactly their own batch's."""
    _, ma, p1, pos, V, w, goal = batch
    mixed = w.copy()
    mixed[[1, 3, 4]] = 0.0
    got = search_paths(ma, p1, pos, V, params, goal=goal, log_w=mixed)
    plain = search_paths(ma, p1, pos, V, params, goal=goal)
    tilted_only = np.array([0, 2, 5])
    alone = search_paths(ma, p1[tilted_only], pos[tilted_only], V[tilted_only], params, goal=goal[tilted_only],
                         log_w=w[tilted_only])
    exact = ("states", "length", "probability", "first", "distance", "stop", "n_searched", "cost", "informed")
    for i in (1, 3, 4):
        a, b = one(got, i), one(plain, i)
        for k in exact:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"aircraft {i} {k}")
    for k, i in enumerate(tilted_only):
        assert_same(one(got, i), one(alone, k))


@pytest.mark.parametrize("params", PARAMS)
def test_tilt_equals_the_explicitly_tilted_model(batch, params):
    """Every aircraft of a batch with different tilts = its own single-aircraft run on its P_x."""
    m, ma, p1, pos, V, w, goal = batch
    got = search_paths(ma, p1, pos, V, params, goal=goal, log_w=w)
    assert len(got)  # the batch finds paths
    for i in range(len(p1)):
        ref = search_paths(explicit_model(m, w[i]), p1[i:i + 1], pos[i:i + 1], V[i:i + 1], params, goal=goal[i:i + 1])
        assert_same(one(got, i), one(ref, 0))


def test_result_does_not_depend_on_the_batch(batch):
    _, ma, p1, pos, V, w, goal = batch
    params = PARAMS[0]
    full = search_paths(ma, p1, pos, V, params, goal=goal, log_w=w)
    order = np.array([4, 0, 5])
    sub = search_paths(ma, p1[order], pos[order], V[order], params, goal=goal[order], log_w=w[order])
    for k, i in enumerate(order):
        assert_same(one(sub, k), one(full, i))


def test_tilted_goal_bounds_equal_the_explicit_model(batch):
    m, ma, _, _, _, w, _ = batch
    goals = np.array([10, 11, 10])
    h = goal_reach_probability(ma, goals, 64, w[:3])
    b = goal_best_probability(ma, goals, 64, w[:3])
    M = best_path_products(ma, w[:3])
    for i in range(3):
        ex = explicit_model(m, w[i])
        np.testing.assert_allclose(h[i], goal_reach_probability(ex, goals[i:i + 1])[0], rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(b[i], goal_best_probability(ex, goals[i:i + 1])[0], rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(M[i], best_path_products(ex), rtol=1e-10, atol=1e-15)


def test_tilt_rows_are_distributions_and_checked(batch):
    _, ma, _, _, _, w, _ = batch
    t = ChainTilt(ma.P, w)
    rows = t.rows(np.arange(ma.n_states), np.zeros(ma.n_states, np.int64))
    np.testing.assert_allclose(rows.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.array_equal(rows > 0, ma.P > 0)  # A(s) unchanged
    with pytest.raises(ValueError, match="shape"):
        ChainTilt(ma.P, w[:, :3])
    with pytest.raises(ValueError, match="finite"):
        ChainTilt(ma.P, np.full_like(w, np.nan))


def test_extreme_weights_on_unreachable_states(batch):
    """A weight far above the others on a state a row cannot reach leaves that row's tilt intact
    (the row's own shift, as hier_intent.priors.tilt_rows)."""
    m, ma, _, _, _, w, _ = batch
    w2 = w[:2].copy()
    w2[:, 0] = 900.0  # e^{w − max} of every other state underflows
    t = ChainTilt(ma.P, w2)
    S = ma.n_states
    for i in range(2):
        dense = t.dense(np.array([i]))[0]
        np.testing.assert_allclose(dense, t.rows(np.arange(S), np.full(S, i)), rtol=1e-12, atol=0)
        np.testing.assert_allclose(dense.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.columns(np.arange(S), np.full(S, i)), dense.T, rtol=1e-12, atol=0)
        no0 = ma.P[:, 0] == 0  # rows that cannot reach state 0 keep their relative weights
        w_ref = np.where(np.arange(S) == 0, 0.0, w2[i])  # state 0 is unreachable from these rows
        ref = ma.P[no0] * np.exp(w_ref - w_ref.max())
        np.testing.assert_allclose(dense[no0], ref / ref.sum(axis=1, keepdims=True), rtol=1e-12, atol=0)
