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

Side by side, the peer: the same socket, parser and report assembly writing one short line per
report with no tracking (``decode_only``) — the floor the I/O path sets.

Usage: ``python benchmarks/live_latency.py [--quick | --smoke] [--json PATH]`` (default: 60 s
scored after 30 s of warm-up per fleet; ``--quick`` 20 s after 10 s; ``--smoke`` 2 s after 1 s,
for tests/test_benchmark_scripts.py: the figures then mean nothing).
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
from hier_intent.learning.experiments.live import LIVE_LOOKAHEAD, FeedServer, WatchService, feed_schedule
from hier_intent.inference.tracker import IntentTracker
from hier_intent.units import utc_iso

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "trajair_fixture"
FLEETS = (1, 100, 1000)
#: Seconds scored and of warm-up per fleet.
SIZES = {"full": (60, 30), "quick": (20, 10), "smoke": (2, 1)}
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


def _serve(schedule, port_q, stop_ev):
    """Child process: the feed on the other core."""
    if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    server = FeedServer(schedule, 0, speed=1.0, wait_for_client=True).start()
    port_q.put(server.port)
    while not (stop_ev.is_set() or server.done.wait(0.1)):
        pass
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


def run_one(model, reports, n: int, seconds: int, warmup: int, peer: bool, out_dir: Path, seed: int) -> dict:
    """Latency (ms: p50, p99, max), lines and reports per update of one fleet and service."""
    rng = np.random.default_rng(seed)
    ap = load_airport("KBTP")
    df = fleet(reports, n, seconds + warmup, rng)
    start = time.time() + 2.0
    schedule = feed_schedule(df, ap, "sbs", start)
    ctx = mp.get_context("fork")
    port_q, stop_ev = ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=_serve, args=(schedule, port_q, stop_ev), daemon=True)
    proc.start()
    port = port_q.get(timeout=30)
    path = out_dir / f"{'decode' if peer else 'watch'}_{n}.jsonl"
    cls = DecodeOnly if peer else WatchService
    with open(path, "w", encoding="utf-8") as out:
        svc = cls(IntentTracker(model, lookahead_s=LIVE_LOOKAHEAD), ap, f"sbs://127.0.0.1:{port}", out, record_latency=True)
        th = threading.Thread(target=svc.run, kwargs={"max_seconds": seconds + warmup + 30.0}, daemon=True)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        th.start()
        t_end = time.perf_counter() + seconds + warmup + 30.0
        while time.perf_counter() < t_end and svc.assembler.counts["messages"] < len(schedule):
            time.sleep(0.05)
        svc.stop()
        th.join(30.0)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    stop_ev.set()
    proc.join(30.0)
    lat = np.asarray(svc.stats.latency_s) * 1e3
    scored = lat[np.asarray(svc.stats.latency_t) >= start + warmup]
    if not len(scored):
        raise RuntimeError(f"no line scored at {n} aircraft (read {svc.assembler.counts['messages']} of {len(schedule)})")
    return {"p50": float(np.percentile(scored, 50)), "p99": float(np.percentile(scored, 99)),
            "max": float(scored.max()), "lines": int(svc.stats.lines), "scored": int(len(scored)),
            "completed": svc.assembler.counts["messages"] / len(schedule), "cpu_per_wall_s": cpu / wall,
            "cpu_ms_per_report": 1e3 * cpu / max(svc.assembler.counts["reports"], 1),
            "reports_per_update": svc.assembler.counts["reports"] / max(svc.stats.updates, 1)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true")
    g.add_argument("--smoke", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    seconds, warmup = SIZES[size]
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # the service: one core
    model = faa_pattern_model("KBTP")
    reports = read_trajair(FIXTURE)
    load0 = os.getloadavg()
    res: dict = {"latency_ms": {}, "decode_only_latency_ms": {}, "reports_per_update": {}, "lines": {},
                 "completed_fraction": {}, "cpu_per_wall_s": {}, "cpu_ms_per_report": {},
                 "decode_only_cpu_ms_per_report": {}}
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(tmp)
        for n in FLEETS:
            w = run_one(model, reports, n, seconds, warmup, False, out_dir, args.seed)
            d = run_one(model, reports, n, seconds, warmup, True, out_dir, args.seed)
            for k in ("p50", "p99", "max"):
                res["latency_ms"].setdefault(k, {})[str(n)] = w[k]
                res["decode_only_latency_ms"].setdefault(k, {})[str(n)] = d[k]
            for k in ("reports_per_update", "lines", "cpu_per_wall_s", "cpu_ms_per_report"):
                res[k][str(n)] = w[k]
            res["completed_fraction"][str(n)] = w["completed"]
            res["decode_only_cpu_ms_per_report"][str(n)] = d["cpu_ms_per_report"]
    res.update({"target_p99_ms": TARGET_P99_MS, "size": size, "seconds_scored": seconds, "warmup_s": warmup,
                "load_average_before": list(load0), "load_average_after": list(os.getloadavg())})
    print(f"live_latency ({size}: {seconds} s scored after {warmup} s, 1 Hz per aircraft, one core; "
          f"load average {load0[0]:.1f} → {os.getloadavg()[0]:.1f})")
    print(f"{'aircraft':>9} | {'watch p50':>9} {'p99':>8} {'max':>8} ms | {'done':>5} {'CPU ms/report':>13} "
          f"{'reports/update':>14} | {'decode-only p50':>15} {'p99':>6} ms {'CPU ms/report':>13}")
    for n in FLEETS:
        s, L, D = str(n), res["latency_ms"], res["decode_only_latency_ms"]
        print(f"{n:>9} | {L['p50'][s]:>9.1f} {L['p99'][s]:>8.1f} {L['max'][s]:>8.1f}    | "
              f"{res['completed_fraction'][s]:>5.0%} {res['cpu_ms_per_report'][s]:>13.2f} "
              f"{res['reports_per_update'][s]:>14.1f} | {D['p50'][s]:>15.2f} {D['p99'][s]:>6.2f}    "
              f"{res['decode_only_cpu_ms_per_report'][s]:>13.3f}")
    print(f"target: p99 < {TARGET_P99_MS:.0f} ms at 1,000 aircraft — "
          f"{'met' if res['latency_ms']['p99']['1000'] < TARGET_P99_MS else 'not met'}")
    if args.json:
        write_json(args.json, res)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
