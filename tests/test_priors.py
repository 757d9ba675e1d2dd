"""Context priors of the model layer (hier_intent/priors.py): the rule, log-linear and per-category
tilts, their file records, and the tilted probabilities."""

import doctest
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hier_intent.priors as priors_module
from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.navigation import NavigationModel
from hier_intent.priors import (CONTEXT_PRIOR_KEY, CombinedPrior, FunctionPrior, LogLinearPrior, NoContext,
                                PerCategoryPrior, RunwayRulePrior, model_context_prior, prior_from_dict, runway_state_labels,
                                tilt_log_probs, tilt_rows, transition_log_likelihood, with_context_prior)

EAST_WEST = {"09": [1.0, 0.0], "27": [-1.0, 0.0]}


def _random_P(rng, S, density=0.6):
    P = rng.random((S, S)) * (rng.random((S, S)) < density)
    P[np.arange(S), rng.integers(0, S, S)] += 0.1  # every row has a successor
    return P / P.sum(axis=1, keepdims=True)


@pytest.fixture(scope="module")
def faa():
    """The FAA-pattern model of KBTP: states named by their landing direction (08 / 26)."""
    return faa_pattern_model("KBTP")


def _faa_runways(model):
    return [s.name.rsplit("_", 1)[-1] if s.name.rsplit("_", 1)[-1] in ("08", "26") else "" for s in model.states]


def test_module_doctests():
    assert doctest.testmod(priors_module).failed == 0


def test_rule_c_one_is_the_switch_and_c_half_no_tilt():
    labels = ["09", "27", "", "09", "27"]
    rng = np.random.default_rng(0)
    P = _random_P(rng, 5, density=1.0)
    wind = np.array([[4.0, 0.0], [-4.0, 1.0], [0.1, 0.2]])  # toward east, toward west, calm
    switch = RunwayRulePrior(labels, EAST_WEST, confidence=1.0)
    rows = tilt_rows(P, np.zeros(3, int), switch.state_log_weights(wind))
    # wind toward east = from the west: land on 27 (heading west, into the wind); 09 states get nothing
    assert np.all(rows[0, [0, 3]] == 0) and np.all(rows[0, [1, 2, 4]] > 0)
    assert np.all(rows[1, [1, 4]] == 0) and np.all(rows[1, [0, 2, 3]] > 0)
    np.testing.assert_allclose(rows[2], P[0])  # calm: no tilt
    # the switch keeps the context-free proportions within the allowed states
    keep = [1, 2, 4]
    np.testing.assert_allclose(rows[0, keep], P[0, keep] / P[0, keep].sum())
    half = RunwayRulePrior(labels, EAST_WEST, confidence=0.5)
    assert np.all(half.state_log_weights(wind) == 0.0)


def test_rule_confidence_is_the_odds_between_runways():
    labels = ["09", "27", ""]
    P = np.array([[1 / 3, 1 / 3, 1 / 3]] * 3)
    for c in (0.6, 0.9):
        prior = RunwayRulePrior(labels, EAST_WEST, confidence=c)
        p = tilt_rows(P, [0], prior.state_log_weights([[-3.0, 0.0]]))[0]  # toward west: land on 09
        assert p[0] / p[1] == pytest.approx(c / (1 - c))
        assert p.sum() == pytest.approx(1.0)


def test_rule_favoured_runway_is_the_airport_rule():
    ap = load_airport("KBTP")
    prior = RunwayRulePrior.from_airport(ap, [""] * 3, 0.9)
    rng = np.random.default_rng(1)
    wind = rng.normal(0, 5, (50, 2))
    fav = prior.favoured_runway(wind)
    want = [prior.runways.index(ap.runway_for_wind(*w).name) for w in wind]
    np.testing.assert_array_equal(fav, want)
    assert prior.favoured_runway([[0.1, -0.2]])[0] == -1  # calm (< 1 kt)


def test_into_wind_picks_the_largest_headwind():
    from hier_intent.airports import into_wind

    d = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]  # landing east, north, west, south
    # air moving west (a head wind landing east), moving south, moving east; one wind as a (2,) row
    np.testing.assert_array_equal(into_wind(d, [[-3.0, 0.5], [0.4, -2.0], [2.0, 0.0]]), [0, 1, 2])
    assert int(into_wind(d, [0.0, 5.0])) == 3


