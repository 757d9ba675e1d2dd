"""``hier-intent trajair`` (learning/experiments/trajair.py) on the committed TrajAir fixture and, when present
(``-m trajair``), on the full 7days1 split.

TrajAir: AirLab, CMU (Patrikar et al., ICRA 2022), CC BY 4.0 (tests/data/trajair_fixture/ATTRIBUTION.md).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.learning.experiments.commands import parse_k
from hier_intent.learning.experiments.trajair import run_trajair
from hier_intent.learning.experiments.trajair_labels import (noise_by_axis, read_split, runway_from_wind, runway_in_use,
                                                             track_labels)
from hier_intent.learning.experiments.trajair_protocol import PROTOCOL_LOOKAHEAD_S, constant_velocity, protocol_windows
from hier_intent.learning.experiments.trajair_predict import RESOLUTION_GRID_M

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
FULL = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajair" / "7days1"
SEED = 7


@pytest.fixture(scope="module")
def kbtp():
    return load_airport("KBTP")


@pytest.fixture(scope="module")
def split_dir(tmp_path_factory):
    """The fixture re-split so the test split holds the long pattern-work aircraft (a1279f, > 131 s
    of continuous reports): train = the other files + the fixture's test file."""
    d = tmp_path_factory.mktemp("trajair")
    (d / "train").mkdir()
    (d / "test").mkdir()
    for f in (FIXTURE / "train").glob("*.txt"):
        shutil.copy(f, d / ("test" if f.name.startswith("10_0_") else "train") / f.name)
    for f in (FIXTURE / "test").glob("*.txt"):
        shutil.copy(f, d / "train" / f.name)
    return d


