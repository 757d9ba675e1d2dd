"""The DBN as a Pyro model: parameters, sampling, and tracks the rest of the library reads."""

import numpy as np
import pandas as pd
import pytest
import torch

from hier_intent.airports import load_airport
from hier_intent.dbn import (
    BEHAVIORS,
    DBNParameters,
    FullModelOptions,
    dbn_model,
    kind_codes,
    product_log_likelihood,
    sample_events,
    sample_flights,
)
from hier_intent.io import validate_reports
from hier_intent.model import NavigationState, TCPKind
from hier_intent.navigation import NavigationModel, goal_navigation_states
from hier_intent.simulator.trajectory import TRUTH_COLUMNS
from hier_intent.inference.dbn_exact import exact_posterior, posteriors_for_tracks

SEED = 909


def pattern_model() -> NavigationModel:
    """A hand-made navigation model of runway 27's left traffic pattern at the thesis airport.

    Circuit: take-off climb (CH→CD on the runway) → crosswind turn → downwind turn → level-off
    (CD→CH) → entry45_27 (goal, abeam midfield) → descent start (CH→CD) → base turn → final turn →
    flare (CD→CH) → threshold_27 (goal) → again (touch-and-go).
    """
    ap = load_airport("thesis")
    end = ap.runway_end("27")
    pts = end.pattern_points(ap.pattern_offset_m, ap.pattern_altitude_m)
    d = end.direction                                # landing direction (west for 27)
    nrm = pts["downwind_mid"][:2] / np.linalg.norm(pts["downwind_mid"][:2])  # toward the downwind side
    r = 45.0 / (3.0 * np.pi / 180.0)                 # standard-rate turn radius at 45 m/s: turns start r early
    H = ap.pattern_altitude_m

    def at(xy, z):
        return np.array([xy[0], xy[1], z])

    xw, dw, base = pts["crosswind_turn"][:2], pts["downwind_start"][:2], pts["base_turn"][:2]
    spec = [  # (kind, position, s.d. horizontal, s.d. vertical); TCPs where the maneuver *starts*
        (TCPKind.CLIMB_DESCENT_START, at(0.5 * (pts["threshold"][:2] + pts["departure_end"][:2]), 0.0), 250.0, 20.0),
        (TCPKind.TURN_START, at(xw - r * d, 0.5 * H), 200.0, 60.0),              # crosswind turn
        (TCPKind.TURN_START, at(dw - r * nrm, 0.85 * H), 200.0, 50.0),            # downwind turn
        (TCPKind.CLIMB_DESCENT_END, at(dw - r * d, H), 400.0, 40.0),              # level-off early downwind
        (TCPKind.CLIMB_DESCENT_START, at(base + 2.5 * r * d, H), 300.0, 40.0),   # descent start on downwind
        (TCPKind.TURN_START, at(base + r * d, 0.8 * H), 200.0, 50.0),             # base turn
        (TCPKind.TURN_START, at(pts["final_turn"][:2] + r * nrm, 0.5 * H), 200.0, 50.0),  # final turn
        (TCPKind.CLIMB_DESCENT_END, at(pts["threshold"][:2] - 0.5 * r * d, 0.0), 400.0, 15.0),  # flare
    ]
    states = [NavigationState(i, k, np.asarray(p, float), sh ** 2, sv ** 2, f"{k.value}#{i}")
              for i, (k, p, sh, sv) in enumerate(spec)]
    n_tcp = len(states)
    goals = goal_navigation_states(ap, start_index=n_tcp)
    states += goals
    S = len(states)
    names = [g.name for g in goals]
    thr27, ent27 = n_tcp + names.index("threshold_27"), n_tcp + names.index("entry45_27")
    # the circuit, with the 45° entry point (a goal, abeam midfield on downwind) between 3 and 4
    circuit = [0, 1, 2, 3, ent27, 4, 5, 6, 7, thr27]
    P = np.zeros((S, S))
    for a, b, c in zip(circuit, circuit[1:] + circuit[:1], circuit[2:] + circuit[:2]):
        P[a, b] = 0.9
        P[a, c] = 0.1  # a skipped state (an MCP the estimator misses)
    for g in range(n_tcp, S):
        if P[g].sum() == 0:
            P[g, g] = 1.0  # goals off the circuit (runway 09) are absorbing
    pi0 = np.zeros(S)
    pi0[[2, 3]] = [0.5, 0.5]  # airborne at the start: crosswind or downwind
    return NavigationModel(states=states, transitions=P, initial=pi0, observation=np.eye(S), airport="thesis")


