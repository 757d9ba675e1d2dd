"""Every script in benchmarks/ runs at its smallest size and writes the JSON keys docs/interfaces.md lists.

A script is run as ``python benchmarks/NAME.py --smoke --json PATH`` (``--quick`` if it has no
``--smoke``) in a subprocess, as a user runs it. It must exit 0, print something, warn nothing on
stderr, and write strict JSON (no ``NaN`` / ``Infinity`` literal) that has the keys of
docs/interfaces.md "Benchmarks" with finite numbers below them. The runs are far too small
for their figures to mean anything: the figures of the real runs are in docs/; the deterministic
comparisons with the peers (filterpy, hmmlearn) are unit tests (tests/test_imm.py,
tests/test_baum_welch.py, tests/test_benchmarks_estimation.py). A new script is picked up by the
glob and fails here until its keys are listed in :data:`KEYS`.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))

_MD = ("mode_detection",)
_SS = _MD + ("steady_state_false_positive_rate",)
_FF = ("filtered", "smoothed")

#: Per script, the JSON paths (tuples of keys) that must hold a finite number, or a dict whose every
#: leaf is one. docs/interfaces.md "Benchmarks" (``dbn_exact.py`` has no row there: its headline keys).
KEYS = {
    "mode_detection": [
        _MD + ("turn_detection_probability",), _MD + ("turn_false_detection_rate",),
        _MD + ("climb_detection_probability",), _MD + ("climb_false_detection_rate",),
        _SS + ("cusum_horizontal",), _SS + ("cusum_vertical",), _SS + ("argmax_horizontal",),
        _SS + ("argmax_vertical",), _MD + ("turn_start_time_error_s", "3.0"),
        ("imm", "horizontal_position_sd_m"), ("imm", "nees_fraction_inside_95")],
    "imm_throughput": [("filterpy_ratio", "1"), ("filterpy_ratio", "1000")]
    + [("full_estimator_updates_per_s", n) for n in ("1", "100", "1000", "10000")],
    "baum_welch": [("speedup_vs_hmmlearn",), ("max_rel_loglik_diff_vs_hmmlearn",), ("pyro_map_rel_loglik_diff",)],
    "intent_throughput": [("updates_per_s", n) for n in ("1", "100", "1000")] + [("stage_share",)],
    "mcp_smoothing": [(k, f) for k in ("position_rmse_m", "change_time_error_s", "prediction_rmse_m_200s")
                      for f in _FF],
    "dbn_exact": [("tiny_max_abs_exact_vs_enumeration",), ("tiny_max_abs_exact_vs_brute_force",),
                  ("model_max_abs_exact_vs_enumeration",), ("exact_one_flight_us_per_event",),
                  ("simulated_operations", "mean_p_complying"), ("sampled_complying", "mean_p_complying")],
    "live_latency": [(k, q, n) for k in ("latency_ms", "batched_latency_ms", "decode_only_latency_ms",
                                         "cpu_clock_latency_ms", "cpu_clock_batched_latency_ms")
                     for q in ("p50", "p99") for n in ("1", "100", "1000")]
    + [("reports_per_update",), ("target_p99_ms",), ("max_sustainable_reports_per_s",)]
    + [("throughput_reports_per_s", c) for c in ("10", "100", "1000")],
    "scale_out": [("wall_s", n) for n in ("in_process", "1", "2")]
    + [("speedup_2_vs_1",), ("results_equal",), ("task_overhead_ms", "local_pool"), ("task_overhead_ms", "dask"),
       ("estep_core_s_per_million_observations",), ("worker_peak_rss_mb",)]
    + [("per_million_reports", k) for k in ("extraction_core_s", "learning_core_s", "parquet_bytes", "memory_bytes")],
    "context_prior_fit": [("same_flights", "navigation_fit_s"), ("same_flights", "ratio_with_over_without")]
    + [("recovery", m, k) for m in ("map", "svi") for k in ("fit_s", "w_rms_error", "mean_tv_to_truth")]
    + [("recovery", "svi_over_map_time",)],
}

#: Peers a script compares with (not installed: the script cannot run; ``pip install -e '.[bench]'``).
NEEDS = {"imm_throughput": ("filterpy",), "baum_welch": ("hmmlearn",)}

#: Scripts that must exist (a renamed or deleted one would otherwise drop out of the glob silently).
EXPECTED = ("mode_detection", "imm_throughput", "baum_welch", "intent_throughput", "mcp_smoothing", "dbn_exact",
            "live_latency", "scale_out")


def smallest_size(script: Path) -> str:
    """``--smoke`` if the script has it, else ``--quick``."""
    return "--smoke" if "--smoke" in script.read_text() else "--quick"


def strict_json(text: str):
    """``json.loads`` that refuses the non-standard ``NaN`` / ``Infinity`` / ``-Infinity`` literals."""
    def refuse(const):
        raise ValueError(f"non-strict JSON literal {const}")

    return json.loads(text, parse_constant=refuse)


def finite_leaves(value, where: str) -> list[str]:
    """Paths below ``value`` that are not finite numbers (empty list: all are)."""
    if isinstance(value, dict):
        if not value:
            return [f"{where}: empty"]
        return [bad for k, v in value.items() for bad in finite_leaves(v, f"{where}.{k}")]
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return [] if ok else [f"{where}: {value!r}"]


def test_expected_scripts_present_and_listed():
    names = {p.stem for p in SCRIPTS}
    assert set(EXPECTED) <= names
    assert names <= set(KEYS), f"list the JSON keys of {sorted(names - set(KEYS))} in KEYS"


def test_checks_refuse_what_they_should():
    with pytest.raises(ValueError, match="NaN"):
        strict_json('{"a": NaN}')
    with pytest.raises(ValueError, match="Infinity"):
        strict_json('{"a": [-Infinity]}')
    assert strict_json('{"a": null}') == {"a": None}
    assert finite_leaves({"a": {"b": 1.0, "c": 2}}, "x") == []
    assert finite_leaves({"a": {"b": None, "c": True}, "d": {}}, "x") == ["x.a.b: None", "x.a.c: True", "x.d: empty"]


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_benchmark_script_runs_at_its_smallest_size(script, tmp_path):
    for mod in NEEDS.get(script.stem, ()):
        pytest.importorskip(mod)
    out = tmp_path / f"{script.stem}.json"
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(script.relative_to(ROOT)), smallest_size(script), "--json", str(out)]
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"{' '.join(cmd)} exited {run.returncode}:\n{run.stderr[-3000:]}"
    assert run.stdout.strip(), "the script prints its table"
    assert "Warning" not in run.stderr, run.stderr[-3000:]
    res = strict_json(out.read_text())
    missing, bad = [], []
    for path in KEYS[script.stem]:
        node = res
        for k in path:
            if not isinstance(node, dict) or k not in node:
                missing.append(".".join(path))
                break
            node = node[k]
        else:
            bad += finite_leaves(node, ".".join(path))
    assert not missing, f"missing keys: {missing}"
    assert not bad, f"not finite: {bad}"
