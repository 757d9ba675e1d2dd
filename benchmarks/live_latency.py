"""Latency of ``hier-intent watch``: socket read → JSON line written, at 1, 100 and 1,000 aircraft at 1 Hz (issue 20).

Fleet: the tracks of the TrajAir fixture (tests/data/trajair_fixture, KBTP, 1-s reports), aircraft
i replaying track i mod F from a random start report with its own address and a phase of i / N s,
so the N aircraft's reports arrive spread evenly over every second — N reports per second.
A :class:`~hier_intent.learning.experiments.live.FeedServer` in a second process (the other core)
serves them as SBS-1 text on 127.0.0.1 at real time; the service
(:class:`~hier_intent.learning.experiments.live.WatchService`, the FAA-pattern model, the tracker's
default settings with watch's look-aheads: every 30 s to 300 s) runs here on one core (affinity set, BLAS one thread)
and writes its JSON lines to a file. Latency of a line: from the ``recv`` that returned the bytes
of its position message to the line written and flushed. The first ``warmup`` seconds are not
scored (the classifier and the path search start working only after tens of reports).

When the service cannot keep up (a loaded machine), it reads less than the feed sent before the
run's time limit: ``completed_fraction`` says how much, and the percentiles are over what was
written. ``cpu_ms_per_report``: CPU time of this process per report (the service's cost, which a
dedicated core must cover: 1,000 reports/s need < 1 ms each).

Two loops of the service, side by side in one run (``--mode both``, the default):

* ``per_read`` (``watch``'s default, :data:`~hier_intent.learning.experiments.live.BATCH_WINDOW_S`
  = 0): every socket read goes to the tracker at once, in one batched update (one report per
  aircraft per update), whatever it holds; the unprefixed keys;
* ``batched``: the reports read within a coalescing window (:data:`COALESCE_S`, 5 ms, counted
  from the read of the oldest waiting report; ``watch --batch-window-s 0.005``) share one update;
  keys ``batched_…``.

Both write the same lines (tests/test_live.py). Beside them the peer: the same socket, parser and
report assembly writing one short line per report with no tracking (``decode_only``) — the floor
the I/O path sets.

On an idle core of its own (``cpu_clock_latency_ms``, ``cpu_clock_batched_latency_ms``): each
fleet's feed replayed into the same code on the CPU clock (:func:`cpu_clock_replay`: each batch
takes the CPU time it takes, so the other jobs of a shared machine do not count; latency from a
report's arrival). On a loaded machine these are the figures to compare; the live rows then
mostly measure the scheduler.

Throughput on one core (``throughput_reports_per_s``): the 1,000-aircraft feed's bytes processed
off-line (the same parser, assembler, tracker and lines, no socket) in chunks of 10, 100 and
1,000 reports (10 ms, 0.1 s and 1 s of the feed): reports per CPU second after the warm-up. The
largest is the most reports a second one core sustains (with latencies of about a second); the
live rows show what the coalescing window gives at 1,000 reports a second.

Usage: ``python benchmarks/live_latency.py [--quick | --smoke] [--mode both|batched|per_read]
[--fleets 1,100,1000] [--json PATH]`` (default: 60 s scored after 30 s of warm-up per fleet;
``--quick`` 20 s after 10 s; ``--smoke`` 3 s after 1 s and the throughput on 100 aircraft, for
tests/test_benchmark_scripts.py: the figures then mean nothing). The service pins itself to the
first core it may use and the feed to the last; ``taskset -c 0`` puts both on core 0 (the feed
costs a few per cent of it: ``feed_cpu_per_wall_s``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.io import read_trajair
from hier_intent.jsonio import write_json
from hier_intent.learning.experiments.live import BATCH_WINDOW_S, LIVE_LOOKAHEAD, FeedServer, WatchService, feed_schedule
from hier_intent.inference.tracker import IntentTracker
from hier_intent.units import utc_iso

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "trajair_fixture"
FLEETS = (1, 100, 1000)
#: Seconds scored and of warm-up per fleet.
SIZES = {"full": (60, 30), "quick": (20, 10), "smoke": (3, 1)}
TARGET_P99_MS = 50.0


def fleet(reports: pd.DataFrame, n: int, seconds: int, rng: np.random.Generator) -> pd.DataFrame:
    """N aircraft replaying the fixture's tracks for ``seconds`` s (module docstring)."""
    tracks = [g for _, g in reports.groupby("flight_id", sort=True) if len(g) >= seconds]
    if not tracks:
        raise ValueError(f"no fixture track has {seconds} reports")
    parts = []
    for i in range(n):
        g = tracks[i % len(tracks)]
        o = int(rng.integers(0, len(g) - seconds + 1))
        part = g.iloc[o:o + seconds].drop(columns=["scene"], errors="ignore").copy()
        part["t"] = np.arange(seconds, dtype=float) + i / n
        part["icao24"] = f"{0xA00000 + i:06x}"
        part["flight_id"] = part["icao24"]
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def _serve(schedule, port_q, stop_ev, cpu_q):
    """Child process: the feed, on the last core of the affinity (the other core, unless pinned)."""
    if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    server = FeedServer(schedule, 0, speed=1.0, wait_for_client=True).start()
    port_q.put(server.port)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    while not (stop_ev.is_set() or server.done.wait(0.1)):
        pass
    cpu_q.put((time.process_time() - cpu0) / (time.perf_counter() - wall0))
    stop_ev.wait(30.0)
    server.stop()