@pytest.fixture(scope="module")
def params():
    return DBNParameters.from_navigation_model(pattern_model(), stickiness=0.95)


@pytest.fixture(scope="module")
def flights(params):
    """6 complying flights (≥ 8 events) and 6 non-complying ones."""
    rc, tc = sample_flights(params, 6, np.random.default_rng(SEED), behavior="complying",
                            options=FullModelOptions(min_events=8), id_prefix="c")
    rn, tn = sample_flights(params, 6, np.random.default_rng(SEED + 1), behavior="non-complying",
                            max_events=12, id_prefix="n")
    return pd.concat([rc, rn], ignore_index=True), pd.concat([tc, tn], ignore_index=True)


def test_from_navigation_model(params):
    m = pattern_model()
    ap = load_airport("thesis")
    S = m.n_states
    assert params.n_states == S and params.n_product == S + 1
    np.testing.assert_allclose(params.nav_transition, m.transitions.toarray())
    np.testing.assert_allclose(params.nav_start, m.initial)
    np.testing.assert_array_equal(params.goal_index, m.goal_states)
    np.testing.assert_allclose(params.nav_cov[:, 0, 0], m.var_h)
    np.testing.assert_allclose(params.nav_cov[:, 2, 2], m.var_v)
    assert params.noncomplying_log_density == pytest.approx(
        -np.log(np.pi * ap.airspace_radius_m ** 2 * ap.airspace_ceiling_m))
    A = params.product_transition()
    np.testing.assert_allclose(A.sum(axis=1), 1.0)
    np.testing.assert_allclose(params.product_initial().sum(), 1.0)
    assert params.behavior_transition[0, 0] == 0.95
    # first goal from each TCP state along the circuit: mostly entry45_27 (0 … 3) or threshold_27
    # (4 … 7); a state is skipped w.p. 0.1 (first-step equations of the absorbing chain)
    h = params.goal_absorption
    thr, ent = list(params.goal_names).index("threshold_27"), list(params.goal_names).index("entry45_27")
    assert h[7, thr] == pytest.approx(0.9 + 0.1 * h[0, thr])
    assert h[6, thr] == pytest.approx(0.9 * h[7, thr] + 0.1)
    assert h[3, ent] == pytest.approx(0.9 + 0.1 * h[4, ent])
    assert np.all(h[4:8, thr] > 0.9) and np.all(h[:4, ent] > 0.9)
    np.testing.assert_allclose(h.sum(axis=1), 1.0)
    np.testing.assert_allclose(params.goal_table().sum(axis=1), 1.0)
    with pytest.raises(ValueError):
        DBNParameters.from_navigation_model(m, stickiness=0.0)
    with pytest.raises(ValueError):
        DBNParameters.from_navigation_model(m, p_complying=1.5)


def test_kind_codes():
    np.testing.assert_array_equal(kind_codes([TCPKind.TURN_START, "CH->CD", "CD->CH", 3]), [0, 1, 2, 3])
    with pytest.raises(ValueError):
        kind_codes(["CT->CV"])
    with pytest.raises(ValueError):
        kind_codes([4])


def test_sample_events_follow_the_chain(params):
    """Empirical p(z_1) and p(z_2) of the Pyro model's samples match p(z_0) A, p(z_0) A² (row → column)."""
    N = 4000
    ev = sample_events(params, N, 3, np.random.default_rng(SEED))
    K = params.n_product
    p1 = params.product_initial() @ params.product_transition()
    p2 = p1 @ params.product_transition()
    for t, p in ((1, p1), (2, p2)):
        freq = np.bincount(ev["z"][:, t], minlength=K) / N
        assert np.all(np.abs(freq - p) <= 4.0 * np.sqrt(p * (1 - p) / N) + 1e-12)
    # emitted kinds agree with the states (complying), goals with the absorption table
    comp = ev["z"] < params.n_states
    np.testing.assert_array_equal(ev["kind"][comp], params.nav_kind[ev["z"][comp]])
    assert np.all(ev["goal"][~comp] == params.n_goals)
    assert set(np.unique(ev["behavior"])) <= {0, 1}


