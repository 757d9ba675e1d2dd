"""Proper scores of the predictive distribution (learning/experiments/calibration.py) and the conflicts command."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.inference.forecast import ForecastMixture
from hier_intent.learning.experiments.calibration import (LOOKAHEAD_S, calibration_figures, calibration_metrics,
                                                          constant_velocity_inputs, reliability, score_forecast,
                                                          with_dead_reckoning)
from hier_intent.learning.forecast_errors import ForecastInputs

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
LA = np.array([10.0, 60.0])


def test_score_forecast_of_the_true_distribution_covers_its_levels():
    rng = np.random.default_rng(0)
    n = 1500
    means = np.zeros((n, 2, 2, 3))
    means[:, 1, :, 0] = [500.0, 3000.0]
    mix = ForecastMixture(LA, means, np.tile([0.5, 0.5], (n, 1)), np.full((n, 2, 2, 3), 100.0))
    y = mix.sample(rng, 1)[:, 0]
    sc = score_forecast(mix, y, rng, n_samples=200)
    for lv, cov in sc["coverage"].items():
        np.testing.assert_allclose(cov, float(lv), atol=0.04)  # 1500 windows: s.e. ≤ 0.013
    wider = ForecastMixture(LA, means, mix.weights, mix.sigma * 3)
    assert np.all(np.array(score_forecast(wider, y, rng)["nll"]) > np.array(sc["nll"]))  # proper: truth scores best


def test_reliability_of_probabilities_that_mean_what_they_say():
    rng = np.random.default_rng(1)
    n = 4000
    p = rng.uniform(0.05, 0.95, n)
    means = np.zeros((n, 2, 2, 3))
    means[:, 1, :, 0] = 1000.0
    follow = rng.random(n) < p  # the truth follows path 0 with its predicted probability
    fut = np.where(follow[:, None, None], means[:, 0], means[:, 1]) + rng.normal(0, 50, (n, 2, 3))
    X = ForecastInputs(LA, means, np.column_stack([p, 1 - p]), np.zeros((n, 2), np.int64))
    r = reliability(X, fut, bins=5)
    np.testing.assert_allclose(r["observed"], r["predicted"], atol=0.04)
    assert r["n_windows"] == n and sum(r["count"]) == 2 * n
    # overconfident probabilities: the observed frequency is pulled toward 1/2
    over = ForecastInputs(LA, means, np.column_stack([p > 0.5, p <= 0.5]).astype(float) * 0.98 + 0.01,
                          X.kind)
    ro = reliability(over, fut, bins=5)
    assert ro["observed"][-1] < ro["predicted"][-1] - 0.1


def test_dead_reckoning_is_appended_as_its_own_kind():
    obs = np.zeros((3, 11, 3))
    obs[:, :, 0] = np.arange(11.0) * 40.0
    cv = constant_velocity_inputs(obs, LA)
    np.testing.assert_allclose(cv.means[:, 0, :, 0], np.tile(400.0 + 40.0 * LA, (3, 1)))
    X = ForecastInputs(LA, np.zeros((3, 2, 2, 3)), np.tile([0.5, 0.5], (3, 1)), np.tile([0, 1], (3, 1)))
    Xb = with_dead_reckoning(X, cv)
    assert Xb.means.shape == (3, 3, 2, 3) and np.all(Xb.kind[:, 2] == 2)


@pytest.mark.slow
def test_calibration_metrics_on_the_trajair_fixture():
    """End to end on the committed fixture's flights (the FAA-pattern model standing in for a learned
    one: nothing to learn), train / test = alternate flights."""
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.learning.experiments.trajair_labels import read_split

    rep = read_split(FIXTURE, "train")
    ids = np.sort(rep["flight_id"].unique())
    tr, te = rep[rep["flight_id"].isin(ids[::2])], rep[rep["flight_id"].isin(ids[1::2])]
    faa = faa_pattern_model("KBTP")
    m, _ = calibration_metrics(faa, faa, tr, te, every_train=20, every_test=20, n_samples=100)
    assert m["lookahead_s"] == list(LOOKAHEAD_S)
    assert set(m["nll"]) == {"learned", "constant_velocity", "unlearned"}
    assert set(m["coverage"]) == {"0.5", "0.9", "0.95"} and m["n_windows"]["test"] > 0
    assert set(calibration_figures(m)) == {"calibration_coverage.png", "calibration_nll.png",
                                           "calibration_reliability.png"}


def test_conflicts_command_rejects_bad_flags(tmp_path):
    for extra, msg in ((["--horizon", "-5"], "must be > 0"),):
        r = subprocess.run([sys.executable, "-m", "hier_intent", "conflicts", "--data", str(FIXTURE), "--out",
                            str(tmp_path / "o"), *extra], capture_output=True, text=True)
        assert r.returncode == 2 and msg in r.stderr
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    r = subprocess.run([sys.executable, "-m", "hier_intent", "conflicts", "--data", str(FIXTURE), "--out",
                        str(tmp_path / "full")], capture_output=True, text=True)
    assert r.returncode == 2 and "exists" in r.stderr


_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajair" / "7days1"


@pytest.mark.slow
@pytest.mark.skipif(not _DATA.is_dir(), reason="TrajAir 7days1 not present")
def test_conflicts_pairs_on_trajair_scenes():
    """Real simultaneous pairs: aircraft of one TrajAir scene share the clock."""
    from hier_intent.learning.experiments.conflicts import scene_of, scored_pairs
    from hier_intent.learning.experiments.trajair_labels import read_split

    te = read_split(_DATA, "test")
    te = te[np.isin(scene_of(te["flight_id"]), ["test:24"])]
    keys = te[["flight_id", "t"]][te["t"] % 5 == 0].reset_index(drop=True)
    alt = te["alt_m"][te["t"] % 5 == 0].to_numpy()
    pairs = scored_pairs(keys, alt, 100.0)
    assert len(pairs) > 0
    assert pd.Series(np.r_[pairs["i"], pairs["j"]]).map(keys["flight_id"]).str.startswith("test:24-").all()


def test_concat_windows_pads_paths():
    from hier_intent.learning.experiments.calibration import concat_windows

    def part(n, c):
        X = ForecastInputs(LA, np.ones((n, c, 2, 3)), np.full((n, c), 1.0 / c), np.zeros((n, c), np.int64))
        return {"keys": pd.DataFrame({"flight_id": ["f"] * n, "t": np.arange(n, dtype=float)}),
                "obs": np.zeros((n, 11, 3)), "fut": np.zeros((n, 2, 3)), "groups": np.array(["f"] * n),
                "inputs": {"learned": X}}

    w = concat_windows([part(2, 1), part(3, 4)])
    X = w["inputs"]["learned"]
    assert X.means.shape == (5, 4, 2, 3) and len(w["keys"]) == 5
    np.testing.assert_allclose(X.weights.sum(1), 1.0)
    assert np.all(X.kind[:2, 1:] == -1) and np.all(X.weights[:2, 1:] == 0)
