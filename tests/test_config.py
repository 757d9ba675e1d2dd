"""IntentConfig: one typed configuration of inference, read from the model file in one place (issue #14, item 4),
and the learner's presets (item 5: the defaults are the recommended settings; the thesis is a preset)."""

from __future__ import annotations

import dataclasses
import inspect
import json

import numpy as np
import pandas as pd
import pytest
from sklearn.base import clone

from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.inference.changepoints import CusumParams
from hier_intent.inference.classifier import ClassifierParams
from hier_intent.inference.config import (
    ESTIMATOR_KEY,
    IntentConfig,
    MatchingConfig,
    estimator_from_record,
    estimator_to_record,
    learner_record,
)
from hier_intent.inference.estimation import (
    AltitudeMeasurement,
    EstimatorConfig,
    FleetEstimator,
    HorizontalMeasurement,
)
from hier_intent.inference.extraction import GoalEventRules, MCPTable
from hier_intent.inference.imm import horizontal_plane
from hier_intent.inference.matching import LOG_Q0_MIN, ModelArrays, with_inference_settings
from hier_intent.inference.tracker import (
    IntentTracker,
    classify_reports,
    method_predictions,
    predict_reports,
    resolve_config,
)
from hier_intent.learning.navigation_learner import LEARNER_PRESETS, NavigationModelLearner

CONFIGS = {
    "thesis": EstimatorConfig.thesis(),
    "position_only": EstimatorConfig.thesis(h_meas=HorizontalMeasurement.position_only()),
    "resampled": EstimatorConfig.thesis(h_meas=HorizontalMeasurement.position_white(7.3),
                                        v_meas=AltitudeMeasurement(quantum_m=0.0, white_var_m2=4.1),
                                        cusum_h=CusumParams((0.35, 0.7)), mu0_h=(0.8, 0.2), min_turn_rate_rad_s=None,
                                        horizontal=horizontal_plane(q_cv=0.4, P=np.array([[0.95, 0.05], [0.2, 0.8]]))),
}


def _track(n=40):
    """A turning track, 1 Hz, with velocity (m, m/s)."""
    t = np.arange(n, dtype=float)
    psi = np.where(t < 15, 0.0, np.deg2rad(3.0) * (t - 15))
    v = 60.0
    ve, vn = v * np.sin(psi), v * np.cos(psi)
    e, nn = np.cumsum(ve), np.cumsum(vn)
    rng = np.random.default_rng(3)
    return t, e + rng.normal(0, 5, n), nn + rng.normal(0, 5, n), 300.0 + np.zeros(n), ve, vn


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_estimator_record_round_trip_runs_the_same_estimator(name):
    cfg = CONFIGS[name]
    rec = json.loads(json.dumps(estimator_to_record(cfg)))  # through the model file's JSON
    back = estimator_from_record(rec)
    assert estimator_to_record(back) == rec
    assert back.h_meas == cfg.h_meas and back.v_meas == cfg.v_meas and back.cusum_h == cfg.cusum_h
    assert back.mu0_h == cfg.mu0_h and back.min_turn_rate_rad_s == cfg.min_turn_rate_rad_s
    assert np.array_equal(back.horizontal.chain.P, cfg.horizontal.chain.P)
    t, e, n, z, ve, vn = _track()
    a, b = FleetEstimator(cfg), FleetEstimator(back)
    for k in range(len(t)):
        ua = a.update(["x"], t[k], [e[k]], [n[k]], [z[k]], [ve[k]], [vn[k]])
        ub = b.update(["x"], t[k], [e[k]], [n[k]], [z[k]], [ve[k]], [vn[k]])
        assert np.array_equal(ua.x_h, ub.x_h, equal_nan=True) and np.array_equal(ua.x_v, ub.x_v, equal_nan=True)
        assert [m.t_change for m in ua.mcps] == [m.t_change for m in ub.mcps]


def test_malformed_estimator_record_is_refused():
    rec = estimator_to_record(EstimatorConfig.thesis())
    with pytest.raises(ValueError, match="malformed"):
        estimator_from_record({k: v for k, v in rec.items() if k != "h_meas"})
    with pytest.raises(ValueError):
        estimator_from_record({**rec, "h_meas": {**rec["h_meas"], "kind": "radar"}})


