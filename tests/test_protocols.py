"""The four prediction protocols (docs/interfaces.md "Prediction protocols"), checked by hand on tiny cases.

``strict`` is the combined prediction at every scored (report, τ); ``thesis_mean`` the mean over the
paths lasting to τ (its window is checked in tests/test_reproduce.py::test_thesis_window_by_hand);
``thesis_paths`` every (report, path) lasting to τ once; ``whole_window`` the RMS over τ' ≤ τ of
the strict errors. Every other method is scored on exactly the learned model's pairs.
"""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from hier_intent.learning.experiments.evaluation import (PROTOCOLS, EvaluationSettings, PredictionSums, TruthIndex,
                                                         _add_error, loop_paths, path_cover, prediction_protocols,
                                                         thesis_paths_errors, whole_window_rms)

LA = np.array([0.0, 30.0, 60.0])
SHORT = LA <= 40.0  # the thesis's 40 s minimum window


def _case():
    """Report 0: paths a (lasts 100 s) and b (30 s); report 1: path c (20 s). Squared errors by hand."""
    traj = SimpleNamespace(searched_end_time=np.array([100.0, 30.0, 20.0]))
    cover = path_cover(traj, LA, t_max=300.0)
    e2_paths = np.array([[1.0, 4.0, 9.0], [1.0, 16.0, 25.0], [0.0, 100.0, 100.0]])
    aircraft = np.array([0, 0, 1])
    e2_window = np.array([[1.0, 5.0, 9.0], [0.0, 49.0, 81.0]])  # each report's thesis-window prediction
    has = np.array([[True, True, True], [True, False, False]])
    return cover, e2_paths, aircraft, e2_window, has


def test_path_cover_by_hand():
    cover, *_ = _case()
    assert cover.tolist() == [[True, True, True], [True, True, False], [True, False, False]]
    capped = path_cover(SimpleNamespace(searched_end_time=np.array([100.0])), LA, t_max=50.0)
    assert capped.tolist() == [[True, True, False]]  # t_max caps a path's duration


def test_thesis_paths_by_hand():
    cover, e2_paths, aircraft, e2_window, has = _case()
    mask = np.ones((2, 3), bool)
    sse, w = thesis_paths_errors(e2_paths, aircraft, cover, e2_window, has, SHORT, mask)
    # τ 0: a, b, c (1 + 1 + 0); τ 30: a, b and, inside the minimum window, report 1's own
    # prediction (4 + 16 + 49); τ 60: only a (9) — report 1 has no path there and is past 40 s
    assert sse.tolist() == [2.0, 69.0, 9.0]
    assert w.tolist() == [[2, 2, 1], [1, 1, 0]]
    rms = np.sqrt(sse / w.sum(axis=0))
    assert rms == pytest.approx([np.sqrt(2 / 3), np.sqrt(23.0), 3.0])
    # a pair that is not scored (the flight has ended at t + 60 s) drops every path there
    mask[0, 2] = False
    sse2, w2 = thesis_paths_errors(e2_paths, aircraft, cover, e2_window, has, SHORT, mask)
    assert sse2[2] == 0.0 and w2[:, 2].tolist() == [0, 0]
    # each path counts with its own error: a low-probability, inaccurate path raises the RMS
    # (thesis §6.1.3: "lower probability paths are less accurate … average error increases")
    assert np.sqrt(sse[1] / w[:, 1].sum()) > np.sqrt(e2_window[0, 1])


def test_baselines_on_the_same_samples_by_hand():
    """Another method under thesis_paths: its own error at the pair, counted once per learned sample."""
    _, e2_paths, aircraft, e2_window, has = _case()
    cover, *_ = _case()
    _, w = thesis_paths_errors(e2_paths, aircraft, cover, e2_window, has, SHORT, np.ones((2, 3), bool))
    sums = SimpleNamespace(methods=["paths_state_only"], sse=np.zeros((1, 3)), count=np.zeros((1, 3), np.int64))
    truth = np.zeros((2, 3, 3))
    pred = np.zeros((2, 3, 3))
    pred[0, :, 0], pred[1, :, 0] = np.sqrt(10.0), np.sqrt(20.0)  # squared errors 10 and 20 everywhere
    _add_error(sums, "paths_state_only", pred, truth, np.ones((2, 3), bool), weight=w)
    assert sums.count[0].tolist() == [3, 3, 1]  # the weights w: [2, 1], [2, 1], [1, 0]
    assert sums.sse[0] == pytest.approx([2 * 10 + 20, 2 * 10 + 20, 10])
    # without weights: the strict rule, one sample per pair
    strict = SimpleNamespace(methods=["state_only"], sse=np.zeros((1, 3)), count=np.zeros((1, 3), np.int64))
    _add_error(strict, "state_only", pred, truth, np.ones((2, 3), bool))
    assert strict.count[0].tolist() == [2, 2, 2] and strict.sse[0] == pytest.approx([30.0, 30.0, 30.0])