def test_sampling_is_reproducible_and_leaves_torch_alone(params):
    state = torch.get_rng_state().clone()
    a, ta = sample_flights(params, 2, np.random.default_rng(SEED), max_events=4)
    b, tb = sample_flights(params, 2, np.random.default_rng(SEED), max_events=4)
    c, _ = sample_flights(params, 2, np.random.default_rng(SEED + 7), max_events=4)
    assert torch.equal(torch.get_rng_state(), state)
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(ta, tb)
    assert not a["east_m"].head(20).equals(c["east_m"].head(20))
    ea = sample_events(params, 3, 4, np.random.default_rng(1))
    eb = sample_events(params, 3, 4, np.random.default_rng(1))
    np.testing.assert_array_equal(ea["z"], eb["z"])


def test_sampled_tracks_are_valid_reports(flights, params):
    rep, truth = flights
    clean, report = validate_reports(rep, airport="thesis", on_invalid="raise")
    assert report.ok and len(clean) == len(rep)
    for c in TRUTH_COLUMNS + ("dbn_event", "dbn_nav_state", "dbn_goal_index", "dbn_skipped"):
        assert c in truth.columns
    assert len(truth) == len(rep)
    np.testing.assert_array_equal(truth["flight_id"].to_numpy(), rep["flight_id"].to_numpy())
    comp = truth["flight_id"].str.startswith("c")
    assert set(truth.loc[comp, "behavior"]) == {BEHAVIORS[0]}
    assert set(truth.loc[~comp, "behavior"]) == {BEHAVIORS[1]}
    assert set(truth.loc[~comp, "goal"]) == {"none"}
    assert np.all(truth.loc[comp, "dbn_nav_state"] >= 0) and np.all(truth.loc[~comp, "dbn_nav_state"] == -1)
    # complying flights end at their goal: the last waypoint is a goal state, reached (not skipped)
    for fid, g in truth[comp].groupby("flight_id"):
        assert g["dbn_nav_state"].iloc[-1] in params.goal_index
        assert g["goal"].iloc[-1] == params.state_names[g["dbn_nav_state"].iloc[-1]]
    # reports are 1 s apart and close to the truth (ADS-B errors of table 3.1)
    dt = rep.groupby("flight_id")["t"].diff().dropna()
    np.testing.assert_allclose(dt, 1.0)
    err = np.hypot(rep["east_m"] - truth["east_m"], rep["north_m"] - truth["north_m"])
    assert err.median() < 40.0
    # the speed stays in the pattern range (the dynamics keep V up to the noise)
    speed = np.hypot(truth["v_east_mps"], truth["v_north_mps"])
    assert speed.between(30.0, 60.0).all()


def test_library_reads_sampled_tracks(flights, params):
    from hier_intent.inference.estimation import estimate_track
    from hier_intent.inference.extraction import extract_mcps

    rep, truth = flights
    one = rep[rep["flight_id"] == "c-0000"]
    est = estimate_track(one)
    assert len(est.t) == len(one)
    mcps = extract_mcps(rep, "thesis", n_jobs=1)
    assert mcps.n_flights == rep["flight_id"].nunique()
    assert len(mcps.tcp()) > 0
    post = posteriors_for_tracks(params, rep, mcps=mcps)
    assert set(post) == set(rep["flight_id"].unique())
    pc = {k: np.concatenate([p.p_complying for f, p in post.items() if f.startswith(k) and len(p)])
          for k in ("c", "n")}
    assert pc["c"].size >= 20 and pc["n"].size >= 20
    # most behaviour mass on complying for complying flights (measured 0.77 at this seed; the
    # misses are turn MCPs the direct-to guidance adds at goal and vertical waypoints), little for
    # random ones (measured 0.00)
    assert pc["c"].mean() > 0.7
    assert pc["n"].mean() < 0.1
    for p in post.values():
        if len(p):
            np.testing.assert_allclose(p.behavior.sum(axis=1), 1.0, atol=1e-12)
            assert np.all(np.diff(p.t) >= 0)


