"""Loss-of-separation probability (inference/conflict.py) and the conflicts scoring (learning/experiments/conflicts.py)."""

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from hier_intent.inference.conflict import (SEP_H_M, SEP_V_M, loss_of_separation_probability,
                                            segments_lose_separation, straight_line_miss)
from hier_intent.inference.forecast import ForecastMixture
from hier_intent.learning.experiments.conflicts import actual_separation, conflict_metrics, scene_of, scored_pairs
from hier_intent.units import FT, NM


def test_defaults_are_half_a_nautical_mile_and_500_ft():
    assert SEP_H_M == pytest.approx(926.0) and SEP_V_M == pytest.approx(152.4)


def test_segments_match_dense_sampling():
    rng = np.random.default_rng(0)
    d0 = rng.normal(0, 1500, (1000, 3)) * [1, 1, 0.2]
    d1 = d0 + rng.normal(0, 1500, (1000, 3)) * [1, 1, 0.2]
    d1[:50] = d0[:50]  # no relative motion
    d1[50:100, :2] = d0[50:100, :2]  # vertical motion only
    s = np.linspace(0, 1, 5001)[None, :, None]
    d = d0[:, None] + s * (d1 - d0)[:, None]
    h, v = np.hypot(d[..., 0], d[..., 1]) / SEP_H_M, np.abs(d[..., 2]) / SEP_V_M
    dense = ((h < 1) & (v < 1)).any(1)
    margin = np.maximum(h, v).min(1)
    clear = np.abs(margin - 1) > 3e-3  # leave out grazing cases the grid cannot decide
    got = segments_lose_separation(d0, d1)
    assert clear.sum() > 950 and dense[clear].any() and not dense[clear].all()
    np.testing.assert_array_equal(got[clear], dense[clear])


def _straight(n, start, vel, sig, la):
    means = np.asarray(start, float)[None, None, None] + la[None, None, :, None] * np.asarray(vel, float)
    return ForecastMixture(la, np.broadcast_to(means, (n, 1, la.size, 3)), np.ones((n, 1)),
                           np.broadcast_to(np.asarray(sig, float), (n, 1, la.size, 3)))


def test_probability_matches_a_gaussian_cross_track_oracle():
    """a flies east past b (standing still, exact) at a lateral offset c; a's cross-track error
    e ~ N(0, σ²) is the same at every look-ahead (joint draws), so LoS ⇔ |c + e| < 0.5 NM."""
    la = np.arange(0.0, 121.0, 10.0)
    c, sd = 800.0, 300.0
    a = _straight(3, [-3000.0, c, 0.0], [50.0, 0.0, 0.0], [1e-3, sd, 1e-3], la)
    b = _straight(3, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1e-3, 1e-3, 1e-3], la)
    p = loss_of_separation_probability(a, b, np.random.default_rng(1), n_samples=20000)
    oracle = norm.cdf((SEP_H_M - c) / sd) - norm.cdf((-SEP_H_M - c) / sd)
    np.testing.assert_allclose(p, oracle, atol=0.012)  # MC s.e. 0.0035
    # symmetric in the pair, 0 when far apart or beyond the horizon, 1 on a collision course
    q = loss_of_separation_probability(b, a, np.random.default_rng(1), n_samples=20000)
    np.testing.assert_allclose(q, oracle, atol=0.012)
    far = _straight(3, [0.0, 20000.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], la)
    assert np.all(loss_of_separation_probability(a, far, np.random.default_rng(2)) == 0.0)
    hit = _straight(3, [-3000.0, 0.0, 0.0], [50.0, 0.0, 0.0], [1.0, 1.0, 1.0], la)
    assert np.all(loss_of_separation_probability(hit, b, np.random.default_rng(3)) == 1.0)
    assert np.all(loss_of_separation_probability(hit, b, np.random.default_rng(3), horizon_s=30.0) == 0.0)
    with pytest.raises(ValueError, match="same rows"):
        loss_of_separation_probability(a, b.subset([0]), np.random.default_rng(0))


def test_straight_line_miss_head_on_and_vertical():
    pos_a, pos_b = np.array([[0.0, 0.0, 0.0]]), np.array([[6000.0, 300.0, 100.0]])
    va, vb = np.array([[50.0, 0.0, 0.0]]), np.array([[-50.0, 0.0, 0.0]])
    m = straight_line_miss(pos_a, va, pos_b, vb)  # meet at t = 60 s, 300 m abeam, 100 m above
    assert m[0] == pytest.approx(max(300.0 / SEP_H_M, 100.0 / SEP_V_M))
    assert straight_line_miss(pos_a, va, pos_b, vb, horizon_s=30.0)[0] > 1.0


def _reports():
    t = np.arange(0.0, 200.0)
    a = pd.DataFrame({"flight_id": "test:3-aaa", "t": t, "east_m": 50.0 * t - 5000.0, "north_m": 0.0, "alt_m": 500.0})
    b = pd.DataFrame({"flight_id": "test:3-bbb", "t": t, "east_m": 0.0, "north_m": 0.0, "alt_m": 520.0})
    c = pd.DataFrame({"flight_id": "test:4-ccc", "t": t, "east_m": 0.0, "north_m": 0.0, "alt_m": 520.0})
    return pd.concat([a, b, c], ignore_index=True)