def test_rule_on_the_encoders_wind_lands_into_a_metar_wind():
    """End to end, the sign conventions agree: a METAR wind *from* 270° (a west wind) is encoded as
    air moving east (wind_east_ms > 0); the rule favours 27 (landing westward, into it), as
    ``Airport.runway_for_wind`` and the encoder's own runway group do; from 090° it favours 09."""
    import pandas as pd

    from hier_intent.context import context_features

    ap = load_airport("thesis")
    t = pd.to_datetime(["2026-06-01T12:00Z", "2026-06-01T12:00Z"], utc=True)
    reports = pd.DataFrame({"flight_id": ["a", "b"], "t": t, "east_m": 0.0, "north_m": 0.0, "alt_m": 300.0,
                            "wind_dir_deg": [270.0, 90.0], "wind_speed_kt": [12.0, 12.0]})
    ctx = context_features(reports, ap, "wind,runway")
    wind = ctx.columns_of("wind")
    assert wind[0, 0] > 6.0 and wind[1, 0] < -6.0  # toward east, toward west (m/s)
    prior = RunwayRulePrior.from_airport(ap, ["09", "27"], confidence=0.9)
    favoured = [prior.runways[k] for k in prior.favoured_runway(wind)]
    assert favoured == ["27", "09"]
    assert [ap.runway_for_wind(*w).name for w in wind] == favoured
    assert [ctx.groups["runway"][k].split("=")[1] for k in ctx.columns_of("runway").argmax(axis=1)] == favoured
    w = prior.state_log_weights(wind)
    assert w[0, 1] == 0.0 and w[0, 0] == pytest.approx(np.log(0.1 / 0.9))  # 27's state kept, 09's down-weighted


def test_rule_rejects_bad_input():
    with pytest.raises(ValueError, match="unknown runways"):
        RunwayRulePrior(["09", "36"], EAST_WEST)
    with pytest.raises(ValueError, match="confidence"):
        RunwayRulePrior(["09"], EAST_WEST, confidence=1.5)
    with pytest.raises(ValueError, match="shape"):
        RunwayRulePrior(["09"], EAST_WEST).state_log_weights([[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="NaN"):
        RunwayRulePrior(["09"], EAST_WEST).state_log_weights([[np.nan, 2.0]])


def test_runway_state_labels_by_majority():
    seqs = [np.array([0, 1, 3]), np.array([0, 1]), np.array([2, 1, 0]), np.array([2, 3]), np.array([4])]
    runways = ["09", "09", "27", "27", None]
    lab = runway_state_labels(seqs, runways, n_states=6, min_share=0.6, min_flights=2)
    # state 0: 09, 09, 27 → 2/3 ≥ 0.6 → 09; state 1: same; state 2: 27 ×2; state 3: 09, 27 → shared;
    # state 4: only an unknown runway → shared; state 5: never visited
    assert lab.tolist() == ["09", "09", "27", "", "", ""]
    assert runway_state_labels(seqs, runways, 6, min_share=0.9).tolist() == ["", "", "27", "", "", ""]
    with pytest.raises(ValueError, match="sequences"):
        runway_state_labels(seqs, runways[:2], 6)


def test_log_linear_zero_is_context_free_and_reference_point():
    X = np.random.default_rng(2).normal(size=(7, 3))
    zero = LogLinearPrior(["a", "b", "c"], 4, 2)
    assert np.all(zero.state_log_weights(X) == 0) and np.all(zero.goal_log_weights(X) == 0)
    assert np.all(zero.behavior_log_odds(X) == 0)
    W = np.arange(12.0).reshape(4, 3)
    prior = LogLinearPrior(["a", "b", "c"], 4, 2, W=W, V=np.ones((2, 3)), a=[1.0, 0.0, -1.0], x0=X[3])
    np.testing.assert_allclose(prior.state_log_weights(X), (X - X[3]) @ W.T)
    assert np.all(prior.state_log_weights(X[3]) == 0)  # the reference context: no tilt
    np.testing.assert_allclose(prior.behavior_log_odds(X), X[:, 0] - X[:, 2] - (X[3, 0] - X[3, 2]))
    with pytest.raises(ValueError, match="shape"):
        LogLinearPrior(["a"], 4, W=np.ones((3, 1)))
    with pytest.raises(ValueError, match="sd: keys"):
        LogLinearPrior(["a"], 4, sd={"w": np.ones((4, 1))})


def test_per_category_codes_one_hot_and_unseen():
    table = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 2.0]])
    codes = PerCategoryPrior(["weekday"], 3, categories=[5, 2], state_table=table)
    w = codes.state_log_weights([[2.0], [5.0], [7.0]])
    np.testing.assert_array_equal(w, [table[1], table[0], [0, 0, 0]])  # 7: unseen → context-free
    hot = PerCategoryPrior(["morning", "evening"], 3, state_table=table, behavior_table=[0.5, -0.5])
    np.testing.assert_array_equal(hot.state_log_weights([[0, 1], [1, 0], [0, 0]]), [table[1], table[0], [0, 0, 0]])
    np.testing.assert_array_equal(hot.behavior_log_odds([[0, 1], [0, 0]]), [-0.5, 0.0])
    with pytest.raises(ValueError, match="one-hot"):
        hot.state_log_weights([[1, 1]])


