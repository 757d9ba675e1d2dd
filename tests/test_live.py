"""hier-intent replay and watch over real sockets on 127.0.0.1 (learning/experiments/live.py).

The TrajAir fixture is replayed as a feed into the live service; its lines must equal the batch
predictions (predict_reports) on the same reports, and a feed that drops and comes back must
cost exactly the messages sent while it was down.
"""

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.geo import prediction_records
from hier_intent.inference.tracker import IntentTracker, predict_reports
from hier_intent.io import read_trajair, write_reports
from hier_intent.learning.experiments.live import FeedServer, WatchService, feed_schedule, parse_source, update_batches
from hier_intent.sources import read_beast, read_sbs
from hier_intent.units import utc_seconds

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
AP = load_airport("KBTP")
START = float(utc_seconds("2026-12-20T15:00:00Z")[0])
SPEED = 25.0


@pytest.fixture(scope="module")
def model():
    return faa_pattern_model("KBTP")


@pytest.fixture(scope="module")
def reports():
    """Four aircraft of the TrajAir fixture, 50 reports each, starting within 4 s of each other."""
    r = read_trajair(FIXTURE)
    parts = []
    for k, f in enumerate(["10-a08937", "10-a0b7f4", "10-a1279f#1", "24-a982ca"]):
        g = r[r["flight_id"] == f].iloc[20:70].copy()
        g["t"] = g["t"] - g["t"].iloc[0] + k
        parts.append(g.drop(columns="scene"))
    return pd.concat(parts, ignore_index=True)


def _watch(model, source, **kw):
    out = io.StringIO()
    svc = WatchService(IntentTracker(model), AP, source, out, **kw)
    th = threading.Thread(target=svc.run, kwargs={"max_seconds": 120.0}, daemon=True)
    th.start()
    return svc, out, th


def _finish(svc, th, server, timeout=120.0):
    """Wait until the feed is done and the service has read every message delivered; stop both."""
    t_end = time.perf_counter() + timeout
    while time.perf_counter() < t_end and not (server.done.is_set()
                                               and svc.assembler.counts["messages"] >= len(server.sent)):
        time.sleep(0.05)
    svc.stop()
    th.join(30.0)
    server.stop()
    assert not th.is_alive()


def _lines(out):
    return [json.loads(ln) for ln in out.getvalue().splitlines()]


def _batch_records(model, config, sbs_text):
    """predict_reports on the reports of an SBS text (read as watch reads it) → watch records."""
    rep = read_sbs(sbs_text, AP, validate=False)
    pred = predict_reports(model, rep, config=config)
    here = {(f, t): (e, n, a) for f, t, e, n, a in rep[["flight_id", "t", "east_m", "north_m", "alt_m"]].itertuples(
        index=False)}
    goals = [model.states[g].name for g in model.goal_states]
    return prediction_records(pred, AP, goal_names=goals, positions=here)


def _assert_same_records(live, batch):
    key = lambda r: (r["flight_id"], r["t"])  # noqa: E731
    a, b = sorted(live, key=key), sorted(batch, key=key)
    assert [key(r) for r in a] == [key(r) for r in b]
    for x, y in zip(a, b):
        for k in ("icao24", "time", "behavior", "p_complying", "goal", "source"):
            assert x[k] == y[k], (key(x), k)
        for k in ("lat", "lon", "alt_ft", "q1_best", "p_thresh"):
            assert x[k] == pytest.approx(y[k], rel=1e-9, abs=1e-12), (key(x), k)
        assert len(x["paths"]) == len(y["paths"])
        for p, q in zip(x["paths"], y["paths"]):
            assert p["probability"] == pytest.approx(q["probability"], rel=1e-9)
            pa = np.array([[v["lookahead_s"], v["lat"], v["lon"], v["alt_ft"]] for v in p["points"]], float)
            qa = np.array([[v["lookahead_s"], v["lat"], v["lon"], v["alt_ft"]] for v in q["points"]], float)
            np.testing.assert_allclose(pa, qa, rtol=1e-9, atol=1e-7)  # 1e-7 deg ≈ 1 cm, 1e-7 ft


