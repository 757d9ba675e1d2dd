"""Start-of-track pseudo-observation of the behavior classifier (extension of algs. 3–4, eq. 5.24).

An aircraft with no navigation history that has had none rejected since its track started is at
the chain's start: ŝ(1) among the start states {π0 ≥ π_start}; after a rejection alg. 4's
no-history rule (p_man = 1) holds again; without the model's ``start_state_min`` the thesis.
"""

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp

from hier_intent.model import NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.inference.classifier import COMPLYING, NON_COMPLYING, ClassifierParams, classify_behavior
from hier_intent.inference.matching import START_STATES_KEY, ModelArrays, start_state_mask, with_inference_settings, with_match_gate
from hier_intent.inference.tracker import IntentTracker, classify_reports
from hier_intent.learning.experiments.evaluation import EvaluationSettings, classifier_metrics
from test_classifier import two_turn_flight  # the same synthetic approach (tests/test_classifier.py)

SEED = 20261212


def three_state_model(pi0, start_state_min=None):
    states = [NavigationState(i, TCPKind.TURN_START, np.array([1000.0 * i, 0.0, 300.0]), 1e4, 100.0, f"s{i}")
              for i in range(3)]
    m = NavigationModel(states, sp.csr_array(np.full((3, 3), 1 / 3)), np.asarray(pi0, float),
                        sp.identity(3, format="csr"), "thesis")
    return with_inference_settings(m, 3.0, True, start_state_min=start_state_min)


def test_start_states_and_model_record():
    assert start_state_mask([0.5, 0.45, 0.05], None) is None
    assert start_state_mask([0.5, 0.45, 0.05], 0.1).tolist() == [True, True, False]
    for bad in (0.0, -1.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="start-state"):
            start_state_mask([1.0], bad)
    m = three_state_model([0.5, 0.45, 0.05], 0.1)
    assert m.learner[START_STATES_KEY] == 0.1
    assert ModelArrays.from_model(m).start.tolist() == [True, True, False]
    assert START_STATES_KEY in with_match_gate(m, 2.5).learner  # other settings kept
    assert ModelArrays.from_model(three_state_model([0.5, 0.45, 0.05])).start is None  # thesis: off


def test_start_of_track_classifies_no_history_reports_against_the_start_states():
    ma = ModelArrays.from_model(three_state_model([0.5, 0.45, 0.05], 0.1))
    # Q1: state 2 (not a start state) best, state 1 next
    lq = np.log(np.array([[0.001, 0.05, 0.9]] * 3))
    hist = np.zeros(3, bool)
    belief = np.zeros((3, 3))
    k = np.array([30, 30, 30])
    at_start = np.array([True, False, True])
    p = ClassifierParams(p_cl_min=0.01, tau_cl=10.0)
    res = classify_behavior(ma, lq, belief, hist, k, p, at_start=at_start)
    # row 0: at the start, ŝ(1) = state 1 (the best start state), p_man = exp(−3) < 0.05 → complying;
    # row 1: a history was rejected → alg. 4's rule, p_man = 1 → not complying
    assert res.behavior[:2].tolist() == [COMPLYING, NON_COMPLYING]
    assert res.s1[0] == 1 and np.isclose(res.q1_best[0], 0.05) and res.prior.tolist() == [True, False, True]
    assert np.isclose(res.p_man[0], np.exp(-3.0)) and res.p_man[1] == 1.0
    # refined to the start states (eq. 5.27): state 2 gets probability 0
    assert res.refined[0] and res.p_next[0, 2] == 0.0 and np.isclose(res.p_next[0, :2].sum(), 1.0)
    assert np.all(res.s0 == -1)  # no ŝ(0): the pseudo-observation is π0, not a state
    # the thesis (option off in the parameters, or a model without start states): never complying
    for off in (ClassifierParams(p_cl_min=0.01, tau_cl=10.0, start_of_track=False), None):
        if off is None:
            r = classify_behavior(ModelArrays.from_model(three_state_model([0.5, 0.45, 0.05])), lq, belief, hist,
                                  k, p, at_start=at_start)
        else:
            r = classify_behavior(ma, lq, belief, hist, k, off, at_start=at_start)
        assert np.all(r.behavior == NON_COMPLYING) and not r.prior.any()
    with pytest.raises(ValueError, match="start states"):
        classify_behavior(ModelArrays.from_model(three_state_model([0.5, 0.45, 0.05])), lq, belief, hist, k,
                          ClassifierParams(start_of_track=True), at_start=at_start)