class DecodeOnly(WatchService):
    """The peer: the same socket, parser and assembly; one short line per report, no tracker."""

    def _update(self, released):
        recs = [{"icao24": r[1], "flight_id": r[0], "time": utc_iso(r[2])[0], "lat": r[3], "lon": r[4], "alt_ft": r[5]}
                for r in released]
        self.out.write("".join(json.dumps(x, separators=(",", ":")) + "\n" for x in recs))
        self.stats.lines += len(recs)
        self.stats.updates += 1
        self.note_latency(released, [x["flight_id"] for x in recs])


#: Services compared: name → (WatchService class, keyword arguments, JSON key prefix).
#: The coalescing window of the ``batched`` loop (watch's ``--batch-window-s``), s.
COALESCE_S = 0.005
SERVICES = {"per_read": (WatchService, {}, ""), "batched": (WatchService, {"batch_window_s": COALESCE_S}, "batched_"),
            "decode_only": (DecodeOnly, {"batch_window_s": 0.0}, "decode_only_")}
#: Per-fleet figures of each service in the JSON (beside ``<prefix>latency_ms``).
PER_FLEET = ("reports_per_update", "lines", "cpu_per_wall_s", "cpu_ms_per_report", "update_ms_p99",
             "feed_cpu_per_wall_s", "completed_fraction")


def run_one(model, reports, n: int, seconds: int, warmup: int, service: str, out_dir: Path, seed: int) -> dict:
    """Latency (ms: p50, p99, max), lines and reports per update of one fleet and service."""
    rng = np.random.default_rng(seed)
    ap = load_airport("KBTP")
    df = fleet(reports, n, seconds + warmup, rng)
    start = time.time() + min(2.0, warmup)  # the feed's first report: after the service connected
    schedule = feed_schedule(df, ap, "sbs", start)
    ctx = mp.get_context("fork")
    port_q, cpu_q, stop_ev = ctx.Queue(), ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=_serve, args=(schedule, port_q, stop_ev, cpu_q), daemon=True)
    proc.start()
    port = port_q.get(timeout=30)
    cls, kw, _ = SERVICES[service]
    with open(out_dir / f"{service}_{n}.jsonl", "w", encoding="utf-8") as out:
        svc = cls(IntentTracker(model, lookahead_s=LIVE_LOOKAHEAD), ap, f"sbs://127.0.0.1:{port}", out,
                  record_latency=True, **kw)
        th = threading.Thread(target=svc.run, kwargs={"max_seconds": seconds + warmup + 30.0}, daemon=True)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        th.start()
        t_end = time.perf_counter() + seconds + warmup + 30.0
        while time.perf_counter() < t_end and not (svc.assembler.counts["messages"] >= len(schedule)
                                                   and svc.stats.lines >= svc.assembler.counts["reports"]):
            time.sleep(0.05)  # every message read and every report's line written
        svc.stop()
        th.join(30.0)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    stop_ev.set()
    feed_cpu = cpu_q.get(timeout=60)
    proc.join(30.0)
    lat = np.asarray(svc.stats.latency_s) * 1e3
    scored = lat[np.asarray(svc.stats.latency_t) >= start + warmup]
    if not len(scored):
        raise RuntimeError(f"no line scored at {n} aircraft (read {svc.assembler.counts['messages']} of {len(schedule)})")
    upd = np.asarray(svc.stats.update_s) * 1e3
    return {"p50": float(np.percentile(scored, 50)), "p99": float(np.percentile(scored, 99)),
            "max": float(scored.max()), "lines": int(svc.stats.lines), "scored": int(len(scored)),
            "completed_fraction": svc.assembler.counts["messages"] / len(schedule), "cpu_per_wall_s": cpu / wall,
            "cpu_ms_per_report": 1e3 * cpu / max(svc.assembler.counts["reports"], 1),
            "reports_per_update": svc.assembler.counts["reports"] / max(svc.stats.updates, 1),
            "update_ms_p99": float(np.percentile(upd, 99)) if len(upd) else 0.0,
            "feed_cpu_per_wall_s": float(feed_cpu)}


