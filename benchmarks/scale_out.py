"""Scale-out benchmark: learning from many parquet files on 1 vs 2 Dask workers (docs/scale.md).

    python benchmarks/scale_out.py [--quick | --smoke] [--json PATH] [--seed S]

Data: airport operations and random flights simulated at the ``thesis`` airport, written as
``--files`` canonical reports parquet files (one per "day"); full: 80 + 40 flights in 6 files,
``--quick``: 30 + 14 in 4, ``--smoke``: 6 + 2 in 2 (seconds, for tests/test_benchmark_scripts.py:
every path runs, the times mean nothing).

1. ``learn`` over the files (:func:`hier_intent.learning.partitioned.learn_from_files`, preset
   ``thesis``) three ways, in one run: this process (the reference, its CPU time measured), a Dask
   LocalCluster of 1 worker process and one of 2. Wall time of each (the cluster start is
   timed apart), and whether the models are identical (states, Π, Φ, π0, EM history).
2. Overhead per task: a no-op mapped over 200 tasks on a local pool of 2 processes and on the
   2-worker cluster (both started beforehand), wall time per task.
3. Per-million costs for docs/scale.md (CPU time of this process, so a shared machine inflates
   them less than wall time): CPU seconds of reading + estimation + MCP extraction per million
   reports, of the rest of the learning (clustering, labels, Baum–Welch), parquet and
   in-memory bytes per report; the Baum–Welch E-step CPU seconds per million observations and
   iteration (a 50-state model, 5,000-sequence partitions, lengths as learned); the peak resident
   memory of the 2 workers.

Writes JSON with ``wall_s`` {"in_process", "1", "2"}, ``speedup_2_vs_1``, ``results_equal``
(1 or 0), ``task_overhead_ms`` {"local_pool", "dask"}, ``per_million_reports``
{"extraction_core_s", "learning_core_s", "parquet_bytes", "memory_bytes"},
``estep_core_s_per_million_observations``, ``worker_peak_rss_mb``, plus the details. Timings are
of this machine at this moment (it may be shared: compare the ratios of one run).
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hier_intent.airports import load_airport
from hier_intent.inference.hmm import TimeMajorBatch, expected_counts, pad_sequences
from hier_intent.io import write_reports
from hier_intent.jsonio import write_json
from hier_intent.learning.navigation_learner import NavigationModelLearner
from hier_intent.learning.partitioned import data_files, file_partition, learn_from_files, probe_files
from hier_intent.parallel import LocalExecutor, map_tasks, scheduler
from hier_intent.simulator.core import simulate_dataset

#: (airport operations, random flights, files) of each size.
SIZES = {"full": (80, 40, 6), "quick": (30, 14, 4), "smoke": (6, 2, 2)}
N_OVERHEAD_TASKS = 200
ESTEP_STATES = 50
ESTEP_PARTITION = 5000


def _noop(x):
    return x


def _peak_rss_mb(_=None) -> float:
    """Peak resident memory of this process, MB (Linux ru_maxrss is in kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write_days(directory: Path, n_ops: int, n_random: int, n_files: int, seed: int):
    """Simulate and split the flights over ``n_files`` parquet files; (files, reports)."""
    ap = load_airport("thesis")
    ds = simulate_dataset(ap, n_ops, n_random, np.random.default_rng(seed))
    ids = np.array(sorted(ds.reports["flight_id"].unique()), dtype=object)
    rng = np.random.default_rng(seed + 1)
    rng.shuffle(ids)  # every file a mix of operations and random flights
    for k, part in enumerate(np.array_split(ids, n_files)):
        write_reports(ds.reports[ds.reports["flight_id"].isin(set(part))], directory / f"day-{k:03d}.parquet", ap)
    return data_files(directory), ds.reports


def learner(seed: int):
    return NavigationModelLearner("thesis", seed, preset="thesis")


def model_arrays(m) -> list[np.ndarray]:
    mod = m.model_
    return [mod.transitions.toarray(), mod.observation.toarray(), np.asarray(mod.initial),
            np.array([s.mean for s in mod.states]), np.asarray(mod.learner["log_likelihood_history"])]


def learn_on(spec: str, files, seed: int) -> dict:
    """Wall time of the cluster start and of ``learn`` over the files on ``spec``; the workers'
    peak memory; the wall ms per no-op task on the cluster."""
    t0 = time.perf_counter()
    with scheduler(spec) as ex:
        t1 = time.perf_counter()
        fit = learn_from_files(learner(seed), files)
        t2 = time.perf_counter()
        rss = max(ex.client.run(_peak_rss_mb).values())
        tasks = list(range(N_OVERHEAD_TASKS))
        t3 = time.perf_counter()
        map_tasks(_noop, tasks)
        overhead = 1e3 * (time.perf_counter() - t3) / len(tasks)
    return {"start_s": t1 - t0, "learn_s": t2 - t1, "fit": fit, "worker_peak_rss_mb": rss, "task_ms": overhead}


def local_overhead() -> float:
    """Wall ms per no-op task on a local pool of 2 (started beforehand)."""
    tasks = list(range(N_OVERHEAD_TASKS))
    with LocalExecutor(2) as pool:
        pool.map(_noop, tasks[:2])  # the workers start
        t0 = time.perf_counter()
        pool.map(_noop, tasks)
        return 1e3 * (time.perf_counter() - t0) / len(tasks)


def estep_cost(mean_length: float, seed: int) -> float:
    """CPU s per million observations of one E-step (one partition, ESTEP_STATES states)."""
    rng = np.random.default_rng(seed)
    S = ESTEP_STATES
    lengths = np.maximum(1, rng.poisson(max(mean_length, 1.0), size=ESTEP_PARTITION))
    seqs = [rng.integers(0, S, size=n) for n in lengths]
    P = rng.dirichlet(np.ones(S), size=S)
    B = 0.5 * np.eye(S) + 0.5 / S
    batch = TimeMajorBatch(pad_sequences(seqs, S))
    pi0 = np.full(S, 1.0 / S)
    expected_counts(pi0, P, B, batch)  # work arrays allocated
    t0 = time.process_time()
    for _ in range(3):
        expected_counts(pi0, P, B, batch)
    return (time.process_time() - t0) / 3 / (lengths.sum() / 1e6)


def run(size: str, seed: int) -> dict:
    n_ops, n_random, n_files = SIZES[size]
    with tempfile.TemporaryDirectory() as tmp:
        files, reports = write_days(Path(tmp), n_ops, n_random, n_files, seed)
        parquet_bytes = sum(f.stat().st_size for f in files)
        ref = learner(seed)
        cfg = probe_files(files, "thesis")[1]
        c0 = time.process_time()
        map_tasks(file_partition, [(str(f), ref.airport, cfg, ref.goal_rules, ref.warmup_s) for f in files], 1)
        ext = time.process_time() - c0  # reading, estimation and MCP extraction of every file (CPU)
        c0, t0 = time.process_time(), time.perf_counter()
        learn_from_files(ref, files)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        runs = {n: learn_on(f"local:{n}", files, seed) for n in (1, 2)}
    n_rep = len(reports)
    equal = all(all(np.array_equal(a, b) for a, b in zip(model_arrays(ref), model_arrays(r["fit"])))
                for r in runs.values())
    rest = max(cpu - ext, 0.0)  # clustering, labels, Baum–Welch (CPU)
    ds = ref.model_.data_summary
    mean_len = ds["observations"] / max(ds["sequences"], 1)
    return {
        "config": {"size": size, "seed": seed, "files": n_files, "flights": int(reports["flight_id"].nunique()),
                   "reports": n_rep, "observations": int(ds["observations"]), "states": int(ref.model_.n_states),
                   "em_iterations": int(ref.n_iter_), "python": platform.python_version(),
                   "cores": os.cpu_count()},
        "wall_s": {"in_process": wall, "1": runs[1]["learn_s"], "2": runs[2]["learn_s"]},
        "cluster_start_s": {"1": runs[1]["start_s"], "2": runs[2]["start_s"]},
        "speedup_2_vs_1": runs[1]["learn_s"] / runs[2]["learn_s"],
        "results_equal": 1.0 if equal else 0.0,
        "task_overhead_ms": {"local_pool": local_overhead(), "dask": runs[2]["task_ms"]},
        "per_million_reports": {"extraction_core_s": ext / n_rep * 1e6, "learning_core_s": rest / n_rep * 1e6,
                                "parquet_bytes": parquet_bytes / n_rep * 1e6,
                                "memory_bytes": float(reports.memory_usage(deep=True).sum()) / n_rep * 1e6},
        "in_process_cpu_s": cpu,
        "estep_core_s_per_million_observations": estep_cost(mean_len, seed),
        "mean_sequence_length": mean_len,
        "worker_peak_rss_mb": runs[2]["worker_peak_rss_mb"],
    }


def print_table(out: dict) -> None:
    c, w = out["config"], out["wall_s"]
    print(f"\nlearn over {c['files']} parquet files: {c['flights']} flights, {c['reports']:,} reports, "
          f"{c['states']} states, {c['em_iterations']} EM iterations")
    print(f"{'runs on':28s} {'start [s]':>10s} {'learn [s]':>10s}  same model")
    print(f"{'this process':28s} {'-':>10s} {w['in_process']:10.2f}  (reference)")
    for n in ("1", "2"):
        print(f"{'Dask LocalCluster, ' + n + ' worker' + ('s' if n == '2' else ''):28s} "
              f"{out['cluster_start_s'][n]:10.2f} {w[n]:10.2f}  {'yes' if out['results_equal'] else 'NO'}")
    o, pm = out["task_overhead_ms"], out["per_million_reports"]
    print(f"\n2 vs 1 worker: {out['speedup_2_vs_1']:.2f}x; overhead per task: local pool {o['local_pool']:.2f} ms, "
          f"Dask {o['dask']:.2f} ms")
    print(f"per million reports: extraction {pm['extraction_core_s']:,.0f} core-s, rest of learning "
          f"{pm['learning_core_s']:,.0f} core-s, parquet {pm['parquet_bytes'] / 1e6:.1f} MB, in memory "
          f"{pm['memory_bytes'] / 1e6:.1f} MB")
    print(f"E-step: {out['estep_core_s_per_million_observations']:.2f} core-s per million observations and "
          f"iteration ({ESTEP_STATES} states); worker peak RSS {out['worker_peak_rss_mb']:.0f} MB")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="30 + 14 flights in 4 files")
    size.add_argument("--smoke", action="store_true", help="6 + 2 flights in 2 files (seconds; tests)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--seed", type=int, default=2121, help="data seed")
    args = ap.parse_args(argv)
    logging.getLogger("distributed").setLevel(logging.ERROR)
    out = run("smoke" if args.smoke else "quick" if args.quick else "full", args.seed)
    print_table(out)
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