def approach_flight(rng):
    """From (0, −2000) north towards (0, 0), right turn there, east, right turn at ≈ (4000, −900)."""
    t, rep, kin = two_turn_flight(rng)
    frame = pd.DataFrame({"flight_id": "f", "t": t, **{c: rep[c] for c in
                                                       ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")}})
    return frame, np.array([kin["east"][0, 180], kin["north"][0, 180], 300.0])


def test_tracker_start_of_track_until_the_first_rejection():
    """Through the tracker: before the first turn (no history yet) the aircraft flying at the first
    turn state is complying with the option and not without it; the second turn does not fit
    (0 → 1 impossible), and after that rejection it is not complying either way."""
    frame, turn2 = approach_flight(np.random.default_rng(SEED))
    means = np.array([[0.0, 0.0, 300.0], turn2])
    states = [NavigationState(i, TCPKind.TURN_START, means[i], 150.0 ** 2, 30.0 ** 2, f"s{i}") for i in range(2)]
    base = NavigationModel(states, sp.csr_array(np.eye(2)), np.array([0.9, 0.1]), sp.identity(2, format="csr"),
                           "thesis")
    out = {}
    for name, pi_start in (("thesis", None), ("start", 0.5)):
        m = with_inference_settings(base, 3.0, True, start_state_min=pi_start)
        out[name] = classify_reports(m, frame, p_cl_min=1e-4, tau_cl=0.0)
    th, st = out["thesis"], out["start"]
    assert np.array_equal(th["has_history"], st["has_history"])  # the histories are the same
    assert not th["has_prior"].to_numpy()[~th["has_history"].to_numpy()].any()
    t = st["t"].to_numpy()
    before = (t >= 5) & (t < 45)  # flying north at s0, no MCP yet
    assert not st["has_history"].to_numpy()[before].any()
    assert np.all(th["behavior"].to_numpy()[before] == NON_COMPLYING)
    assert np.all(st["behavior"].to_numpy()[before] == COMPLYING) and np.all(st["s1"].to_numpy()[before] == 0)
    # the second turn's MCP does not fit: history rejected, then not complying in both
    hh = st["has_history"].to_numpy()
    k_rej = np.flatnonzero(hh[:-1] & ~hh[1:])
    assert len(k_rej) == 1 and t[k_rej[0]] > 150
    after = np.arange(len(t)) > k_rej[0]
    assert not st["has_prior"].to_numpy()[after].any()
    assert np.all(st["behavior"].to_numpy()[after] == NON_COMPLYING)
    # the tracker's memory: rejected set at the misfit, cleared when the track restarts
    trk = IntentTracker(with_inference_settings(base, 3.0, True, start_state_min=0.5), search=False)
    for r in frame.itertuples():
        trk.update(["f"], r.t, [r.east_m], [r.north_m], [r.alt_m], [r.v_east_mps], [r.v_north_mps])
    assert trk._mem.rejected.any()
    trk._mem.clear(np.ones(len(trk._mem.rejected), bool))
    assert not trk._mem.rejected.any()


def test_classifier_metrics_sweep_uses_the_recorded_prior():
    rec = pd.DataFrame({"flight_id": ["a", "a", "b", "b"], "t": [0.0, 1.0, 0.0, 1.0],
                        "log_q1_best": np.log([0.5, 0.5, 0.5, 1e-9]), "k_man": [3, 4, 3, 4],
                        "has_history": [False, True, False, False], "has_prior": [True, True, True, False]})
    labels = pd.DataFrame({"positive": [True, False]}, index=["a", "b"])
    st = EvaluationSettings(p_cl_grid=(1e-4,), tau_cl_grid=(0.0, 10.0, 20.0), no_history_resets=True)
    cl = classifier_metrics(rec, labels, st)
    r0 = [r for r in cl["roc"] if r["tau_cl_s"] == 0.0][0]
    assert r0["tpr"] == 1.0 and r0["fpr"] == 0.5  # the start-of-track report of "a" counts
    assert cl["history_share"] == {"positive": 0.5, "negative": 0.0}
    assert cl["prior_share"] == {"positive": 1.0, "negative": 0.5}
    cl_old = classifier_metrics(rec.drop(columns="has_prior"), labels, st)  # records without the column
    assert [r for r in cl_old["roc"] if r["tau_cl_s"] == 0.0][0]["tpr"] == 0.5


def test_distance_term_ceiling():
    """q_dist_sd_max_m caps σ_h in Q1's distance term only (eq. 5.16); matching keeps σ_h."""
    from hier_intent.inference.matching import DIST_SD_MAX_KEY, Kinematics, distance_var_h, match_navigation_states, \
        next_state_likelihood

    assert np.array_equal(distance_var_h([1e6, 1e4], None), [1e6, 1e4])
    assert np.array_equal(distance_var_h([1e6, 1e4], 500.0), [2.5e5, 1e4])
    with pytest.raises(ValueError, match="ceiling"):
        distance_var_h([1.0], 0.0)
    states = [NavigationState(0, TCPKind.CLIMB_DESCENT_START, np.array([0.0, 0.0, 300.0]), 1000.0 ** 2, 50.0 ** 2,
                              "cd")]
    m = NavigationModel(states, sp.csr_array(np.ones((1, 1))), np.ones(1), sp.identity(1, format="csr"), "thesis")
    thesis = ModelArrays.from_model(m)
    capped = ModelArrays.from_model(with_inference_settings(m, 3.0, True, q_dist_sd_max_m=500.0))
    assert capped.model.learner[DIST_SD_MAX_KEY] == 500.0 and thesis.dist_var_h is None
    # an aircraft 800 m from the state, at its height, flying away from it (bearing term ≈ 0)
    kin = Kinematics(np.array([[800.0, 0.0, 300.0]]), np.array([[40.0, 0.0, 0.0]]), np.array([40.0]),
                     np.array([np.pi / 2]), np.zeros(1), np.zeros(1), np.zeros(1, np.int8), np.zeros(1, np.int8))
    a, b = next_state_likelihood(thesis, kin), next_state_likelihood(capped, kin)
    assert np.isclose(a.log_q_dist[0, 0], -0.32) and np.isclose(b.log_q_dist[0, 0], -1.28)
    assert np.allclose(a.log_q_dir, b.log_q_dir)  # bearing / flight-path terms unchanged
    assert np.array_equal(match_navigation_states(capped, kin.position, [1]).log_q0,
                          match_navigation_states(thesis, kin.position, [1]).log_q0)
