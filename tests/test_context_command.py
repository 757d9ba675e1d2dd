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
                                                      goal_log_probabilities, next_goal_labels, parse_context_list)


# ---------------------------------------------------------------------------------- the goal score
def test_goal_log_probabilities_by_hand():
    """s0 → s1 (0.5) | s2 (0.5); s1 → goal a (0.8) | dead end d (0.2, absorbing, no goal);
    s2 → goal b. From s0: m_a = 0.4, m_b = 0.5, none = 0.1; with v = (log 2, 0):
    P(a) = 0.8 / 1.4, P(b) = 0.5 / 1.4, P(none) = 0.1 / 1.4."""
    P = np.zeros((6, 6))
    P[0, 1] = P[0, 2] = 0.5
    P[1, 3], P[1, 5] = 0.8, 0.2
    P[2, 4] = 1.0
    P[3, 3] = P[4, 4] = P[5, 5] = 1.0
    h = absorption_probabilities(P, [3, 4])
    np.testing.assert_allclose(h[0], [0.4, 0.5])
    p_next = np.eye(6)[[0, 1, 5]]  # in s0; in s1; in the dead end
    lp = goal_log_probabilities(p_next, np.broadcast_to(h, (3, 6, 2)), np.tile([np.log(2.0), 0.0], (3, 1)))
    np.testing.assert_allclose(np.exp(lp[0]), np.array([0.8, 0.5, 0.1]) / 1.4)
    np.testing.assert_allclose(np.exp(lp[1]), np.array([1.6, 0.0, 0.2]) / 1.8)
    assert lp[1, 1] == -np.inf  # from s1 goal b cannot be reached: log 0, no floor
    np.testing.assert_allclose(lp[2], [-np.inf, -np.inf, 0.0])  # all mass on "no runway reached"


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
