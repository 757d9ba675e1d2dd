"""Approximate and deterministic DBN engines (hier_intent.inference.dbn_approx) against the exact engine."""

from __future__ import annotations

import numpy as np
import pytest

from hier_intent.dbn import DBNParameters, sample_events
from hier_intent.inference import dbn_approx as da
from hier_intent.inference.dbn_exact import exact_posterior, posterior_marginals, total_variation

SEED = 20261212


def _params(S: int = 6, seed: int = SEED, stickiness: float = 0.9, sd_h: float = 400.0,
            sd_v: float = 60.0) -> DBNParameters:
    """A small DBN: S states of the three TCP kinds and one goal, sparse random transitions."""
    rng = np.random.default_rng(seed)
    kinds = np.array([i % 3 for i in range(S - 1)] + [3])
    P = rng.random((S, S)) * (rng.random((S, S)) < 0.6)
    np.fill_diagonal(P, 0.0)
    P[:, S - 1] += 0.2  # every state can reach the goal
    P[S - 1] = 0.0
    P[S - 1, S - 1] = 1.0
    P /= P.sum(axis=1, keepdims=True)
    mean = rng.uniform(-3000.0, 3000.0, (S, 3))
    mean[:, 2] = rng.uniform(100.0, 600.0, S)
    cov = np.zeros((S, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = sd_h ** 2
    cov[:, 2, 2] = sd_v ** 2
    R, H = 8000.0, 1800.0
    return DBNParameters(behavior_prior=np.array([0.6, 0.4]),
                         behavior_transition=np.array([[stickiness, 1 - stickiness], [1 - stickiness, stickiness]]),
                         nav_start=np.full(S, 1.0 / S), nav_transition=P, nav_mean=mean, nav_cov=cov, nav_kind=kinds,
                         goal_index=np.array([S - 1]), noncomplying_log_density=-float(np.log(np.pi * R * R * H)),
                         airspace_radius_m=R, airspace_ceiling_m=H)


def _flights(params, n, T, seed):
    ev = sample_events(params, n, T, np.random.default_rng(seed))
    return [(ev["pos"][i], ev["cov"][i], ev["kind"][i], np.arange(T, dtype=float)) for i in range(n)]


def _mean_tv(posts, exacts):
    return float(np.mean([total_variation(p, e)["mean"] for p, e in zip(posts, exacts)]))


def _tiny():
    """A 7-state DBN with wide states and one 6-event flight whose posterior is far from certain."""
    params = _params(S=7, seed=SEED + 1, sd_h=1500.0, sd_v=300.0, stickiness=0.8)
    best = None
    for f in _flights(params, 10, 6, SEED + 8):  # the flight of the most uncertain exact posterior
        ex = exact_posterior(params, *f)
        z = np.concatenate([ex.previous, ex.behavior[:, 1:]], axis=1)
        h = float(-(z * np.log(np.where(z > 0, z, 1.0))).sum())
        if best is None or h > best[0]:
            best = (h, f, ex)
    assert best[0] > 1.0  # far from certain: the Monte Carlo tests below can fail
    return params, best[1], best[2]


@pytest.fixture(scope="module")
def small():
    params = _params()
    flights = _flights(params, 6, 12, SEED + 1)
    exacts = [exact_posterior(params, *f) for f in flights]
    return params, flights, exacts


def test_smc_tv_falls_with_particle_count(small):
    params, flights, exacts = small
    tv = {}
    for N in (10, 100, 1000):
        rng = np.random.default_rng(SEED + N)
        tv[N] = _mean_tv([da.smc_posterior(params, *f, N, rng) for f in flights], exacts)
    assert tv[10] > tv[100] > tv[1000]
    assert tv[1000] < 0.02
    # Monte Carlo error ∝ N^−1/2: 100× the particles gives ≈ 10× less; allow a factor 2 either way
    assert 0.05 * tv[10] < tv[1000] < 0.5 * tv[10]


def test_rao_blackwell_and_bootstrap(small):
    params, flights, exacts = small
    rng = np.random.default_rng(SEED)
    hist = _mean_tv([da.smc_posterior(params, *f, 100, rng) for f in flights], exacts)
    rb = _mean_tv([da.smc_posterior(params, *f, 100, rng, estimate="rao-blackwell") for f in flights], exacts)
    boot = _mean_tv([da.smc_posterior(params, *f, 2000, rng, proposal="bootstrap") for f in flights], exacts)
    assert rb < hist  # the sampling step integrated out
    assert boot < 0.05  # the bootstrap filter is consistent too (needs more particles)
    with pytest.raises(ValueError, match="optimal proposal"):
        da.smc_posterior(params, *flights[0], 10, rng, proposal="bootstrap", estimate="rao-blackwell")


def test_smc_unbiased_on_tiny_model():
    """Mean of R independent filters ≈ exact within Monte Carlo error (+ the O(1/N) self-normalisation bias)."""
    params, f, ex = _tiny()
    R, N = 200, 100
    rng = np.random.default_rng(SEED + 9)
    runs = np.stack([da.smc_posterior(params, *f, N, rng).behavior for _ in range(R)])
    mean, se = runs.mean(axis=0), runs.std(axis=0, ddof=1) / np.sqrt(R)
    assert np.all(np.abs(mean - ex.behavior) <= 4.0 * se + 2.0 / N)
    runs_g = np.stack([da.smc_posterior(params, *f, N, rng).goal for _ in range(R)])
    assert np.all(np.abs(runs_g.mean(axis=0) - ex.goal) <= 4.0 * runs_g.std(axis=0, ddof=1) / np.sqrt(R) + 2.0 / N)


def test_pyro_smcfilter_agrees_with_vectorised():
    params, f, ex = _tiny()
    rng = np.random.default_rng(SEED + 10)
    R, N = 40, 200
    py = np.stack([da.smc_posterior(params, *f, N, rng, engine="pyro").previous for _ in range(R)])
    ve = np.stack([da.smc_posterior(params, *f, N, rng).previous for _ in range(R)])
    se = np.sqrt(py.var(axis=0, ddof=1) / R + ve.var(axis=0, ddof=1) / R)
    assert np.all(np.abs(py.mean(axis=0) - ve.mean(axis=0)) <= 4.0 * se + 2.0 / N)
    assert np.all(np.abs(py.mean(axis=0) - ex.previous) <= 4.0 * np.sqrt(py.var(axis=0, ddof=1) / R) + 2.0 / N)
    # same spread: both are the optimal-proposal filter with systematic resampling at ESS < N/2
    ratio = py.std(axis=0).sum() / ve.std(axis=0).sum()
    assert 0.6 < ratio < 1.6


def test_pyro_smc_restores_torch_rng_and_is_seeded_by_rng():
    import torch

    params, f, _ = _tiny()
    torch.manual_seed(123)
    before = torch.random.get_rng_state().clone()
    a = da.smc_posterior(params, *f, 50, np.random.default_rng(1), engine="pyro")
    assert torch.equal(torch.random.get_rng_state(), before)
    b = da.smc_posterior(params, *f, 50, np.random.default_rng(1), engine="pyro")
    np.testing.assert_array_equal(a.previous, b.previous)


def test_smc_bad_input(small):
    params, flights, _ = small
    rng = np.random.default_rng(SEED)
    with pytest.raises(ValueError, match="n_particles"):
        da.smc_posterior(params, *flights[0], 0, rng)
    with pytest.raises(ValueError, match="engine"):
        da.smc_posterior(params, *flights[0], 10, rng, engine="gpu")
    with pytest.raises(ValueError, match="proposal"):
        da.smc_posterior(params, *flights[0], 10, rng, proposal="magic")
    with pytest.raises(ValueError, match="no MCP events"):
        da.smc_posterior(params, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, int), np.zeros(0), 10, rng)
    # an event impossible under the model: behavior always complying, and an MCP kind (CD→CH) no state has
    fields = {k: getattr(params, k) for k in params.__dataclass_fields__ if not k.startswith("_")}
    fields["nav_kind"] = np.array([0, 0, 1, 1, 0, 3])
    assert len(fields["nav_kind"]) == params.n_states
    p = DBNParameters(**fields).with_behavior(stickiness=1.0, p_complying=1.0)
    pos, cov, _, t = flights[0]
    kinds = np.full(len(t), 2)
    for engine in ("vectorised", "pyro"):
        with pytest.raises(ValueError, match="SMC failed at MCP event 0"):
            da.smc_posterior(p, pos, cov, kinds, t, 10, rng, engine=engine)


def test_svi_valid_and_beats_uniform(small):
    params, flights, exacts = small
    K = params.n_product
    fl = [tuple(x[:6] for x in f) for f in flights[:2]]
    ex = [exact_posterior(params, *f) for f in fl]
    posts = [da.svi_posterior(params, *f, n_steps=30) for f in fl]
    for p in posts:
        for name in ("behavior", "goal"):
            a = getattr(p, name)
            assert np.all(a >= -1e-12) and np.allclose(a.sum(axis=1), 1.0)
        assert np.all(p.previous >= -1e-12) and np.all(p.previous.sum(axis=1) <= 1 + 1e-9)
        np.testing.assert_allclose(p.previous.sum(axis=1), p.behavior[:, 0], atol=1e-9)
    uniform = [posterior_marginals(params, np.full((len(f[3]), K), 1.0 / K), f[3]) for f in fl]
    tv_svi = _mean_tv(posts, ex)
    tv_uni = _mean_tv(uniform, ex)
    assert tv_svi < 0.5 * tv_uni


def test_svi_structured_close_to_exact_and_batched_equals_single(small):
    params, flights, exacts = small
    f = tuple(x[:6] for x in flights[0])
    st = da.svi_posterior(params, *f, guide="structured", window=1, n_steps=120)
    assert total_variation(st, exact_posterior(params, *f))["mean"] < 0.03  # the one-step posterior's family
    # batched over flights (different lengths) = each flight alone (Adam is element-wise)
    ev = {"a": tuple(x[:5] for x in flights[0]), "b": tuple(x[:3] for x in flights[1])}
    batch = da.svi_posteriors(params, ev, n_steps=10)
    for k, f in ev.items():
        one = da.svi_posterior(params, *f, n_steps=10)
        np.testing.assert_allclose(batch[k].previous, one.previous, atol=1e-6)
        np.testing.assert_allclose(batch[k].goal, one.goal, atol=1e-6)
    with pytest.raises(ValueError, match="guide"):
        da.svi_posterior(params, *flights[0], guide="amortised")
    with pytest.raises(ValueError, match="n_steps"):
        da.svi_posterior(params, *flights[0], n_steps=0)


# ---------------------------------------------------------------------------- deterministic
@pytest.fixture(scope="module")
def track():
    from hier_intent.airports import load_airport
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.simulator.core import simulate_dataset
    from hier_intent.inference.dbn_exact import mcp_arrays
    from hier_intent.inference.extraction import extract_mcps

    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 1, 1, np.random.default_rng(SEED))
    model = faa_pattern_model("thesis")
    params = DBNParameters.from_navigation_model(model)
    mcps = extract_mcps(ds.reports, ap)
    fr = mcps.frame[~mcps.frame["at_start"]]
    events = {str(f): mcp_arrays(g) for f, g in fr.groupby("flight_id")}
    return model, params, ds.reports, events


