"""Learning a navigation model from many parquet files: each worker reads its own files.

``hier-intent learn --data 'DIR_OR_GLOB' --scheduler …`` (docs/scale.md). The reports never
leave the worker that reads them; only their reductions travel:

1. **Estimator configuration** (:func:`hier_intent.inference.extraction.estimator_config_for`):
   estimated from the first file (sorted order) by one task (a design choice): the noise level of a
   source does not change from file to file, and one file (a day of traffic) holds thousands of
   second differences. An explicit ``estimator_config`` of the learner is used as given.
2. **Per file** (:func:`file_partition`, one task per file, on the workers): read the file,
   extract the MCPs and goal events of its flights
   (:func:`~hier_intent.inference.extraction.extract_mcps`, batch-independent per flight) and
   keep the first and last report of every flight (all that exit events and entry points use).
3. **On the client**: the MCP tables and track ends are concatenated in file order
   (:func:`concat_partitions`), then clustering, labels and Baum–Welch run as for one table
   (:meth:`NavigationModelLearner.fit` with ``track_ends``); the Baum–Welch E-step is itself
   mapped over partitions of the label sequences (:mod:`hier_intent.learning.baum_welch`).

The files, their order and every reduction depend only on the data: the model is the same
whatever the scheduler. A flight id may appear in one file only.
"""

from __future__ import annotations

import glob
from pathlib import Path

import pandas as pd

from hier_intent.airports import load_airport
from hier_intent.inference.extraction import MCPTable, estimator_config_for, extract_mcps
from hier_intent.io import read_any
from hier_intent.parallel import map_tasks

__all__ = ["data_files", "file_partition", "file_config", "probe_files", "concat_partitions", "learn_from_files"]

_GLOB_CHARS = set("*?[")


def data_files(spec) -> list[Path] | None:
    """The parquet files ``spec`` names, sorted; None when it is one data set for :func:`hier_intent.io.read_any`.

    A glob (``*``, ``?``, ``[``) or a directory holding ``*.parquet`` files that is not a simulated
    directory (no ``reports.parquet``) names many files.

    Raises
    ------
    ValueError
        A glob that matches no parquet file.
    """
    text = str(spec)
    if _GLOB_CHARS & set(text):
        files = sorted(Path(p) for p in glob.glob(text, recursive=True) if p.endswith(".parquet"))
        if not files:
            raise ValueError(f"--data {text}: no .parquet file matches")
        return files
    path = Path(text)
    if path.is_dir() and not (path / "reports.parquet").exists():
        files = sorted(path.glob("*.parquet"))
        return files or None
    return None


def _first_and_last(reports: pd.DataFrame) -> pd.DataFrame:
    """The first and the last report of every flight (one row if a flight has one report)."""
    r = reports.sort_values(["flight_id", "t"], kind="stable")
    g = r.groupby("flight_id", sort=False)
    ends = pd.concat([g.head(1), g.tail(1)]).sort_values(["flight_id", "t"], kind="stable")
    return ends[~ends.index.duplicated()].reset_index(drop=True)


def file_config(task):
    """``(path, airport or None)`` → (airport name or None, estimator configuration) of the file's reports (a task)."""
    path, airport = task
    reports, _truth, name = read_any(path, airport)
    if len(reports) == 0:
        raise ValueError(f"{path}: no reports")
    return name, estimator_config_for(reports)


def probe_files(files, airport: str | None = None):
    """The airport (``airport``, else the one the first file names; None if neither) and the
    estimator configuration of the first file (step 1 of the module docstring; one task)."""
    return map_tasks(file_config, [(str(Path(files[0])), airport)], 1)[0]


def file_partition(task):
    """One file's share of the learning (a task run where the file is read).

    Parameters
    ----------
    task : tuple
        ``(path, airport, config, rules, warmup_s)``: the file, the airport (name or Airport),
        the EstimatorConfig, GoalEventRules and warm-up (s) of the extraction.

    Returns
    -------
    table : MCPTable
    ends : DataFrame
        First and last report of every flight.
    n_reports : int
    """
    path, airport, config, rules, warmup_s = task
    reports, _truth, _ap = read_any(path, airport if isinstance(airport, str) else airport.name)
    if len(reports) == 0:
        raise ValueError(f"{path}: no reports")
    table = extract_mcps(reports, airport, config=config, n_jobs=1, rules=rules, warmup_s=warmup_s)
    return table, _first_and_last(reports), int(len(reports))


def concat_partitions(parts, files) -> tuple[MCPTable, pd.DataFrame]:
    """The MCP tables and track ends of :func:`file_partition`, concatenated in file order.

    Raises
    ------
    ValueError
        A flight id in two files (named).
    """
    seen: dict[str, Path] = {}
    for (table, _ends, _n), f in zip(parts, files):
        for fid in table.flights["flight_id"].astype(str):
            if fid in seen:
                raise ValueError(f"flight {fid} is in two files: {seen[fid]} and {f}")
            seen[fid] = f
    first = parts[0][0]
    frame = pd.concat([p[0].frame for p in parts], ignore_index=True)
    flights = pd.concat([p[0].flights for p in parts], ignore_index=True)
    ends = pd.concat([p[1] for p in parts], ignore_index=True)
    return MCPTable(frame, flights, first.airport, dict(first.config)), ends


def learn_from_files(learner, files, description: str | None = None, n_jobs: int | None = 1):
    """Fit ``learner`` (a NavigationModelLearner) on the reports of many parquet files (module docstring).

    Parameters
    ----------
    learner : NavigationModelLearner
        Its ``estimator_config``, when None, is set to the first file's (``set_params``).
    files : list of path
        Canonical reports parquet files of one airport; one task per file.
    description : str, optional
        ``data_summary["source"]`` (default: the number of files).
    n_jobs : int or None
        Local processes (ignored inside a Dask :func:`hier_intent.parallel.scheduler` block).

    Returns
    -------
    learner
        Fitted; ``learner.n_reports_`` holds the number of reports read.
    """
    files = [Path(f) for f in files]
    if not files:
        raise ValueError("no data files")
    if learner.behavior_filter == "self-training":
        raise ValueError("behavior_filter='self-training' classifies every report: it needs one reports table")
    ap = load_airport(learner.airport) if isinstance(learner.airport, str) else learner.airport
    if learner.estimator_config is None:
        learner.set_params(estimator_config=probe_files(files, ap.name)[1])
    tasks = [(str(f), ap, learner.estimator_config, learner.goal_rules, learner.warmup_s) for f in files]
    parts = map_tasks(file_partition, tasks, n_jobs)
    table, ends = concat_partitions(parts, files)
    learner.fit(table, description=description or f"{len(files)} parquet files", track_ends=ends)
    learner.n_reports_ = int(sum(p[2] for p in parts))
    return learner
