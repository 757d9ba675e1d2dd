"""Hostile input to every command (issue #17): one line, exit status 2, no traceback, no data lost.

Each case runs the dispatcher in-process (``hier_intent.cli.main``) on small data (two simulated
flights cut to their first minute) and checks the exit status, that stderr holds no traceback,
that the error names the file / flag / row, and that no input was changed.
"""

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent import outputs
from hier_intent.airports import load_airport
from hier_intent.cli import main
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.io import write_dataset, write_reports
from hier_intent.outputs import OutputError, atomic_directory, atomic_path, check_output
from hier_intent.simulator.core import simulate_dataset

FIXTURE = Path(__file__).parent / "data" / "trajair_fixture"


def _digest(p: Path):
    if p.is_dir():
        return {str(q.relative_to(p)): _digest(q) for q in sorted(p.rglob("*")) if q.is_file()}
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.exists() else None


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    """Inputs of the hostile cases (a dict of paths)."""
    d = tmp_path_factory.mktemp("hostile")
    ds = simulate_dataset(load_airport("thesis"), 1, 0, np.random.default_rng(3))
    keep = ds.reports["t"] - ds.reports.groupby("flight_id")["t"].transform("min") < 60.0
    rep = ds.reports[keep].reset_index(drop=True)
    truth = ds.truth[ds.truth.set_index(["flight_id", "t"]).index.isin(rep.set_index(["flight_id", "t"]).index)]
    write_dataset(d / "sim", rep, truth.reset_index(drop=True), dict(ds.meta))
    other = truth.copy()
    other["t"] = other["t"] + 0.5  # another simulation's times
    write_dataset(d / "mixed", rep, other, dict(ds.meta))
    p = {"dir": d, "sim": d / "sim", "mixed": d / "mixed", "model": faa_pattern_model("thesis").save(d / "model.json"),
         "dataset": ds}
    p["reports"] = write_reports(rep, d / "reports.parquet", airport="thesis")
    p["dup"] = write_reports(rep.loc[rep.index.repeat(5)].reset_index(drop=True), d / "dup.parquet", airport="thesis")
    ms = rep.copy()
    ms["t"] = ms["t"] * 1000.0
    p["ms"] = write_reports(ms, d / "ms.parquet", airport="thesis")
    far = rep.copy()
    far.loc[far["flight_id"] == far["flight_id"].iloc[0], "east_m"] += 1.0e7  # 10,000 km
    p["far"] = write_reports(far, d / "far.parquet", airport="thesis")
    rep.to_parquet(d / "noairport.parquet", index=False)
    p["noairport"] = d / "noairport.parquet"
    (d / "garbage.parquet").write_bytes(np.random.default_rng(0).bytes(2000))
    p["garbage"] = d / "garbage.parquet"
    (d / "afile").write_text("x")
    p["afile"] = d / "afile"
    for name, edit in (("tj_header", lambda ls: ["frame id x y z wind_x wind_y"] + ls),
                       ("tj_cols", lambda ls: ls[:4] + [ls[4] + " 1.0"] + ls[5:]),
                       ("tj_text", lambda ls: ls[:6] + [" ".join(ls[6].split()[:3] + ["abc"] + ls[6].split()[4:])]
                        + ls[7:])):
        shutil.copytree(FIXTURE, d / name)
        f = sorted((d / name / "train").glob("*.txt"))[0]
        f.write_text("\n".join(edit(f.read_text().splitlines())) + "\n")
        p[name] = d / name
        p[name + "_file"] = f
    return p


def _run(argv, capsys):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.out, cap.err


def _one_line_error(argv, capsys, *must):
    rc, _, err = _run(argv, capsys)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[hier-intent]")]
    assert rc == 2, err
    assert len(lines) == 1 and "error:" in lines[0], err
    for m in must:
        assert m in lines[0], (m, lines[0])
    return lines[0]