def test_replay_into_watch_equals_batch_predictions(model, reports):
    schedule = feed_schedule(reports, AP, "sbs", START)
    server = FeedServer(schedule, 0, speed=SPEED, wait_for_client=True).start()
    svc, out, th = _watch(model, f"sbs://127.0.0.1:{server.port}")
    _finish(svc, th, server)
    live = _lines(out)
    assert len(server.sent) == len(schedule) and not server.lost
    assert len(live) == len(reports) and svc.stats.connects == 1
    text = b"".join(m for _, m in schedule).decode()
    _assert_same_records(live, _batch_records(model, svc.tracker.config, text))
    # and the reports watch tracked are the fixture's, to the feed's quantization (6 decimals, 1 ft)
    got = pd.DataFrame([(r["icao24"], r["t"], r["east_m"], r["north_m"], r["alt_m"]) for r in live],
                       columns=["icao24", "t", "e", "n", "a"]).sort_values(["icao24", "t"])
    ref = reports.assign(t=START + reports["t"] - reports["t"].min()).sort_values(["icao24", "t"])
    assert np.array_equal(got["t"].to_numpy(), ref["t"].to_numpy())
    assert np.hypot(got["e"].to_numpy() - ref["east_m"].to_numpy(), got["n"].to_numpy() - ref["north_m"].to_numpy()).max() < 0.15
    assert np.abs(got["a"].to_numpy() - ref["alt_m"].to_numpy()).max() <= 0.5 * 0.3048 + 1e-9


def test_feed_drop_and_restart_loses_only_what_was_sent_while_down(model, reports):
    schedule = feed_schedule(reports, AP, "sbs", START)
    server = FeedServer(schedule, 0, speed=SPEED, wait_for_client=True).start()
    svc, out, th = _watch(model, f"sbs://127.0.0.1:{server.port}", backoff_s=0.05, backoff_max_s=0.2)
    while len(server.sent) < len(schedule) // 3:
        time.sleep(0.01)
    server.pause()  # the receiver goes away: its connection closes, the port refuses
    time.sleep(0.6)  # ≈ 15 s of data at 25×
    server.resume()
    _finish(svc, th, server)
    assert svc.stats.connects == 2 and svc.stats.disconnects == 1
    lost, sent = set(server.lost), set(server.sent)
    assert lost and sent.isdisjoint(lost) and len(sent) + len(lost) == len(schedule)
    live = _lines(out)
    assert svc.assembler.counts["messages"] == len(sent)
    text = b"".join(schedule[i][1] for i in sorted(sent)).decode()
    batch = _batch_records(model, svc.tracker.config, text)
    assert len(live) == len(sent)
    _assert_same_records(live, batch)
    assert sorted(lost) == list(range(min(lost), max(lost) + 1))  # one outage: a contiguous run of messages


def test_beast_feed_into_watch_matches_the_recorded_stream(model, reports, tmp_path):
    two = reports[reports["icao24"].isin(["a08937", "a0b7f4"])].groupby("flight_id").head(25)
    schedule = feed_schedule(two, AP, "beast", START)
    server = FeedServer(schedule, 0, speed=SPEED, wait_for_client=True).start()
    svc, out, th = _watch(model, f"beast://127.0.0.1:{server.port}", beast_epoch=START)
    _finish(svc, th, server)
    (tmp_path / "feed.beast").write_bytes(b"".join(m for _, m in schedule))
    rec = read_beast(tmp_path / "feed.beast", AP, epoch=START, validate=False)
    live = _lines(out)
    assert len(live) == len(rec) == len(two)
    got = {(r["flight_id"], r["t"]): (r["east_m"], r["north_m"], r["alt_m"]) for r in live}
    for f, t, e, n, a in rec[["flight_id", "t", "east_m", "north_m", "alt_m"]].itertuples(index=False):
        assert got[(f, t)] == pytest.approx((e, n, a), abs=1e-9)


