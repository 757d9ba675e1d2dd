"""Scale-out (docs/scale.md): the one executor, Baum–Welch as map-reduce, learning from many files.

The results must not depend on what runs them: the same partitioning gives the same bits on one
process, a local pool or a Dask cluster (the partition sums are added in partition order); another
partitioning changes only the rounding (relative log-likelihood ≤ 1e-12, the same structure).
One LocalCluster of 2 in-process workers serves the default run (module-scoped, a second to
start); the killed-worker test starts worker processes and is slow-marked.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from hier_intent.cli import main
from hier_intent.inference.extraction import estimator_config_for
from hier_intent.inference.hmm import sample_sequences
from hier_intent.io import read_trajair, write_reports
from hier_intent.learning.baum_welch import BaumWelchHMM, default_emission_init, partition_bounds
from hier_intent.learning.navigation_learner import NavigationModelLearner
from hier_intent.learning.partitioned import data_files, learn_from_files
from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.parallel import (
    DaskExecutor,
    LocalExecutor,
    active_executor,
    map_tasks,
    parse_scheduler,
    scheduler,
    use_executor,
)

distributed = pytest.importorskip("distributed")

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"
SEED = 2121
S = 6


def _square(x: int) -> int:
    return x * x


@pytest.fixture(scope="module")
def sequences():
    """400 label sequences (lengths 4..11) of a sparse 6-state HMM."""
    rng = np.random.default_rng(SEED)
    P = np.zeros((S, S))
    for i in range(S):
        P[i, rng.choice(S, size=3, replace=False)] = rng.dirichlet(np.full(3, 2.0))
    seqs, _ = sample_sequences(rng.dirichlet(np.ones(S)), P, default_emission_init(S, 0.85),
                               rng.integers(4, 12, size=400), rng)
    return seqs


def _fit(seqs, partition_size, executor=None, max_iter=300):
    return BaumWelchHMM(S, tol=1e-7 if max_iter == 300 else None, max_iter=max_iter,
                        partition_size=partition_size).fit(seqs, executor=executor)


@pytest.fixture(scope="module")
def reference(sequences):
    """One partition, this process: the fit as before the map-reduce."""
    return _fit(sequences, None)


@pytest.fixture(scope="module")
def cluster_executor():
    """A LocalCluster of 2 single-threaded in-process workers."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        yield DaskExecutor(client)


def _same_fit(a, b):
    """Bit-for-bit the same parameters and histories."""
    np.testing.assert_array_equal(a.loglik_history_, b.loglik_history_)
    np.testing.assert_array_equal(a.startprob_, b.startprob_)
    np.testing.assert_array_equal(a.transmat_.toarray(), b.transmat_.toarray())
    np.testing.assert_array_equal(a.emissionprob_.toarray(), b.emissionprob_.toarray())


def test_parse_scheduler():
    assert parse_scheduler("local").kind == "local" and not parse_scheduler(None).distributed
    assert parse_scheduler("local:3").workers == 3 and parse_scheduler("local:3").distributed
    assert parse_scheduler("tcp://10.0.0.2:8786").address == "tcp://10.0.0.2:8786"
    for bad in ("local:0", "local:x", "dask", "10.0.0.2:8786", "tcp://"):
        with pytest.raises(ValueError, match="--scheduler"):
            parse_scheduler(bad)


def test_partition_bounds_cover_every_sequence_once():
    assert partition_bounds(10, None) == [(0, 10)] == partition_bounds(10, 10) == partition_bounds(10, 99)
    assert partition_bounds(10, 4) == [(0, 4), (4, 8), (8, 10)]
    with pytest.raises(ValueError):
        partition_bounds(10, 0)