def throughput(model, reports, n: int, seconds: int, warmup: int, chunk: int, out_dir: Path, seed: int) -> float:
    """Reports per CPU second of the whole service (parser, assembler, tracker, lines) on the feed
    of ``n`` aircraft read ``chunk`` reports at a time, off-line, after ``warmup`` s of the feed."""
    ap = load_airport("KBTP")
    schedule = feed_schedule(fleet(reports, n, seconds + warmup, np.random.default_rng(seed)), ap, "sbs", 0.0)
    blobs = [b"".join(m for _, m in schedule[i:i + chunk]) for i in range(0, len(schedule), chunk)]
    n_warm = min((warmup * n + chunk - 1) // chunk, len(blobs) - 1)
    src = out_dir / "feed.sbs"
    src.write_bytes(b"")
    cpu0, r0 = time.process_time(), 0
    with open(out_dir / f"throughput_{chunk}.jsonl", "w", encoding="utf-8") as out:
        svc = WatchService(IntentTracker(model, lookahead_s=LIVE_LOOKAHEAD), ap, f"file://{src}", out)
        for k, b in enumerate(blobs):
            if k == n_warm:
                cpu0, r0 = time.process_time(), svc.assembler.counts["reports"]
            svc._process(svc.parser.feed(b, time.perf_counter()))
        svc._process([], flush=True)
    return (svc.assembler.counts["reports"] - r0) / max(time.process_time() - cpu0, 1e-9)


def cpu_clock_replay(model, reports, n: int, seconds: int, warmup: int, window: float, out_dir: Path,
                     seed: int) -> dict:
    """The service on an idle core of its own, simulated on the CPU clock (ms: p50, p99, max).

    The fleet's feed arrives at its schedule times; the real parser, assembler, tracker and lines
    process it, each batch taking the CPU time it takes here (``time.process_time``: other load
    on the machine does not count). The loop takes everything that has arrived; with a
    ``window`` it first waits until ``window`` s after the oldest waiting report arrived, or
    until there are as many waiting as aircraft tracked (:meth:`WatchService._run_socket`).
    Latency: from a report's arrival to its line written, over the reports after ``warmup`` s.
    """
    ap = load_airport("KBTP")
    schedule = feed_schedule(fleet(reports, n, seconds + warmup, np.random.default_rng(seed)), ap, "sbs", 0.0)
    arrive = np.array([t for t, _ in schedule])
    src = out_dir / "feed.sbs"
    src.write_bytes(b"")
    lat: list[float] = []
    with open(out_dir / f"cpu_clock_{n}.jsonl", "w", encoding="utf-8") as out:
        svc = WatchService(IntentTracker(model, lookahead_s=LIVE_LOOKAHEAD), ap, f"file://{src}", out)
        clock, i = 0.0, 0
        while i < len(schedule):
            clock = max(clock, arrive[i])  # idle until the next report arrives
            if window > 0:
                k = i + max(len(svc._current), 1) - 1  # the report that completes a round of the aircraft
                end = arrive[i] + window if k >= len(arrive) else min(arrive[i] + window, arrive[k])
                clock = max(clock, end)
            j = int(np.searchsorted(arrive, clock, side="right"))
            cpu0 = time.process_time()
            svc._process(svc.parser.feed(b"".join(m for _, m in schedule[i:j]), 0.0))
            clock += time.process_time() - cpu0
            lat.extend((clock - arrive[i:j]).tolist())
            i = j
    a = np.asarray(lat[warmup * n:]) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _table(res: dict, fleets, modes) -> None:
    """Print the latency table (one row per fleet and loop)."""
    print(f"{'aircraft':>9} {'loop':>11} | {'p50':>7} {'p99':>7} {'max':>7} ms | {'done':>5} {'CPU ms/report':>13} "
          f"{'CPU share':>9} {'reports/update':>14} {'update p99 ms':>13} | {'feed CPU':>8}")
    for n in fleets:
        s = str(n)
        for m in modes:
            pre = SERVICES[m][2]
            L = res[pre + "latency_ms"]
            print(f"{n:>9} {m:>11} | {L['p50'][s]:>7.1f} {L['p99'][s]:>7.1f} {L['max'][s]:>7.1f}    | "
                  f"{res[pre + 'completed_fraction'][s]:>5.0%} {res[pre + 'cpu_ms_per_report'][s]:>13.3f} "
                  f"{res[pre + 'cpu_per_wall_s'][s]:>9.0%} {res[pre + 'reports_per_update'][s]:>14.1f} "
                  f"{res[pre + 'update_ms_p99'][s]:>13.1f} | {res[pre + 'feed_cpu_per_wall_s'][s]:>8.0%}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true")
    g.add_argument("--smoke", action="store_true")
    ap.add_argument("--mode", choices=("both", "batched", "per_read"), default="both",
                    help="the service loops measured (default both, side by side)")
    ap.add_argument("--fleets", default=",".join(map(str, FLEETS)), help="aircraft per fleet (default 1,100,1000)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    seconds, warmup = SIZES[size]
    fleets = [int(x) for x in args.fleets.split(",")]
    modes = (["per_read", "batched"] if args.mode == "both" else [args.mode]) + ["decode_only"]
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # the service: one core
    model = faa_pattern_model("KBTP")
    reports = read_trajair(FIXTURE)
    load0 = os.getloadavg()
    res: dict = {"target_p99_ms": TARGET_P99_MS, "size": size, "seconds_scored": seconds, "warmup_s": warmup,
                 "batch_window_s": BATCH_WINDOW_S, "coalesce_window_s": COALESCE_S, "modes": modes}
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(tmp)
        for n in fleets:
            for m in modes:
                pre = SERVICES[m][2]
                w = run_one(model, reports, n, seconds, warmup, m, out_dir, args.seed)
                for k in ("p50", "p99", "max"):
                    res.setdefault(pre + "latency_ms", {}).setdefault(k, {})[str(n)] = w[k]
                for k in PER_FLEET:
                    res.setdefault(pre + k, {})[str(n)] = w[k]
        for n in fleets:
            for m in ("per_read", "batched"):
                window = COALESCE_S if m == "batched" else BATCH_WINDOW_S
                c = cpu_clock_replay(model, reports, n, seconds, warmup, window, out_dir, args.seed)
                for k, v in c.items():
                    res.setdefault("cpu_clock_" + SERVICES[m][2] + "latency_ms", {}).setdefault(k, {})[str(n)] = v
        n_tp = max(fleets) if size != "smoke" else min(max(fleets), 100)
        res["throughput_fleet"] = n_tp
        res["throughput_reports_per_s"] = {str(c): throughput(model, reports, n_tp, min(seconds, 20), warmup, c,
                                                             out_dir, args.seed) for c in (10, 100, 1000)}
    res["max_sustainable_reports_per_s"] = max(res["throughput_reports_per_s"].values())
    res.update({"load_average_before": list(load0), "load_average_after": list(os.getloadavg())})
    print(f"live_latency ({size}: {seconds} s scored after {warmup} s, 1 Hz per aircraft, one core; "
          f"load average {load0[0]:.1f} → {os.getloadavg()[0]:.1f}; batched: a {1e3 * COALESCE_S:g}-ms coalescing window)")
    _table(res, fleets, modes)
    print("on an idle core of its own (simulated on the CPU clock: latency from arrival, ms):")
    for n in fleets:
        print(f"{n:>9} " + " | ".join(
            f"{m} p50 {res['cpu_clock_' + SERVICES[m][2] + 'latency_ms']['p50'][str(n)]:.1f} "
            f"p99 {res['cpu_clock_' + SERVICES[m][2] + 'latency_ms']['p99'][str(n)]:.1f}" for m in ("per_read", "batched")))
    tp = res["throughput_reports_per_s"]
    print(f"throughput on one core ({n_tp} aircraft, off-line): "
          + ", ".join(f"{v:,.0f} reports/s in chunks of {c}" for c, v in tp.items()))
    if "1000" in res["latency_ms"]["p99"]:
        print(f"target: p99 < {TARGET_P99_MS:.0f} ms at 1,000 aircraft — "
              f"{'met' if res['latency_ms']['p99']['1000'] < TARGET_P99_MS else 'not met'}")
    if args.json:
        write_json(args.json, res)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