def test_file_source_evicts_silent_aircraft_and_starts_new_tracks(model, tmp_path):
    r = read_trajair(FIXTURE)
    a = r[r["flight_id"] == "10-a08937"].iloc[:40].assign(t=lambda d: np.arange(40.0))
    b = r[r["flight_id"] == "10-a0b7f4"].iloc[:120].assign(t=lambda d: np.arange(120.0) + 0.5)
    a2 = r[r["flight_id"] == "10-a08937"].iloc[40:50].assign(t=lambda d: 110.0 + np.arange(10.0))
    sched = feed_schedule(pd.concat([a, b, a2]), AP, "sbs", START)
    (tmp_path / "feed.sbs").write_bytes(b"".join(m for _, m in sched))
    out = io.StringIO()
    svc = WatchService(IntentTracker(model, search=False), AP, f"file://{tmp_path / 'feed.sbs'}", out, evict_s=10.0)
    svc.chunk_bytes = 2048
    svc.run()
    ids = [json.loads(ln)["flight_id"] for ln in out.getvalue().splitlines()]
    assert ids.count("a08937") == 40 and ids.count("a0b7f4") == 120 and ids.count("a08937#1") == 10
    assert svc.stats.evicted >= 1 and set(svc.tracker.flight_ids) <= {"a0b7f4", "a08937#1"}
    svc.assembler.clock += 11.0
    svc.evict()
    assert svc.tracker.flight_ids == []


