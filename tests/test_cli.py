"""The command line (docs/interfaces.md): summaries, files, and one-line errors on bad input."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from hier_intent.cli import main


def test_simulate_then_plot(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--airport", "thesis", "--ops", "3", "--random", "2", "--seed", "5",
                 "--out", str(out), "--quiet"]) == 0
    assert "simulated 5 flights" in capsys.readouterr().out
    reports = pd.read_parquet(out / "reports.parquet")
    truth = pd.read_parquet(out / "truth.parquet")
    meta = json.loads((out / "meta.json").read_text())
    assert list(reports.columns)[:7] == ["flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]
    for col in ("flight_id", "t", "east_m", "north_m", "alt_m", "mode_h", "mode_v", "behavior", "goal",
                "h_maneuver_start", "v_maneuver_start", "v_maneuver_end"):
        assert col in truth.columns
    assert set(truth["behavior"]) == {"complying", "non-complying"}
    assert meta["airport"] == "thesis" and meta["seed"] == 5
    assert len(reports) == len(truth)
    png = tmp_path / "p.png"
    assert main(["plot", "--data", str(out), "--out", str(png), "--max", "3"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_data(tmp_path):
    for d in ("a", "b"):
        assert main(["simulate", "--ops", "2", "--random", "1", "--seed", "11", "--out", str(tmp_path / d), "--quiet"]) == 0
    a = pd.read_parquet(tmp_path / "a" / "reports.parquet")
    b = pd.read_parquet(tmp_path / "b" / "reports.parquet")
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize("argv, msg", [
    (["simulate", "--airport", "NOWHERE", "--ops", "1", "--random", "0", "--seed", "1", "--out", "x"], "unknown airport"),
    (["simulate", "--ops", "0", "--random", "0", "--seed", "1", "--out", "x"], "nothing to simulate"),
    (["simulate", "--ops", "-1", "--random", "0", "--seed", "1", "--out", "x"], "non-negative"),
    (["plot", "--data", "/does/not/exist", "--out", "x.png"], "no such file"),
])
def test_bad_input_is_one_line_error(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


def test_python_dash_m_entry_point():
    r = subprocess.run([sys.executable, "-m", "hier_intent", "--version"], capture_output=True, text=True, check=True)
    assert r.stdout.startswith("hier-intent ")