# ------------------------------------------------------------------ outputs never destroy inputs
def test_outputs_never_overwrite_inputs(fx, capsys, tmp_path):
    m, rep, sim = fx["model"], fx["reports"], fx["sim"]
    before = {k: _digest(fx[k]) for k in ("model", "reports", "sim")}
    cases = [
        (["predict", "--model", m, "--data", rep, "--out", rep, "--quiet"], "is the input"),
        (["predict", "--model", m, "--data", sim, "--out", sim / "p.parquet", "--quiet"], "lies inside the input"),
        (["evaluate", "--model", m, "--data", sim, "--json", m, "--quiet"], "--json"),
        (["plot", "--data", sim, "--out", rep], "exists (pass --overwrite"),
        (["learn", "--data", rep, "--out", tmp_path / "m.json", "--figure", rep, "--quiet"], "--figure"),
        (["simulate", "--ops", "1", "--random", "0", "--seed", "1", "--out", sim, "--quiet"], "--overwrite"),
    ]
    for argv, msg in cases:
        _one_line_error(argv, capsys, msg)
    assert {k: _digest(fx[k]) for k in ("model", "reports", "sim")} == before


def test_existing_results_need_overwrite(fx, capsys, tmp_path):
    png = tmp_path / "x.png"
    png.write_bytes(b"old")
    _one_line_error(["plot", "--data", fx["sim"], "--out", png], capsys, "exists (pass --overwrite")
    assert png.read_bytes() == b"old"
    _one_line_error(["plot", "--data", fx["sim"], "--out", tmp_path / "x.parquet"], capsys, "image file")
    rc, out, _ = _run(["plot", "--data", fx["sim"], "--out", png, "--overwrite"], capsys)
    assert rc == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert [q.name for q in tmp_path.iterdir()] == ["x.png"]  # no temporary file left


def test_simulate_overwrite_replaces_the_whole_dataset(fx, tmp_path, capsys, monkeypatch):
    import hier_intent.simulator.core as core

    monkeypatch.setattr(core, "simulate_dataset", lambda *a, **k: fx["dataset"])  # the writing is under test
    d = tmp_path / "sim"
    d.mkdir()
    (d / "stale.txt").write_text("an earlier result")
    argv = ["simulate", "--ops", "1", "--random", "0", "--seed", "1", "--out", d, "--quiet"]
    _one_line_error(argv, capsys, "exists")
    assert (d / "stale.txt").exists()
    rc, _, _ = _run(argv + ["--overwrite"], capsys)
    assert rc == 0 and sorted(q.name for q in d.iterdir()) == ["meta.json", "reports.parquet", "truth.parquet"]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["sim"]


# ------------------------------------------------------------------ every OSError kind, SIGINT
def test_os_errors_are_one_line(fx, capsys, tmp_path, monkeypatch):
    m, sim = fx["model"], fx["sim"]
    _one_line_error(["predict", "--model", m, "--data", sim, "--out", sim.parent, "--quiet"], capsys, "is a directory")
    _one_line_error(["predict", "--model", m, "--data", sim, "--out", fx["afile"] / "p.parquet", "--quiet"], capsys,
                    "not a directory")
    _one_line_error(["simulate", "--ops", "1", "--random", "0", "--seed", "1", "--out", fx["afile"], "--quiet"],
                    capsys, "not a directory")
    monkeypatch.setattr(outputs.os, "access", lambda *a, **k: False)  # a read-only place (root ignores chmod)
    _one_line_error(["plot", "--data", sim, "--out", tmp_path / "ro" / "x.png"], capsys, "permission denied")
    monkeypatch.undo()

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x.png"))

    monkeypatch.setattr(outputs.os, "replace", denied)  # the write itself fails, after the computing
    err = _one_line_error(["plot", "--data", sim, "--out", tmp_path / "x.png"], capsys, "permission denied")
    assert str(tmp_path / "x.png") in err
    assert list(tmp_path.iterdir()) == []  # the temporary file is removed


def test_sigint_removes_partial_output(fx, capsys, tmp_path, monkeypatch):
    import hier_intent.io as hio
    import hier_intent.plotting as plotting
    import hier_intent.simulator.core as core

    def interrupted(directory, *a, **k):
        (Path(directory) / "reports.parquet").write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(core, "simulate_dataset", lambda *a, **k: fx["dataset"])
    monkeypatch.setattr(hio, "write_dataset", interrupted)
    rc, _, err = _run(["simulate", "--ops", "1", "--random", "0", "--seed", "1", "--out", tmp_path / "o", "--quiet"],
                      capsys)
    assert rc == 130 and "interrupted; partial output removed" in err
    assert list(tmp_path.iterdir()) == []

    def half_png(reports, airport, path=None, **k):
        Path(path).write_bytes(b"\x89PNG half")
        raise KeyboardInterrupt

    (tmp_path / "x.png").write_bytes(b"the earlier figure")
    monkeypatch.setattr(plotting, "plot_flights", half_png)
    rc, _, err = _run(["plot", "--data", fx["sim"], "--out", tmp_path / "x.png", "--overwrite"], capsys)
    assert rc == 130 and "interrupted; partial output removed" in err
    assert os.listdir(tmp_path) == ["x.png"] and (tmp_path / "x.png").read_bytes() == b"the earlier figure"


