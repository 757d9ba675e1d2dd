"""NavigationModel (hier_intent/navigation.py): validation, convention, versioned file."""

import json

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.airports import load_airport
from hier_intent.model import NavigationState, TCPKind
from hier_intent.navigation import (NAVIGATION_MODEL_FORMAT, NAVIGATION_MODEL_VERSION,
                                    NavigationModel, goal_navigation_states)


def small_model(**kw):
    airport = load_airport("thesis")
    tcp = [NavigationState(0, TCPKind.TURN_START, np.array([1000.0, -500.0, 300.0]), 150.0**2, 20.0**2, "CT0"),
           NavigationState(1, TCPKind.CLIMB_DESCENT_START, np.array([-800.0, 200.0, 305.0]), 200.0**2, 15.0**2, "CH0"),
           NavigationState(2, TCPKind.CLIMB_DESCENT_END, np.array([0.0, 2000.0, 150.0]), 90.0**2, 30.0**2, "CD0")]
    goals = goal_navigation_states(airport, start_index=3)
    states = tcp + goals
    S = len(states)
    # Asymmetric transitions: 0 → 1 likely, 1 → 0 impossible.
    P = np.zeros((S, S))
    P[0, [1, 2]] = [0.9, 0.1]
    P[1, [1, 2, 3]] = [0.2, 0.5, 0.3]
    P[2, [0, 4]] = [0.6, 0.4]
    for g in range(3, S):
        P[g, g] = 1.0  # goal states are terminal
    O = np.eye(S) * 0.95  # 5% of MCPs match no state: rows sum to < 1
    O[0, 1] = 0.03
    pi0 = np.full(S, 1.0 / S)
    args = dict(states=states, transitions=sp.csr_array(P), initial=pi0, observation=O,
                airport="thesis", learner={"method": "em", "k": {TCPKind.TURN_START: 1}, "tol": 1e-4,
                                           "history": np.array([-3.0, -2.5])},
                data_summary={"n_flights": 10, "n_mcps": {"CV->CT": np.int64(12)}})
    args.update(kw)
    return NavigationModel(**args), P


def test_goal_states_come_from_the_airport_file():
    airport = load_airport("thesis")
    goals = goal_navigation_states(airport, start_index=5)
    assert [g.name for g in goals] == [g.name for g in airport.goal_states()]
    assert [g.index for g in goals] == list(range(5, 5 + len(goals)))
    assert all(g.kind == TCPKind.GOAL for g in goals)
    np.testing.assert_allclose(goals[0].mean, airport.goal_states()[0].position)


def test_transition_convention_with_asymmetric_matrix():
    m, P = small_model()
    # P[i, j] = p(next = j | now = i): successors of 0 are {1, 2}; 1 cannot go back to 0.
    idx, prob = m.successors(0)
    assert idx.tolist() == [1, 2] and prob == pytest.approx([0.9, 0.1])
    idx1, _ = m.successors(1)
    assert 0 not in idx1.tolist()
    np.testing.assert_allclose(m.transitions.toarray(), P)
    np.testing.assert_allclose(np.asarray(m.transitions.sum(axis=1)).ravel(), 1.0)
    # The transposed matrix (columns summing to 1) is rejected.
    with pytest.raises(ValueError, match="rows must sum to 1"):
        small_model(transitions=P.T)
    # One step of the chain from state 0 puts 0.9 on state 1.
    dist = m.transitions.T @ np.eye(m.n_states)[0]
    assert dist[1] == pytest.approx(0.9)


def test_queries():
    m, P = small_model()
    S = m.n_states
    assert m.branching_factor == pytest.approx(np.count_nonzero(P) / S)
    assert m.means.shape == (S, 3) and m.var_h.shape == (S,)
    assert m.states_of_kind(TCPKind.GOAL).tolist() == list(range(3, S))
    assert m.goal_states == tuple(range(3, S))
    assert m.state_index("threshold_27") in m.goal_states
    assert isinstance(m.transitions, sp.csr_array) and isinstance(m.observation, sp.csr_array)
    assert m.learner["history"] == [-3.0, -2.5] and m.data_summary["n_mcps"]["CV->CT"] == 12
    assert m.learner["k"] == {"CV->CT": 1}  # enum keys stored by value
    assert "n_states=" in repr(m)