def test_presets_and_overrides():
    rec, th = IntentConfig(), IntentConfig.preset("thesis")
    assert rec.matching == MatchingConfig.preset("recommended") == MatchingConfig(2.5, True, 0.03, 600.0)
    assert th.matching == MatchingConfig() and dataclasses.replace(th, matching=rec.matching) == rec
    assert rec.classifier == ClassifierParams()  # the classifier defaults are defined once, there
    c = rec.replace_settings(p_min=0.2, horizon_s=120.0, p_cl_min=1e-3, tau_cl=0.0, lookahead_s="10:30:10",
                             match_gate_sigma=3.0, warmup_s=5.0)
    assert (c.search.p_min, c.search.t_max, c.classifier.p_cl_min, c.classifier.tau_cl) == (0.2, 120.0, 1e-3, 0.0)
    assert c.lookahead_s == (10.0, 20.0, 30.0) and c.matching.match_gate_sigma == 3.0 and c.warmup_s == 5.0
    assert c.matching.start_state_min == 0.03  # the other matching settings kept
    assert rec.replace_settings(p_min=None, p_cl_min=None) == rec  # None: keep (the CLI's unset options)
    assert rec.replace_settings(match_gate_sigma=None).matching.match_gate_sigma is None  # None is a setting here
    with pytest.raises(ValueError, match="unknown inference setting"):
        rec.replace_settings(p_minimum=0.1)
    with pytest.raises(ValueError):
        rec.replace_settings(p_cl_min=2.0)
    with pytest.raises(ValueError):
        rec.replace_settings(match_gate_sigma=-1.0)
    with pytest.raises(ValueError, match="look-ahead"):
        rec.replace_settings(lookahead_s="10:x")
    with pytest.raises(ValueError, match="preset"):
        IntentConfig.preset("best")
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.warmup_s = 3.0  # type: ignore[misc]


def test_from_model_reads_the_learner_record():
    faa = faa_pattern_model("thesis")
    base = IntentConfig.from_model(faa)  # no record: the thesis's settings and estimator
    assert base.matching == MatchingConfig() and base.warmup_s == 10.0 and not base.include_at_start
    assert estimator_to_record(base.estimator) == estimator_to_record(EstimatorConfig.thesis())
    est = CONFIGS["resampled"]
    entry = {"mean_m": [[0.0, 0.0, 0.0]], "var_h_m2": [1e4], "var_v_m2": [100.0], "gate_sigma": 3.0, "k": 1}
    rules = GoalEventRules(min_separation_s=45.0)
    m = dataclasses.replace(faa, learner={**faa.learner, **learner_record(
        est, "recommended", 7.0, True, rules, dataclasses.replace(MatchingConfig.preset(), entry_points=entry))})
    m = type(m).from_dict(json.loads(json.dumps(m.to_dict())))  # through the model file
    c = IntentConfig.from_model(m)
    assert m.learner["preset"] == "recommended" and ESTIMATOR_KEY in m.learner
    assert estimator_to_record(c.estimator) == estimator_to_record(est)
    assert (c.warmup_s, c.include_at_start, c.goal_rules) == (7.0, True, rules)
    assert c.matching == dataclasses.replace(MatchingConfig.preset(), entry_points=entry)
    assert IntentConfig.from_model(m, p_min=0.3, match_gate_sigma=None).matching.match_gate_sigma is None
    # the model-copy helper writes what from_model reads
    g = IntentConfig.from_model(with_inference_settings(faa, 3.0, True, start_state_min=0.1)).matching
    assert g == MatchingConfig(3.0, True, 0.1, None)