def _all_priors(S=4, G=2):
    rng = np.random.default_rng(3)
    return [
        NoContext(S, G),
        LogLinearPrior(["a", "b"], S, G, W=rng.normal(size=(S, 2)), V=rng.normal(size=(G, 2)), a=rng.normal(size=2),
                       x0=rng.normal(size=2), sd={"W": rng.random((S, 2))}),
        PerCategoryPrior(["code"], S, G, categories=[3, 1, 4], state_table=rng.normal(size=(3, S)),
                         goal_table=rng.normal(size=(3, G)), behavior_table=rng.normal(size=3), counts=[5, 0, 2]),
        PerCategoryPrior(["x", "y"], S, G, state_table=rng.normal(size=(2, S))),
        RunwayRulePrior(["09", "", "27", "27"], EAST_WEST, confidence=0.8123456789, calm_mps=0.7, n_goals=G),
        CombinedPrior([RunwayRulePrior(["09", "", "27", "27"], EAST_WEST, 0.7, feature_names=["we", "wn"]),
                       LogLinearPrior(["h", "we"], S, G, W=rng.normal(size=(S, 2)), a=[1.0, 2.0])]),
    ]


@pytest.mark.parametrize("prior", _all_priors(), ids=lambda p: p.kind)
def test_round_trip_is_exact(prior):
    d = json.loads(json.dumps(prior.to_dict(), allow_nan=False))
    back = prior_from_dict(d)
    assert type(back) is type(prior) and back.to_dict() == prior.to_dict()
    rng = np.random.default_rng(4)
    X = rng.normal(0, 3, (20, back.n_features))
    if isinstance(prior, CombinedPrior):
        wind, lin = prior.parts
        np.testing.assert_allclose(back.state_log_weights(X), wind.state_log_weights(X[:, :2])
                                   + lin.state_log_weights(X[:, [2, 0]]))
        assert back.feature_names == ("we", "wn", "h") and back.goal_log_weights(X).shape == (20, 2)
    if isinstance(prior, PerCategoryPrior):
        X = np.array([[3.0], [1.0], [2.0]]) if prior.n_features == 1 else np.array([[1, 0], [0, 0], [0, 1]])
    for name in ("state_log_weights", "goal_log_weights", "behavior_log_odds"):
        np.testing.assert_array_equal(getattr(back, name)(X), getattr(prior, name)(X))


def test_unknown_kind_and_function_prior_not_saved():
    with pytest.raises(ValueError, match="unknown context prior kind"):
        prior_from_dict({"kind": "mystery", "n_states": 2})
    rec = NoContext(2).to_dict()
    assert rec["version"] == 1
    with pytest.raises(ValueError, match="version 2"):
        prior_from_dict({**rec, "version": 2})
    rec.pop("version")  # a record written before the field existed reads as version 1
    assert isinstance(prior_from_dict(rec), NoContext)
    with pytest.raises(TypeError):
        FunctionPrior(["a"], 2).to_dict()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), S=st.integers(1, 8), N=st.integers(1, 5), scale=st.floats(0.0, 30.0))