def test_watch_stops_on_request_without_a_feed(model):
    svc, out, th = _watch(model, "sbs://127.0.0.1:9", backoff_s=0.01, backoff_max_s=0.05)  # nothing listens
    time.sleep(0.3)
    svc.stop()
    th.join(5.0)
    assert not th.is_alive() and svc.stats.connects == 0 and out.getvalue() == ""
    for bad in ("tcp://x:1", "sbs://host", "sbs://host:0", "file:///no/such/file"):
        with pytest.raises(Exception, match="--source"):
            parse_source(bad)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cli_replay_and_watch_shut_down_cleanly_on_signals(model, reports, tmp_path):
    data = tmp_path / "tracks.parquet"
    write_reports(reports, data, airport="KBTP")
    model.save(tmp_path / "faa.json")
    port = _free_port()
    exe = [sys.executable, "-m", "hier_intent"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rep = subprocess.Popen(exe + ["replay", "--data", str(data), "--port", str(port), "--speed", "20", "--wait",
                                  "--loop", "--start", "2026-12-20T15:00:00Z"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    out = tmp_path / "w.jsonl"
    wat = subprocess.Popen(exe + ["watch", "--source", f"sbs://127.0.0.1:{port}", "--model", str(tmp_path / "faa.json"),
                                  "--out", str(out), "--max-seconds", "120"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.time() + 120
        while time.time() < t_end and (not out.exists() or out.read_text().count("\n") < 10):
            time.sleep(0.2)
        wat.send_signal(signal.SIGTERM)
        w_out, w_err = wat.communicate(timeout=30)
        rep.send_signal(signal.SIGINT)
        r_out, r_err = rep.communicate(timeout=30)
    finally:
        for p in (wat, rep):
            if p.poll() is None:
                p.kill()
    assert wat.returncode == 0, w_err
    assert rep.returncode == 0, r_err
    assert w_out.startswith("watched sbs://127.0.0.1") and "→" in w_out
    assert r_out.startswith("served ")
    lines = [json.loads(ln) for ln in out.read_text().splitlines()]  # every line complete
    assert len(lines) >= 10 and {"icao24", "time", "lat", "lon", "alt_ft", "behavior", "p_complying", "goal",
                                  "paths"} <= set(lines[0])


def test_cli_watch_refuses_an_existing_output(model, tmp_path, capsys):
    from hier_intent.cli import main

    model.save(tmp_path / "faa.json")
    (tmp_path / "w.jsonl").write_text("earlier\n")
    args = ["watch", "--source", "sbs://127.0.0.1:9", "--model", str(tmp_path / "faa.json"),
            "--out", str(tmp_path / "w.jsonl"), "--max-seconds", "0.1"]
    assert main(args) == 2 and "--overwrite" in capsys.readouterr().err
    assert (tmp_path / "w.jsonl").read_text() == "earlier\n"
    assert main(args[:-2] + ["--max-seconds", "-1", "--overwrite"]) == 2


def test_replay_loop_serves_later_times_each_pass():
    r = pd.DataFrame({"flight_id": "x", "icao24": "abc123", "t": [0.0, 1.0, 2.0], "east_m": [0.0, 50.0, 100.0],
                      "north_m": 0.0, "alt_m": 300.0, "v_east_mps": np.nan, "v_north_mps": np.nan})
    for fmt in ("sbs", "beast"):
        server = FeedServer(feed_schedule(r, AP, fmt, START), 0, speed=200.0, loop=True, wait_for_client=True).start()
        out = io.StringIO()
        svc = WatchService(IntentTracker(faa_pattern_model("KBTP"), search=False), AP,
                           f"{fmt}://127.0.0.1:{server.port}", out, beast_epoch=START)
        th = threading.Thread(target=svc.run, kwargs={"max_seconds": 30.0}, daemon=True)
        th.start()
        while svc.assembler.counts["reports"] < 9 and th.is_alive():
            time.sleep(0.02)
        svc.stop()
        th.join(10.0)
        server.stop()
        t = [json.loads(ln)["t"] - START for ln in out.getvalue().splitlines()]
        assert t[:9] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], fmt  # span 2 s + 1 s per pass
        assert svc.assembler.counts["late"] == 0


def _file_lines(model, path, **kw):
    """The lines ``watch`` writes for a ``file://`` feed, and the sizes of its tracker updates."""
    out = io.StringIO()
    svc = WatchService(IntentTracker(model), AP, f"file://{path}", out, **kw)
    sizes = []
    update = svc._update
    svc._update = lambda released: (sizes.append(len(released)), update(released))
    svc.run()
    return out.getvalue().splitlines(), sizes


def test_batched_loop_writes_the_lines_of_the_per_report_loop(model, reports, tmp_path):
    reports = reports.groupby("flight_id").head(30)  # four aircraft, 30 reports each
    (tmp_path / "feed.sbs").write_bytes(b"".join(m for _, m in feed_schedule(reports, AP, "sbs", START)))
    one, one_sizes = _file_lines(model, tmp_path / "feed.sbs", max_batch=1)  # one report per tracker update
    batched, sizes = _file_lines(model, tmp_path / "feed.sbs")  # the whole file read at once
    assert set(one_sizes) == {1} and len(one) == len(reports)
    assert max(sizes) == 4 and sum(sizes) == len(reports)  # four aircraft: four reports per update
    assert sorted(one) == sorted(batched)  # the same lines, byte for byte (written per update: another order)
    for icao in {json.loads(ln)["icao24"] for ln in one}:  # each aircraft's lines in time order
        assert [ln for ln in batched if f'"icao24":"{icao}"' in ln] == [ln for ln in one if f'"icao24":"{icao}"' in ln]
    # and over a socket, read as it arrives within the coalescing window: the same lines (in arrival order)
    server = FeedServer(feed_schedule(reports, AP, "sbs", START), 0, speed=SPEED, wait_for_client=True).start()
    svc, out, th = _watch(model, f"sbs://127.0.0.1:{server.port}", batch_window_s=0.05)
    _finish(svc, th, server)
    assert sorted(out.getvalue().splitlines()) == sorted(one)


def test_a_read_with_two_reports_of_one_aircraft_processes_both_in_order(model):
    r = read_trajair(FIXTURE)
    a = r[r["flight_id"] == "10-a08937"].iloc[20:23].assign(t=[0.0, 1.0, 2.0])
    b = r[r["flight_id"] == "10-a0b7f4"].iloc[20:22].assign(t=[0.5, 1.5])
    msgs = [m for _, m in feed_schedule(pd.concat([a, b]), AP, "sbs", START)]
    assert update_batches([("x", "x", 0.0), ("y", "y", 0.5), ("x", "x", 1.0), ("x#1", "x", 90.0)]) == [
        [("x", "x", 0.0), ("y", "y", 0.5)], [("x", "x", 1.0)], [("x#1", "x", 90.0)]]
    assert update_batches([("x", "x", 0.0), ("y", "y", 0.5)], max_batch=1) == [[("x", "x", 0.0)], [("y", "y", 0.5)]]

    def lines(chunks):
        out = io.StringIO()
        svc = WatchService(IntentTracker(model), AP, "sbs://127.0.0.1:9", out)
        for c in chunks:
            svc._process(svc.parser.feed(c, time.perf_counter()))
        return out.getvalue().splitlines(), svc.stats.updates

    together, n_updates = lines([b"".join(msgs)])  # one read holds all five reports
    alone, _ = lines(msgs)  # one read per report
    assert n_updates == 3  # (a0, b0.5), (a1, b1.5), (a2)
    assert sorted(together) == sorted(alone) and len(alone) == 5
    times = [json.loads(ln)["t"] - START for ln in together if json.loads(ln)["icao24"] == a["icao24"].iloc[0]]
    assert times == [0.0, 1.0, 2.0]  # the aircraft's reports in time order, each tracked