@pytest.fixture(scope="module")
def run(split_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    m = run_trajair(split_dir, out, stride=5, rms_stride=10, n_jobs=1, seed=SEED, n_clusters=parse_k("3,3,3"))
    return m, out


def test_noise_second_difference_recovers_white_noise():
    rng = np.random.default_rng(SEED)
    t = np.arange(600.0)
    sd = 12.0
    df = pd.DataFrame({"flight_id": "a", "t": t, "east_m": 50.0 * t + rng.normal(0, sd, t.size),
                       "north_m": 500.0 * np.sin(t / 100.0) + rng.normal(0, sd, t.size),
                       "alt_m": 300.0 + rng.normal(0, 2 * sd, t.size)})
    nz = noise_by_axis(df)
    # trimming the top 1% of |Δ²x| biases σ low by ≈ 4%; 600 samples: ±3% sampling error
    assert 0.88 * sd < nz["east_m"] < 1.05 * sd
    assert 0.88 * sd < nz["north_m"] < 1.05 * sd
    assert 0.88 * 2 * sd < nz["alt_m"] < 1.05 * 2 * sd


def test_protocol_windows_and_constant_velocity():
    t = np.r_[np.arange(0.0, 140.0), np.arange(200.0, 300.0)]  # 140 s continuous, then 100 s
    df = pd.DataFrame({"flight_id": "a", "t": t, "east_m": 10.0 * t, "north_m": 0.0 * t, "alt_m": 300.0})
    w = protocol_windows(df, stride=1)
    assert len(w) == 140 - 131 + 1  # only the first stretch holds 131 s
    assert w["t0"].iloc[0] == 10.0
    assert len(protocol_windows(df, stride=3)) == 4
    obs = np.stack([np.column_stack([10.0 * np.arange(11), np.zeros(11), np.full(11, 300.0)])])
    cv = constant_velocity(obs, PROTOCOL_LOOKAHEAD_S)
    np.testing.assert_allclose(cv[0, -1], [100.0 + 1200.0, 0.0, 300.0])
    with pytest.raises(ValueError):
        protocol_windows(df, stride=0)


def test_runway_from_wind_rule(kbtp):
    # one report per flight is enough for the wind rule; along-runway unit vector û (08 → 26)
    e0, e1 = kbtp.runway_ends[0], kbtp.runway_ends[1]
    u = (np.asarray(e1.threshold) - np.asarray(e0.threshold))
    u = u / np.hypot(*u)
    w_along = np.array([-3.0, 2.0, 0.1])
    df = pd.DataFrame({"flight_id": ["a", "b", "c"], "t": [0.0, 1.0, 2.0], "east_m": 0.0, "north_m": 0.0,
                       "alt_m": 500.0, "wind_east_mps": w_along * u[0], "wind_north_mps": w_along * u[1]})
    p = runway_from_wind(df, kbtp, calm_runway="26", persistence=False)
    assert p.to_dict() == {"a": "08", "b": "26", "c": "26"}


def test_runway_in_use_and_labels_on_fixture(kbtp):
    tr = read_split(FIXTURE, "train")
    used = runway_in_use(tr, kbtp)
    assert set(used.unique()) <= {"08", "26"} and len(used) >= 1
    lab = track_labels(tr, kbtp)
    assert set(lab["operation"]) <= {"ground", "pattern", "arrival", "departure", "transit"}
    # a1279f (scene 10): apron and taxi, a 55 s hole, then take-off and pattern work (ATTRIBUTION.md)
    assert lab.loc["train:10-a1279f", "operation"] == "ground"
    assert lab.loc["train:10-a1279f#1", "operation"] == "pattern"
    assert lab.loc["train:10-a08937", "operation"] == "departure"  # from the ground up to 550 m, gone
    assert lab.loc["train:10-a0b7f4", "goal"] == "26" and bool(lab.loc["train:10-a0b7f4", "full_stop"])
    assert lab["positive"].equals(lab["operation"].isin(["pattern", "arrival", "departure"]))


def test_read_split_errors(tmp_path):
    with pytest.raises(ValueError, match="no test/"):
        read_split(tmp_path, "test")


def test_pipeline_on_fixture(run):
    m, out = run
    assert (out / "report.md").is_file() and (out / "metrics.json").is_file()
    for f in ("navigation_model.png", "error_vs_lookahead.png", "predicted_paths.png"):
        assert (out / "figures" / f).stat().st_size > 10_000
    def no_constant(name):  # strict JSON (hier_intent.jsonio.write_json): NaN is written as null
        raise AssertionError(f"metrics.json holds the non-JSON constant {name}")

    j = json.loads((out / "metrics.json").read_text(), parse_constant=no_constant)
    tp = j["trajair_protocol"]
    for k in ("minADE5_km", "minFDE5_km", "constant_velocity_ADE_km", "constant_velocity_FDE_km", "n_windows"):
        assert k in tp
    assert tp["n_windows"] > 50
    assert 0.0 < tp["minADE5_km"] < tp["minFDE5_km"]
    assert 0.0 < tp["constant_velocity_ADE_km"] < tp["constant_velocity_FDE_km"]
    assert 0.0 <= j["runway_from_wind_accuracy"] <= 1.0
    assert 1.0 < j["noise"]["estimator_sd_h_m"] < 30.0
    rms = j["prediction"]["rms_error_m"]
    assert len(rms["state_only"]) == len(j["prediction"]["lookahead_s"])
    rc = j["runway_conditioned"]  # one model per runway configuration (or a recorded skip)
    assert set(rc["models"]) == set(rc["test_flights"])
    assert all("n_states" in v or "skipped" in v for v in rc["models"].values())
    assert "Patrikar" in (out / "report.md").read_text() and "CC BY 4.0" in (out / "report.md").read_text()
    # path sets: headline = the 5 most probable distinct paths of the mixture (weights and resolution
    # fitted on the training windows); the coverage set under its own keys; the tracker's most probable
    dd, cov, mp = tp["most_probable_distinct"], tp["coverage"], tp["most_probable"]
    assert tp["path_set"] == "most_probable_distinct" and tp["minADE5_km"] == dd["minADE5_km"]
    assert tp["minFDE5_km"] == dd["minFDE5_km"] and tp["coverage_minADE5_km"] == cov["minADE5_km"]
    assert 0.0 < cov["minADE5_km"] and 0.0 < mp["minADE5_km"] and 0.0 < dd["at_resolution_0"]["minADE5_km"]
    assert dd["resolution_m"] in RESOLUTION_GRID_M and 0.0 < dd["mean_probability_of_the_k_paths"] <= 1.0 + 1e-9
    assert dd["mean_probability_of_the_k_paths"] >= dd["at_resolution_0"]["mean_probability_of_the_k_paths"] - 1e-9
    assert set(dd["source_weights"]["resolution_choice_minADE_km"]) == {f"{d:g}" for d in RESOLUTION_GRID_M}
    assert len(tp["per_lookahead_km"]["most_probable_distinct_best_ade_path"]) == len(PROTOCOL_LOOKAHEAD_S)
    assert cov["mean_candidates"] >= 6 and abs(sum(cov["selected_source_share"].values()) - 1.0) < 1e-9
    sw = cov["source_weights"]
    assert abs(sum(sw["pi"].values()) - 1.0) < 1e-9 and sw["n_windows"] > 0
    assert set(tp["breakdown_km"]) >= {"tracker_output", "regime", "most_probable_final_spread", "operation"}
    assert sum(v["n_windows"] for v in tp["breakdown_km"]["regime"].values()) == tp["n_windows"]
    assert len(tp["per_lookahead_km"]["coverage_best_ade_path"]) == len(PROTOCOL_LOOKAHEAD_S)
    # issue 22: the ablation's "all" set is the headline itself; every set is scored on every window
    ab = tp["ablation"]
    assert set(ab) == {"intent", "intent+faa", "intent+mode_only", "intent+primitives", "intent+faa+mode_only", "all"}
    assert ab["all"]["minADE5_km"] == tp["minADE5_km"] and ab["all"]["minFDE5_km"] == tp["minFDE5_km"]
    for e in ab.values():
        assert e["minADE5_km"] > 0 and e["resolution_m"] in RESOLUTION_GRID_M
        assert sum(v["n_windows"] for v in e["by_operation"].values()) == tp["n_windows"]
    lp = tp["loops"]
    assert lp["threshold_deg"] == 300.0 and all(0.0 <= lp[k]["share"] <= 1.0 for k in
                                                ("most_probable_distinct", "intent_candidates", "flown_test"))
    assert j["run"]["seconds"] > 0 and j["run"]["cpu_seconds"] > 0 and j["run"]["protocol_seconds"] > 0
    # the report states each target as met or missed
    names = {t["name"] for t in j["targets"]}
    assert {"minADE5 (km)", "runway_from_wind_accuracy"} <= names
    rep = (out / "report.md").read_text()
    assert rep.count("**met**") + rep.count("**MISSED**") + rep.count("not measurable") == len(j["targets"])
    assert (out / "figures" / "protocol_error_vs_lookahead.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.trajair
@pytest.mark.skipif(not (FULL / "train").is_dir(), reason="TrajAir 7days1 not present")
def test_full_7days1(tmp_path):
    m = run_trajair(FULL, tmp_path, stride=10, n_jobs=None, seed=0)
    tp = m["trajair_protocol"]
    assert tp["n_windows"] > 5000
    # figures measured on 7days1 (docs/trajair.md); bounds leave room for seed/run variation
    assert tp["minADE5_km"] < tp["most_probable"]["minADE5_km"] < tp["constant_velocity_ADE_km"]
    assert tp["path_set"] == "most_probable_distinct" and tp["coverage_minADE5_km"] < tp["constant_velocity_ADE_km"]
    assert tp["constant_velocity_FDE_km"] > 2.0 * tp["minFDE5_km"]
    assert m["runway_from_wind_accuracy"] > 0.9


def test_protocol_headline_choice_is_checked():
    from hier_intent.learning.experiments.trajair_protocol import trajairnet_protocol

    with pytest.raises(ValueError, match="headline must be"):
        trajairnet_protocol(None, pd.DataFrame(), None, headline="best")


def test_cli_errors(tmp_path, capsys):
    from hier_intent.cli import main

    (tmp_path / "d" / "train").mkdir(parents=True)  # the output lies outside the input (output safety)
    assert main(["trajair", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "no TrajAir *.txt files" in capsys.readouterr().err
    assert main(["trajair", "--data", str(FIXTURE), "--out", str(tmp_path / "o"), "--stride", "0"]) == 2
    assert "--stride" in capsys.readouterr().err
