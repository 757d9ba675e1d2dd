"""Navigation-intent search (thesis algs. 5–6): guarantees, brute-force references, batching."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.model import NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.inference.matching import ModelArrays
from hier_intent.inference.search import (SearchParams, StopReason, best_path_products, continuation_costs,
                              continuation_successors,
                              goal_best_probability, goal_reach_probability, informed_search, search_paths,
                              uninformed_search)

SEED = 20140601


def random_model(rng, S=12, branching=4, n_terminal=2, n_goal=1, scale=3000.0):
    """A sparse random model; the last ``n_goal`` states are goals, ``n_terminal`` others absorb."""
    means = rng.uniform(-scale, scale, (S, 3))
    means[:, 2] = rng.uniform(0, 600, S)
    kinds = [TCPKind.TURN_START] * (S - n_goal) + [TCPKind.GOAL] * n_goal
    states = [NavigationState(i, kinds[i], means[i], 200.0 ** 2, 30.0 ** 2, f"s{i}") for i in range(S)]
    P = np.zeros((S, S))
    for i in range(S):
        nxt = rng.choice([j for j in range(S) if j != i], size=branching, replace=False)
        P[i, nxt] = rng.dirichlet(np.ones(branching))
    for i in rng.choice(S - n_goal, size=n_terminal, replace=False):
        P[i] *= 0.5
        P[i, i] = 0.5
    return NavigationModel(states, sp.csr_array(P), np.full(S, 1.0 / S), sp.identity(S, format="csr"), "thesis")


def setup(rng, N=5, **kw):
    m = random_model(rng, **kw)
    ma = ModelArrays.from_model(m)
    p1 = rng.dirichlet(np.full(ma.n_states, 0.5), size=N)
    pos = rng.uniform(-4000, 4000, (N, 3))
    V = rng.uniform(30, 60, N)
    return ma, p1, pos, V


def path_sets(ps, i):
    return {tuple(int(s) for s in ps.states[r, :ps.length[r]]): float(ps.probability[r])
            for r in range(ps.offsets[i], ps.offsets[i + 1])}


def brute_uninformed(ma, p1, pos, V, p_min, t_max, max_depth):
    """Reference alg. 5 by explicit recursion."""
    out = {}

    def D(path):
        d = np.linalg.norm(ma.means[path[0]] - pos)
        return d + sum(ma.step[a, b] for a, b in zip(path[:-1], path[1:]))

    def grow(path, p):
        s = path[-1]
        stop = ma.terminal[s] or D(path) >= t_max * V or len(path) >= max_depth
        kids = [] if stop else [(j, p * ma.P[s, j]) for j in range(ma.n_states)
                                if ma.P[s, j] > 0 and p * ma.P[s, j] >= p_min]
        if not kids:
            out[tuple(path)] = p
        for j, q in kids:
            grow(path + [j], q)

    for s in range(ma.n_states):
        if p1[s] >= p_min and p1[s] > 0:
            grow([s], p1[s])
    return out


def brute_reach(ma, g, max_depth, best=False):
    """h_g(s) (or b_g(s), the largest product, with ``best``) by enumerating every path s … g (no
    immediate repeats, g only at the end)."""
    h = np.zeros(ma.n_states)

    def walk(path, q):
        s = path[-1]
        if s == g:
            h[path[0]] = max(h[path[0]], q) if best else h[path[0]] + q
            return
        if len(path) >= max_depth:
            return
        for j in range(ma.n_states):
            if j != s and ma.P[s, j] > 0:
                walk(path + [j], q * ma.P[s, j])

    for s in range(ma.n_states):
        walk([s], 1.0)
    return h


def brute_informed(ma, p1, pos, V, g, p_min, t_max, max_depth, condition=True):
    """Reference alg. 6: every path s_1 … g (no immediate repeats, g only at the end) whose proper
    suffixes meet the growth bound, with P ≥ p_min (P(n | g) with ``condition``)."""
    out = {}
    if condition:
        p1 = p1 / float(p1 @ brute_reach(ma, g, max_depth))
    p1max = p1.max()

    def D(path):
        return np.linalg.norm(ma.means[path[0]] - pos) + sum(ma.step[a, b] for a, b in zip(path[:-1], path[1:]))

    def grow(suffix, q):
        full = p1[suffix[0]] * q
        if full >= p_min and full > 0:
            out[tuple(suffix)] = full
        if D(suffix) >= t_max * V or len(suffix) >= max_depth:
            return
        for j in range(ma.n_states):
            if j != suffix[0] and j != g and ma.P[j, suffix[0]] > 0 and p1max * ma.P[j, suffix[0]] * q >= p_min:
                grow([j] + suffix, ma.P[j, suffix[0]] * q)

    grow([g], 1.0)
    return out


@pytest.mark.parametrize("p_min", [0.01, 0.05, 0.2])
def test_uninformed_matches_brute_force_and_probabilities_multiply(p_min):
    rng = np.random.default_rng(SEED)
    ma, p1, pos, V = setup(rng)
    params = SearchParams(p_min=p_min, t_max=400.0)
    ps = uninformed_search(ma, p1, pos, V, params)
    assert len(ps) >= 5 and (p_min > 0.1 or ps.length.max() >= 2)
    for i in range(len(V)):
        got = path_sets(ps, i)
        ref = brute_uninformed(ma, p1[i], pos[i], V[i], p_min, 400.0, params.max_depth)
        assert got.keys() == ref.keys()
        for path, p in got.items():
            # eq. 5.1: P = p(s1) Π π
            prod = p1[i, path[0]] * np.prod([ma.P[a, b] for a, b in zip(path[:-1], path[1:])])
            assert p == pytest.approx(prod, rel=1e-12)
            assert p == pytest.approx(ref[path], rel=1e-12)
    assert np.all(ps.probability >= p_min)  # no returned path below p_min
    # sorted by aircraft then decreasing probability
    for i in range(len(V)):
        pr = ps.probability[ps.offsets[i]:ps.offsets[i + 1]]
        assert np.all(np.diff(pr) <= 0)


@pytest.mark.parametrize("p_min", [0.02, 0.05, 0.1, 0.3])
def test_at_most_one_over_p_min_paths_of_any_length(p_min):
    rng = np.random.default_rng(SEED + 1)
    for S in (8, 20, 40):
        ma, p1, pos, V = setup(rng, N=4, S=S, branching=min(S - 1, 10), n_terminal=0, n_goal=0)
        ps = uninformed_search(ma, p1, pos, V, SearchParams(p_min=p_min, t_max=1e6, max_depth=12))
        for i in range(4):
            a, b = ps.offsets[i], ps.offsets[i + 1]
            counts = np.bincount(ps.length[a:b])
            assert counts.max(initial=0) <= np.floor(1.0 / p_min)


def test_one_step_extensions_sum_to_parent_without_threshold():
    """Eqs. 5.29–5.32: with p_min = 0, all m-state paths sum to 1 and siblings sum to the parent."""
    rng = np.random.default_rng(SEED + 2)
    ma, p1, pos, V = setup(rng, N=3, S=7, branching=3, n_terminal=0, n_goal=0)
    for m in (1, 2, 3, 4):
        ps = uninformed_search(ma, p1, pos, V, SearchParams(p_min=0.0, t_max=1e9, max_depth=m))
        assert np.all(ps.length == m)
        for i in range(3):
            got = path_sets(ps, i)
            assert sum(got.values()) == pytest.approx(1.0, abs=1e-12)
            if m > 1:
                parents = uninformed_search(ma, p1[i:i + 1], pos[i:i + 1], V[i:i + 1],
                                            SearchParams(p_min=0.0, t_max=1e9, max_depth=m - 1))
                for par, p in path_sets(parents, 0).items():
                    kids = sum(q for path, q in got.items() if path[:-1] == par)
                    assert kids == pytest.approx(p, rel=1e-12)  # eq. 5.31


def test_stop_reasons_and_t_max():
    rng = np.random.default_rng(SEED + 3)
    ma, p1, pos, V = setup(rng, N=6)
    t_max = 150.0
    ps = uninformed_search(ma, p1, pos, V, SearchParams(p_min=0.02, t_max=t_max))
    for r in range(len(ps)):
        path = ps.states[r, :ps.length[r]]
        a = ps.aircraft[r]
        D = np.linalg.norm(ma.means[path[0]] - pos[a]) + sum(ma.step[x, y] for x, y in zip(path[:-1], path[1:]))
        assert ps.distance_m[r] == pytest.approx(D)
        # every proper prefix was below t_max (it was extended)
        D_pre = D - (ma.step[path[-2], path[-1]] if len(path) > 1 else D)
        if len(path) > 1:
            assert D_pre < t_max * V[a]
        reason = ps.stop[r]
        last = path[-1]
        if reason == StopReason.TERMINAL:
            assert ma.terminal[last]
        elif reason == StopReason.TIME:
            assert D >= t_max * V[a] and not ma.terminal[last]
        elif reason == StopReason.PROBABILITY:
            assert np.all(ps.probability[r] * ma.P[last] < 0.02)
    assert set(ps.stop.tolist()) >= {StopReason.TIME}


@pytest.mark.parametrize("condition", [False, True])
def test_informed_matches_brute_force_and_ends_at_goal(condition):
    rng = np.random.default_rng(SEED + 4)
    ma, p1, pos, V = setup(rng, N=5, S=10, branching=4, n_goal=1)
    g = int(ma.goals[0])
    params = SearchParams(p_min=0.01, t_max=600.0, max_depth=8, condition_on_goal=condition, informed_retry=())
    ps = informed_search(ma, p1, pos, V, np.full(5, g), params)
    assert ps.informed.all() and ps.length.max() >= 3  # non-trivial: multi-state paths found
    assert np.all(ps.last_state() == g)
    assert np.all(ps.probability >= 0.01)
    for r in range(len(ps)):  # the goal only at the end
        assert g not in ps.states[r, :ps.length[r] - 1]
    for i in range(5):
        got = path_sets(ps, i)
        ref = brute_informed(ma, p1[i], pos[i], V[i], g, 0.01, 600.0, 8, condition)
        assert got.keys() == ref.keys()
        for path, p in got.items():
            assert p == pytest.approx(ref[path], rel=1e-10)
        if condition:  # P(n | g) of disjoint paths to g: at most 1 in all
            assert sum(got.values()) <= 1.0 + 1e-12
        # first_probability stays p(s_1 | x̂, m̂)
        for r in range(ps.offsets[i], ps.offsets[i + 1]):
            assert ps.first_probability[r] == pytest.approx(p1[i, ps.states[r, 0]])


def test_goal_reach_probability_matches_enumeration():
    rng = np.random.default_rng(SEED + 7)
    ma, p1, pos, V = setup(rng, N=1, S=8, branching=3, n_goal=2)
    for depth in (1, 3, 6):
        h = goal_reach_probability(ma, ma.goals, depth)
        for k, g in enumerate(ma.goals):
            np.testing.assert_allclose(h[k], brute_reach(ma, int(g), depth), rtol=1e-12, atol=1e-15)
        b = goal_best_probability(ma, ma.goals, depth)
        for k, g in enumerate(ma.goals):
            np.testing.assert_allclose(b[k], brute_reach(ma, int(g), depth, best=True), rtol=1e-12, atol=1e-15)
        assert np.all(b <= h + 1e-15)
    h = goal_reach_probability(ma, ma.goals, 64)
    assert np.all(h <= 1.0 + 1e-12) and np.all(h[np.arange(2), ma.goals] == 1.0)


def test_best_path_products_bound_every_path():
    rng = np.random.default_rng(SEED + 10)
    ma, p1, pos, V = setup(rng, N=1, S=7, branching=3, n_goal=1)
    M = best_path_products(ma)
    assert np.all(np.diag(M) == 1.0)
    # against the enumeration of every path of ≤ S + 1 states (longer ones repeat a state: no larger product)
    for j in range(ma.n_states):
        ref = np.zeros(ma.n_states)

        def walk(path, q):
            if path[-1] == j:
                ref[path[0]] = max(ref[path[0]], q)
            if len(path) > ma.n_states:
                return
            for k in range(ma.n_states):
                if k != path[-1] and ma.P[path[-1], k] > 0:
                    walk(path + [k], q * ma.P[path[-1], k])

        for s0 in range(ma.n_states):
            walk([s0], 1.0)
        np.testing.assert_allclose(M[:, j], ref, rtol=1e-12, atol=0.0)


def test_informed_finds_a_path_whenever_one_exists_within_t_max():
    """Brute force over every path to the goal within t_max (no probability limit): when one has
    P(n | g) ≥ p_min × the smallest retry factor, alg. 6 with its retries returns a path — the
    brute-force set at the first p_min level of the ladder that has one."""
    rng = np.random.default_rng(SEED + 8)
    n_found = n_none = n_retried = 0
    for trial in range(6):
        t_max = (20.0, 200.0)[trial % 2]
        params = SearchParams(p_min=0.2, t_max=t_max, max_depth=6)
        ladder = [params.informed_p_min] + [params.informed_p_min * f for f in params.informed_retry]
        ma, p1, pos, V = setup(rng, N=6, S=9, branching=3, n_goal=1)
        g = int(ma.goals[0])
        if trial % 2 == 0:  # the goal itself is not a likely next state: paths must be grown to it
            p1[:, g] = 0.0
            p1 /= p1.sum(axis=1, keepdims=True)
        ps = informed_search(ma, p1, pos, V, np.full(6, g), params)
        for i in range(6):
            refs = [brute_informed(ma, p1[i], pos[i], V[i], g, p, t_max, 6) for p in ladder]
            level = next((k for k, r in enumerate(refs) if r), None)
            got = path_sets(ps, i)
            if level is None:
                assert not got
                n_none += 1
            else:
                assert got.keys() == refs[level].keys()
                n_found += 1
                n_retried += level > 0
    assert n_found and n_retried and n_none  # every branch of the test ran


def test_continuation_successors_rules():
    rng = np.random.default_rng(SEED + 11)
    ma, p1, pos, V = setup(rng, N=1, S=12, branching=4, n_terminal=2)
    Pn = ma.P * ~np.eye(ma.n_states, dtype=bool)
    ml = continuation_successors(ma, "most_likely")
    ex = continuation_successors(ma, "expected")
    np.testing.assert_array_equal(ml, np.argmax(Pn, axis=1))
    for s in range(ma.n_states):  # argmin_j Σ_k π_sk |μ_k − μ_j|² over the successors, by loops
        succ = [j for j in range(ma.n_states) if Pn[s, j] > 0]
        cost = [sum(Pn[s, k] * np.sum((ma.means[k] - ma.means[j]) ** 2) for k in succ) for j in succ]
        assert ex[s] == succ[int(np.argmin(cost))]
    assert np.any(ex != ml)  # the rules differ on this model
    with pytest.raises(ValueError, match="continuation"):
        continuation_successors(ma, "mode")
    with pytest.raises(ValueError, match="continuation"):
        SearchParams(continuation="mode")


@pytest.mark.parametrize("revisit", [True, False])
@pytest.mark.parametrize("rule", ["expected", "most_likely"])
def test_continued_paths_reach_t_max_unless_absorbing(rule, revisit):
    rng = np.random.default_rng(SEED + 9)
    ma, p1, pos, V = setup(rng, N=6, S=12, n_terminal=2)
    t_max = 400.0
    params = SearchParams(p_min=0.1, t_max=t_max, continuation=rule, continuation_revisit=revisit)
    succ = continuation_successors(ma, rule)
    cost = continuation_costs(ma, rule)
    bare = search_paths(ma, p1, pos, V, SearchParams(p_min=0.1, t_max=t_max, continue_chain=False))
    ps = search_paths(ma, p1, pos, V, params)
    assert len(ps) == len(bare)
    np.testing.assert_array_equal(ps.n_searched, bare.length)
    np.testing.assert_array_equal(ps.probability, bare.probability)
    Pn = ma.P * ~np.eye(ma.n_states, dtype=bool)
    absorbing = np.diag(ma.P) >= Pn.max(axis=1)
    n_cont = n_rep = 0
    for r in range(len(ps)):
        path = ps.states[r, :ps.length[r]]
        k = ps.n_searched[r]
        assert np.array_equal(path[:k], bare.states[r, :k])  # the searched prefix is kept
        for i in range(k, len(path)):  # the continuation: the rule's successor (among the unvisited ones)
            a, b = path[i - 1], path[i]
            assert Pn[a, b] > 0 and not absorbing[a]
            if revisit:
                assert b == succ[a]
            else:
                assert b not in path[:i]
                free = [j for j in range(ma.n_states) if np.isfinite(cost[a, j]) and j not in path[:i]]
                assert cost[a, b] == min(cost[a, j] for j in free)
        n_cont += len(path) > k
        n_rep += len(set(path[k:])) < len(path[k:])
        D = np.linalg.norm(ma.means[path[0]] - pos[ps.aircraft[r]]) + sum(ma.step[x, y] for x, y in
                                                                       zip(path[:-1], path[1:]))
        assert ps.distance_m[r] == pytest.approx(D)
        # no path ends before t_max (D / V, eq. 5.33) unless at an absorbing state (or, without
        # revisits, with every successor of its last state on it)
        stuck = not revisit and all(j in path for j in range(ma.n_states) if Pn[path[-1], j] > 0)
        assert D >= t_max * V[ps.aircraft[r]] or absorbing[path[-1]] or stuck
    assert n_cont > 0
    if not revisit:
        assert n_rep == 0
    elif rule == "expected":
        assert n_rep > 0  # the "expected" rule cycles on this chain when revisits are allowed


def test_informed_is_the_goal_subset_of_an_unbounded_search_and_cheaper():
    """Without the t_max and depth limits, alg. 6 finds exactly the uninformed paths' prefixes that
    reach the goal... and tests fewer states on a goal-directed model."""
    # a ladder: 0 → 1 → 2 → goal(3), with side branches 0 → 4, 1 → 5 (absorbing)
    S = 6
    means = np.array([[0, 1000, 300], [0, 3000, 300], [0, 5000, 300], [0, 7000, 0], [2000, 1000, 300],
                      [2000, 3000, 300]], float)
    kinds = [TCPKind.TURN_START] * 3 + [TCPKind.GOAL] + [TCPKind.TURN_START] * 2
    states = [NavigationState(i, kinds[i], means[i], 1e4, 100.0, f"s{i}") for i in range(S)]
    P = np.zeros((S, S))
    P[0, 1], P[0, 4] = 0.6, 0.4
    P[1, 2], P[1, 5] = 0.7, 0.3
    P[2, 3] = 1.0
    P[3, 3] = P[4, 4] = P[5, 5] = 1.0
    m = NavigationModel(states, sp.csr_array(P), np.full(S, 1 / S), sp.identity(S, format="csr"), "thesis")
    ma = ModelArrays.from_model(m)
    p1 = np.array([[0.8, 0.1, 0.05, 0.0, 0.05, 0.0]])
    pos = np.zeros((1, 3))
    V = np.array([40.0])
    params = SearchParams(p_min=0.01, t_max=1e5, condition_on_goal=False, informed_retry=())
    inf = informed_search(ma, p1, pos, V, np.array([3]), params)
    uni = uninformed_search(ma, p1, pos, V, params)
    to_goal = {p: q for p, q in path_sets(uni, 0).items() if p[-1] == 3}
    assert path_sets(inf, 0) == pytest.approx(to_goal)
    assert len(inf) < len(uni)
    assert inf.n_tested[0] < uni.n_tested[0]
    assert inf.n_tested[0] >= inf.n_added[0] > 0


def test_fallback_to_uninformed_when_goal_unreachable():
    rng = np.random.default_rng(SEED + 5)
    ma, p1, pos, V = setup(rng, N=3, S=10, n_goal=1)
    g = int(ma.goals[0])
    # make the goal unreachable: nobody transitions into it, and p(s1 = g) = 0
    P = ma.model.transitions.toarray()
    P[:, g] = 0.0
    P[g, :] = 0.0
    P[g, g] = 1.0
    P /= P.sum(axis=1, keepdims=True)
    m2 = NavigationModel(ma.model.states, sp.csr_array(P), ma.model.initial, ma.model.observation, "thesis")
    ma2 = ModelArrays.from_model(m2)
    p1[:, g] = 0.0
    p1 /= p1.sum(axis=1, keepdims=True)
    params = SearchParams(p_min=0.05, t_max=300.0, continue_chain=False)
    goals = np.array([g, -1, g])
    out = search_paths(ma2, p1, pos, V, params, goal=goals)
    ref = uninformed_search(ma2, p1, pos, V, params)
    assert not out.informed.any()
    assert out.goal.tolist() == [g, -1, g]
    for i in range(3):
        assert path_sets(out, i) == path_sets(ref, i)
    # the failed informed search is part of the cost
    assert out.n_tested[0] > ref.n_tested[0] and out.n_tested[1] == ref.n_tested[1]
    cont = search_paths(ma2, p1, pos, V, SearchParams(p_min=0.05, t_max=300.0), goal=goals)
    np.testing.assert_array_equal(cont.n_searched, out.length)  # the fallback's paths are continued too


def test_informed_paths_stop_at_the_goal_unless_asked_to_continue():
    rng = np.random.default_rng(SEED + 12)
    ma, p1, pos, V = setup(rng, N=4, S=10, n_goal=1)
    g = int(ma.goals[0])
    goals = np.full(4, g)
    stop = search_paths(ma, p1, pos, V, SearchParams(p_min=0.02, t_max=600.0), goal=goals)
    cont = search_paths(ma, p1, pos, V, SearchParams(p_min=0.02, t_max=600.0, stop_at_goal=False), goal=goals)
    assert stop.informed.any()
    inf_rows = stop.informed[stop.aircraft]
    assert np.all(stop.length[inf_rows] == stop.n_searched[inf_rows])  # the destination ends the path
    assert np.all(stop.last_state()[inf_rows] == g)
    assert np.any(cont.length[inf_rows] > cont.n_searched[inf_rows])  # the chain goes on past g
    np.testing.assert_array_equal(cont.n_searched, stop.n_searched)


def test_mixed_goals_batched_equals_one_by_one():
    rng = np.random.default_rng(SEED + 6)
    ma, p1, pos, V = setup(rng, N=6, S=14, n_goal=2)
    goals = np.array([ma.goals[0], -1, ma.goals[1], -1, ma.goals[0], ma.goals[1]])
    params = SearchParams(p_min=0.02, t_max=300.0)
    active = np.array([True, True, False, True, True, True])
    out = search_paths(ma, p1, pos, V, params, active=active, goal=goals)
    assert out.n_paths[2] == 0 and out.n_tested[2] == 0
    for i in np.flatnonzero(active):
        one = search_paths(ma, p1[i:i + 1], pos[i:i + 1], V[i:i + 1], params, goal=goals[i:i + 1])
        assert path_sets(out, i) == pytest.approx(path_sets(one, 0), rel=1e-12)
        assert out.n_tested[i] == one.n_tested[0] and out.n_added[i] == one.n_added[0]
        assert out.informed[i] == one.informed[0]
    inf_rows = np.flatnonzero(out.informed)
    for i in inf_rows:
        a, b = out.offsets[i], out.offsets[i + 1]
        rows = np.arange(a, b)
        assert np.all(out.states[rows, out.n_searched[rows] - 1] == goals[i])  # the searched part ends at g


def test_bad_parameters_and_speed():
    with pytest.raises(ValueError, match="p_min"):
        SearchParams(p_min=1.5)
    with pytest.raises(ValueError, match="t_max"):
        SearchParams(t_max=0.0)
    with pytest.raises(ValueError, match="informed_retry"):
        SearchParams(informed_retry=(0.5, 1.0))
    rng = np.random.default_rng(SEED)
    ma, p1, pos, V = setup(rng, N=2)
    with pytest.raises(ValueError, match="positive speed"):
        uninformed_search(ma, p1, pos, np.array([40.0, 0.0]), SearchParams())
