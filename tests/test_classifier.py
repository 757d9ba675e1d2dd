"""Behavior classification (algs. 3–4, eqs. 5.20–5.27): threshold, k_man, history rejection, refinement."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.measurement import measure_batch
from hier_intent.model import ADSBErrorModel, NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.simulator.core import simulate_dataset
from hier_intent.units import DEG
from hier_intent.inference.classifier import (
    COMPLYING,
    NON_COMPLYING,
    ClassifierParams,
    classification_rates,
    classify_behavior,
    effective_k_man,
    p_man,
)
from hier_intent.inference.matching import ModelArrays, with_inference_settings
from hier_intent.learning.experiments.mode_detection import kinematics
from hier_intent.inference.tracker import IntentTracker, classify_reports

SEED = 777


def small_model(P):
    S = len(P)
    states = [NavigationState(i, TCPKind.TURN_START, np.array([1000.0 * i, 0.0, 300.0]), 1e4, 100.0, f"s{i}")
              for i in range(S)]
    return ModelArrays.from_model(NavigationModel(states, sp.csr_array(np.asarray(P, float)), np.full(S, 1 / S),
                                                  sp.identity(S, format="csr"), "thesis"))


def test_p_man_and_threshold():
    assert np.allclose(p_man([0, 10, 20], 10.0), np.exp([0.0, -1.0, -2.0]))  # eq. 5.25
    assert p_man([0, 1, 50], 0.0).tolist() == [1.0, 0.0, 0.0]  # τ_cl = 0
    ma = small_model(np.full((3, 3), 1 / 3))
    lq = np.log(np.array([[0.01, 0.001, 0.0001]] * 3))
    belief = np.tile([1.0, 0.0, 0.0], (3, 1))
    res = classify_behavior(ma, lq, belief, np.ones(3, bool), np.array([0, 30, 200]),
                            ClassifierParams(p_cl_min=1e-3, tau_cl=10.0))
    assert np.allclose(res.p_thresh, np.maximum(np.exp(-np.array([0, 30, 200]) / 10.0), 1e-3))  # eq. 5.26
    # Q1(ŝ(1)) = 0.01 (unnormalised): reject while p_thresh > 0.01
    assert res.behavior.tolist() == [NON_COMPLYING, NON_COMPLYING, COMPLYING]
    assert res.s1.tolist() == [0, 0, 0] and np.allclose(res.q1_best, 0.01)
    assert np.all(res.s0 == 0) and res.refined.tolist() == [False, False, True]


def test_no_history_means_k_man_zero_alg4():
    """Alg. 4 lines 3–5: while max P(S(0)) = 0, k_man ← 0, so p_man = 1 and H0 is rejected."""
    ma = small_model(np.full((3, 3), 1 / 3))
    lq = np.log(np.array([[0.9, 0.5, 0.1]] * 2))
    k = np.array([500, 500])
    hist = np.array([False, True])
    belief = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    for tau in (0.0, 10.0):
        res = classify_behavior(ma, lq, belief, hist, k, ClassifierParams(p_cl_min=1e-4, tau_cl=tau,
                                                                          no_history_resets=True))
        assert res.p_man.tolist()[0] == 1.0 and res.behavior.tolist() == [NON_COMPLYING, COMPLYING]
        assert res.k_man.tolist() == [500, 500]  # the counter itself is reported as given
    # the earlier reading (reset only at a rejection) keeps the counter
    res = classify_behavior(ma, lq, belief, hist, k, ClassifierParams(p_cl_min=1e-4, tau_cl=10.0,
                                                                      no_history_resets=False))
    assert res.behavior.tolist() == [COMPLYING, COMPLYING]
    # default: the model's record (ModelArrays.no_history_resets), False for a model without one
    assert not ma.no_history_resets
    res = classify_behavior(ma, lq, belief, hist, k, ClassifierParams(p_cl_min=1e-4, tau_cl=10.0))
    assert res.behavior.tolist() == [COMPLYING, COMPLYING]
    ma2 = ModelArrays.from_model(with_inference_settings(ma.model, 3.0, True))
    assert ma2.no_history_resets and ma2.log_q0_min == -4.5
    res = classify_behavior(ma2, lq, belief, hist, k, ClassifierParams(p_cl_min=1e-4, tau_cl=10.0))
    assert res.behavior.tolist() == [NON_COMPLYING, COMPLYING]
    assert effective_k_man(k, hist).tolist() == [0, 500]
    # the sweep applies the same rule when given the recorded history flags
    r = classification_rates(lq.max(axis=1), k, np.array([True, True]), [1e-4], [10.0], has_history=hist)
    assert r[0]["tpr"] == 0.5


def test_k_man_decay_flips_to_complying_and_p_cl_min_floor():
    ma = small_model(np.full((2, 2), 0.5))
    lq = np.log(np.array([[0.05, 0.01]]))
    k = np.arange(0, 100)
    params = ClassifierParams(p_cl_min=1e-4, tau_cl=10.0)
    b1 = np.array([[1.0, 0.0]])
    beh = np.array([classify_behavior(ma, lq, b1, np.ones(1, bool), np.array([kk]), params).behavior[0]
                    for kk in k])
    flip = int(np.argmax(beh == COMPLYING))
    assert flip == int(np.ceil(-10.0 * np.log(0.05)))  # first k with exp(−k/τ) ≤ Q1(ŝ(1))
    assert np.all(beh[flip:] == COMPLYING) and np.all(beh[:flip] == NON_COMPLYING)
    # the floor: Q1 below p_cl_min is never complying, however long the history
    low = classify_behavior(ma, np.log(np.array([[1e-5, 1e-6]])), b1, np.ones(1, bool),
                            np.array([10 ** 6]), params)
    assert low.behavior[0] == NON_COMPLYING


def test_s1_restricted_to_states_reachable_from_s0_and_refinement():
    P = np.array([[0.0, 0.5, 0.5, 0.0], [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.25, 0.25, 0.25, 0.25]])
    ma = small_model(P)
    q1 = np.array([[0.02, 0.3, 0.1, 0.6]] * 3)
    belief = np.array([[0.9, 0.1, 0.0, 0.0], [0.9, 0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    hist = np.array([True, True, False])
    res = classify_behavior(ma, np.log(q1), belief, hist, np.array([1000, 0, 1000]),
                            ClassifierParams(p_cl_min=1e-4, tau_cl=10.0))
    assert res.s0.tolist() == [0, 0, -1]
    # from s0 = 0 only states 1, 2 are reachable: ŝ(1) = 1 (0.3), not the global argmax 3 (0.6)
    assert res.s1.tolist() == [1, 1, 3]
    assert res.behavior.tolist() == [COMPLYING, NON_COMPLYING, COMPLYING]
    # refinement (eq. 5.27): unreachable states zeroed, sums to 1, only where complying with a history
    assert res.refined.tolist() == [True, False, False]
    assert np.allclose(res.p_next[0], [0.0, 0.75, 0.25, 0.0])
    assert np.allclose(res.p_next.sum(axis=1), 1.0)
    assert np.allclose(res.p_next[1], q1[1] / q1[1].sum()) and np.allclose(res.p_next[2], q1[2] / q1[2].sum())


def test_classifier_params_validation():
    with pytest.raises(ValueError, match="p_cl_min"):
        ClassifierParams(p_cl_min=2.0)
    with pytest.raises(ValueError, match="tau_cl"):
        ClassifierParams(tau_cl=-1.0)


def two_turn_flight(rng):
    """North, right turn at (0, 0), east, right turn at (4000, −900): reports (K,) arrays."""
    t = np.arange(0.0, 260.0)
    K = len(t)
    w = np.zeros((1, K))
    w[0, 50:80] = 3 * DEG  # 90° right at (0, 0) after 50 s from (0, −2000)
    w[0, 180:210] = 3 * DEG
    kin = kinematics(t, np.array([40.0]), np.array([0.0]), w, np.zeros((1, K)), np.zeros((1, K)), alt0=300.0)
    kin["north"] -= 2000.0
    pos = np.stack([kin["east"].T, kin["north"].T, kin["alt"].T], axis=-1)
    vel = np.stack([kin["v_east"].T, kin["v_north"].T], axis=-1)
    rep = measure_batch(rng, pos, vel, ADSBErrorModel(nacp=10, nacv=3))
    return t, {k: v[:, 0] for k, v in rep.items()}, kin


def test_history_rejection_resets_k_man_when_a_maneuver_does_not_fit():
    rng = np.random.default_rng(SEED)
    t, rep, kin = two_turn_flight(rng)
    k2 = 180
    turn2 = np.array([kin["east"][0, k2], kin["north"][0, k2], 300.0])
    # two turn states: the first turn's and the second's; from state 0 the model goes nowhere but 0
    S = 2
    means = np.array([[0.0, 0.0, 300.0], turn2])
    states = [NavigationState(i, TCPKind.TURN_START, means[i], 150.0 ** 2, 30.0 ** 2, f"s{i}") for i in range(S)]
    P_bad = np.eye(2)  # 0 → 1 impossible
    P_ok = np.array([[0.0, 1.0], [0.0, 1.0]])
    outs = {}
    for name, P in (("bad", P_bad), ("ok", P_ok)):
        m = NavigationModel(states, sp.csr_array(P), np.full(S, 0.5), sp.identity(S, format="csr"), "thesis")
        trk = IntentTracker(m, tau_cl=10.0, p_cl_min=1e-4, search=False)
        rows = []
        for k in range(len(t)):
            o = trk.update(["f"], t[k], rep["east_m"][[k]], rep["north_m"][[k]], rep["alt_m"][[k]],
                           rep["v_east_mps"][[k]], rep["v_north_mps"][[k]])
            rows.append((o.behavior.k_man[0], bool(o.has_history[0]), o.observations.state.tolist(),
                         o.observations.fits.tolist()))
        outs[name] = rows
    obs_bad = [(k, r[2], r[3]) for k, r in enumerate(outs["bad"]) if r[2]]
    assert [o[1] for o in obs_bad] == [[0], [1]]  # both turns matched, in order
    assert obs_bad[0][2] == [True] and obs_bad[1][2] == [False]  # the second does not fit
    k_mis = obs_bad[1][0]
    assert outs["bad"][k_mis][0] == 0 and not outs["bad"][k_mis][1]  # k_man = 0, history rejected
    assert outs["bad"][k_mis - 1][0] == k_mis  # counted every report since the start
    assert outs["bad"][k_mis + 5][0] == 5
    # with the transition allowed, the same maneuver fits: no reset, history kept
    assert outs["ok"][k_mis][0] == k_mis + 1 and outs["ok"][k_mis][1]


@pytest.fixture(scope="module")
def small_sim():
    ds = simulate_dataset(load_airport("thesis"), 6, 6, np.random.default_rng(SEED))
    c = classify_reports(faa_pattern_model("thesis"), ds.reports)
    return c


def test_tpr_fpr_move_as_the_thesis_describes(small_sim):
    """Raising p_cl_min or τ_cl makes the classifier stricter: TPR and FPR both fall (thesis fig. 6-2)."""
    c = small_sim
    positive = c["flight_id"].str.startswith("ops").to_numpy()
    grid_p = [1e-12, 1e-8, 1e-4, 1e-2, 0.1, 0.5]
    grid_tau = [0.0, 10.0, 20.0]
    roc = classification_rates(c["log_q1_best"], c["k_man"], positive, grid_p, grid_tau)
    tpr = np.array([r["tpr"] for r in roc]).reshape(len(grid_tau), len(grid_p))
    fpr = np.array([r["fpr"] for r in roc]).reshape(len(grid_tau), len(grid_p))
    assert np.all(np.diff(tpr, axis=1) <= 0) and np.all(np.diff(fpr, axis=1) <= 0)  # in p_cl_min
    assert np.all(np.diff(tpr, axis=0) <= 0) and np.all(np.diff(fpr, axis=0) <= 0)  # in τ_cl
    assert tpr[0, 0] - tpr[0, -1] > 0.1 and fpr[0, 0] - fpr[0, -1] > 0.01  # they do move
    assert tpr[1, 0] < tpr[0, 0]
    # even the unlearned FAA-pattern model separates the classes at the thesis's setting
    chosen = [r for r in roc if r["p_cl_min"] == 1e-4 and r["tau_cl_s"] == 10.0][0]
    assert chosen["tpr"] > 2 * chosen["fpr"]
    # the recorded decisions equal the rule re-applied at the tracker's own setting
    assert np.array_equal(c["behavior"].to_numpy() == COMPLYING,
                          c["log_q1_best"].to_numpy() >= np.log(np.maximum(p_man(c["k_man"], 10.0), 1e-4)))
