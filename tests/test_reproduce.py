"""``hier-intent reproduce`` and ``evaluate`` end to end (tiny size), the evaluation helpers, bad input.

The end-to-end run (``--size tiny``: 20 + 20 training and 6 + 6 test flights, a reduced Monte Carlo)
is shared by the tests of this module through a module-scoped fixture.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hier_intent.cli import main
from hier_intent.learning.experiments.evaluation import (
    EvaluationSettings,
    choose_operating_point,
    classifier_metrics,
    evaluate_dataset,
    flight_labels,
    run_prediction,
    tpr_at_fpr,
)
from hier_intent.jsonio import to_jsonable
from hier_intent.inference.config import MatchingConfig
from hier_intent.learning.experiments.reproduce import learner_settings
from hier_intent.learning.experiments.report import judge, published_comparison

KEYS = ("mode_detection", "imm", "navigation_model", "classifier", "prediction", "informed", "search_cost")
FIGURES = ("classifier_rates.png", "classifier_roc.png", "classifier_valid_prior.png", "search_paths.png",
           "search_cost.png", "prediction_rms.png", "prediction_most_likely.png", "prediction_durations.png",
           "navigation_model.png", "turn_detection.png", "climb_detection.png")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "run"
    rc = main(["reproduce", "--out", str(out), "--size", "tiny", "--seed", "7", "--n-jobs", "2", "--quiet"])
    assert rc == 0
    return out


def _is_prob(v):
    return v is not None and 0.0 <= v <= 1.0


# ====================================================================== end to end
def test_reproduce_writes_report_metrics_figures(tiny):
    for f in ("report.md", "metrics.json", "model.json", "data/train/reports.parquet", "data/test/truth.parquet"):
        assert (tiny / f).is_file(), f
    for f in FIGURES:
        p = tiny / "figures" / f
        assert p.is_file() and p.stat().st_size > 10_000, f
    m = json.loads((tiny / "metrics.json").read_text())
    for k in KEYS:
        assert k in m, k
    report = (tiny / "report.md").read_text()
    first_table = report.split("\n\n")[1]
    assert first_table.startswith("| # | experiment | quantity | thesis | ours | ours better? |")
    assert "## Where we miss the thesis" in report
    for f in FIGURES:
        assert f"figures/{f}" in report, f


def test_reproduce_metric_values_are_sane(tiny):
    m = json.loads((tiny / "metrics.json").read_text())
    md = m["mode_detection"]
    assert all(_is_prob(v) for v in md["turn_detection_probability"].values())
    assert md["turn_detection_probability"]["3.0"] > md["turn_detection_probability"]["1.0"]
    assert 5.0 < m["imm"]["horizontal_position_sd_m"] < 30.0
    nav = m["navigation_model"]
    settings = learner_settings()  # the learner's defaults: the recommended preset
    assert m["preset"] == m["run"]["preset"] == "recommended"
    k = sum(settings["n_clusters"].values())
    # + 2 thresholds, 2 entry points (+ up to settings["exit_states"] learned exit states)
    assert k + 4 <= nav["n_states"] <= k + 4 + settings["exit_states"]
    assert nav["branching_factor"] >= 1.0
    # learned from the training set's complying flights only, with the inference settings recorded
    assert nav["training_flights"] == 20 and "complying" in nav["source"]
    assert nav["match_gate_sigma"] == MatchingConfig.preset("recommended").match_gate_sigma == 2.5
    assert nav["no_history_resets"] is True
    assert nav["log_likelihood_pruned"] >= nav["log_likelihood_full"] - 1e-6
    cl = m["classifier"]
    assert cl["n_scored"] == cl["n_reports"] > 0 and cl["n_positive"] > 0 and cl["n_negative"] > 0
    for r in cl["roc"]:
        assert _is_prob(r["tpr"]) and _is_prob(r["fpr"]) and _is_prob(r["valid_prior_share"])
    for tau in (0.0, 10.0, 20.0):  # the ROC is monotone: a higher threshold accepts fewer reports
        pts = sorted((r for r in cl["roc"] if r["tau_cl_s"] == tau), key=lambda r: r["p_cl_min"])
        assert len(pts) == 121
        assert np.all(np.diff([r["tpr"] for r in pts]) <= 1e-12)
        assert np.all(np.diff([r["fpr"] for r in pts]) <= 1e-12)
        assert np.all(np.diff([r["valid_prior_share"] for r in pts]) <= 1e-12)
    ch = cl["chosen"]
    assert ch["tau_cl_s"] == 10.0 and _is_prob(ch["tpr"]) and _is_prob(ch["fpr"])
    # alg. 4's no-history rule: no report without a valid history is complying, so the rates are
    # bounded by the history shares (at the most permissive sweep point)
    # (with the start-of-track pseudo-observation: the shares with a history or at the track's start)
    hs = cl["prior_share"]
    assert cl["no_history_rule"] is True and _is_prob(hs["positive"]) and _is_prob(hs["negative"])
    loose = [r for r in cl["roc"] if r["p_cl_min"] == min(q["p_cl_min"] for q in cl["roc"]) and r["tau_cl_s"] == 0]
    assert loose[0]["tpr"] <= hs["positive"] + 1e-12 and loose[0]["fpr"] <= hs["negative"] + 1e-12
    assert _is_prob(cl["tpr_at_fpr_0.05"])
    pr = m["prediction"]
    la = pr["lookahead_s"]
    assert la[0] == 0.0 and la[-1] == 300.0
    for k in ("state_only", "mode_only", "unlearned", "learned_pmin_0.05", "learned_pmin_0.2", "learned_most_likely"):
        v = np.array(pr["rms_error_m"][k], float)
        assert v.shape == (len(la),) and np.all(np.isfinite(v)) and np.all(v > 0), k
        assert v[-1] > v[0]  # errors grow with the look-ahead
    # at t = 0 every method starts from the same estimate
    v0 = [pr["rms_error_m"][k][0] for k in ("state_only", "mode_only", "learned_pmin_0.05")]
    assert max(v0) - min(v0) < 1e-6
    assert pr["n_scored"] > 0 and pr["stride"] == 20
    share = np.array(pr["duration_share"]["0.05"]["share"], float)
    assert share[0] == pytest.approx(1.0) and np.all(np.diff(share) <= 1e-12)
    inf = m["informed"]
    if inf["n_reports"]:
        for k in ("paths_ratio", "states_sampled_ratio", "peak_rms_ratio"):
            assert inf[k] is not None and inf[k] > 0, k
    sc = m["search_cost"]
    assert [r["p_min"] for r in sc] == list(EvaluationSettings().search_p_min)
    for r in sc:
        assert r["states_tested"] >= r["states_added"] >= 0 and r["paths"] <= r["states_added"] + 1e-9
    paths = [r["paths"] for r in sc]
    assert paths[0] >= paths[-1]


def test_evaluate_end_to_end_matches_reproduce(tiny, tmp_path):
    js = tmp_path / "m.json"
    figs = tmp_path / "figs"
    rc = main(["evaluate", "--model", str(tiny / "model.json"), "--data", str(tiny / "data" / "test"), "--json",
               str(js), "--figures", str(figs), "--stride", "20", "--n-jobs", "1", "--quiet"])
    assert rc == 0
    m = json.loads(js.read_text())
    for k in ("navigation_model", "classifier", "prediction", "informed", "search_cost"):
        assert k in m
    assert (figs / "prediction_rms.png").is_file() and (figs / "classifier_roc.png").is_file()
    ref = json.loads((tiny / "metrics.json").read_text())
    # the same functions on the same data: identical numbers (also with 1 worker instead of 2)
    assert m["classifier"]["roc"] == ref["classifier"]["roc"]
    assert m["classifier"]["chosen"] == ref["classifier"]["chosen"]
    # reproduce also scores the analog forecast (it has the training truth; evaluate has not)
    assert m["prediction"]["rms_error_m"] == {k: v for k, v in ref["prediction"]["rms_error_m"].items()
                                             if k != "analog"}
    assert m["search_cost"] == ref["search_cost"]


# ====================================================================== bad input
def _one_line_error(capsys, argv, needle):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert needle in err


def test_bad_size_one_line(tmp_path, capsys):
    _one_line_error(capsys, ["reproduce", "--out", str(tmp_path / "x"), "--size", "huge", "--quiet"], "unknown --size")


def test_unwritable_out_dir_one_line(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("not a directory")
    _one_line_error(capsys, ["reproduce", "--out", str(f / "sub"), "--size", "tiny", "--quiet"],
                    "--out: cannot create")


def test_bad_n_jobs_one_line(tmp_path, capsys):
    _one_line_error(capsys, ["reproduce", "--out", str(tmp_path / "x"), "--n-jobs", "0", "--quiet"], "--n-jobs")


def test_evaluate_bad_input(tiny, tmp_path, capsys):
    _one_line_error(capsys, ["evaluate", "--model", str(tmp_path / "none.json"), "--data", str(tiny / "data" / "test"),
                             "--json", str(tmp_path / "m.json")], "no such model file")
    nt = tmp_path / "no_truth"
    nt.mkdir()
    (nt / "reports.parquet").write_bytes((tiny / "data" / "test" / "reports.parquet").read_bytes())
    _one_line_error(capsys, ["evaluate", "--model", str(tiny / "model.json"), "--data", str(nt), "--json",
                             str(tmp_path / "m.json")], "no truth.parquet")
    _one_line_error(capsys, ["evaluate", "--model", str(tiny / "model.json"), "--data", str(tiny / "data" / "test"),
                             "--json", str(tmp_path / "m.json"), "--p-cl-min", "1e-4"], "--tau-cl")


# ====================================================================== helpers
def test_tpr_at_fpr_interpolates():
    roc = [{"tpr": 0.2, "fpr": 0.0}, {"tpr": 0.6, "fpr": 0.04}, {"tpr": 0.8, "fpr": 0.08}, {"tpr": 1.0, "fpr": 1.0}]
    assert tpr_at_fpr(roc, 0.04) == pytest.approx(0.6)
    assert tpr_at_fpr(roc, 0.05) == pytest.approx(0.65)
    assert tpr_at_fpr(roc, 0.0) == pytest.approx(0.2)


def test_choose_operating_point_rule():
    roc = [{"p_cl_min": p, "tau_cl_s": 10.0, "tpr": t, "fpr": f}
           for p, t, f in ((1e-6, 0.9, 0.10), (1e-4, 0.8, 0.035), (1e-2, 0.7, 0.02), (1.0, 0.0, 0.0))]
    ch = choose_operating_point(roc, 10.0, 0.04)
    assert ch["p_cl_min"] == 1e-4 and ch["rule"].startswith("max TPR at FPR")
    bad = [{"p_cl_min": p, "tau_cl_s": 10.0, "tpr": t, "fpr": f}
           for p, t, f in ((1e-6, 0.95, 0.9), (1e-2, 0.7, 0.3), (1.0, 0.0, 0.0))]
    ch = choose_operating_point(bad, 10.0, 0.04)
    assert ch["p_cl_min"] == 1e-2 and "TPR − FPR" in ch["rule"]
    with pytest.raises(ValueError):
        choose_operating_point(roc, 20.0, 0.04)


def test_classifier_metrics_by_hand():
    # two flights: a complying one (3 reports) and a random one (3 reports)
    rec = pd.DataFrame({"flight_id": ["a", "a", "a", "b", "b", "b"], "t": [0, 1, 2, 0, 1, 2],
                        "log_q1_best": np.log([0.5, 1e-3, 1e-6, 1e-8, 1e-3, 0.9]),
                        "k_man": [5, 5, 5, 5, 5, 5], "has_history": [True, True, False, False, False, True]})
    truth = pd.DataFrame({"flight_id": ["a", "b"], "t": [0.0, 0.0], "east_m": 0.0, "north_m": 0.0, "alt_m": 0.0,
                          "behavior": ["complying", "non-complying"], "operation": ["x+full_stop", "random"],
                          "goal": ["27", "none"]})
    lab = flight_labels(truth)
    assert lab.loc["a", "full_stop"] and not lab.loc["b", "full_stop"]
    st = EvaluationSettings(p_cl_grid=(1e-4,), tau_cl_grid=(0.0, 10.0))
    m = classifier_metrics(rec, lab, st)
    r0 = next(r for r in m["roc"] if r["tau_cl_s"] == 0.0)
    assert r0["tpr"] == pytest.approx(2 / 3) and r0["fpr"] == pytest.approx(2 / 3)
    assert r0["valid_prior_share"] == pytest.approx(3 / 6)  # complying with a history: a@0, a@1, b@2
    r10 = next(r for r in m["roc"] if r["tau_cl_s"] == 10.0)  # p_man = exp(-0.5) ≈ 0.61: only 0.9 passes
    assert r10["tpr"] == 0.0 and r10["fpr"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="without truth"):
        classifier_metrics(rec.assign(flight_id=["a", "a", "a", "c", "c", "c"]), lab, st)
    # a fixed operating point (``hier-intent evaluate --p-cl-min --tau-cl``)
    g = classifier_metrics(rec, lab, st, chosen={"p_cl_min": 1e-4, "tau_cl_s": 0.0})["chosen"]
    assert g["rule"] == "given" and g["p_cl_min"] == 1e-4 and g["tau_cl_s"] == 0.0
    assert g["tpr"] == pytest.approx(2 / 3) and g["fpr"] == pytest.approx(2 / 3)
    assert g["valid_prior_share"] == pytest.approx(3 / 6)


def test_flight_labels_errors():
    with pytest.raises(ValueError, match="no truth"):
        flight_labels(None)
    with pytest.raises(ValueError, match="lacks columns"):
        flight_labels(pd.DataFrame({"flight_id": ["a"], "t": [0.0]}))
    bad = pd.DataFrame({"flight_id": ["a"], "t": [0.0], "east_m": 0.0, "north_m": 0.0, "alt_m": 0.0,
                        "behavior": ["maybe"]})
    with pytest.raises(ValueError, match="unknown behavior"):
        flight_labels(bad)


def test_prediction_independent_of_n_jobs(tiny):
    from hier_intent.io import read_dataset
    from hier_intent.navigation import NavigationModel

    model = NavigationModel.load(tiny / "model.json")
    rep, tru, _ = read_dataset(tiny / "data" / "test")
    keep = sorted(rep["flight_id"].unique())[:2] + sorted(rep["flight_id"].unique())[-2:]
    rep, tru = rep[rep["flight_id"].isin(keep)], tru[tru["flight_id"].isin(keep)]
    st = EvaluationSettings(stride=50, search_p_min=(0.05, 0.2))
    lab = flight_labels(tru)
    a = run_prediction(model, rep, tru, lab, p_cl_min=1e-4, tau_cl=10.0, settings=st, n_jobs=1)
    b = run_prediction(model, rep, tru, lab, p_cl_min=1e-4, tau_cl=10.0, settings=st, n_jobs=2)
    np.testing.assert_array_equal(a.sse, b.sse)
    np.testing.assert_array_equal(a.count, b.count)
    assert a.n_scored == b.n_scored > 0


def test_evaluate_dataset_rejects_missing_truth(tiny):
    from hier_intent.io import read_dataset
    from hier_intent.navigation import NavigationModel

    model = NavigationModel.load(tiny / "model.json")
    rep, tru, _ = read_dataset(tiny / "data" / "test")
    with pytest.raises(ValueError, match="no truth"):
        evaluate_dataset(model, rep, None)


def test_jsonable_and_judge():
    out = to_jsonable({"a": np.float64(np.nan), "b": (1, np.int64(2)), "c": np.array([1.0, np.inf]), 3: True})
    assert out == {"a": None, "b": [1, 2], "c": [1.0, None], "3": True}
    json.dumps(out, allow_nan=False)
    assert judge(0.9, 0.95, "approx", "higher") == "no"
    assert judge(0.951, 0.95, "approx", "higher") == "same"
    assert judge(0.03, 0.05, "bound", "lower") == "yes"
    assert judge(0.06, 0.05, "bound", "lower") == "no"
    assert judge(None, 0.05, "bound", "lower") == "not measured"
    assert judge(1.0, 1.0, "approx", None) == "n/a"


def test_published_comparison_rows():
    m = {"classifier": {"tpr_at_fpr_0.05": 0.9, "at_p_cl_min_1e-4_tau_0": {"tpr": 0.9, "fpr": 0.04},
                        "chosen": {"tau_cl_s": 10.0, "p_cl_min": 1e-4, "tpr": 0.7, "fpr": 0.03},
                        "valid_prior_share_max": 0.3},
         "prediction": {"lookahead_s": [0.0, 200.0, 300.0],
                        "rms_error_m": {"learned_pmin_0.05": [10.0, 1000.0, 3000.0],
                                        "learned_pmin_0.2": [10.0, 900.0, 2900.0],
                                        "state_only": [10.0, 4000.0, 8000.0], "mode_only": [10.0, 1500.0, 6000.0]},
                        "window_statements": {}}}
    rows = {r["quantity"]: r for r in published_comparison(m)}
    assert rows["TPR at FPR ≤ 0.05, τ_cl = 0"]["better"] == "yes"
    assert rows["chosen operating point: FPR"]["better"] == "yes"
    assert rows["RMS error at 200 s, learned, p_min 0.05 (m)"]["better"] == "yes"
    assert rows["state-only / learned RMS at 200 s"]["ours"] == pytest.approx(4.0)
    assert rows["mode-only / learned RMS at 200 s"]["better"] == "no"
    assert rows["RMS(p_min 0.2) / RMS(p_min 0.05) at 200 s"]["better"] == "yes"
    assert any(q.startswith("chosen operating point (") and r["better"] == "no" for q, r in rows.items())


# ====================================================================== thesis protocol
def test_thesis_window_by_hand():
    """Variable prediction window (thesis §5.4.2, §6.1.3): a path predicts only up to its own
    duration; the mean renormalises over the paths that last; the 40 s minimum window is kept."""
    from types import SimpleNamespace

    from hier_intent.learning.experiments.evaluation import _thesis_window

    la = np.array([0.0, 30.0, 60.0, 120.0])
    # aircraft 0: two paths (P 0.6 lasting 100 s, P 0.2 lasting 200 s); aircraft 1: one 20 s path;
    # aircraft 2: no path
    paths = SimpleNamespace(probability=np.array([0.6, 0.2, 0.5]), aircraft=np.array([0, 0, 1]))
    traj = SimpleNamespace(searched_end_time=np.array([100.0, 200.0, 20.0]))
    pos = np.zeros((3, 4, 3))
    pos[0, :, 0], pos[1, :, 0], pos[2, :, 0] = 10.0, 20.0, 30.0
    mean_all = np.full((3, 4, 3), -1.0)
    fallback = np.full((3, 4, 3), -2.0)
    ml = np.array([0, 2, -1])

    class P(SimpleNamespace):
        def __len__(self):
            return 3

    mean, most, ok, most_ok = _thesis_window(P(**vars(paths)), pos, traj, la, ml, mean_all, mean_all, fallback,
                                             t_max=300.0, min_window=40.0)
    # both paths cover 0–60 s: (0.6·10 + 0.2·20) / 0.8 = 12.5; at 120 s only the second: 20
    assert mean[0, :3, 0] == pytest.approx([12.5] * 3) and mean[0, 3, 0] == pytest.approx(20.0)
    assert ok[0].all() and most_ok[0].tolist() == [True, True, True, False]  # ML path ends at 100 s
    # aircraft 1: the 20 s path, then the all-path mean inside the 40 s minimum window, then nothing
    assert mean[1, 0, 0] == pytest.approx(30.0) and mean[1, 1, 0] == pytest.approx(-1.0)
    assert ok[1].tolist() == [True, True, False, False]
    # aircraft 2 (no path): only the minimum window
    assert ok[2].tolist() == [True, True, False, False]
    # t_max caps a path's duration
    _, _, ok2, _ = _thesis_window(P(**vars(paths)), pos, traj, la, ml, mean_all, mean_all, fallback,
                                  t_max=50.0, min_window=40.0)
    assert ok2[0].tolist() == [True, True, False, False]


def test_thesis_protocol_metrics_present(tiny):
    pr = json.loads((tiny / "metrics.json").read_text())["prediction"]
    th = pr["thesis_protocol"]
    la = pr["lookahead_s"]
    cov = np.array(th["coverage_by_lookahead"], float)
    assert cov.shape == (len(la),) and np.all((cov >= 0) & (cov <= 1 + 1e-12))
    assert cov[la.index(40.0)] == pytest.approx(1.0)  # the 40 s minimum window is always predicted
    # fewer pairs are scored than in the strict protocol, never more
    assert np.all(np.array(th["n_scored_by_lookahead"]) <= np.array(pr["n_scored_by_lookahead"]))
    for k in ("state_only", "mode_only", "learned_pmin_0.05", "learned_most_likely"):
        v = th["rms_error_m"][k]
        assert len(v) == len(la) and v[0] == pytest.approx(pr["rms_error_m"][k][0])
    assert all(_is_prob(v) for v in th["window_statements"].values())
    an = np.array(pr["rms_error_m"]["analog"], float)  # scored from the estimated state
    assert an.shape == (len(la),) and an[0] < 100.0 and np.all(an[1:][np.isfinite(an[1:])] > 0)
    ab = pr["analog_bound"]  # hier_intent.learning.analog on the complying flights
    assert ab["lookahead_s"] == [40.0, 100.0, 200.0, 300.0] and ab["n_test_flights"] > 0
    assert all(v is None or v > 0 for v in ab["rms_analog_m"])


def test_cache_keys_data_apart_from_learner(tmp_path, monkeypatch):
    """The simulated sets do not depend on the learner settings; the cached model does."""
    import hier_intent.learning.experiments.reproduce as ex

    spec = {"train_ops": 1, "train_random": 1}
    d1 = ex._cache_dir(tmp_path, "tiny", 7, spec)
    m1 = ex._model_cache(d1)
    assert ex._model_cache(d1, "thesis") != m1 and ex._model_cache(d1, "thesis").parent == d1
    monkeypatch.setattr(ex, "learner_settings", lambda preset="recommended": {
        **learner_settings(preset), "inference": MatchingConfig(match_gate_sigma=2.0)})
    assert ex._cache_dir(tmp_path, "tiny", 7, spec) == d1
    assert ex._model_cache(d1) != m1 and ex._model_cache(d1).parent == d1
    assert ex._cache_dir(tmp_path, "tiny", 8, spec) != d1


def test_reproduce_cache_reuses_data_and_model(tmp_path):
    cache = tmp_path / "cache"
    for run in ("a", "b"):
        rc = main(["reproduce", "--out", str(tmp_path / run), "--size", "tiny", "--seed", "5", "--n-jobs", "1",
                   "--quiet", "--cache", str(cache)])
        assert rc == 0
    notes = json.loads((tmp_path / "b" / "metrics.json").read_text())["run"]["notes"]
    assert any("train set read from the cache" in n for n in notes)
    assert any("navigation model read from the cache" in n for n in notes)
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert a["classifier"]["tpr_at_fpr_0.05"] == b["classifier"]["tpr_at_fpr_0.05"]
    assert a["prediction"]["rms_error_m"] == b["prediction"]["rms_error_m"]


def test_truth_lookup_rule_by_hand():
    """One truth-lookup rule (TruthIndex): the truth sample within 0.5 s of t + τ, no interpolation."""
    from hier_intent.learning.experiments.evaluation import TRUTH_TOLERANCE_S, TruthIndex, prediction_errors

    truth = pd.DataFrame({"flight_id": ["a"] * 4 + ["b"] * 2, "t": [0.0, 1.0, 2.0, 3.0, 10.0, 11.0],
                          "east_m": [0.0, 10.0, 20.0, 30.0, 500.0, 510.0], "north_m": 0.0, "alt_m": 100.0})
    idx = TruthIndex(truth, ["a", "b"])
    pos, ok = idx.at(np.array([0, 0, 1, 1]), np.array([[1.0, 1.4, 1.6, 3.6], [2.0, 2.5, -0.6, 0.4],
                                                       [10.0, 11.2, 12.0, 3.0], [9.5, 10.9, 11.6, 2.0]]))
    assert TRUTH_TOLERANCE_S == 0.5
    assert ok.tolist() == [[True, True, True, False], [True, True, False, True],
                           [True, True, False, False], [True, True, False, False]]
    assert pos[0, :3, 0].tolist() == [10.0, 10.0, 20.0] and pos[1, 1, 0] == 20.0  # 2.5 → the sample at 2 s
    assert pos[2, :2, 0].tolist() == [500.0, 510.0] and np.isnan(pos[0, 3]).all()
    pred = pd.DataFrame({"flight_id": ["a", "a", "b", "zz"], "t": [0.0, 0.0, 10.0, 0.0],
                         "lookahead_s": [2.0, 3.7, 1.0, 1.0], "east_m": [23.0, 0.0, 506.0, 0.0],
                         "north_m": [4.0, 0.0, 0.0, 0.0], "alt_m": [100.0, 100.0, 97.0, 100.0]})
    err = prediction_errors(pred, truth)
    # row 2 (t + τ = 3.7 s: after the flight's last sample, none within 0.5 s) and the flight without truth
    # are dropped
    assert err["flight_id"].tolist() == ["a", "b"]
    assert np.allclose(err["error_h_m"], [5.0, 4.0]) and np.allclose(err["error_v_m"], [0.0, 3.0])
    assert np.allclose(err["error_m"], [5.0, 5.0])
    with pytest.raises(ValueError, match="no prediction"):
        prediction_errors(pred.iloc[[1, 3]], truth)


def test_evaluation_predicts_with_the_tracker_functions(tiny):
    """The evaluation's path prediction is the tracker's: searching and predicting again with the
    public functions evaluation calls gives the tracker's own Prediction, bit for bit."""
    from hier_intent.inference.tracker import IntentTracker, predict_paths, search_intent_paths, stream_reports
    from hier_intent.learning.experiments.evaluation import _predict_paths
    from hier_intent.navigation import NavigationModel

    model = NavigationModel.load(tiny / "model.json")
    rep = pd.read_parquet(tiny / "data" / "test" / "reports.parquet")
    rep = rep[rep["flight_id"].isin(rep["flight_id"].unique()[:4])]
    trk = IntentTracker(model, lookahead_s=[0.0, 60.0, 200.0])
    n_paths = 0
    for k, _fids, out in stream_reports(trk, rep):
        if k % 25:
            continue
        active = out.valid & (out.behavior.behavior == 1)
        ps = search_intent_paths(trk.ma, out.behavior.p_next, out.kinematics, active, trk.config)
        assert np.array_equal(ps.n_paths, out.paths.n_paths) and np.array_equal(ps.probability, out.paths.probability)
        pp = predict_paths(trk.ma, ps, out.kinematics, trk.config, out.prediction.mode_only)
        mean, most, _traj, _ml = _predict_paths(trk.ma, ps, out.kinematics, trk.config, out.prediction.mode_only)
        for a in (pp.mean, mean):
            assert np.array_equal(a, out.prediction.mean, equal_nan=True)
        assert np.array_equal(most, out.prediction.most_likely, equal_nan=True)
        n_paths += int(ps.n_paths.sum())
    assert n_paths > 0


def test_reproduce_rejects_an_unknown_preset(tmp_path, capsys):
    from hier_intent.cli import CLIError
    from hier_intent.learning.experiments.reproduce import reproduce

    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--out", str(tmp_path / "o"), "--size", "tiny", "--preset", "best"])
    assert e.value.code == 2 and "--preset" in capsys.readouterr().err
    with pytest.raises(CLIError, match="unknown --preset"):
        reproduce(tmp_path / "o", size="tiny", preset="best", progress=False)
    assert learner_settings("thesis")["n_clusters"] == "thesis" and learner_settings("thesis")["exit_states"] is None