def test_deterministic_equals_tracker(track):
    from hier_intent.inference.classifier import COMPLYING
    from hier_intent.inference.tracker import IntentTracker, resolve_config, stream_reports

    model, params, reports, events = track
    fid = max(events, key=lambda f: len(events[f][0]))
    rep = reports[reports["flight_id"] == fid]
    t_ev = events[fid][3]
    assert len(t_ev) >= 2
    post = da.deterministic_posterior(model, params, rep, t_ev)
    trk = IntentTracker(model, resolve_config(model, None, rep, estimator_config="auto", search=False))
    S = params.n_states
    seen = np.zeros(len(t_ev), bool)
    for _k, _fids, out in stream_reports(trk, rep):
        if not out.valid[0]:
            continue
        for j in np.flatnonzero(~seen & (t_ev <= out.t[0] + 1e-9)):
            seen[j] = True
            comp = out.behavior.behavior[0] == COMPLYING
            assert post.behavior[j].tolist() == ([1.0, 0.0] if comp else [0.0, 1.0])
            if comp:
                prev = out.prev_state[0] if out.has_history[0] else params.nav_start
                np.testing.assert_allclose(post.previous[j], prev)
                np.testing.assert_allclose(post.next[j], out.behavior.p_next[0])
                np.testing.assert_allclose(post.goal[j], prev @ params.goal_table()[:S])
            else:
                assert post.previous[j].sum() == 0 and post.goal[j][-1] == 1.0
    assert seen.all()
    # a valid DBNPosterior: TV to exact is defined and in [0, 1]
    ex = exact_posterior(params, *events[fid][:3], t_ev)
    tv = total_variation(post, ex)
    assert 0.0 <= tv["mean"] <= 1.0