def test_whole_window_by_hand():
    # strict sums: τ 0 → (2, 3 pairs), τ 30 → (69, 3), τ 60 → (9, 1); whole window: cumulative
    assert whole_window_rms([2.0, 69.0, 9.0], [3, 3, 1]) == pytest.approx(
        [np.sqrt(2 / 3), np.sqrt(71 / 6), np.sqrt(80 / 7)])
    out = whole_window_rms([0.0, 4.0], [0, 1])
    assert np.isnan(out[0]) and out[1] == pytest.approx(2.0)  # no pair yet at τ 0


def test_protocols_assembled_by_hand():
    settings = EvaluationSettings(lookahead_s=tuple(LA), window_s=(30.0, 60.0))
    sums = PredictionSums.empty(settings)
    for m in sums.methods:  # every method: squared error 4 per sample, 10 strict pairs per τ
        i = sums.methods.index(m)
        sums.count[i] = [10, 10, 10]
        sums.sse[i] = 4.0 * sums.count[i]
    i = sums.methods.index
    sums.count[i("thesis_learned_pmin_0.05")] = [10, 8, 5]  # thesis_mean's pairs: where a path lasts
    sums.count[i("paths_learned_pmin_0.05")] = [20, 12, 5]  # thesis_paths' samples: one per path
    sums.sse[i("paths_learned_pmin_0.05")] = [20.0, 48.0, 45.0]
    sums.sse[i("analog_true")] = [0.0, 10.0, 90.0]
    sums.sse[i("learned_pmin_0.05")] = [0.0, 40.0, 160.0]
    pr = prediction_protocols(sums, settings, "thesis-mean definition")
    assert set(pr) == set(PROTOCOLS) == {"strict", "thesis_paths", "thesis_mean", "whole_window"}
    st, tp, tm, ww = pr["strict"], pr["thesis_paths"], pr["thesis_mean"], pr["whole_window"]
    assert st["rms_error_m"]["learned_pmin_0.05"] == pytest.approx([0.0, 2.0, 4.0])
    assert st["rms_error_m"]["analog_true"] == pytest.approx([0.0, 1.0, 3.0])
    assert "analog" not in st["rms_error_m"] and st["rms_error_m"]["analog_estimated"] == pytest.approx([2.0] * 3)
    assert st["coverage_by_lookahead"] == [1.0, 1.0, 1.0]
    assert tp["rms_error_m"]["learned_pmin_0.05"] == pytest.approx([1.0, 2.0, 3.0])
    assert tp["n_samples_by_lookahead"] == [20, 12, 5]
    assert tp["n_scored_by_lookahead"] == [10, 8, 5] and tp["coverage_by_lookahead"] == [1.0, 0.8, 0.5]
    assert tm["coverage_by_lookahead"] == [1.0, 0.8, 0.5] and tm["definition"] == "thesis-mean definition"
    assert ww["rms_error_m"]["learned_pmin_0.05"] == pytest.approx([0.0, np.sqrt(40 / 20), np.sqrt(200 / 30)])
    assert ww["n_scored_by_lookahead"] == [10, 20, 30]
    for p in pr.values():
        assert p["lookahead_s"] == [0.0, 30.0, 60.0]
        assert p["rms_error_m"]["learned_most_likely"] == p["rms_error_m"]["learned_most_likely_pmin_0.05"]
        assert "share_of_window_learned_2x_below_state_only" in p["window_statements"]


def test_truth_states_by_hand():
    """The analog from the true state reads true positions and velocities at the report times."""
    truth = pd.DataFrame({"flight_id": ["a", "a", "b"], "t": [0.0, 1.0, 5.0], "east_m": [0.0, 10.0, 7.0],
                          "north_m": [0.0, 0.0, 1.0], "alt_m": [100.0, 100.0, 50.0],
                          "v_east_mps": [10.0, 10.0, 0.0], "v_north_mps": [0.0, 0.0, 2.0], "v_up_mps": [0.0, 0.0, 0.0]})
    idx = TruthIndex(truth, ["a", "b"])
    pos, vel, ok = idx.states_at(np.array([0, 1]), np.array([[1.0, 0.0], [5.0, 9.0]]))
    assert ok.tolist() == [[True, True], [True, False]]
    assert pos[0, 0].tolist() == [10.0, 0.0, 100.0] and vel[1, 0].tolist() == [0.0, 2.0, 0.0]
    assert np.isnan(vel[1, 1]).all()
    p2, ok2 = idx.at(np.array([0, 1]), np.array([[1.0, 0.0], [5.0, 9.0]]))
    assert np.array_equal(ok2, ok) and np.allclose(p2[ok], pos[ok])


def test_loop_paths_by_hand():
    """A path loops where one segment's arc turns through more than 300° (ω τ_a), before t_max."""
    traj = SimpleNamespace(sigma=np.array([[1.0, 0.0], [-1.0, 1.0], [1.0, 1.0]]),
                           omega=np.full((3, 2), 0.05), tau_a=np.array([[110.0, 0.0], [100.0, 10.0], [10.0, 110.0]]),
                           t0=np.array([[0.0, 100.0], [0.0, 400.0], [0.0, 350.0]]))
    # 0.05 rad/s × 110 s = 315° (a loop); 100 s = 286° (none); path 2's loop starts after t_max
    assert loop_paths(traj, t_max=300.0).tolist() == [True, False, False]
    assert loop_paths(traj, t_max=400.0).tolist() == [True, False, True]