def test_tilted_probabilities_sum_to_one(seed, S, N, scale):
    rng = np.random.default_rng(seed)
    P = _random_P(rng, S)
    prior = LogLinearPrior(["a", "b"], S, W=rng.normal(0, scale, (S, 2)))
    X = rng.normal(0, 3, (N, 2))
    rows = rng.integers(0, S, N)
    w = prior.state_log_weights(X)
    Px = tilt_rows(P, rows, w)
    np.testing.assert_allclose(Px.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(Px[P[rows] == 0] == 0)  # A(s) unchanged
    with np.errstate(divide="ignore"):
        lp = tilt_log_probs(np.log(P[rows]), w)
    np.testing.assert_allclose(np.exp(lp).sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.exp(lp), Px, rtol=1e-9, atol=1e-300)
    dst = np.array([rng.choice(S, p=p) for p in Px])
    np.testing.assert_allclose(transition_log_likelihood(P, rows, dst, w), lp[np.arange(N), dst])


def test_tilt_rows_shift_is_over_the_successors():
    """A large weight on an unreachable state does not underflow the reachable ones (oracle:
    the softmax over the successors, in closed form)."""
    P = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    w = np.array([[-800.0, -801.0, 0.0], [-900.0, 3.0, -1000.0]])
    rows = tilt_rows(P, [0, 1], w)
    np.testing.assert_allclose(rows[0], [1 / (1 + np.exp(-1.0)), 1 / (1 + np.e), 0.0], rtol=1e-12)
    np.testing.assert_array_equal(rows[1], [0.0, 0.0, 1.0])
    with np.errstate(divide="ignore"):
        np.testing.assert_allclose(rows, np.exp(tilt_log_probs(np.log(P), w)), rtol=1e-12)
    # every successor at e^{-inf} (a switch against the only way on): the row stays zero, no NaN
    np.testing.assert_array_equal(tilt_rows(P, [0], [[-np.inf, -np.inf, 0.0]]), [[0.0, 0.0, 0.0]])


def test_model_file_keeps_the_prior(faa, tmp_path):
    runways = _faa_runways(faa)
    prior = RunwayRulePrior.from_airport(load_airport("KBTP"), runways, confidence=0.85)
    encoder = {"kind": "test-encoder", "features": ["wind_east_mps", "wind_north_mps"]}
    m = with_context_prior(faa, prior, encoder)
    assert CONTEXT_PRIOR_KEY not in faa.learner  # a copy
    path = m.save(tmp_path / "m.json")
    back, enc = model_context_prior(NavigationModel.load(path))
    assert enc == encoder
    X = np.random.default_rng(5).normal(0, 5, (30, 2))
    np.testing.assert_array_equal(back.state_log_weights(X), prior.state_log_weights(X))
    # a file without a prior is the context-free model
    old, enc0 = model_context_prior(NavigationModel.load(faa.save(tmp_path / "old.json")))
    assert isinstance(old, NoContext) and enc0 is None and old.n_goals == len(faa.goal_states)
    with pytest.raises(ValueError, match="states"):
        with_context_prior(faa, NoContext(3))


def test_docs_user_prior_snippet_runs(tmp_path):
    """The user-defined prior of docs/priors.md ("Your own prior") runs, tilts, and is saved."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "priors.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "class WeekendCircuits" in b]
    assert len([line for line in block.splitlines() if line.strip()]) < 30
    ns: dict = {}
    exec(compile(block, "docs/priors.md", "exec"), ns)
    P, Pm, S = ns["P"], ns["P_morning"], ns["S"]
    circuit = ns["circuit"]
    np.testing.assert_allclose(Pm.sum(axis=1), 1.0)
    assert np.all(Pm[:, circuit].sum(axis=1) >= P[:, circuit].sum(axis=1) - 1e-12)
    assert np.any(Pm[:, circuit].sum(axis=1) > P[:, circuit].sum(axis=1) + 0.05)  # some row prefers the circuit
    afternoon = ns["prior"].state_log_weights(ns["X"][1:])
    assert np.all(afternoon == 0)
    back, _ = model_context_prior(NavigationModel.load(ns["model"].save(tmp_path / "m.json")))
    np.testing.assert_array_equal(back.state_log_weights(ns["X"]), ns["prior"].state_log_weights(ns["X"]))
    assert type(back).__name__ == "WeekendCircuits"
