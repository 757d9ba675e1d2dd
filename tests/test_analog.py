"""hier_intent.learning.analog: the nearest-neighbour predictability diagnostic."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hier_intent.learning.analog import AnalogForecaster, analog_features, predictability_bound


def _tracks(rng: np.random.Generator, n: int, turn: bool) -> pd.DataFrame:
    """n straight (or left-turning at 3 °/s after 60 s) 50 m/s flights of 200 s from random starts."""
    rows = []
    for i in range(n):
        t = np.arange(0.0, 200.0)
        psi0 = rng.uniform(0, 2 * np.pi)
        rate = np.where(t > 60, np.deg2rad(3.0), 0.0) if turn else np.zeros_like(t)
        psi = psi0 + np.cumsum(rate)
        ve, vn = 50 * np.sin(psi), 50 * np.cos(psi)
        e0, n0 = rng.uniform(-5e3, 5e3, 2)
        rows.append(pd.DataFrame({"flight_id": f"f{i}", "t": t, "east_m": e0 + np.cumsum(ve), "north_m": n0 + np.cumsum(vn),
                                  "alt_m": 300.0, "v_east_mps": ve, "v_north_mps": vn, "v_up_mps": 0.0}))
    return pd.concat(rows, ignore_index=True)


def test_features_and_targets_by_hand():
    tr = _tracks(np.random.default_rng(0), 2, turn=False)
    phi, x, v, d = analog_features(tr, stride=50, history_s=(30.0,), lookahead_s=(10.0, 190.0))
    assert phi.shape == (8, 9) and d.shape == (8, 2, 3)
    f0 = tr[tr.flight_id == "f0"].reset_index(drop=True)
    # report 50 of f0: past position at t = 20 s (weighted 0.5), displacement to t = 60 s
    np.testing.assert_allclose(phi[1, 6:9], 0.5 * f0.loc[20, ["east_m", "north_m", "alt_m"]].to_numpy(float))
    np.testing.assert_allclose(d[1, 0], (f0.loc[60, ["east_m", "north_m", "alt_m"]] - f0.loc[50, ["east_m", "north_m",
                                                                                                   "alt_m"]]).to_numpy(float))
    assert np.isnan(d[1, 1]).all()  # t = 240 s is past the flight's end
    # before the flight's start the history is the first position
    np.testing.assert_allclose(phi[0, 6:9], 0.5 * f0.loc[0, ["east_m", "north_m", "alt_m"]].to_numpy(float))


def test_analog_learns_a_turn_that_propagation_misses():
    rng = np.random.default_rng(3)
    out = predictability_bound(_tracks(rng, 300, True), _tracks(rng, 30, True), lookahead_s=(60.0,), stride=20,
                               train_stride=5, n_neighbors=10)
    # the 3 °/s turn at 60 s is in every track: the analogs know it; straight propagation does not
    assert out["n_reports"][0] > 0
    assert out["rms_analog_m"][0] < 0.3 * out["rms_state_only_true_m"][0]


def test_estimator_contract_and_bad_input():
    f = AnalogForecaster(lookahead_s=(10.0,), n_neighbors=3, stride=20)
    assert f.get_params()["n_neighbors"] == 3 and not hasattr(f, "index_")
    tr = _tracks(np.random.default_rng(1), 3, False)
    assert f.fit(tr) is f and f.n_train_ == 30
    bad = tr.copy()
    bad.loc[5, "east_m"] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        f.fit(bad)
    with pytest.raises(ValueError, match="lacks the columns"):
        f.fit(tr.drop(columns=["v_up_mps"]))
    dup = pd.concat([tr.iloc[:5], tr.iloc[4:5], tr.iloc[5:]], ignore_index=True)
    with pytest.raises(ValueError, match="increase strictly"):
        f.fit(dup)


def test_neighbours_past_their_flight_end_are_left_out():
    """The forecast at τ averages only the neighbours whose flight lasts to t + τ."""
    rng = np.random.default_rng(4)
    tr = _tracks(rng, 20, False)
    f = AnalogForecaster(lookahead_s=(10.0, 150.0), n_neighbors=5, history_s=(), stride=10).fit(tr)
    x = tr[tr.flight_id == "f0"].iloc[[100]]
    phi = f.features(x[["east_m", "north_m", "alt_m"]].to_numpy(float),
                     x[["v_east_mps", "v_north_mps", "v_up_mps"]].to_numpy(float))
    d = f.predict_features(phi)
    # the 5 neighbours are f0's own reports at t = 80 … 120 s (other flights differ in position or
    # heading by kilometres): 10 s ahead each moved 500 m; none of them lasts to t + 150 s (≥ 230 s)
    nn = f.index_.kneighbors(phi, return_distance=False)[0]
    assert set(nn) == {8, 9, 10, 11, 12}
    assert np.linalg.norm(d[0, 0]) == pytest.approx(500.0, rel=1e-6)
    assert np.isnan(d[0, 1]).all()
    with pytest.raises(ValueError, match="past positions"):
        f.features(np.zeros((1, 3)), np.zeros((1, 3)), history=[np.zeros((1, 3))])