def test_tracker_and_batch_functions_use_the_config():
    faa = faa_pattern_model("thesis")
    trk = IntentTracker(faa)
    assert trk.config == IntentConfig.from_model(faa) and trk.params is trk.config
    assert trk.ma.log_q0_min == LOG_Q0_MIN and trk.ma.start is None  # thesis matching (no record)
    cfg = IntentConfig.preset("recommended", p_min=0.2)
    t2 = IntentTracker(faa, cfg)
    assert t2.config is cfg and t2.ma.log_q0_min == -0.5 * 2.5 ** 2 and t2.ma.start is not None
    assert t2.ma.no_history_resets and np.all(t2.ma.dist_var_h <= 600.0 ** 2)
    est = CONFIGS["position_only"]
    t3 = IntentTracker(faa, est, search=False, p_cl_min=1e-3)  # the old positional estimator and keywords
    assert t3.config.estimator is est and not t3.config.search_paths and t3.config.classifier.p_cl_min == 1e-3
    assert t3.estimator.config is est
    assert resolve_config(faa, cfg, match_gate_sigma=3.0).matching.match_gate_sigma == 3.0
    with pytest.raises(ValueError, match="auto"):
        resolve_config(faa, estimator="auto")  # "auto" needs the reports it is estimated from
    # one set of settings: no function repeats the classifier / search defaults as keywords
    for fn in (predict_reports, classify_reports, method_predictions):
        params = inspect.signature(fn).parameters
        assert "config" in params and not {"p_cl_min", "tau_cl", "p_min", "horizon_s"} & set(params)
    # ModelArrays takes the matching settings explicitly (default: the model's record)
    assert ModelArrays.from_model(faa, MatchingConfig(match_gate_sigma=3.0)).log_q0_min == -4.5
    assert ModelArrays.from_model(faa).log_q0_min == LOG_Q0_MIN


def test_predict_reports_summary_reports_the_settings_used():
    faa = faa_pattern_model("thesis")
    t, e, n, z, ve, vn = _track(30)
    rep = pd.DataFrame({"flight_id": "a", "t": t, "east_m": e - 4000.0, "north_m": n + 1389.0, "alt_m": z,
                        "v_east_mps": ve, "v_north_mps": vn})
    out = predict_reports(faa, rep, p_min=0.2, horizon_s=120.0, lookahead_s=[60.0])
    assert out.attrs["summary"]["p_min"] == 0.2 and out.attrs["summary"]["horizon_s"] == 120.0
    assert set(out["lookahead_s"]) == {60.0}
    cl = classify_reports(faa, rep, IntentConfig.from_model(faa, p_cl_min=1.0))
    assert (cl["behavior"] == 0).all()  # p_cl_min = 1: nothing is complying


def test_learner_presets():
    rec = NavigationModelLearner("thesis", 0).resolved_settings()
    assert {k: rec[k] for k in LEARNER_PRESETS["recommended"]} == LEARNER_PRESETS["recommended"]
    assert rec["inference"] == MatchingConfig.preset("recommended")
    assert sum(rec["n_clusters"].values()) == 51 and rec["exit_states"] == 8 and rec["entry_points"] == 16
    th = NavigationModelLearner("thesis", 0, preset="thesis").resolved_settings()
    assert th["n_clusters"] == "thesis" and th["exit_states"] is None and th["entry_points"] is None
    assert th["inference"] == MatchingConfig()
    # explicit arguments override the preset
    ov = NavigationModelLearner("thesis", 0, exit_states=None, n_clusters="auto",
                                inference={"match_gate_sigma": 3.0}).resolved_settings()
    assert ov["exit_states"] is None and ov["n_clusters"] == "auto" and ov["entry_points"] == 16
    assert ov["inference"] == MatchingConfig(3.0, True, 0.03, 600.0)
    L = NavigationModelLearner("thesis", 0, preset="thesis", entry_points=4)
    assert clone(L).get_params()["preset"] == "thesis" and clone(L).resolved_settings()["entry_points"] == 4
    with pytest.raises(ValueError, match="preset"):
        NavigationModelLearner("thesis", 0, preset="best").resolved_settings()
    with pytest.raises(ValueError, match="inference"):
        NavigationModelLearner("thesis", 0, inference=3.0).resolved_settings()
    # the recommended preset's exit states need the reports: a clear error for an MCP table
    table = MCPTable(pd.DataFrame(), pd.DataFrame(), "thesis")
    with pytest.raises(ValueError, match="preset='thesis'"):
        NavigationModelLearner("thesis", 0).fit(table)


