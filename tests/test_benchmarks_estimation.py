"""The estimation benchmarks (benchmarks/mode_detection.py, benchmarks/imm_throughput.py) at tiny sizes.

They must not rot: every code path runs, the JSON carries the INTERFACES.md keys, the values are sane.
The figures of the real runs are in docs/estimation.md; these runs are far too small to test goals.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from hier_intent.learning.experiments import mode_detection as sc

ROOT = Path(__file__).resolve().parents[1]
SEED = 8128

TINY_MD = {"n_runs": 12, "turn_rates": (1.0, 3.0), "climb_rates": (100, 500), "steady_runs": 1, "steady_s": 400.0,
           "steady_turn_rates": (0.0, 2.0), "steady_climb_rates": (0, 150, 300), "accel_runs": 3, "nees_runs": 3,
           "nees_s": 450.0, "terminal": True}


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mode_detection_benchmark_keys_values_and_figures(tmp_path, monkeypatch):
    mod = _load("mode_detection")
    real = sc.run_mode_detection
    monkeypatch.setattr(mod, "run_mode_detection",
                        lambda rng, quick, figures_dir: real(rng, quick, figures_dir, sizes=TINY_MD))
    out = tmp_path / "md.json"
    figs = tmp_path / "figs"
    assert mod.main(["--quick", "--json", str(out), "--figures", str(figs), "--seed", str(SEED)]) == 0
    res = json.loads(out.read_text())
    md, imm = res["mode_detection"], res["imm"]
    assert set(md["turn_detection_probability"]) == {"1.0", "3.0"}
    assert set(md["climb_detection_probability"]) == {"100", "500"}
    assert md["turn_detection_probability"]["3.0"] >= 0.8 and md["turn_detection_probability"]["1.0"] <= 0.2
    assert md["climb_detection_probability"]["500"] >= 0.8 and md["climb_detection_probability"]["100"] <= 0.2
    assert 0.0 <= md["turn_false_detection_rate"] <= 0.2 and 0.0 <= md["climb_false_detection_rate"] <= 0.2
    ss = md["steady_state_false_positive_rate"]
    assert {"cusum_horizontal", "cusum_vertical", "argmax_horizontal", "argmax_vertical"} <= set(ss)
    assert all(0.0 <= v <= 1.0 for v in ss.values())
    assert "cusum_vertical_transition_band" in ss  # 150 ft/min is in the band and reported separately
    assert ss["argmax_horizontal"] > ss["cusum_horizontal"]  # 2 °/s: argmax flips, CUSUM does not
    err = md["turn_start_time_error_s"]["3.0"]
    assert err is not None and 0.0 <= err < 5.0
    assert set(md["acceleration_time_to_false_turn_s"]) == {"0.5", "1.0", "2.0", "3.0"}
    assert imm["horizontal_position_sd_m"] == pytest.approx(12.3, abs=1.0)
    assert 0.7 <= imm["nees_fraction_inside_95"] <= 1.0
    tf = imm["terminal_flight"]
    assert tf["operation"] == "entry45+missed_approach+circuit+full_stop" and tf["duration_s"] > 300
    assert tf["east_inside_3sigma"] > 0.9 and len(tf["mcps"]) >= 4
    names = set(res["figures"])
    assert {"turn_detection.png", "steady_state_false_positives.png", "terminal_modes.png", "nees.png"} <= names
    for n in names:
        assert (figs / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Turn detection" in sc.format_mode_detection_table(res)


def test_imm_throughput_benchmark_keys_and_sane_ratios(tmp_path, monkeypatch):
    pytest.importorskip("filterpy")
    mod = _load("imm_throughput")
    tiny = {"single_steps": 300, "single_chunk": 100, "single_passes": 1, "fleet_aircraft": 40, "fleet_steps": 15,
            "fleet_chunks": 2, "fleet_chunk_aircraft": 3, "check_aircraft": 4, "full": {1: 15, 40: 8},
            "full_passes": 1}
    res = mod.run_throughput(np.random.default_rng(SEED), quick=True, sizes=tiny)
    assert set(res["filterpy_ratio"]) == {"1", "40"}
    assert set(res["full_estimator_updates_per_s"]) == {"1", "40"}
    for k in ("1", "40"):
        assert res["agreement"][k]["ok"] and res["agreement"][k]["x_rel"] <= 1e-8
        assert res["agreement"][k]["n_updates_compared"] > 0
    # loose: a shared machine; ours is ~8x filterpy for one aircraft and far more batched
    assert res["filterpy_ratio"]["1"] > 1.5
    assert res["filterpy_ratio"]["40"] > 3.0
    assert all(v > 100.0 for v in res["full_estimator_updates_per_s"].values())
    mod.print_table(res)
    # the command line writes the JSON (run_throughput swapped for the tiny run)
    real = mod.run_throughput
    monkeypatch.setattr(mod, "run_throughput", lambda rng, quick: real(rng, quick, sizes=tiny))
    out = tmp_path / "thr.json"
    assert mod.main(["--quick", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert "filterpy_ratio" in got and "full_estimator_updates_per_s" in got and got["quick"] is True


def test_agreement_check_catches_a_transposed_mode_chain():
    # the benchmark's chain is asymmetric so that a convention mistake cannot pass the 1e-8 check
    pytest.importorskip("filterpy")
    mod = _load("imm_throughput")
    pb = mod.Problem()
    rng = np.random.default_rng(SEED + 1)
    _, kin = mod.maneuvering_kinematics(rng, 2, 60)
    z = mod.position_measurements(rng, kin)
    assert mod.check_agreement(pb, z, 2)["ok"]
    imm_fp = pb.filterpy_imm(z[0, 0])
    imm_fp.M = mod.PI_BENCH.T.copy()  # filterpy given the other convention: the estimates must differ
    lm, x, P = pb.init_state(z[:1, 0])
    from hier_intent.inference.imm import C_POS, imm_step_standard
    worst = 0.0
    for k in range(1, 60):
        res = imm_step_standard(lm, x, P, pb.Pi, pb.A, pb.Q, z[:1, k], C_POS, pb.R)
        lm, x, P = res.log_mu, res.x, res.P
        imm_fp.predict()
        imm_fp.update(z[0, k])
        worst = max(worst, float(np.abs(np.exp(lm[0]) - imm_fp.mu).max()))
    assert worst > 1e-3