def test_pairs_share_a_scene_and_the_truth_finds_the_onset():
    rep = _reports()
    assert list(scene_of(["test:3-aaa", "train:12-0a1b"])) == ["test:3", "train:12"]
    keys = pd.DataFrame({"flight_id": ["test:3-aaa", "test:3-bbb", "test:4-ccc", "test:3-aaa", "test:3-bbb"],
                         "t": [0.0, 0.0, 0.0, 60.0, 60.0]})
    pairs = scored_pairs(keys, np.array([500.0, 520.0, 520.0, 500.0, 20.0]), airborne_m=100.0)
    assert pairs[["i", "j"]].values.tolist() == [[0, 1]]  # other scene and the one on the ground left out
    act = actual_separation(keys, pairs, rep, 120.0, 0.5 * NM, 500 * FT)
    # a reaches 926 m west of b when 50 t − 5000 > −926: t > 81.48 → first whole second 82
    assert bool(act["event"][0]) and act["onset"][0] == 82.0 and act["tracked"][0] and not act["los_now"][0]


def test_conflict_metrics_perfect_score_and_cpa_operating_point():
    n = 200
    y = np.arange(n) % 4 == 0
    scored = pd.DataFrame({"event": y, "t": np.arange(n) * 5.0, "onset": np.where(y, np.arange(n) * 5.0 + 30, np.nan),
                           "i_flight": "a", "j_flight": np.where(np.arange(n) < 100, "b", "c")})
    p = y * 0.9 + 0.05
    miss = np.where(y, 0.5, 2.0)
    miss[1] = 0.5  # one CPA false alert
    m, raw = conflict_metrics(scored, p, miss)
    assert m["auc"] == 1.0 and m["cpa_auc"] < 1.0
    o = m["at_cpa_false_alert_rate"]
    assert o["tpr"] == 1.0 and o["cpa_tpr"] == 1.0 and o["false_alert_rate"] == pytest.approx(1 / 150)
    assert o["lead_time_s"] == 30.0 and m["n_events"] == 50 and m["n_pairs"] == 2
    with pytest.raises(ValueError, match="both events and non-events"):
        conflict_metrics(scored.assign(event=False), p, miss)


def test_probability_matches_brute_force_monte_carlo_on_two_gaussians():
    """Two straight-flying aircraft, each with a constant (along, cross, vertical) error drawn once per
    future (joint draws): brute force samples the two offsets with its own generator and checks the
    separation on a 0.1 s grid; the estimator (exact per 10-s segment) agrees within Monte Carlo error."""
    la = np.arange(0.0, 121.0, 10.0)
    sa, sb = np.array([150.0, 250.0, 60.0]), np.array([100.0, 200.0, 80.0])
    a = _straight(1, [-3000.0, 300.0, 0.0], [50.0, 0.0, 0.0], sa, la)
    b = _straight(1, [0.0, -2500.0, 100.0], [0.0, 40.0, 0.0], sb, la)
    p = loss_of_separation_probability(a, b, np.random.default_rng(11), n_samples=10000)[0]
    rng = np.random.default_rng(12)
    n = 10000
    ea, eb = rng.standard_normal((n, 3)) * sa, rng.standard_normal((n, 3)) * sb  # a flies east: along = east
    off_a = np.column_stack([ea[:, 0], ea[:, 1], ea[:, 2]])
    off_b = np.column_stack([-eb[:, 1], eb[:, 0], eb[:, 2]])  # b flies north: along = north, left = west
    tau = np.arange(0.0, 120.0 + 1e-9, 0.1)
    pa = np.array([-3000.0, 300.0, 0.0]) + tau[:, None] * [50.0, 0.0, 0.0]
    pb = np.array([0.0, -2500.0, 100.0]) + tau[:, None] * [0.0, 40.0, 0.0]
    hit = np.zeros(n, bool)
    for c in range(0, n, 2000):
        d = (pb[None] + off_b[c:c + 2000, None]) - (pa[None] + off_a[c:c + 2000, None])
        hit[c:c + 2000] = ((np.hypot(d[..., 0], d[..., 1]) < SEP_H_M) & (np.abs(d[..., 2]) < SEP_V_M)).any(1)
    brute = hit.mean()
    assert 0.1 < brute < 0.9
    assert abs(p - brute) < 4 * np.sqrt(2 * brute * (1 - brute) / n)