def test_save_load_roundtrip_is_exact(tmp_path):
    m, _ = small_model()
    path = m.save(tmp_path / "model.json")
    raw = json.loads(path.read_text())
    assert raw["format"] == NAVIGATION_MODEL_FORMAT and raw["version"] == NAVIGATION_MODEL_VERSION
    assert len(raw["sha256"]) == 64
    m2 = NavigationModel.load(path)
    assert m2.airport == m.airport and m2.goal_states == m.goal_states
    assert [s.name for s in m2.states] == [s.name for s in m.states]
    assert [s.kind for s in m2.states] == [s.kind for s in m.states]
    np.testing.assert_array_equal(m2.means, m.means)
    np.testing.assert_array_equal(m2.var_h, m.var_h)
    np.testing.assert_array_equal(m2.var_v, m.var_v)
    np.testing.assert_array_equal(m2.initial, m.initial)
    np.testing.assert_array_equal(m2.transitions.toarray(), m.transitions.toarray())
    np.testing.assert_array_equal(m2.observation.toarray(), m.observation.toarray())
    assert m2.learner == m.learner and m2.data_summary == m.data_summary


def test_other_version_or_format_is_rejected(tmp_path):
    m, _ = small_model()
    raw = json.loads(m.save(tmp_path / "m.json").read_text())
    for key, val, msg in (("version", 2, "version 2 is not supported"),
                          ("format", "something-else", "not a navigation model file")):
        bad = dict(raw, **{key: val})
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=msg):
            NavigationModel.load(tmp_path / "bad.json")


def test_damaged_or_truncated_file_is_rejected(tmp_path):
    m, _ = small_model()
    path = m.save(tmp_path / "m.json")
    text = path.read_text()
    (tmp_path / "trunc.json").write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match="damaged or truncated"):
        NavigationModel.load(tmp_path / "trunc.json")
    # A changed number that still gives a valid model: caught by the checksum.
    raw = json.loads(text)
    raw["states"][0]["mean_enu_m"][0] += 1.0
    (tmp_path / "edited.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="checksum mismatch"):
        NavigationModel.load(tmp_path / "edited.json")
    # A missing field.
    raw = json.loads(text)
    del raw["transitions"]
    (tmp_path / "missing.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="damaged"):
        NavigationModel.load(tmp_path / "missing.json")
    # Inconsistent sparse arrays.
    raw = json.loads(text)
    raw["transitions"]["indices"][0] = 99
    (tmp_path / "csr.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="inconsistent csr"):
        NavigationModel.load(tmp_path / "csr.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a JSON object"):
        NavigationModel.load(tmp_path / "list.json")


def test_invalid_models_are_rejected():
    m, P = small_model()
    S = m.n_states
    with pytest.raises(ValueError, match="observation rows"):
        small_model(observation=np.eye(S) * 1.1)
    with pytest.raises(ValueError, match="initial"):
        small_model(initial=np.full(S, 0.5))
    with pytest.raises(ValueError, match="shape"):
        small_model(transitions=np.eye(S + 1))
    with pytest.raises(ValueError, match="goal_states"):
        small_model(goal_states=[3])
    bad_state = list(m.states)
    bad_state[0] = NavigationState(0, TCPKind.TURN_START, np.zeros(3), 0.0, 1.0)
    with pytest.raises(ValueError, match="variances"):
        small_model(states=bad_state)
    bad_state[0] = NavigationState(7, TCPKind.TURN_START, np.zeros(3), 1.0, 1.0)
    with pytest.raises(ValueError, match="index 7"):
        small_model(states=bad_state)
    with pytest.raises(ValueError, match="cannot be stored"):
        small_model(learner={"f": object()})
    with pytest.raises(ValueError, match="non-finite"):
        small_model(data_summary={"x": float("nan")})
    with pytest.raises(ValueError, match="outside"):
        m.successors(S)
