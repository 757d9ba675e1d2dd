"""``hier-intent context`` and the context options of ``learn`` / ``predict`` (docs/context.md).

Oracles: the goal log score of a three-state chain computed by hand; the bootstrap margin of a
pass against itself is exactly zero; the command end to end at tiny size on simulated daily
traffic writes the documented keys with finite values; ``learn --context`` records the prior in
the model file and ``predict`` reads it back.
"""

import json

import numpy as np
import pandas as pd
import pytest

from hier_intent.cli import main
from hier_intent.dbn import absorption_probabilities
from hier_intent.learning.experiments.context import (CONTEXT_SCORE_KEYS, FlightScores, bootstrap_margins,
                                                      goal_log_probabilities, next_goal_labels, parse_context_list,
                                                      state_goal_distribution)


# ---------------------------------------------------------------------------------- the goal score
def test_goal_log_probabilities_by_hand():
    """s0 → s1 (0.5) | s2 (0.5); s1 → goal a (0.8) | dead end d (0.2, absorbing, no goal);
    s2 → goal b. From s0: m_a = 0.4, m_b = 0.5, none = 0.1; with v = (log 2, 0):
    P(a) = 0.8 / 1.4, P(b) = 0.5 / 1.4, P(none) = 0.1 / 1.4; a mixture of states mixes their laws."""
    P = np.zeros((6, 6))
    P[0, 1] = P[0, 2] = 0.5
    P[1, 3], P[1, 5] = 0.8, 0.2
    P[2, 4] = 1.0
    P[3, 3] = P[4, 4] = P[5, 5] = 1.0
    h = absorption_probabilities(P, [3, 4])
    np.testing.assert_allclose(h[0], [0.4, 0.5])
    p_next = np.eye(6)[[0, 1, 5, 0]]  # in s0; in s1; in the dead end; (below) half s0, half s2
    p_next[3, [0, 2]] = 0.5
    hh = state_goal_distribution(h, [np.log(2.0), 0.0])
    np.testing.assert_allclose(hh[0], np.array([0.8, 0.5, 0.1]) / 1.4)
    np.testing.assert_allclose(hh.sum(axis=1), 1.0)
    lp = goal_log_probabilities(p_next, np.broadcast_to(hh, (4, 6, 3)))
    np.testing.assert_allclose(np.exp(lp[0]), np.array([0.8, 0.5, 0.1]) / 1.4)
    np.testing.assert_allclose(np.exp(lp[1]), np.array([1.6, 0.0, 0.2]) / 1.8)
    assert lp[1, 1] == -np.inf  # from s1 goal b cannot be reached: log 0, no floor
    np.testing.assert_allclose(lp[2], [-np.inf, -np.inf, 0.0])  # all mass on "none"
    np.testing.assert_allclose(np.exp(lp[3]), 0.5 * hh[0] + 0.5 * np.array([0.0, 1.0, 0.0]))


def test_next_goal_labels():
    """Goal = the runway of the next touchdown (a touch-and-go counts), "none" (index T) when the
    aircraft never lands again; on the ground, non-complying, no truth sample: not scored (−1)."""
    t = np.arange(8.0)
    truth = pd.DataFrame({"flight_id": ["a"] * 8 + ["r"] * 2, "t": np.r_[t, 0.0, 1.0],
                          "on_ground": [0, 0, 1, 1, 0, 0, 0, 0, 0, 0], "behavior": ["complying"] * 8 + ["non-complying"] * 2,
                          "runway": ["27"] * 8 + ["09"] * 2})
    truth["on_ground"] = truth["on_ground"].astype(bool)
    reports = pd.DataFrame({"flight_id": ["a"] * 7 + ["r"] * 2, "t": [0.0, 1.0, 2.0, 3.0, 4.0, 7.0, 30.0, 0.0, 1.0]})
    lab = next_goal_labels(reports.iloc[::-1], truth, ["09", "27"])  # any row order: labels in time order
    assert lab["a"].tolist() == [1, 1, -1, -1, 2, 2, -1]
    assert lab["r"].tolist() == [-1, -1]