def test_pairwise_probabilities_are_the_pairs_of_one_mixture_and_skip_the_ground():
    from hier_intent.inference.conflict import pairwise_loss_of_separation

    la = np.arange(0.0, 121.0, 10.0)
    parts = [_straight(1, [-3000.0, 0.0, 300.0], [50.0, 0.0, 0.0], [50.0, 80.0, 20.0], la),
             _straight(1, [3000.0, 0.0, 300.0], [-50.0, 0.0, 0.0], [50.0, 80.0, 20.0], la),
             _straight(1, [0.0, 9000.0, 300.0], [0.0, 0.0, 0.0], [50.0, 80.0, 20.0], la),
             _straight(1, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0], la)]
    mix = ForecastMixture(la, np.concatenate([m.means for m in parts]), np.ones((4, 1)),
                          np.concatenate([m.sigma for m in parts]))
    pairs, p = pairwise_loss_of_separation(mix, np.random.default_rng(0), airborne=[True, True, True, False])
    assert pairs.tolist() == [[0, 1], [0, 2], [1, 2]]
    ref = loss_of_separation_probability(mix.subset([0, 0, 1]), mix.subset([1, 2, 2]), np.random.default_rng(0))
    np.testing.assert_array_equal(p, ref)
    assert p[0] == 1.0 and p[1] == 0.0 and p[2] == 0.0


def test_tracker_conflict_probabilities_for_aircraft_tracked_together():
    """IntentTracker.conflict_probabilities: two aircraft head-on at the same height lose separation,
    a third 3 km abeam does not, and the one on the ground is left out."""
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.forecast import UPDATE_KINDS, inputs_from_update
    from hier_intent.inference.tracker import IntentTracker

    class StraightLineErrors:  # all weight on the dead-reckoning path, 10 m s.d.
        def mixture(self, X):
            w = np.where(X.kind == UPDATE_KINDS.index("cv"), 1.0, 0.0)
            return ForecastMixture(X.lookahead_s, X.means, w, np.full(X.means.shape, 10.0), X.kind)

    trk = IntentTracker(faa_pattern_model("thesis"), lookahead_s=np.arange(10.0, 121.0, 10.0))
    ids = ["a", "b", "c", "g"]
    for t in range(12):
        out = trk.update(ids, float(t), [-4000.0 + 50 * t, 4000.0 - 50 * t, -4000.0 + 50 * t, 0.0],
                         [0.0, 0.0, 3000.0, 0.0], [300.0, 300.0, 300.0, 0.0], [50.0, -50.0, 50.0, 0.0], [0.0] * 4)
    X, rows = inputs_from_update(out)
    assert X.lookahead_s[0] == 0.0 and rows.tolist() == [0, 1, 2, 3] and np.all(X.kind[:, -1] == 2)
    tab = trk.conflict_probabilities(out, StraightLineErrors(), np.random.default_rng(0))
    assert list(tab.columns) == ["flight_id_a", "flight_id_b", "t", "p_los"]
    got = {(a, b): p for a, b, p in zip(tab["flight_id_a"], tab["flight_id_b"], tab["p_los"])}
    assert got == {("a", "b"): 1.0, ("a", "c"): 0.0, ("b", "c"): 0.0}


def test_conflicts_from_prediction_rows_pairs_reports_at_one_time():
    """predict --conflicts' table: rows of two head-on flights and one far away at the same report time."""
    from hier_intent.learning.experiments.conflicts import conflicts_from_predictions
    from hier_intent.learning.forecast_errors import ForecastErrorLearner, ForecastInputs

    la = np.arange(10.0, 121.0, 10.0)
    t = np.arange(0.0, 21.0)
    tracks = {"x:1-a": (-4000.0, 50.0, 0.0), "x:1-b": (4000.0, -50.0, 0.0), "x:1-c": (-4000.0, 50.0, 6000.0)}
    reports = pd.concat([pd.DataFrame({"flight_id": f, "t": t, "east_m": e0 + v * t, "north_m": n0, "alt_m": 300.0})
                         for f, (e0, v, n0) in tracks.items()], ignore_index=True)
    rows = pd.concat([pd.DataFrame({"flight_id": f, "t": 20.0, "path": 0, "lookahead_s": la,
                                    "east_m": e0 + v * (20.0 + la), "north_m": n0, "alt_m": 300.0,
                                    "path_probability": 1.0, "source": "intent"})
                      for f, (e0, v, n0) in tracks.items()], ignore_index=True)
    n = 200  # forecast errors of kinds intent, mode_only, cv fitted on windows that follow their path
    X = ForecastInputs(la, np.zeros((n, 2, la.size, 3)), np.tile([1.0, 1.0], (n, 1)), np.tile([0, 2], (n, 1)))
    y = np.random.default_rng(0).normal(0, 20.0, (n, la.size, 3))
    fe = ForecastErrorLearner(kinds=("intent", "mode_only", "cv"), blend_kind="cv", calibrate=None).fit(X, y)
    tab = conflicts_from_predictions(rows, reports, fe, np.random.default_rng(1))
    got = {(a, b): p for a, b, p in zip(tab["flight_id_a"], tab["flight_id_b"], tab["p_los"])}
    assert set(got) == {("x:1-a", "x:1-b"), ("x:1-a", "x:1-c"), ("x:1-b", "x:1-c")} and np.all(tab["t"] == 20.0)
    assert got[("x:1-a", "x:1-b")] == 1.0 and got[("x:1-a", "x:1-c")] == 0.0 and got[("x:1-b", "x:1-c")] == 0.0