def test_option_ranges_name_the_allowed_range(fx, capsys, tmp_path):
    _one_line_error(["simulate", "--seed", "1", "--out", tmp_path / "n", "--nacp", "99"], capsys, "--nacp", "5..11")
    _one_line_error(["simulate", "--seed", "1", "--out", tmp_path / "n", "--nacv", "0"], capsys, "--nacv", "1..4")
    _one_line_error(["learn", "--data", fx["reports"], "--out", tmp_path / "m.json", "--radius-km", "0"], capsys,
                    "--radius-km")


# ------------------------------------------------------------------ readers
def test_reader_errors_name_the_file_and_line(fx, capsys, tmp_path):
    _one_line_error(["plot", "--data", fx["tj_header"], "--out", tmp_path / "x.png"], capsys,
                    f"{fx['tj_header_file']}:1:", "header line")
    _one_line_error(["plot", "--data", fx["tj_cols"], "--out", tmp_path / "x.png"], capsys,
                    f"{fx['tj_cols_file']}:5:", "8 columns, expected 7")
    _one_line_error(["plot", "--data", fx["tj_text"], "--out", tmp_path / "x.png"], capsys,
                    f"{fx['tj_text_file']}:7:", "column y")
    _one_line_error(["predict", "--model", fx["model"], "--data", fx["garbage"], "--out", tmp_path / "p.parquet"],
                    capsys, str(fx["garbage"]), "not a readable parquet")
    _one_line_error(["predict", "--model", fx["garbage"], "--data", fx["sim"], "--out", tmp_path / "p.parquet"],
                    capsys, "garbage.parquet")


# ------------------------------------------------------------------ validation is visible
def test_validation_is_reported_and_strict_refuses(fx, capsys, tmp_path):
    rc, out, err = _run(["plot", "--data", fx["dup"], "--out", tmp_path / "x.png", "--max", "1"], capsys)
    assert rc == 0
    n = len(pd.read_parquet(fx["dup"]))
    assert f"{n:,} rows in, {n // 5:,} kept; dropped duplicate_time {n - n // 5:,}" in err
    _one_line_error(["plot", "--data", fx["dup"], "--out", tmp_path / "y.png", "--strict"], capsys, "--strict",
                    f"duplicate_time {n - n // 5:,}")


def test_millisecond_timestamps_are_named(fx, capsys, tmp_path):
    _one_line_error(["predict", "--model", fx["model"], "--data", fx["ms"], "--out", tmp_path / "p.parquet"], capsys,
                    "timestamps look like milliseconds")


def test_far_flights_refused_by_learn(fx, capsys, tmp_path):
    _one_line_error(["learn", "--data", fx["far"], "--out", tmp_path / "m.json", "--quiet"], capsys,
                    "1 flights reach beyond 50 km of thesis", "up to 10,001 km")
    assert not (tmp_path / "m.json").exists()


def test_predict_asks_for_the_airport(fx, capsys, tmp_path):
    _one_line_error(["predict", "--model", fx["model"], "--data", fx["noairport"], "--out", tmp_path / "p.parquet"],
                    capsys, "pass --airport")


def test_evaluate_refuses_truth_of_other_data(fx, capsys, tmp_path):
    _one_line_error(["evaluate", "--model", fx["model"], "--data", fx["mixed"], "--json", tmp_path / "e.json",
                     "--quiet", "--n-jobs", "1"], capsys, "does not match the reports", "truth.parquet")
    assert not (tmp_path / "e.json").exists()


