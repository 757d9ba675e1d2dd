"""The estimation benchmarks (benchmarks/mode_detection.py, benchmarks/imm_throughput.py): what is deterministic.

The Monte Carlo at the ``--smoke`` sizes (seeded: detection curves, false-alarm rates, IMM
consistency, figures) and the IMM's agreement with filterpy to 1e-8. No time is asserted here:
the speed comparisons with filterpy are measurements, printed and written by the benchmark
itself (ours and filterpy side by side); tests/test_benchmark_scripts.py runs every script.
The figures of the real runs are in docs/estimation.md; these runs are far too small to test goals.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SEED = 8128

TINY_IMM = {"single_steps": 300, "single_chunk": 100, "single_passes": 1, "fleet_aircraft": 40, "fleet_steps": 15,
            "fleet_chunks": 2, "fleet_chunk_aircraft": 3, "check_aircraft": 4, "full": {1: 15, 40: 8},
            "full_passes": 1}


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mode_detection_benchmark_keys_values_and_figures(tmp_path):
    mod = _load("mode_detection")
    out = tmp_path / "md.json"
    figs = tmp_path / "figs"
    assert mod.main(["--smoke", "--json", str(out), "--figures", str(figs), "--seed", str(SEED)]) == 0
    res = json.loads(out.read_text())
    assert res["size"] == "smoke" and res["mode_detection"]["turn_start_time_error_s"]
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
    from hier_intent.learning.experiments.mode_detection_report import format_mode_detection_table

    assert "Turn detection" in format_mode_detection_table(res)


def test_imm_throughput_benchmark_agrees_with_filterpy():
    # the estimates the benchmark times are filterpy's to 1e-8 (x, P, μ after every update); the
    # speed ratios themselves are the benchmark's output, not asserted (a shared machine)
    pytest.importorskip("filterpy")
    mod = _load("imm_throughput")
    res = mod.run_throughput(np.random.default_rng(SEED), quick=True, sizes=TINY_IMM)
    assert set(res["filterpy_ratio"]) == {"1", "40"}
    assert set(res["full_estimator_updates_per_s"]) == {"1", "40"}
    for k, n in (("1", 1 * 300), ("40", 4 * 15)):
        a = res["agreement"][k]
        assert a["ok"] and a["x_rel"] <= 1e-8 and a["P_rel"] <= 1e-8 and a["mu_abs"] <= 1e-8
        assert a["n_updates_compared"] == n
    # every timed aircraft-update of the full estimator was counted once per pass
    for k, v in res["full_estimator"].items():
        assert v["steps_timed"] == TINY_IMM["full"][int(k)] - 1 and len(v["passes"]) == 1
    mod.print_table(res)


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