def test_enumerated_model_evidence_equals_forward(params):
    """TraceEnum_ELBO's loss of the enumerated model (empty guide) is −log p(y_0..T−1)."""
    import pyro
    from pyro.infer import TraceEnum_ELBO

    ev = sample_events(params, 1, 5, np.random.default_rng(SEED))
    pos, cov, kind = ev["pos"][0], ev["cov"][0], ev["kind"][0]
    post = exact_posterior(params, pos, cov, kind)
    with pyro.get_param_store().scope():
        loss = TraceEnum_ELBO(max_plate_nesting=0).loss(dbn_model, lambda *a, **k: None, params, pos, cov, kind)
    assert loss == pytest.approx(-post.log_evidence.sum(), rel=1e-10)


def test_dbn_model_input_checks(params):
    with pytest.raises(ValueError):
        dbn_model(params)  # neither data nor T
    with pytest.raises(ValueError):
        dbn_model(params, np.zeros((2, 3)), np.zeros((2, 3, 3)), [0, 0], n_observed=3)
    with pytest.raises(ValueError):
        product_log_likelihood(params, np.zeros((2, 3)), np.zeros((2, 3, 3)) - np.eye(3), [0, 0])
    with pytest.raises(ValueError):
        sample_flights(params, 1, 5)  # an int is not a Generator
    with pytest.raises(ValueError):
        sample_flights(params, 0, np.random.default_rng(0))
    with pytest.raises(ValueError):
        sample_flights(params, 1, np.random.default_rng(0), behavior="maybe")


def test_plot_dbn_samples(flights, params, tmp_path):
    from matplotlib.figure import Figure

    from hier_intent.plotting import plot_dbn_samples

    rep, truth = flights
    fig = plot_dbn_samples(params, rep, truth, tmp_path / "s.png", max_flights=4)
    out = tmp_path / "s.png"
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert out.exists() and out.stat().st_size > 10_000
    assert isinstance(plot_dbn_samples(params, rep, truth, max_flights=2), Figure)  # saving is optional
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.png"]
    with pytest.raises(ValueError):
        plot_dbn_samples(params, rep, truth, tmp_path / "x.png", flight_ids=["nope"])


def test_goal_courses_are_the_gate_directions(params):
    from hier_intent.dbn import goal_courses

    c = dict(zip(params.goal_names, goal_courses(params, load_airport("thesis"))))
    np.testing.assert_allclose(c["threshold_27"], [-1.0, 0.0], atol=1e-9)  # landing west on 27
    np.testing.assert_allclose(c["entry45_27"], [1.0, 0.0], atol=1e-9)     # downwind of 27: east
    np.testing.assert_allclose(c["threshold_09"], [1.0, 0.0], atol=1e-9)


def test_complying_flights_cross_goal_gates_along_the_course(flights, params):
    """Most goals the complying flights pass are seen by the estimator's goal-event rule."""
    from hier_intent.inference.extraction import extract_mcps

    rep, truth = flights
    comp = rep[rep["flight_id"].str.startswith("c")]
    ev = extract_mcps(comp, "thesis", n_jobs=1).goal_events()
    t = truth[truth["flight_id"].str.startswith("c")]
    passes = t[t["dbn_nav_state"].isin(params.goal_index)].drop_duplicates(["flight_id", "dbn_event"])
    assert len(passes) >= 6
    assert len(ev) >= 0.8 * len(passes)  # measured 14 of 15


def test_full_model_trace_names_every_random_choice(params):
    """The continuous layers are Pyro sites of the same model (no hidden numpy draws)."""
    import pyro
    from pyro import poutine

    with torch.random.fork_rng(devices=[]), pyro.get_param_store().scope():
        torch.manual_seed(SEED)
        tr = poutine.trace(dbn_model).get_trace(params, T=6, full=True,
                                                full_options=FullModelOptions(min_events=3))
    sites = {n for n, s in tr.nodes.items() if s["type"] == "sample"}
    for name in ("z_0", "g_0", "kind_0", "speed", "start", "accel", "mode_u", "rate_u"):
        assert name in sites
    fl = tr.nodes["_RETURN"]["value"]
    assert any(n.startswith("w_") for n in sites)
    assert len(fl["t"]) == len(fl["e"]) and np.all(np.diff(fl["t"]) == 1.0)
    # the flight's events are the sampled z's (truncated at the first goal after min_events)
    z = np.array([int(tr.nodes[f"z_{t}"]["value"]) for t in range(6)])
    np.testing.assert_array_equal(fl["z"], z[:len(fl["z"])])