@pytest.mark.slow  # ~15 s: the process imports every command
def test_no_traceback_from_a_real_process(fx, tmp_path):
    """The installed entry point (a subprocess, as a user runs it) prints one line and exits 2."""
    r = subprocess.run([sys.executable, "-m", "hier_intent", "plot", "--data", str(fx["tj_header"]), "--out",
                        str(tmp_path / "x.png")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------ hier_intent.outputs
def test_check_output_rules(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "r.parquet").write_bytes(b"x")
    with pytest.raises(OutputError, match="is the input"):
        check_output(data / "r.parquet", inputs=[data / "r.parquet"])
    with pytest.raises(OutputError, match="lies inside"):
        check_output(data / "sub" / "o.parquet", inputs=[data])
    with pytest.raises(OutputError, match="contains the input"):
        check_output(tmp_path, inputs=[data / "r.parquet"], kind="dir", overwrite=True)
    with pytest.raises(OutputError, match="exists"):
        check_output(data / "r.parquet")
    assert check_output(data / "r.parquet", overwrite=True) == data / "r.parquet"
    assert check_output(tmp_path / "new" / "deeper", kind="dir") == tmp_path / "new" / "deeper"
    assert check_output(tmp_path / "empty_dir_ok", kind="dir", inputs=[None])
    with pytest.raises(ValueError, match="kind"):
        check_output(tmp_path / "x", kind="table")


def test_atomic_writers_leave_old_or_new(tmp_path):
    f = tmp_path / "a.bin"
    f.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(f) as tmp:
            tmp.write_bytes(b"ne")
            raise RuntimeError("writer failed")
    assert f.read_bytes() == b"old" and os.listdir(tmp_path) == ["a.bin"]
    d = tmp_path / "ds"
    d.mkdir()
    (d / "stale").write_text("s")
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(d) as tmp:
            (tmp / "new").write_text("n")
            raise KeyboardInterrupt
    assert sorted(os.listdir(d)) == ["stale"]
    with atomic_directory(d) as tmp:
        (tmp / "new").write_text("n")
    assert sorted(os.listdir(d)) == ["new"] and sorted(os.listdir(tmp_path)) == ["a.bin", "ds"]


# ------------------------------------------------------------------ the checks behind the commands
def test_far_flights_and_truth_match():
    from hier_intent.io import DataValidationError, check_truth_matches, far_flights

    rep = pd.DataFrame({"flight_id": ["a", "a", "b#1", "b#1"], "t": [0.0, 1.0, 5.0, 6.0],
                        "east_m": [0.0, 10.0, 60_000.0, 60_010.0], "north_m": 0.0, "alt_m": 300.0,
                        "v_east_mps": 10.0, "v_north_mps": 0.0})
    assert far_flights(rep) == (["b#1"], 60_010.0)
    assert far_flights(rep, radius_m=70_000.0) == ([], 0.0)
    truth = pd.DataFrame({"flight_id": ["a", "a", "b", "b", "b"], "t": [0.0, 1.0, 4.0, 5.0, 6.0]})
    check_truth_matches(rep, truth)  # split ids "b#1" match truth "b"
    with pytest.raises(DataValidationError, match="1 of 4 reports"):
        check_truth_matches(rep, truth.iloc[:-1])


def test_empty_diagnosis_names_the_cause():
    from hier_intent.io import validate_reports

    t = np.arange(20.0)
    base = pd.DataFrame({"flight_id": "a", "t": t, "east_m": 40.0 * t, "north_m": 0.0, "alt_m": 300.0,
                         "v_east_mps": 40.0, "v_north_mps": 0.0})
    out, rep = validate_reports(base.assign(t=1.7e12 + 1000.0 * t))
    assert len(out) == 0 and "timestamps look like milliseconds" in rep.diagnosis
    out, rep = validate_reports(base.assign(alt_m=1e6))
    assert len(out) == 0 and "most by altitude_limit" in rep.diagnosis and "milliseconds" not in rep.diagnosis
    out, rep = validate_reports(base)
    assert len(out) == 20 and rep.diagnosis == "" and rep.one_line() == "20 rows in, 20 kept"


def test_trajair_without_a_protocol_window_is_refused_and_writes_nothing(capsys, tmp_path):
    """A test split whose aircraft are never reported for 131 s: one line naming the split, and no
    output directory left behind (it used to fail with "error: path_set" after writing model.json)."""
    split = tmp_path / "short"
    shutil.copytree(FIXTURE, split)
    for f in (split / "test").glob("*.txt"):
        rows = [ln.split() for ln in f.read_text().splitlines() if ln.strip()]
        first: dict = {}
        keep = [" ".join(r) for r in rows if float(r[0]) - first.setdefault(r[1], float(r[0])) < 60.0]
        f.write_text("\n".join(keep) + "\n")
    out = tmp_path / "out"
    _one_line_error(["trajair", "--data", split, "--out", out, "--quiet"], capsys,
                    "the test split has no 131-s window")
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
