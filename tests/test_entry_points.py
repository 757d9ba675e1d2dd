"""Learned track-start (entry) points gating the start-of-track pseudo-observation (issue #6)."""

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.matching import ENTRY_POINTS_KEY, START_STATES_KEY, ModelArrays, at_entry_point
from hier_intent.inference.tracker import classify_reports
from hier_intent.learning.navigation_learner import NavigationModelLearner, track_starts

SEED = 5


@pytest.fixture(scope="module")
def learned():
    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 20, 0, np.random.default_rng(SEED))
    L = NavigationModelLearner(ap, preset="thesis", rng=SEED, n_clusters={TCPKind.TURN_START: 6, TCPKind.CLIMB_DESCENT_START: 4,
                                                          TCPKind.CLIMB_DESCENT_END: 4},
                               n_init=2, n_jobs=1, inference={"start_state_min": 0.01}, entry_points=3,
                               entry_gate_sigma=3.0).fit(ds.reports)
    return ap, ds, L


def _with_entry(model, rec):
    learner = {k: v for k, v in model.learner.items() if k != ENTRY_POINTS_KEY}
    if rec is not None:
        learner[ENTRY_POINTS_KEY] = rec
    return NavigationModel(model.states, model.transitions, model.initial, model.observation, model.airport,
                           learner=learner)


def test_track_starts_and_record(learned, tmp_path):
    ap, ds, L = learned
    first = track_starts(ds.reports)
    assert first.shape == (20, 3)
    f0 = ds.reports[ds.reports.flight_id == ds.reports.flight_id.iloc[0]].sort_values("t").iloc[0]
    np.testing.assert_allclose(first[0], f0[["east_m", "north_m", "alt_m"]].to_numpy(float))
    rec = L.model_.learner[ENTRY_POINTS_KEY]
    assert rec["k"] == 3 and rec["n_tracks"] == 20 and rec["gate_sigma"] == 3.0 and len(rec["mean_m"]) == 3
    m2 = NavigationModel.load(L.model_.save(tmp_path / "m.json"))
    assert m2.learner[ENTRY_POINTS_KEY] == rec
    # every training track starts at one of its entry points
    assert at_entry_point(ModelArrays.from_model(m2), first).all()
    with pytest.raises(ValueError, match="first report"):
        NavigationModelLearner(ap, preset="thesis", rng=SEED, entry_points=2).fit(L.mcps_)


def test_at_entry_point_by_hand(learned):
    _, _, L = learned
    rec = {"mean_m": [[0.0, 0.0, 0.0], [10000.0, 0.0, 300.0]], "var_h_m2": [100.0 ** 2, 1000.0 ** 2],
           "var_v_m2": [10.0 ** 2, 100.0 ** 2], "gate_sigma": 3.0}
    ma = ModelArrays.from_model(_with_entry(L.model_, rec))
    x = np.array([[250.0, 0.0, 0.0],     # 2.5 σ_h from the first
                  [350.0, 0.0, 0.0],     # 3.5 σ_h
                  [200.0, 0.0, 25.0],    # (2² + 2.5²) = 10.25 > 9
                  [10000.0, 2000.0, 300.0],  # 2 σ_h from the second
                  [np.nan, 0.0, 0.0]])
    assert at_entry_point(ma, x).tolist() == [True, False, False, True, False]
    # no record: every start qualifies; a malformed record is refused
    assert at_entry_point(ModelArrays.from_model(_with_entry(L.model_, None)), x).all()
    with pytest.raises(ValueError, match="malformed"):
        ModelArrays.from_model(_with_entry(L.model_, {**rec, "var_h_m2": [1.0]}))


def test_start_of_track_only_at_an_entry_point(learned):
    """The same flight, started where the training tracks start or far from all of them."""
    _, ds, L = learned
    m = L.model_
    assert m.learner[START_STATES_KEY] == 0.01
    fid = ds.reports.flight_id.iloc[0]
    f = ds.reports[ds.reports.flight_id == fid].sort_values("t").iloc[:60].reset_index(drop=True)
    far = f.assign(flight_id="far", east_m=f.east_m + 30000.0)  # the same start 30 km east
    frame = pd.concat([f.assign(flight_id="home"), far], ignore_index=True)
    rec_on = classify_reports(m, frame)
    rec_off = classify_reports(_with_entry(m, None), frame)
    on = rec_on.groupby("flight_id")["has_prior"].first()
    assert bool(on["home"]) and not bool(on["far"])
    # without entry points both tracks get the start-of-track prior
    off = rec_off.groupby("flight_id")["has_prior"].first()
    assert bool(off["home"]) and bool(off["far"])
