"""MCP extraction over data sets (inference/extraction.py): MCPs vs truth, goal events, alg. 2 labels."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.io import read_trajair, tracks_from_reports
from hier_intent.model import NavigationState, TCPKind
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.extraction import (
    MCP_COLUMNS,
    RESAMPLED_CUSUM_H,
    GoalEventRules,
    MCPTable,
    detect_goal_events,
    estimator_config_for,
    extract_mcps,
    goal_gates,
    label_mcps,
    mcp_sequences,
)

SEED = 11
FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
TCP = ("CV->CT", "CH->CD", "CD->CH")


@pytest.fixture(scope="module")
def sim():
    ap = load_airport("thesis")
    ds = simulate_dataset(ap, 8, 8, np.random.default_rng(SEED))
    table = extract_mcps(ds.reports, ap, n_jobs=1)
    return ap, ds, table


def test_table_layout_order_and_kinds(sim):
    ap, ds, table = sim
    f = table.frame
    assert tuple(f.columns) == MCP_COLUMNS
    assert set(f["kind"]) <= set(TCP) | {"goal"}  # CT→CV is not a TCP: never listed
    assert table.flights["n_ct_cv"].sum() > 0  # ... but counted
    assert list(table.flights["flight_id"]) == list(pd.unique(ds.reports["flight_id"]))
    assert table.flights["n_reports"].sum() == len(ds.reports)
    # flights contiguous, in input order; time order within a flight
    order = {fid: i for i, fid in enumerate(table.flights["flight_id"])}
    assert np.all(np.diff(f["flight_id"].map(order).to_numpy()) >= 0)
    for _, g in f.groupby("flight_id"):
        assert np.all(np.diff(g["t_change"].to_numpy()) >= 0)
    tcp = f[f["kind"].isin(TCP)]
    assert np.all(tcp["t_detect"] >= tcp["t_change"])
    assert np.all(np.isfinite(f[["east_m", "north_m", "alt_m", "sd_h_m", "sd_v_m"]].to_numpy()))
    assert (f["goal"] != "").sum() == (f["kind"] == "goal").sum()
    counts = table.counts()
    assert sum(counts[k] for k in TCP) + counts["at_start"] == len(tcp)
    assert table.summary()["flights"] == 16 and table.hours > 0


def test_mcps_lie_near_true_maneuver_starts(sim):
    ap, ds, table = sim
    f, truth = table.frame, ds.truth
    for kind, col in (("CV->CT", "h_maneuver_start"), ("CH->CD", "v_maneuver_start"),
                      ("CD->CH", "v_maneuver_end")):
        d = f[(f["kind"] == kind) & ~f["at_start"]]
        assert len(d) >= 15
        err = []
        for _, m in d.iterrows():
            tt = truth.loc[(truth["flight_id"] == m["flight_id"]) & truth[col], "t"].to_numpy()
            err.append(np.min(np.abs(tt - m["t_change"])) if tt.size else np.inf)
        err = np.array(err)
        # median change-time error of a few reports; most MCPs within 10 s of a true start
        # (the rest: ground-roll accelerations, gentle turns under the 1.5 °/s truth threshold,
        # and the CUSUM's argmax drifting back on long legs)
        assert np.median(err) <= 3.0, kind
        assert np.mean(err <= 10.0) >= 0.65, kind
    # positions: the MCP position is the estimate at k_c, close to the truth at that time
    tcp = f[f["kind"].isin(TCP)]
    m = tcp.merge(truth[["flight_id", "t", "east_m", "north_m", "alt_m"]], left_on=["flight_id", "t_change"],
                  right_on=["flight_id", "t"], suffixes=("", "_true"))
    assert len(m) == len(tcp)
    dh = np.hypot(m["east_m"] - m["east_m_true"], m["north_m"] - m["north_m_true"])
    assert np.median(dh) < 40.0  # NACp 9: 12 m s.d. per axis, plus the maneuver lag
    assert np.median(np.abs(m["alt_m"] - m["alt_m_true"])) < 30.0  # Laplace(18 m) bias per flight


def test_deterministic_and_independent_of_n_jobs(sim):
    ap, ds, table = sim
    again = extract_mcps(ds.reports, ap, n_jobs=1)
    two = extract_mcps(ds.reports, ap, n_jobs=2, chunk_size=32)
    pd.testing.assert_frame_equal(again.frame, table.frame)
    pd.testing.assert_frame_equal(two.frame, table.frame)
    pd.testing.assert_frame_equal(two.flights, table.flights)
    # tracks give the same table as the reports frame
    tr = extract_mcps(tracks_from_reports(ds.reports), ap)
    pd.testing.assert_frame_equal(tr.frame, table.frame)


def test_goal_events_at_touchdowns_and_threshold_crossings(sim):
    ap, ds, table = sim
    f = table.frame
    ge = f[f["kind"] == "goal"]
    gates = goal_gates(ap)
    # the same rule on the true trajectories finds the same events (estimate vs truth)
    n_true = 0
    for fid, g in ds.truth.groupby("flight_id", sort=False):
        ev = detect_goal_events(g["t"].to_numpy(), g[["east_m", "north_m", "alt_m"]].to_numpy(),
                                g[["v_east_mps", "v_north_mps", "v_up_mps"]].to_numpy(), gates)
        det = ge[ge["flight_id"] == fid]
        assert [e["goal"] for e in ev] == det["goal"].tolist(), fid
        np.testing.assert_allclose([e["t_change"] for e in ev], det["t_change"], atol=3.0)
        n_true += len(ev)
    assert n_true >= 10
    # every touchdown on the runway in use follows a crossing of its threshold by a few seconds
    n_td = 0
    for tr in ds.trajectories:
        for td in tr.extra.get("touchdowns", []):
            times = ge.loc[(ge["flight_id"] == tr.flight_id) & (ge["goal"] == f"threshold_{tr.runway}"),
                           "t_change"].to_numpy()
            assert np.any((times <= td["t"]) & (times >= td["t"] - 30.0)), (tr.flight_id, td["t"])
            n_td += 1
    assert n_td >= 5
    # random flights do not enter the traffic pattern's gates here
    assert not ge["flight_id"].str.startswith("rnd").any()


def test_goal_rule_on_synthetic_tracks():
    ap = load_airport("thesis")
    end = ap.runway_end("27")
    gates = goal_gates(ap)
    d = end.direction
    t = np.arange(0.0, 41.0)
    s = -600.0 + 30.0 * t  # along the landing direction, 30 m/s, threshold crossed at t = 20 s
    pos = np.column_stack([end.threshold[0] + s * d[0], end.threshold[1] + s * d[1], np.full(t.size, 15.0)])
    vel = np.column_stack([np.full(t.size, 30.0 * d[0]), np.full(t.size, 30.0 * d[1]), np.zeros(t.size)])
    ev = detect_goal_events(t, pos, vel, gates)
    assert [e["goal"] for e in ev] == ["threshold_27"]
    assert ev[0]["t_change"] == pytest.approx(20.0) and ev[0]["t_detect"] == 20.0
    high = pos.copy()
    high[:, 2] = 305.0  # pattern altitude: an overflight, not an arrival
    assert detect_goal_events(t, high, vel, gates) == []
    slow = detect_goal_events(t * 3.0, pos, vel / 3.0, gates)  # 10 m/s: a take-off roll, not an arrival
    assert slow == []
    back = detect_goal_events(t, pos[::-1], -vel, gates)  # the other way: not runway 27's threshold
    assert all(e["goal"] != "threshold_27" for e in back)
    wide = GoalEventRules(threshold_half_width_m=10.0)
    off = pos.copy()
    off[:, :2] += 50.0 * np.array([d[1], -d[0]])  # 50 m right of the centreline
    assert detect_goal_events(t, off, vel, goal_gates(ap, wide), wide) == []
    assert [e["goal"] for e in detect_goal_events(t, off, vel, gates)] == ["threshold_27"]


def _state(i, kind, mean, sd_h, sd_v, name):
    return NavigationState(i, kind, np.array(mean, float), sd_h ** 2, sd_v ** 2, name)


def test_label_mcps_is_thesis_algorithm_2():
    states = [_state(0, TCPKind.TURN_START, [0, 0, 300], 100.0, 30.0, "A"),
              _state(1, TCPKind.TURN_START, [300, 0, 300], 1000.0, 30.0, "B"),
              _state(2, TCPKind.CLIMB_DESCENT_START, [130, 0, 300], 50.0, 30.0, "C"),
              _state(3, TCPKind.GOAL, [0, 0, 0], 30.0, 7.6, "threshold_27")]
    f = pd.DataFrame({"kind": ["CV->CT", "CV->CT", "CH->CD", "goal", "goal", "CD->CH"],
                      "east_m": [120.0, 20.0, 120.0, 0.0, 0.0, 0.0], "north_m": 0.0,
                      "alt_m": [300.0, 300.0, 300.0, 0.0, 0.0, 0.0],
                      "goal": ["", "", "", "threshold_27", "threshold_09", ""]})
    labels, logq = label_mcps(f, states)
    # (120, 0): nearer A in distance, but B's wide spread gives the larger ℓ_h ℓ_v (eq. 5.3)
    assert labels.tolist() == [1, 0, 2, 3, -1, -1]
    assert logq[0] == pytest.approx(-(180.0 ** 2) / (2 * 1000.0 ** 2))
    assert logq[3] == 0.0 and np.isneginf(logq[4]) and np.isneginf(logq[5])
    with pytest.raises(ValueError, match="unknown MCP kinds"):
        label_mcps(f.assign(kind="CT->CV"), states)


def test_mcp_sequences(sim):
    ap, ds, table = sim
    from hier_intent.navigation import goal_navigation_states
    states = [_state(0, TCPKind.TURN_START, [0, 0, 300], 3000.0, 300.0, "CT0"),
              _state(1, TCPKind.CLIMB_DESCENT_START, [0, 0, 300], 3000.0, 300.0, "CD0"),
              _state(2, TCPKind.CLIMB_DESCENT_END, [0, 0, 300], 3000.0, 300.0, "CH0")]
    states += goal_navigation_states(ap, start_index=3)
    seqs, ids = mcp_sequences(table, states, return_flight_ids=True)
    f = table.frame[~table.frame["at_start"]]
    code = {"CV->CT": 0, "CH->CD": 1, "CD->CH": 2}
    name = {s.name: s.index for s in states}
    for s, fid in zip(seqs, ids):
        g = f[f["flight_id"] == fid]
        want = [code[k] if k in code else name[n] for k, n in zip(g["kind"], g["goal"])]
        assert s.tolist() == want
    assert len(seqs) == f["flight_id"].nunique()
    with_start = mcp_sequences(table, states, include_at_start=True)
    assert sum(map(len, with_start)) == sum(map(len, seqs)) + int(table.frame["at_start"].sum())


def test_estimator_config_for_each_source(sim):
    ap, ds, table = sim
    cfg = estimator_config_for(ds.reports)
    assert cfg.h_meas.kind == "pos_vel" and cfg.v_meas.quantum_m > 0
    novel = ds.reports.assign(v_east_mps=np.nan, v_north_mps=np.nan)
    cfg = estimator_config_for(novel)
    assert cfg.h_meas.kind == "pos" and cfg.h_meas.correlation[0] > 0.99  # Gauss–Markov
    assert cfg.v_meas.quantum_m > 0  # 25-ft grid detected
    tj = read_trajair(FIXTURE)
    cfg = estimator_config_for(tj)
    assert cfg.h_meas.kind == "pos" and cfg.h_meas.correlation == (0.0, 0.0)  # white (resampled)
    assert cfg.v_meas.quantum_m == 0.0 and cfg.v_meas.white_var_m2 >= (25 * 0.3048) ** 2 / 12 - 1e-9
    assert cfg.cusum_h == RESAMPLED_CUSUM_H
    assert 3.0 <= np.sqrt(cfg.h_meas.white_var[0]) < 30.0


def test_trajair_fixture_extracts_on_the_position_only_path():
    tj = read_trajair(FIXTURE)
    table = extract_mcps(tj, "KBTP")
    assert isinstance(table, MCPTable) and table.airport == "KBTP"
    assert table.config["estimator"]["horizontal_measurement"] == "pos"
    c = table.counts()
    assert c["CV->CT"] >= 5 and c["CH->CD"] >= 5 and c["CD->CH"] >= 5
    # the fixture has landings on runway 26 (TrajAir scene 10)
    assert table.summary()["goal_events"].get("threshold_26", 0) >= 1


def test_bad_input(sim):
    ap, ds, table = sim
    with pytest.raises(ValueError, match="no flights"):
        extract_mcps([], ap)
    with pytest.raises(ValueError, match="n_jobs"):
        extract_mcps(ds.reports, ap, n_jobs=-3)
    with pytest.raises(ValueError, match="chunk_size"):
        extract_mcps(ds.reports, ap, chunk_size=0)
    with pytest.raises(ValueError, match="not a hier_intent.io.Track"):
        extract_mcps([1, 2], ap)
    tr = tracks_from_reports(ds.reports)
    with pytest.raises(ValueError, match="unique"):
        extract_mcps([tr[0], tr[0]], ap)
    with pytest.raises(ValueError, match="warmup_s"):
        extract_mcps(tr[:1], ap, warmup_s=-1.0)