def test_deterministic_bad_input(track):
    model, params, reports, events = track
    with pytest.raises(ValueError, match="one flight"):
        da.deterministic_posterior(model, params, reports, [0.0])
    with pytest.raises(ValueError, match="no reports"):
        da.deterministic_posteriors(model, params, reports, {"nope": np.array([1.0])})
    fid = next(iter(events))
    with pytest.raises(ValueError, match="non-decreasing"):
        da.deterministic_posteriors(model, params, reports, {fid: np.array([5.0, 1.0])})


def test_deterministic_defaults_are_the_models(track):
    """Defaults: the model's recorded estimator (``resolve_config``'s rule, as predict_reports) and the
    classifier's :class:`ClassifierParams` (p_cl_min, τ_cl) — no literal defaults of their own."""
    import dataclasses
    import inspect

    from hier_intent.inference.classifier import ClassifierParams
    from hier_intent.inference.config import MatchingConfig, learner_record
    from hier_intent.inference.estimation import EstimatorConfig, HorizontalMeasurement
    from hier_intent.inference.extraction import GoalEventRules

    sig = inspect.signature(da.deterministic_posteriors).parameters
    assert all(sig[k].default is None for k in ("estimator_config", "p_cl_min", "tau_cl"))
    model, params, reports, events = track
    est = EstimatorConfig.thesis(h_meas=HorizontalMeasurement.position_only())
    m = dataclasses.replace(model, learner={**model.learner, **learner_record(
        est, "thesis", 10.0, False, GoalEventRules(), MatchingConfig())})
    fid = max(events, key=lambda f: len(events[f][0]))
    rep, t_ev = reports[reports["flight_id"] == fid], events[fid][3]
    d = ClassifierParams()
    a = da.deterministic_posterior(m, params, rep, t_ev)
    b = da.deterministic_posterior(m, params, rep, t_ev, estimator_config=est, p_cl_min=d.p_cl_min, tau_cl=d.tau_cl)
    for f in ("behavior", "previous", "next", "goal"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