def _scores(rng, n=12):
    return FlightScores(np.array([f"f{i}" for i in range(n)], dtype=object), rng.integers(5, 20, n),
                        -rng.random(n) * 10, np.zeros(n, np.int64), rng.integers(0, 5, n),
                        rng.random((n, 2)) * 1e6, rng.integers(1, 9, (n, 2)), pd.DataFrame())


def test_bootstrap_margin_of_a_pass_against_itself_is_zero_and_paired():
    rng = np.random.default_rng(3)
    a = _scores(rng)
    m = bootstrap_margins(a, a, np.random.default_rng(0), 200)
    for k in ("goal_log_score", "goal_accuracy", "rms_error_m_120s", "rms_error_m_300s"):
        assert m[k] == {"margin": 0.0, "ci_low": 0.0, "ci_high": 0.0}
    b = _scores(np.random.default_rng(4))
    mb = bootstrap_margins(a, b, np.random.default_rng(0), 400)
    g = mb["goal_log_score"]
    assert g["ci_low"] <= g["margin"] <= g["ci_high"]
    with pytest.raises(ValueError, match="same flights"):
        bootstrap_margins(a, FlightScores(a.flights[::-1], *[getattr(a, f) for f in
                                          ("goal_n", "goal_logp", "goal_zero", "goal_hits", "sse", "count",
                                           "records")]), np.random.default_rng(0), 10)


# ---------------------------------------------------------------------------------- parsing
def test_parse_context_list():
    assert parse_context_list("time_of_day,all") == ["none", "time_of_day", "all"]
    assert parse_context_list("wind,none") == ["none", "wind"]
    for bad, msg in (("wind,,all", "comma-separated"), ("wind,wind", "twice"), ("", "comma-separated")):
        with pytest.raises(ValueError, match=msg):
            parse_context_list(bad)
    with pytest.raises(ValueError, match="unknown context 'tide'"):
        parse_context_list("tide", known=("wind",))