def _resampled_track(n=60):
    """A position-only track with its altitude off the 25-ft grid: a resampled source, whose noise
    :func:`estimator_for_data` estimates (σ_p, σ_z) from the table."""
    t, e, n_, z, _ve, _vn = _track(n)
    z = z + np.random.default_rng(5).normal(0.0, 3.0, len(t))
    return pd.DataFrame({"flight_id": "a", "t": t, "east_m": e - 4000.0, "north_m": n_ + 1389.0, "alt_m": z})


@pytest.fixture
def tracker_log(monkeypatch, caplog):
    """caplog of the tracker's logger (the CLI's logging setup stops propagation at "hier_intent")."""
    import logging

    monkeypatch.setattr(logging.getLogger("hier_intent"), "propagate", True)
    caplog.set_level(logging.WARNING, logger="hier_intent.inference.tracker")
    return caplog


def test_model_without_recorded_estimator_uses_the_estimator_of_the_data(tracker_log):
    """The FAA-pattern model, older model files and MCP-table learners record no estimator: with the
    reports of a call, inference uses the estimator chosen from them (the learner's rule,
    :func:`estimator_for_data`), with a warning — not the thesis's ADS-B estimator."""
    from hier_intent.inference.config import recorded_estimator
    from hier_intent.inference.tracker import estimator_for_data

    faa = faa_pattern_model("thesis")
    rep = _resampled_track()
    assert recorded_estimator(faa) is None
    auto = estimator_for_data(rep)
    assert auto.h_meas.kind == "pos" and auto.v_meas.quantum_m == 0.0  # the resampled-source estimator
    cfg = resolve_config(faa, None, rep)
    assert estimator_to_record(cfg.estimator) == estimator_to_record(auto)
    assert estimator_to_record(cfg.estimator) != estimator_to_record(EstimatorConfig.thesis())
    assert any("records no estimator" in r.getMessage() for r in tracker_log.records)
    # what predict_reports does with it: the "auto" result, not the thesis estimator's
    kw = dict(lookahead_s=[60.0], every=10)
    key = ["t", "path", "east_m", "north_m", "alt_m"]
    default = predict_reports(faa, rep, **kw)[key]
    pd.testing.assert_frame_equal(default, predict_reports(faa, rep, estimator="auto", **kw)[key])
    thesis = predict_reports(faa, rep, estimator=EstimatorConfig.thesis(), **kw)[key]
    assert len(thesis) != len(default) or not np.allclose(thesis.to_numpy(float), default.to_numpy(float))
    # an older model file (a learner record without the estimator) follows the same rule
    old = dataclasses.replace(faa, learner={**faa.learner, **learner_record(
        None, "thesis", 10.0, False, GoalEventRules(), MatchingConfig())})
    old = type(old).from_dict(json.loads(json.dumps(old.to_dict())))
    assert ESTIMATOR_KEY not in old.learner
    assert estimator_to_record(resolve_config(old, None, rep).estimator) == estimator_to_record(auto)
    # without reports (a streaming tracker): the thesis's estimator
    assert estimator_to_record(IntentTracker(faa).config.estimator) == estimator_to_record(EstimatorConfig.thesis())


def test_model_with_recorded_estimator_ignores_the_data(tracker_log):
    """A recorded estimator is used whatever the batch (no warning); an explicit configuration too."""
    faa = faa_pattern_model("thesis")
    est = CONFIGS["position_only"]
    m = dataclasses.replace(faa, learner={**faa.learner, **learner_record(
        est, "thesis", 10.0, False, GoalEventRules(), MatchingConfig())})
    rep = _resampled_track()
    assert estimator_to_record(resolve_config(m, None, rep).estimator) == estimator_to_record(est)
    cfg = IntentConfig.preset("thesis")
    assert resolve_config(faa, cfg, rep).estimator is cfg.estimator  # an IntentConfig: as given
    assert resolve_config(faa, est, rep).estimator is est  # an EstimatorConfig: as given
    assert not any("records no estimator" in r.getMessage() for r in tracker_log.records)


def test_matching_defaults_are_documented():
    """IntentConfig()'s matching default is the recommended preset; MatchingConfig() is the thesis's."""
    assert IntentConfig().matching == MatchingConfig.preset("recommended") != MatchingConfig()
    assert MatchingConfig() == MatchingConfig.preset("thesis")
    assert "recommended" in IntentConfig.__doc__ and "thesis" in MatchingConfig.__doc__