@pytest.mark.parametrize("partition_size", [37, 128, 399])
def test_baum_welch_same_result_whatever_the_partitioning(sequences, reference, partition_size):
    m = _fit(sequences, partition_size)
    assert m.n_partitions_ == len(partition_bounds(400, partition_size)) > 1
    assert abs(m.loglik_ - reference.loglik_) <= 1e-12 * abs(reference.loglik_)
    assert abs(m.loglik_full_ - reference.loglik_full_) <= 1e-12 * abs(reference.loglik_full_)
    assert m.n_iter_full_ == reference.n_iter_full_ and m.n_iter_pruned_ == reference.n_iter_pruned_
    assert m.n_pruned_ == reference.n_pruned_ > 0  # the structure: the same transitions pruned
    np.testing.assert_array_equal(m.transmat_.toarray() != 0, reference.transmat_.toarray() != 0)
    np.testing.assert_allclose(m.transmat_.toarray(), reference.transmat_.toarray(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(m.emissionprob_.toarray(), reference.emissionprob_.toarray(), rtol=0, atol=1e-10)


def test_baum_welch_same_bits_whatever_the_workers(sequences, cluster_executor):
    serial = _fit(sequences, 100, max_iter=6)  # 4 partitions, 6 + 6 iterations (a round trip each)
    with LocalExecutor(2) as pool:
        _same_fit(serial, _fit(sequences, 100, pool, max_iter=6))
    _same_fit(serial, _fit(sequences, 100, cluster_executor, max_iter=6))
    with use_executor(cluster_executor):  # the active scheduler is the default executor
        _same_fit(serial, _fit(sequences, 100, max_iter=6))


def test_one_partition_is_the_single_batched_pass(sequences, reference):
    m = BaumWelchHMM(S, tol=1e-7, max_iter=300).fit(sequences)  # default size > 400 sequences
    assert m.n_partitions_ == 1
    _same_fit(reference, m)


def test_map_tasks_on_the_cluster_keeps_task_order(cluster_executor):
    seen: list[int] = []
    with use_executor(cluster_executor):
        assert active_executor() is cluster_executor
        out = map_tasks(_square, list(range(9)), n_jobs=1, on_done=lambda i, r: seen.append(i))
    assert out == [i * i for i in range(9)] and sorted(seen) == list(range(9))
    assert active_executor() is None
    with scheduler("local", n_jobs=1) as ex:  # the default: no Dask, each step keeps its n_jobs
        assert isinstance(ex, LocalExecutor) and active_executor() is None
        assert ex.map(_square, [1, 2, 3]) == [1, 4, 9]


def test_a_task_error_reaches_the_caller(cluster_executor):
    with pytest.raises(TypeError):
        cluster_executor.map(abs, ["x"])


@pytest.fixture(scope="module")
def trajair_files(tmp_path_factory):
    """The TrajAir fixture's 4 training flights (their first 500 s) in 3 parquet files, and the one table."""
    reports = read_trajair(FIXTURE / "train").groupby("flight_id", sort=False).head(500).reset_index(drop=True)
    d = tmp_path_factory.mktemp("days")
    ids = np.array(sorted(reports["flight_id"].unique()), dtype=object)
    for k, part in enumerate(np.array_split(ids, 3)):
        write_reports(reports[reports["flight_id"].isin(part)], d / f"day-{k}.parquet", "KBTP")
    return d, reports


def _learner(cfg):
    k = {TCPKind.TURN_START: 3, TCPKind.CLIMB_DESCENT_START: 2, TCPKind.CLIMB_DESCENT_END: 2}
    return NavigationModelLearner("KBTP", 0, preset="thesis", n_clusters=k, n_init=2, k_max=4,
                                  estimator_config=cfg)


def _same_model(a, b):
    np.testing.assert_array_equal(a.transitions.toarray(), b.transitions.toarray())
    np.testing.assert_array_equal(a.observation.toarray(), b.observation.toarray())
    np.testing.assert_array_equal(a.initial, b.initial)
    assert [s.name for s in a.states] == [s.name for s in b.states]
    np.testing.assert_array_equal([s.mean for s in a.states], [s.mean for s in b.states])


def test_learn_from_files_same_model_as_one_table_and_on_the_cluster(trajair_files, cluster_executor):
    d, reports = trajair_files
    files = data_files(str(d / "*.parquet"))
    assert [f.name for f in files] == ["day-0.parquet", "day-1.parquet", "day-2.parquet"] == \
        [f.name for f in data_files(d)]
    cfg = estimator_config_for(reports)
    one = _learner(cfg).fit(reports)
    local = learn_from_files(_learner(cfg), files)
    assert local.n_reports_ == len(reports)
    _same_model(one.model_, local.model_)  # per-flight extraction is batch-independent
    with use_executor(cluster_executor):
        dask = learn_from_files(_learner(cfg), files)
    _same_model(local.model_, dask.model_)
    assert local.model_.learner["log_likelihood_history"] == dask.model_.learner["log_likelihood_history"]


def test_data_files_errors(tmp_path, trajair_files):
    with pytest.raises(ValueError, match="no .parquet file matches"):
        data_files(str(tmp_path / "*.parquet"))
    assert data_files(FIXTURE) is None  # a TrajAir directory is one data set
    _, reports = trajair_files
    one = reports[reports["flight_id"] == reports["flight_id"].iloc[0]].head(120)
    dup = tmp_path / "dup"
    dup.mkdir()
    for name in ("a.parquet", "b.parquet"):
        write_reports(one, dup / name, "KBTP")
    with pytest.raises(ValueError, match="is in two files"):
        learn_from_files(_learner(None), data_files(dup))


class _KillingExecutor(DaskExecutor):
    """A DaskExecutor that kills one worker process when the ``kill_at``-th map has a result back."""

    def __init__(self, client, kill_at: int):
        super().__init__(client)
        self.calls = 0
        self.kill_at = kill_at
        self.killed: list[int] = []

    def map(self, fn, tasks, on_done=None):
        self.calls += 1
        if self.calls != self.kill_at:
            return super().map(fn, tasks, on_done)

        def kill_one(i, r):
            if not self.killed:  # mid-map: the other tasks of this E-step may still be running
                pid = sorted(self.client.run(os.getpid).values())[0]
                os.kill(pid, signal.SIGKILL)
                self.killed.append(pid)
        return super().map(fn, tasks, kill_one)


@pytest.mark.slow
def test_killed_worker_the_fit_finishes_with_the_same_result(sequences):
    serial = _fit(sequences, 100, max_iter=12)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        ex = _KillingExecutor(client, kill_at=5)
        m = _fit(sequences, 100, ex, max_iter=12)
        assert ex.killed, "no worker was killed"
        assert ex.calls > ex.kill_at
    _same_fit(serial, m)


def _metrics_without_timings(path: Path) -> dict:
    """metrics.json without the wall-clock entries (they differ run to run)."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items()
                    if k not in ("run", "run_time_s") and "timing" not in k and "seconds" not in k}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v
    return strip(json.loads(path.read_text()))


@pytest.mark.slow
def test_cli_learn_over_files_same_model_local_and_local_2(trajair_files, tmp_path, capsys):
    d, _ = trajair_files
    models = {}
    for sched in ("local", "local:2"):
        out = tmp_path / f"{sched.replace(':', '_')}.json"
        rc = main(["learn", "--data", str(d / "day-*.parquet"), "--out", str(out), "--preset", "thesis",
                   "--k", "3,2,2", "--scheduler", sched, "--quiet"])
        assert rc == 0, capsys.readouterr().err
        models[sched] = NavigationModel.load(out)
    _same_model(models["local"], models["local:2"])
    assert main(["learn", "--data", str(d / "day-*.parquet"), "--out", str(tmp_path / "x.json"),
                 "--scheduler", "local:0", "--quiet"]) == 2
    assert "--scheduler" in capsys.readouterr().err


@pytest.mark.slow
def test_trajair_same_metrics_local_and_local_2(tmp_path):
    from hier_intent.learning.experiments.commands import parse_k
    from hier_intent.learning.experiments.trajair import run_trajair

    split = tmp_path / "split"  # the long pattern-work aircraft (10_0_*) in the test split
    for part in ("train", "test"):
        (split / part).mkdir(parents=True)
    for f in (FIXTURE / "train").glob("*.txt"):
        shutil.copy(f, split / ("test" if f.name.startswith("10_0_") else "train") / f.name)
    for f in (FIXTURE / "test").glob("*.txt"):
        shutil.copy(f, split / "train" / f.name)
    metrics = {}
    for sched in ("local", "local:2"):
        out = tmp_path / sched.replace(":", "_")
        with scheduler(sched, n_jobs=2):
            run_trajair(split, out, stride=5, rms_stride=10, n_jobs=2, seed=SEED, n_clusters=parse_k("3,3,3"))
        metrics[sched] = _metrics_without_timings(out / "metrics.json")
    assert metrics["local"]["trajair_protocol"]["n_windows"] > 0
    assert metrics["local"] == metrics["local:2"]


@pytest.mark.slow
def test_reproduce_same_metrics_local_and_local_2(tmp_path, capsys):
    metrics = {}
    for sched in ("local", "local:2"):
        out = tmp_path / sched.replace(":", "_")
        rc = main(["reproduce", "--out", str(out), "--size", "tiny", "--seed", "7", "--n-jobs", "2", "--quiet",
                   "--scheduler", sched])
        assert rc == 0, capsys.readouterr().err
        metrics[sched] = _metrics_without_timings(out / "metrics.json")
    assert metrics["local"]["navigation_model"]["n_states"] > 0
    assert metrics["local"] == metrics["local:2"]