@pytest.mark.parametrize("argv, msg", [
    (["context", "--train", "a", "--test", "b", "--out", "c", "--context", "wind,,x"], "comma-separated"),
    (["context", "--train", "a", "--test", "b", "--out", "c", "--context", "wind,wind"], "twice"),
])
def test_context_parsing_errors_are_one_line(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


# ---------------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def daily(tmp_path_factory):
    """Tiny simulated daily traffic: a training directory (9 flights) and a test directory of one
    airport operations and one random flight, their reports cut to the first 200 (the truth whole)."""
    from hier_intent.io import read_any, write_dataset

    d = tmp_path_factory.mktemp("daily")
    for name, ops, seed in (("train", 8, 5), ("full_test", 2, 6)):
        assert main(["simulate", "--traffic", "daily", "--days", "2", "--ops", str(ops), "--random", "1",
                     "--seed", str(seed), "--out", str(d / name), "--quiet"]) == 0
    reports, truth, _ = read_any(d / "full_test")
    meta = json.loads((d / "full_test" / "meta.json").read_text())
    write_dataset(d / "test", reports.groupby("flight_id", sort=False).head(200), truth, meta)
    return d


def test_context_command_end_to_end(daily):
    out = daily / "ctx"
    assert main(["context", "--train", str(daily / "train"), "--test", str(daily / "test"), "--out", str(out),
                 "--context", "time_of_day", "--resamples", "50", "--stride", "10", "--preset", "thesis",
                 "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert list(m["context"]) == ["none", "time_of_day"]
    for S in m["context"].values():
        assert set(CONTEXT_SCORE_KEYS) <= set(S)
        assert all(S[k] is not None and np.isfinite(S[k]) for k in CONTEXT_SCORE_KEYS), S
        assert S["n_reports"] > 0 and S["n_goal_zero"] >= 0
        assert S["goal_log_score"] <= 0.0 and 0.0 <= S["goal_accuracy"] <= 1.0
    mg = m["context_margins"]["time_of_day"]
    assert mg["goal_log_score"]["ci_low"] <= mg["goal_log_score"]["margin"] <= mg["goal_log_score"]["ci_high"]
    assert m["context_learning"]["priors"]["time_of_day"]["features"] == ["tod_sin", "tod_cos"]
    assert (out / "report.md").read_text().count("| time_of_day |") == 1
    assert (out / "figures" / "context_margins.png").stat().st_size > 0
    # the result is there: a second run refuses to overwrite it
    assert main(["context", "--train", str(daily / "train"), "--test", str(daily / "test"), "--out", str(out),
                 "--quiet"]) == 2


def test_learn_context_recorded_and_predict_uses_it(daily, capsys, monkeypatch):
    import hier_intent.inference.tracker as tracker
    from hier_intent.context import ContextEncoder
    from hier_intent.io import read_any
    from hier_intent.navigation import NavigationModel
    from hier_intent.priors import model_context_prior

    model = daily / "model_tod.json"
    assert main(["learn", "--data", str(daily / "train"), "--out", str(model), "--context", "time_of_day",
                 "--preset", "thesis", "--quiet"]) == 0
    prior, enc = model_context_prior(NavigationModel.load(model))
    assert prior.kind == "log-linear" and prior.feature_names == ("tod_sin", "tod_cos")
    assert enc is not None and enc["names"] == ["time_of_day"]  # (9 flights: W is shrunk to zero)
    # predict hands the recorded prior and each test flight's context (the recorded encoder's) to the tracker
    seen = {}
    real = tracker.predict_reports

    def spy(*args, **kw):
        seen.update(kw)
        return real(*args, **kw)

    monkeypatch.setattr(tracker, "predict_reports", spy)
    assert main(["predict", "--model", str(model), "--data", str(daily / "test"), "--out",
                 str(daily / "pred.parquet"), "--lookahead", "60,120", "--quiet"]) == 0
    assert seen["prior"].to_dict() == prior.to_dict()
    reports = read_any(daily / "test")[0]
    want = ContextEncoder.from_dict(enc).transform(reports, per="flight").to_frame()
    pd.testing.assert_frame_equal(seen["context"], want.set_axis(want.index.astype(str)), check_names=False)
    capsys.readouterr()
    assert main(["learn", "--data", str(daily / "train"), "--out", str(daily / "x.json"), "--context", "tide",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "tide" in err and len(err.splitlines()) == 1


# ---------------------------------------------------------------------------------- trajair --context
def test_trajair_context_flag(tmp_path, capsys, monkeypatch):
    data, out = tmp_path / "split", tmp_path / "o"
    data.mkdir()
    """--context takes wind or none (one line otherwise); --unconditioned is --context none, with a warning."""
    import hier_intent.learning.experiments.trajair as trajair

    assert main(["trajair", "--data", str(data), "--out", str(out), "--context", "time_of_day"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--context must be wind or none" in err and len(err.splitlines()) == 1
    seen = {}

    def fake_run(data, out, **kw):
        seen.update(kw)
        raise ValueError("stop here")

    monkeypatch.setattr(trajair, "run_trajair", fake_run)
    assert main(["trajair", "--data", str(data), "--out", str(out), "--unconditioned"]) == 2
    assert seen["conditioned"] is False and "--unconditioned is deprecated" in capsys.readouterr().err
    assert main(["trajair", "--data", str(data), "--out", str(out)]) == 2
    assert seen["conditioned"] is True  # wind, the default


@pytest.mark.slow  # learns a model on the TrajAir fixture (≈ 5 s of CPU)
def test_wind_prior_summary_on_the_fixture(tmp_path):
    """The runway rule of the single model on the TrajAir fixture: a valid prior record, an accuracy in [0, 1]."""
    import shutil
    from pathlib import Path

    from hier_intent.airports import load_airport
    from hier_intent.learning.navigation_learner import NavigationModelLearner
    from hier_intent.learning.experiments.commands import parse_k
    from hier_intent.learning.experiments.trajair import wind_prior_summary
    from hier_intent.learning.experiments.trajair_labels import read_split
    from hier_intent.priors import prior_from_dict

    fixture = Path(__file__).parent / "data" / "trajair_fixture"
    for split in ("train", "test"):
        (tmp_path / split).mkdir()
    for f in fixture.glob("*/*.txt"):
        shutil.copy(f, tmp_path / ("test" if f.name.startswith("10_0_") else "train") / f.name)
    kbtp = load_airport("KBTP")
    train, test = read_split(tmp_path, "train"), read_split(tmp_path, "test")
    learner = NavigationModelLearner(kbtp, rng=0, preset="thesis", n_clusters=parse_k("3,3,3")).fit(train)
    s = wind_prior_summary(learner, train, test, kbtp, "08")
    rule = prior_from_dict(s["prior"])
    assert rule.kind == "runway-rule" and rule.n_states == learner.model_.n_states
    assert 0.5 <= s["confidence"] <= 1.0 and sum(s["state_runways"].values()) == rule.n_states
    assert s["n_flights"] == 1 and 0.0 <= s["runway_from_wind_accuracy"] <= 1.0


def test_context_figure_margin_outside_its_interval(tmp_path):
    """A percentile interval of a ratio need not contain the margin: the figure draws it (was an
    error from matplotlib on a negative bar)."""
    from hier_intent.learning.experiments.context import context_figure

    mg = {"goal_log_score": {"margin": 0.0, "ci_low": 1e-3, "ci_high": 2e-3},
          "rms_error_m_300s": {"margin": 5.0, "ci_low": -3.0, "ci_high": 4.0}}
    context_figure({"context_margins": {"time_of_day": mg}}, tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 0


def test_goal_examples_one_per_leg_with_the_first_passage_law():
    """Legs start at a sequence's first label and after each goal; a leg's goal is the next goal
    of the sequence; legs that start in a goal or end without one are skipped; the base is
    h[start] of the chain tilted by the prior's state tilt of the leg's flight."""
    from types import SimpleNamespace

    import scipy.sparse as sp

    from hier_intent.learning.experiments.context import goal_examples
    from hier_intent.priors import LogLinearPrior

    P = np.zeros((5, 5))  # 0 → 1 | 2; 1 → goal 3; 2 → goal 4 | 1; goals go back to 0
    P[0, 1] = P[0, 2] = 0.5
    P[1, 3] = 1.0
    P[2, 4], P[2, 1] = 0.5, 0.5
    P[3, 0] = P[4, 0] = 1.0
    model = SimpleNamespace(transitions=sp.csr_matrix(P), goal_states=[3, 4])
    learner = SimpleNamespace(model_=model, sequences_=[[0, 2, 4, 0, 1, 3, 0], [3, 0, 1, 3], [2, 4]],
                              sequence_flights_=["a", "b", "c"])
    W = np.zeros((5, 1))
    W[4, 0] = np.log(3.0)  # x = 1: from 2, goal 4 weighs 3 against 1 → h[2] = (0.25, 0.75)
    prior = LogLinearPrior(["x"], 5, 2, W=W)
    X, g, start, base = goal_examples(learner, prior, np.array([[0.0], [1.0], [1.0]]), ["a", "b", "c"])
    np.testing.assert_array_equal(start, [0, 0, 0, 2])  # a: 0…4, 0…3 (the last 0 ends without a goal); b: 0…3; c: 2…4
    np.testing.assert_array_equal(g, [1, 0, 0, 1])
    np.testing.assert_array_equal(X[:, 0], [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(base[0], [0.75, 0.25])  # x = 0: from 0, 1/2 + 1/2 · 1/2 to goal 3
    np.testing.assert_allclose(base[3], [0.25, 0.75])
