"""The shared plumbing: one process pool, one strict JSON writer, one command dispatcher."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hier_intent import cli
from hier_intent.jsonio import dumps, to_jsonable, write_json
from hier_intent.parallel import available_cores, map_tasks, n_workers


def _square_with_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_map_tasks_keeps_task_order_whatever_the_workers():
    tasks = list(range(23))
    serial = map_tasks(_square_with_pid, tasks, n_jobs=1)
    pooled = map_tasks(_square_with_pid, tasks, n_jobs=2)
    assert [r for r, _ in serial] == [t * t for t in tasks] == [r for r, _ in pooled]
    assert {p for _, p in serial} == {os.getpid()}
    assert os.getpid() not in {p for _, p in pooled}


def test_map_tasks_reports_each_finished_task_once():
    seen: list[int] = []
    map_tasks(abs, [-3, 1, -2], n_jobs=2, on_done=lambda i, r: seen.append(i))
    assert sorted(seen) == [0, 1, 2]


def test_n_workers_bounds():
    assert n_workers(8, 3) == 3
    assert n_workers(1, 100) == 1
    assert n_workers(None, 1000) == available_cores()
    assert n_workers(4, 0) == 1
    with pytest.raises(ValueError, match="integer"):
        n_workers(1.5, 4)


def test_worker_errors_reach_the_caller():
    with pytest.raises(TypeError):
        map_tasks(abs, ["x", "y"], n_jobs=2)


def test_strict_json_nan_is_null_and_numpy_is_plain():
    obj = {"a": np.float64("nan"), "b": [np.inf, -np.inf, 1.5], "c": np.arange(3), "d": np.bool_(True),
           "e": (np.int32(4),), 5: {"f": {2, 1}}, "g": Path("x/y")}
    text = dumps(obj)
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict constant {c}"))
    assert back == {"a": None, "b": [None, None, 1.5], "c": [0, 1, 2], "d": True, "e": [4], "5": {"f": [1, 2]},
                    "g": "x/y"}


@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
                    max_leaves=20))
def test_strict_json_round_trips_everything_but_non_finite_floats(obj):
    back = json.loads(dumps(obj))

    def same(a, b):
        if isinstance(a, float):
            return b is None if not math.isfinite(a) else a == b
        if isinstance(a, list):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        return a == b

    assert same(obj, back)
    assert to_jsonable(obj) == back


def test_write_json_is_atomic_and_leaves_no_temporary(tmp_path):
    dest = tmp_path / "m.json"
    write_json(dest, {"x": 1})
    with pytest.raises(TypeError):
        write_json(dest, {"x": object()})  # unserialisable: the earlier file survives intact
    assert json.loads(dest.read_text()) == {"x": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]


def test_commands_come_from_entry_points():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("simulate", "plot", "learn", "predict", "reproduce", "evaluate", "trajair", "compare-inference",
                 "replay", "watch"):
        assert name in sub.choices, name


def test_cli_error_is_one_line_with_status_2(tmp_path, capsys):
    status = cli.main(["plot", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert err.startswith("hier-intent plot: error: ") and "\n" not in err
