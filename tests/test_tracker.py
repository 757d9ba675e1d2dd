"""Streaming intent tracker, the batch API, ``hier-intent predict`` and the FAA-pattern model."""

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.cli import main
from hier_intent.faa_pattern import FAA_TRANSITIONS, faa_pattern_model
from hier_intent.io import REPORT_COLUMNS, write_reports
from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.classifier import COMPLYING
from hier_intent.inference.estimation import FleetEstimator, ReportStatus
from hier_intent.inference.matching import KIND_CODES, GateArrays, ModelArrays
from hier_intent.inference.tracker import (
    SOURCE_INTENT,
    SOURCE_MODE_ONLY,
    IntentMemory,
    IntentParams,
    IntentTracker,
    ReportBatch,
    StreamPolicy,
    intent_pipeline,
    method_predictions,
    predict_reports,
    stream_reports,
)

SEED = 4242


@pytest.fixture(scope="module")
def sim():
    return simulate_dataset(load_airport("thesis"), 4, 3, np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def faa():
    return faa_pattern_model("thesis")


def head(reports, n):
    return reports.groupby("flight_id", sort=False).head(n).reset_index(drop=True)


# ---------------------------------------------------------------- the FAA-pattern model
def test_faa_pattern_model_structure_and_file_roundtrip(tmp_path):
    ap = load_airport("thesis")
    m = faa_pattern_model(ap)
    assert m.airport == "thesis" and m.learner["learned"] is False
    P = m.transitions.toarray()
    assert np.allclose(P.sum(axis=1), 1.0)
    for e in ap.runway_ends:
        pts = e.pattern_points(ap.pattern_offset_m, ap.pattern_altitude_m)
        for name, key in (("base_turn", "base_turn"), ("final_turn", "final_turn"), ("entry45_start", "entry45"),
                          ("crosswind_turn", "crosswind_turn"), ("downwind_turn", "downwind_start")):
            assert np.allclose(m.states[m.state_index(f"{name}_{e.name}")].mean, pts[key])
        for a, b, p in FAA_TRANSITIONS:
            assert P[m.state_index(f"{a}_{e.name}"), m.state_index(f"{b}_{e.name}")] == pytest.approx(p)
    assert {m.states[g].name for g in m.goal_states} == {g.name for g in ap.goal_states()}
    path = m.save(tmp_path / "faa.json")
    m2 = NavigationModel.load(path)
    assert np.array_equal(m2.transitions.toarray(), P) and np.array_equal(m2.means, m.means)
    one = faa_pattern_model("thesis", runway="27")
    assert one.n_states == 12 + 4 and one.learner["runway_ends"] == ["27"]
    P1 = one.transitions.toarray()
    for g in ("threshold_09", "entry45_09"):  # goals of the other end: isolated
        i = one.state_index(g)
        assert P1[i, i] == 1.0 and P1[:, i].sum() == 1.0
    with pytest.raises(KeyError):
        faa_pattern_model("thesis", runway="36")
    with pytest.raises(ValueError, match="positive"):
        faa_pattern_model("thesis", sd_h_m=0.0)


# ---------------------------------------------------------------- streaming
def _run(trk, reports, order=None):
    """Per report: behavior tuple and predictions, keyed by (flight, t)."""
    out = {}
    for _k, fids, upd in stream_reports(trk, reports):
        for i, f in enumerate(fids):
            a, b = upd.paths.offsets[i], upd.paths.offsets[i + 1]
            out[(f, float(upd.t[i]))] = (
                int(upd.behavior.behavior[i]), float(upd.behavior.log_q1_best[i]), int(upd.behavior.k_man[i]),
                upd.p_next[i].copy(), upd.paths.probability[a:b].copy(),
                np.array([tuple(r[r >= 0]) + (-1,) * (16 - int((r >= 0).sum())) for r in upd.paths.states[a:b]]
                         ).reshape(-1, 16),
                upd.prediction.mean[i].copy(), upd.prev_state[i].copy(), int(upd.paths.n_tested[i]))
    return out


def test_tracker_batched_equals_per_aircraft(sim, faa):
    rep = head(sim.reports, 160)
    batched = _run(IntentTracker(faa), rep)
    one = {}
    for f, g in rep.groupby("flight_id"):
        one.update(_run(IntentTracker(faa), g))
    # a shared tracker fed in an order that scatters the slots (the gather/write-back path)
    trk = IntentTracker(faa, capacity=2)
    ids = list(rep["flight_id"].unique())
    scattered = {}
    g = {f: d.reset_index(drop=True) for f, d in rep.groupby("flight_id")}
    for k in range(160):
        order = [ids[(j * 3 + k) % len(ids)] for j in range(len(ids))]
        order = list(dict.fromkeys(order)) + [f for f in ids if f not in order]
        order = [f for f in order if k < len(g[f])]
        rows = [g[f].iloc[k] for f in order]
        upd = trk.update(order, [r.t for r in rows], [r.east_m for r in rows], [r.north_m for r in rows],
                         [r.alt_m for r in rows], [r.v_east_mps for r in rows], [r.v_north_mps for r in rows])
        for i, f in enumerate(order):
            scattered[(f, float(upd.t[i]))] = (int(upd.behavior.behavior[i]), float(upd.behavior.log_q1_best[i]),
                                               upd.prediction.mean[i].copy())
    assert batched.keys() == one.keys()
    n_comp = sum(v[0] == COMPLYING for v in batched.values())
    assert 0 < n_comp < len(batched)
    for key, a in batched.items():
        b = one[key]
        assert a[0] == b[0] and a[2] == b[2] and a[8] == b[8]
        assert a[1] == pytest.approx(b[1], rel=1e-9, abs=1e-9)
        for x, y in zip(a[3:8], b[3:8]):
            assert x.shape == y.shape and np.allclose(x, y, rtol=1e-9, atol=1e-6, equal_nan=True)
        assert np.array_equal(a[5], b[5])  # the same paths
        c = scattered[key]
        assert c[0] == a[0] and c[1] == pytest.approx(a[1], rel=1e-9, abs=1e-9)
        assert np.allclose(c[2], a[6], rtol=1e-9, atol=1e-6, equal_nan=True)


def test_update_fields_and_invariants(sim, faa):
    rep = head(sim.reports, 200)
    seen_paths = seen_hist = False
    for _k, fids, upd in stream_reports(IntentTracker(faa, p_min=0.05), rep):
        B, S, Q = len(fids), faa.n_states, len(upd.prediction.lookahead_s)
        assert upd.prev_state.shape == (B, S) and upd.p_next.shape == (B, S)
        assert np.allclose(upd.p_next.sum(axis=1), 1.0)
        h = upd.has_history
        assert np.allclose(upd.prev_state[h].sum(axis=1), 1.0) and np.all(upd.prev_state[~h] == 0)
        seen_hist |= bool(h.any())
        assert upd.prediction.mean.shape == (B, Q, 3) and np.all(np.isfinite(upd.prediction.mean))
        ps = upd.paths
        has = ps.n_paths > 0
        assert np.all(upd.behavior.behavior[has] == COMPLYING)
        assert np.all(upd.prediction.source[has] == SOURCE_INTENT) and np.all(upd.prediction.source[~has] == SOURCE_MODE_ONLY)
        assert np.all(ps.probability >= 0.05 - 1e-15)
        seen_paths |= bool(has.any())
    assert seen_paths and seen_hist


def test_intent_pipeline_is_the_tracker(sim, faa):
    """The one-function pipeline with explicit memory gives the tracker's result."""
    rep = head(sim.reports, 60)
    ids = list(rep["flight_id"].unique())
    g = {f: d.reset_index(drop=True) for f, d in rep.groupby("flight_id")}
    ma = ModelArrays.from_model(faa)
    gates = GateArrays.for_model(ma)
    params = IntentParams()
    est = FleetEstimator()
    mem = IntentMemory.empty(len(ids), ma.n_states, int(params.history_s), gates.n_gates)
    trk = IntentTracker(faa)
    for k in range(60):
        cols = {c: np.array([g[f][c].iloc[k] for f in ids]) for c in REPORT_COLUMNS[1:]}
        rb = ReportBatch(ids, cols["t"], cols["east_m"], cols["north_m"], cols["alt_m"], cols["v_east_mps"],
                         cols["v_north_mps"])
        a = intent_pipeline(rb, est, mem, ma, gates, params)
        b = trk.update(ids, cols["t"], cols["east_m"], cols["north_m"], cols["alt_m"], cols["v_east_mps"],
                       cols["v_north_mps"])
        assert np.array_equal(a.behavior.behavior, b.behavior.behavior)
        assert np.allclose(a.prediction.mean, b.prediction.mean)


def test_goal_events_and_3d_mcp_positions_online(sim, faa):
    rep = sim.reports
    truth = sim.truth
    trk = IntentTracker(faa, search=False)
    goal_obs, mcp_err = [], []
    tr = {f: d.set_index("t") for f, d in truth.groupby("flight_id")}
    for _k, fids, upd in stream_reports(trk, rep):
        o = upd.observations
        for j in range(len(o.row)):
            f = fids[o.row[j]]
            if o.kind[j] == KIND_CODES[TCPKind.GOAL]:
                goal_obs.append((f, faa.states[o.state[j]].name))
            else:
                true = tr[f].loc[o.t_change[j], ["east_m", "north_m", "alt_m"]].to_numpy(float)
                mcp_err.append(np.abs(o.position[j] - true))
    assert mcp_err, "no navigation MCP observed"
    err = np.array(mcp_err)
    assert np.median(err[:, :2]) < 30.0 and np.median(err[:, 2]) < 30.0  # both planes placed at k_c
    # every operation that lands crossed the threshold of its runway: a goal observation
    landed = truth[truth["goal"] != "none"].groupby("flight_id")["goal"].first()
    assert len(landed)
    for f, end in landed.items():
        assert (f, f"threshold_{end}") in goal_obs


def test_informed_search_with_a_known_goal(sim, faa):
    truth = sim.truth
    landed = truth[truth["goal"] != "none"].groupby("flight_id")["goal"].first()
    f = landed.index[0]
    goal = f"threshold_{landed.iloc[0]}"
    rep = sim.reports[sim.reports["flight_id"] == f]
    gi = faa.state_index(goal)
    n_inf = 0
    for _k, fids, upd in stream_reports(IntentTracker(faa), rep, goal=goal):
        ps = upd.paths
        if ps.informed[0]:
            n_inf += 1
            rows = np.arange(len(ps))
            assert np.all(ps.states[rows, ps.n_searched - 1] == gi)  # the searched path ends at the goal
            assert np.all(ps.length == ps.n_searched)  # the destination: not continued (roll-out)
        if upd.behavior.behavior[0] == COMPLYING:
            assert ps.goal[0] == gi
    assert n_inf > 0


# ---------------------------------------------------------------- batch API and CLI
def test_predict_reports_rows_and_gap(sim, faa):
    f = sim.reports["flight_id"].unique()[0]
    one = sim.reports[sim.reports["flight_id"] == f].reset_index(drop=True)
    gap = one.drop(index=range(100, 125)).reset_index(drop=True)  # 25 s without reports
    la = [40.0, 120.0]
    out = predict_reports(faa, gap, lookahead_s=la, every=5)
    assert set(out["lookahead_s"]) == set(la)
    assert np.all(np.isfinite(out[["east_m", "north_m", "alt_m"]].to_numpy()))
    t_gap = one["t"].iloc[125]
    assert (out["t"] > t_gap + 30).sum() > 0  # predictions continue after the gap
    # the estimator re-initialised at the gap (status REINIT_GAP), the tracker kept going
    trk = IntentTracker(faa)
    statuses = [int(u.status[0]) for _k, _f, u in stream_reports(trk, gap)]
    assert ReportStatus.REINIT_GAP in statuses
    assert statuses[-1] == ReportStatus.UPDATED
    intent = out[out["source"] == "intent"]
    assert np.all(intent["path_probability"] >= 0.05 - 1e-12)
    assert np.all(out.groupby(["t", "lookahead_s"])["most_likely"].sum() == 1)


def test_predict_reports_bad_input(sim, faa):
    with pytest.raises(ValueError, match="airport"):
        predict_reports(faa, sim.reports, airport="KBTP")
    with pytest.raises(ValueError, match="empty"):
        predict_reports(faa, sim.reports.iloc[:0])
    with pytest.raises(ValueError, match="unknown goal"):
        predict_reports(faa, head(sim.reports, 5), goal="runway_99")
    with pytest.raises(ValueError, match="lacks columns"):
        predict_reports(faa, sim.reports.drop(columns=["alt_m"]))
    bad = head(sim.reports, 3).copy()
    bad[["east_m", "north_m", "alt_m"]] = np.nan
    with pytest.raises(ValueError, match="no report gave a state estimate"):
        predict_reports(faa, bad)


@pytest.mark.parametrize("every", [0, -2])
def test_every_below_one_is_refused(sim, faa, every):
    """predict_reports and method_predictions refuse every < 1 before any work (was a
    ZeroDivisionError in method_predictions)."""
    rep = head(sim.reports, 3)
    for fn in (predict_reports, method_predictions):
        with pytest.raises(ValueError, match="every must be ≥ 1"):
            fn(faa, rep, every=every)


def test_predict_cli_end_to_end(tmp_path, capsys):
    data = tmp_path / "sim"
    assert main(["simulate", "--airport", "thesis", "--ops", "2", "--random", "1", "--seed", "9", "--out",
                 str(data), "--quiet"]) == 0
    model = faa_pattern_model("thesis").save(tmp_path / "faa.json")
    out = tmp_path / "pred.parquet"
    capsys.readouterr()
    assert main(["predict", "--model", str(model), "--data", str(data), "--out", str(out), "--every", "15",
                 "--lookahead", "40:300:20", "--quiet"]) == 0
    msg = capsys.readouterr().out.strip()
    assert msg.startswith("predicted 3 flights") and "\n" not in msg
    df = pd.read_parquet(out)
    for c in ("flight_id", "t", "path", "lookahead_s", "east_m", "north_m", "alt_m", "path_probability",
              "behavior", "p_thresh", "q1_best", "k_man", "source", "most_likely", "within_path"):
        assert c in df.columns
    assert df["flight_id"].nunique() == 3
    assert sorted(df["lookahead_s"].unique()) == list(np.arange(40.0, 301.0, 20.0))
    assert set(df["behavior"]) <= {"complying", "non-complying"}
    # informed: every intent path ends at the goal
    out2 = tmp_path / "pred_goal.parquet"
    assert main(["predict", "--model", str(model), "--data", str(data), "--out", str(out2), "--every", "15",
                 "--goal", "threshold_27", "--quiet"]) == 0
    g = pd.read_parquet(out2)
    inf = g[g["informed"]]
    assert len(inf) and inf["path_states"].str.endswith("threshold_27").all()
    # the goal is the destination: informed paths are not continued past it (the uninformed ones are)
    assert (inf["path_continuation"] == "").all()
    assert (g.loc[~g["informed"] & (g["source"] == "intent"), "path_continuation"] != "").any()


def test_predict_cli_errors(tmp_path, capsys):
    data = tmp_path / "sim"
    assert main(["simulate", "--airport", "thesis", "--ops", "1", "--random", "0", "--seed", "2", "--out",
                 str(data), "--quiet"]) == 0
    model = faa_pattern_model("thesis").save(tmp_path / "faa.json")
    kbtp = faa_pattern_model("KBTP").save(tmp_path / "kbtp.json")
    empty = tmp_path / "empty.parquet"
    cols = {c: pd.Series([], dtype=float) for c in REPORT_COLUMNS}
    cols["flight_id"] = pd.Series([], dtype=str)
    write_reports(pd.DataFrame(cols), empty, airport="thesis")
    out = str(tmp_path / "o.parquet")
    cases = [
        (["--model", str(model), "--data", str(data), "--goal", "nowhere"], "unknown goal 'nowhere'"),
        (["--model", str(kbtp), "--data", str(data)], "is for airport 'KBTP'"),
        (["--model", str(model), "--data", str(empty)], "no reports"),
        (["--model", str(tmp_path / "missing.json"), "--data", str(data)], "no such model file"),
        (["--model", str(model), "--data", str(data), "--p-min", "0"], "--p-min"),
        (["--model", str(model), "--data", str(data), "--lookahead", "a:b"], "look-ahead"),
    ]
    for args, msg in cases:
        capsys.readouterr()
        assert main(["predict", *args, "--out", out, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and "\n" not in err


def test_learned_model_runs_through_the_tracker(sim):
    """A model from the learner (the sequences it learns from are the observations the tracker
    makes online: matched MCPs, goal events, no at-start MCPs) runs through the whole chain."""
    from hier_intent.learning.navigation_learner import NavigationModelLearner

    ops = sim.reports[sim.reports["flight_id"].str.startswith("ops")]
    model = NavigationModelLearner("thesis", np.random.default_rng(SEED), preset="thesis", n_clusters={
        TCPKind.TURN_START: 3, TCPKind.CLIMB_DESCENT_START: 2, TCPKind.CLIMB_DESCENT_END: 2}, n_init=2).fit(ops).model_
    out = predict_reports(model, head(ops, 300), lookahead_s=[60.0, 200.0], every=10)
    assert (out["behavior"] == "complying").any() and (out["source"] == "intent").any()
    intent = out[out["source"] == "intent"]
    assert np.all(intent["path_probability"] >= 0.05 - 1e-12)
    trk = IntentTracker(model, search=False)
    assert trk.params.warmup_s == model.learner["warmup_s"]
    n_obs = sum(int((u.observations.state >= 0).sum()) for _k, _f, u in stream_reports(trk, head(ops, 300)))
    assert n_obs > 0


# ---------------------------------------------------------------------- a live feed (StreamPolicy, issue #17)
def _straight(trk, ids, ts, e0=-4000.0, skip=None, bogus=None):
    """Feed one aircraft per id flying east at 40 m/s; ``bogus``: {k: t} replaces report k's time."""
    outs = []
    for k, t in enumerate(ts):
        if skip is not None and k == skip:
            continue
        tt = (bogus or {}).get(k, t)
        outs.append((k, trk.update(ids, tt, [e0 + 40.0 * t], [1389.0], [305.0], [40.0], [0.0])))
    return outs


def test_string_id_is_one_aircraft(faa):
    trk = IntentTracker(faa)
    out = trk.update("N123", 0.0, [-4000.0], [1389.0], [305.0], [40.0], [0.0])
    assert trk.flight_ids == ["N123"] and out.flight_ids == ["N123"]
    trk.remove("N123")
    assert len(trk) == 0


def test_clock_jump_is_rejected_and_changes_nothing(faa):
    """A report at t = 1e12 is rejected without moving the clock: every later output equals the run
    without that report, bit for bit (before: 239 of 239 later reports rejected, valid stayed True)."""
    ts = np.arange(60.0)
    clean = dict(_straight(IntentTracker(faa), ["N1"], ts, skip=20))
    trk = IntentTracker(faa)
    hit = dict(_straight(trk, ["N1"], ts, bogus={20: 1e12}))
    assert hit[20].status[0] == ReportStatus.REJECT_BAD_TIME and hit[20].clock_jump[0] and not hit[20].valid[0]
    assert trk.counts["clock_jump"] == 1
    for k in range(21, 60):
        assert hit[k].status[0] == ReportStatus.UPDATED and hit[k].valid[0]
        np.testing.assert_array_equal(hit[k].kinematics.position, clean[k].kinematics.position)
        np.testing.assert_array_equal(hit[k].prediction.mean, clean[k].prediction.mean)
    # a jump backwards is a jump too
    out = trk.update(["N1"], 60.0 - 7200.0, [0.0], [0.0], [305.0], [40.0], [0.0])
    assert out.clock_jump[0] and trk.last_report_times()["N1"] == 59.0


def test_a_bogus_first_report_is_outvoted(faa):
    """A first report at 1e12, then real times: after ``confirm_reports`` consistent reports the aircraft
    restarts at the real clock (before: every later report out of order, forever)."""
    trk = IntentTracker(faa, stream=StreamPolicy(confirm_reports=3))
    outs = dict(_straight(trk, ["A"], np.arange(30.0), bogus={0: 1e12}))
    assert [bool(outs[k].clock_jump[0]) for k in (1, 2, 3)] == [True, True, False]
    assert outs[3].status[0] == ReportStatus.INITIALISED and trk.counts["clock_restart"] == 1
    assert all(outs[k].status[0] == ReportStatus.UPDATED for k in range(4, 30))
    # without the check the old behaviour is back (documented: None switches it off)
    old = dict(_straight(IntentTracker(faa, stream=StreamPolicy(max_clock_jump_s=None)), ["A"], np.arange(30.0),
                         bogus={0: 1e12}))
    assert all(old[k].status[0] == ReportStatus.REJECT_OUT_OF_ORDER for k in range(1, 30))


def test_stale_track_is_invalid_until_a_report_is_accepted(faa):
    trk = IntentTracker(faa)  # stale 5 s after the last accepted report
    assert trk.stale_after_s == 5.0 < trk.config.estimator.max_gap_s
    _straight(trk, ["A"], np.arange(11.0))  # accepted up to t = 10
    flags = []
    for t in (12.0, 14.0, 16.0):  # 50 km outliers every 2 s: rejected
        o = trk.update(["A"], t, [50_000.0], [1389.0], [305.0], [40.0], [0.0])
        assert o.status[0] == ReportStatus.REJECT_OUTLIER
        flags.append((bool(o.stale[0]), bool(o.valid[0])))
    assert flags == [(False, True), (False, True), (True, False)]
    assert trk.stale_ids(16.0) == ["A"] and trk.stale_ids(15.0) == []
    assert trk.counts["stale"] == 1


def test_evict_stale_keeps_memory_flat(faa):
    """20 new aircraft a minute for 10 minutes: evicting those silent for 60 s keeps the slots bounded."""
    trk = IntentTracker(faa, capacity=8)
    caps = []
    for minute in range(10):
        ids = [f"m{minute}-{i}" for i in range(20)]
        for s in range(0, 60, 5):
            t = minute * 60.0 + s
            trk.update(ids, t, np.full(20, -4000.0 + 40 * s), np.arange(20) * 300.0, np.full(20, 305.0),
                       np.full(20, 40.0), np.zeros(20))
        gone = trk.evict_stale(t, 60.0)
        assert all(not g.startswith(f"m{minute}-") for g in gone)
        caps.append(trk.capacity)
    assert len(trk) <= 40 and trk.counts["evicted"] == 200 - len(trk)
    assert caps[-1] == caps[2] <= 64  # no growth after the first minutes


def test_automatic_eviction(faa):
    trk = IntentTracker(faa, stream=StreamPolicy(evict_after_s=30.0))
    trk.update(["a", "b"], 0.0, [-4000.0, 0.0], [1389.0, 0.0], [305.0, 305.0], [40.0, 40.0], [0.0, 0.0])
    trk.update(["a"], 20.0, [-3200.0], [1389.0], [305.0], [40.0], [0.0])
    assert sorted(trk.flight_ids) == ["a", "b"]
    trk.update(["a"], 31.0, [-2760.0], [1389.0], [305.0], [40.0], [0.0])
    assert trk.flight_ids == ["a"] and trk.counts["evicted"] == 1


@pytest.mark.parametrize("kw", [{"max_clock_jump_s": 0.0}, {"stale_after_s": -1.0}, {"stale_after_s": None},
                                {"evict_after_s": float("nan")},
                                {"confirm_reports": 0}])
def test_stream_policy_refuses_bad_settings(kw):
    with pytest.raises(ValueError, match="StreamPolicy"):
        StreamPolicy(**kw)
