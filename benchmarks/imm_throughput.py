"""IMM throughput: ours vs filterpy's ``IMMEstimator``, and the full thesis estimator (issue 3 item 6).

    python benchmarks/imm_throughput.py [--quick | --smoke] [--json PATH] [--seed S]

One core: run as a script, the BLAS/OpenMP thread variables are set to 1 before numpy is imported;
``threadpoolctl`` limits the pools during the run (also when the module is imported by a program that
loaded numpy already). Times are CPU
times of this process (``time.process_time``), so other programs on a shared machine disturb them
less than wall time (they still share caches and cores).

(a) The same two-model problem for both libraries: CV (white acceleration, q = 0.5²) and CT
    (Wiener-sequence acceleration, q = 1.0²) on [ξ, ξ̇, ξ̈, η, η̇, η̈] (:func:`hier_intent.inference.imm.horizontal_plane`),
    2-D position measurements with white noise (σ = 10 m), an *asymmetric* mode chain
    Π = [[0.95, 0.05], [0.10, 0.90]] (``Π[i, j] = p(j | i)``, filterpy's ``M[i, j]`` in
    ``IMMEstimator._compute_mixing_probabilities``: c̄ = μ M; a transposed chain would fail the
    agreement check). Tracks: 50 kt, straight legs and turns of random rate and direction.
    Before timing, the estimates (combined x, P and μ after every update) are checked against
    filterpy's to a relative 1e-8; the script stops if they differ.

    * 1 aircraft × 10,000 steps: ours :func:`hier_intent.inference.imm.imm_step_standard` (one aircraft per call,
      the batch-last step :func:`hier_intent.inference.imm.imm_cycle_bl` through its layout adapter) against ``IMMEstimator.predict(); update(z)``.
    * 1,000 aircraft × 100 steps: ours one batched ``imm_step_standard`` call per step (B = 1,000;
      also the batch-last core :func:`hier_intent.inference.imm.imm_cycle_standard_bl` with the state kept
      batch-last, and ours called once per aircraft) against one ``IMMEstimator`` per aircraft.

    Repetitions are interleaved: the run is cut into chunks (1 aircraft: 1,000 steps; 1,000
    aircraft: filterpy and ours-per-aircraft on a slice of the fleet, ours batched on the whole
    fleet), ours and filterpy are timed back to back on every chunk (alternating which goes first),
    and the reported ratio is the median over chunks of the ratio of aircraft-updates per second.
    filterpy has no batch mode: its cost per aircraft-update does not depend on the fleet size.

(b) The full thesis estimator: :class:`hier_intent.inference.estimation.FleetEstimator` (horizontal IMM with the
    correlated-noise filter, vertical IMM with the quantized-altitude filter, both CUSUMs with the
    turn gate, the argmax detector, report checks) on simulated ADS-B reports (Gauss–Markov position
    and velocity errors, Laplace altitude bias, 25 ft quantization) of maneuvering aircraft (turns
    and climbs), one ``update`` per report time for the whole fleet, at 1, 100, 1,000 and 10,000
    aircraft; the first (initialising) report is not timed; the median of 3 passes.

JSON: ``"filterpy_ratio": {"1": r, "1000": r}`` (ours / filterpy aircraft-updates per second),
``"full_estimator_updates_per_s": {"1": n, "100": n, "1000": n, "10000": n}``, and the details.
The table puts ours and filterpy side by side; the ratios are measurements of this machine at this
moment (the unit tests assert only the agreement, never a time): ``expected_min_ratio`` states the
floors the project claims (:data:`EXPECTED_MIN_RATIO`), ``meets_expected`` whether this run met them. ``--smoke``: :data:`SMOKE_SIZES`,
the same fleet sizes at a few steps each (seconds; tests/test_benchmark_scripts.py) — every code path
runs, the times mean little.
"""

from __future__ import annotations

import os
import sys

if "numpy" not in sys.modules:  # run as a script: one thread before numpy loads its BLAS
    for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS"):
        os.environ[_v] = "1"

import argparse  # noqa: E402
import gc  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from hier_intent.jsonio import write_json  # noqa: E402
from hier_intent.measurement import measure_batch  # noqa: E402
from hier_intent.model import ADSBErrorModel  # noqa: E402
from hier_intent.units import DEG, FPM, KT  # noqa: E402
from hier_intent.learning.experiments import mode_detection as sc  # noqa: E402
from hier_intent.inference.estimation import FleetEstimator  # noqa: E402
from hier_intent.inference.imm import C_POS, horizontal_plane, imm_cycle_standard_bl, imm_step_standard  # noqa: E402

#: The comparison problem's mode chain (asymmetric on purpose, see the module docstring).
PI_BENCH = np.array([[0.95, 0.05], [0.10, 0.90]])
#: White position noise of the comparison problem, m.
SIGMA_POS = 10.0
TOL = 1e-8

#: Floors of ours / filterpy that tests/test_benchmarks_estimation.py used to assert (loose for a shared
#: machine); checked and reported here, not by a unit test. docs/estimation.md: batched ~165×; one
#: aircraft ~1.2× since the fixed-order fast step (batch independence) — that floor is not met by design.
EXPECTED_MIN_RATIO = {"1": 1.5, "batched": 3.0}

#: ``--smoke`` sizes (``sizes`` of :func:`run_throughput`): the docs/interfaces.md fleet sizes, a few steps.
SMOKE_SIZES = {"single_steps": 300, "single_chunk": 100, "single_passes": 1, "fleet_aircraft": 1000,
               "fleet_steps": 6, "fleet_chunks": 2, "fleet_chunk_aircraft": 3, "check_aircraft": 4,
               "full": {1: 15, 100: 6, 1000: 4, 10000: 3}, "full_passes": 1}

_clock = time.process_time


# ------------------------------------------------------------------------------ tracks
def maneuvering_kinematics(rng, n_aircraft: int, n_steps: int, speed_kt: float = 50.0, climbs: bool = False):
    """(B, K) truth of aircraft flying straight legs and turns (and, optionally, climbs/descents).

    Legs of 10–40 s; turn legs at ±(1.5–4) °/s with probability 0.4; vertical legs of 20–60 s at
    ±(300–800) ft/min with probability 0.4 (``climbs``). Exact kinematics (:func:`hier_intent.learning.experiments.mode_detection.kinematics`).
    """
    t = np.arange(float(n_steps))
    w = np.zeros((n_aircraft, n_steps))
    vz = np.zeros((n_aircraft, n_steps))
    for i in range(n_aircraft):  # setup only, not timed
        k = 0
        while k < n_steps:
            L = int(rng.integers(10, 41))
            if rng.random() < 0.4:
                w[i, k:k + L] = rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 4.0) * DEG
            k += L
        k = 0
        while climbs and k < n_steps:
            L = int(rng.integers(20, 61))
            if rng.random() < 0.4:
                vz[i, k:k + L] = rng.choice([-1.0, 1.0]) * rng.uniform(300.0, 800.0) * FPM
            k += L
    kin = sc.kinematics(t, np.full(n_aircraft, speed_kt * KT), rng.uniform(0, 2 * np.pi, n_aircraft), w,
                        np.zeros_like(w), vz, alt0=600.0)
    return t, kin


def position_measurements(rng, kin):
    """(B, K, 2) white-noise position measurements of the comparison problem."""
    z = np.stack([kin["east"], kin["north"]], axis=-1)
    return z + rng.normal(0.0, SIGMA_POS, z.shape)


# ------------------------------------------------------------------------------ (a) vs filterpy
class Problem:
    """The comparison problem's matrices and the initial IMM state from the first measurement."""

    def __init__(self):
        self.pm = horizontal_plane(P=PI_BENCH)
        self.A, self.Q = self.pm.transition(1.0)
        self.Pi = self.pm.chain.P
        self.R = np.full(2, SIGMA_POS ** 2)
        self.mu0 = self.pm.chain.stationary()

    def init_state(self, z0):
        """log μ (B, 2), x (B, 2, 6), P (B, 2, 6, 6) from first measurements z0 (B, 2)."""
        B = z0.shape[0]
        x = np.zeros((B, 2, 6))
        x[:, :, 0] = z0[:, None, 0]
        x[:, :, 3] = z0[:, None, 1]
        P = np.tile(np.diag([SIGMA_POS ** 2, 50.0 ** 2, 1.0, SIGMA_POS ** 2, 50.0 ** 2, 1.0]), (B, 2, 1, 1))
        return np.tile(np.log(self.mu0), (B, 1)), x, P

    def filterpy_imm(self, z0):
        """One ``filterpy.kalman.IMMEstimator`` initialised like :meth:`init_state`."""
        from filterpy.kalman import IMMEstimator, KalmanFilter

        _, x, P = self.init_state(z0[None])
        fs = []
        for j in range(2):
            f = KalmanFilter(dim_x=6, dim_z=2)
            f.F, f.Q, f.H = self.A[j].copy(), self.Q[j].copy(), C_POS.copy()
            f.R = np.diag(self.R)
            f.x, f.P = x[0, j][:, None].copy(), P[0, j].copy()
            fs.append(f)
        return IMMEstimator(fs, self.mu0.copy(), self.Pi.copy())


def _ours_steps(pb, state, z, k0, k1):
    """imm_step_standard over steps k0..k1−1 for the batch of ``z (B, K, 2)``; returns the new state."""
    lm, x, P = state
    A, Q, Pi, R = pb.A, pb.Q, pb.Pi, pb.R
    for k in range(k0, k1):
        res = imm_step_standard(lm, x, P, Pi, A, Q, z[:, k], C_POS, R)
        lm, x, P = res.log_mu, res.x, res.P
    return lm, x, P


def _ours_core_steps(pb, state_bl, zbl, k0, k1):
    """The batch-last core over steps k0..k1−1 (state and measurements batch-last)."""
    lm, x, P = state_bl
    idx = np.array([0, 3])
    for k in range(k0, k1):
        res = imm_cycle_standard_bl(lm, x, P, pb.Pi, pb.A, pb.Q, zbl[k], idx, pb.R)
        lm, x, P = res.log_mu, res.x, res.P
    return lm, x, P


def _filterpy_steps(imms, z, k0, k1):
    """filterpy predict + update for each IMM (aircraft i ↔ z[i]) over steps k0..k1−1."""
    for i, imm in enumerate(imms):
        zi = z[i]
        for k in range(k0, k1):
            imm.predict()
            imm.update(zi[k])


def check_agreement(pb: Problem, z, n_check: int) -> dict:
    """Run ours (batched over all of ``z``) and filterpy (the first ``n_check`` aircraft) and compare
    the combined estimates, covariances and mode probabilities after every update."""
    B, K, _ = z.shape
    state = pb.init_state(z[:, 0])
    imms = [pb.filterpy_imm(z[i, 0]) for i in range(n_check)]
    worst = {"x_abs": 0.0, "x_rel": 0.0, "P_abs": 0.0, "P_rel": 0.0, "mu_abs": 0.0}
    for k in range(1, K):
        lm, x, P = state
        res = imm_step_standard(lm, x, P, pb.Pi, pb.A, pb.Q, z[:, k], C_POS, pb.R)
        state = (res.log_mu, res.x, res.P)
        for i, imm in enumerate(imms):
            imm.predict()
            imm.update(z[i, k])
            dx = np.abs(res.x_comb[i] - imm.x.ravel())
            dP = np.abs(res.P_comb[i] - imm.P)
            worst["x_abs"] = max(worst["x_abs"], float(dx.max()))
            worst["x_rel"] = max(worst["x_rel"], float((dx / (1.0 + np.abs(imm.x.ravel()))).max()))
            worst["P_abs"] = max(worst["P_abs"], float(dP.max()))
            worst["P_rel"] = max(worst["P_rel"], float((dP / (1.0 + np.abs(imm.P))).max()))
            worst["mu_abs"] = max(worst["mu_abs"], float(np.abs(np.exp(res.log_mu[i]) - imm.mu).max()))
    worst["n_updates_compared"] = int(n_check * (K - 1))
    worst["ok"] = bool(worst["x_rel"] <= TOL and worst["P_rel"] <= TOL and worst["mu_abs"] <= TOL)
    return worst


def _timed(fn, *args):
    gc.collect()
    t0 = _clock()
    out = fn(*args)
    return _clock() - t0, out


def bench_single(pb: Problem, z, chunk: int, passes: int) -> dict:
    """1 aircraft: ours and filterpy back to back on chunks of ``chunk`` steps, ``passes`` times."""
    K = z.shape[1]
    ratios, t_ours, t_fp, n_steps = [], 0.0, 0.0, 0
    for p in range(passes):
        state = pb.init_state(z[:, 0])
        imms = [pb.filterpy_imm(z[0, 0])]
        for c, k0 in enumerate(range(1, K, chunk)):
            k1 = min(K, k0 + chunk)
            if (c + p) % 2 == 0:
                to, state = _timed(_ours_steps, pb, state, z, k0, k1)
                tf, _ = _timed(_filterpy_steps, imms, z, k0, k1)
            else:
                tf, _ = _timed(_filterpy_steps, imms, z, k0, k1)
                to, state = _timed(_ours_steps, pb, state, z, k0, k1)
            ratios.append(tf / to)
            t_ours += to
            t_fp += tf
            n_steps += k1 - k0
    return {"ratio_median_of_chunks": float(np.median(ratios)), "ratio_min": float(np.min(ratios)),
            "ratio_max": float(np.max(ratios)), "ratio_of_totals": t_fp / t_ours, "n_chunks": len(ratios),
            "ours_updates_per_s": n_steps / t_ours, "filterpy_updates_per_s": n_steps / t_fp,
            "ours_us_per_update": 1e6 * t_ours / n_steps, "filterpy_us_per_update": 1e6 * t_fp / n_steps,
            "steps": int(K - 1), "passes": passes}


def bench_fleet(pb: Problem, z, slices) -> dict:
    """1,000 aircraft: per chunk, ours batched (whole fleet, all steps), ours batch-last core, and
    filterpy / ours-per-aircraft on the chunk's slice of the fleet (``slices``: index arrays)."""
    B, K, _ = z.shape
    zbl = np.ascontiguousarray(np.moveaxis(z, 0, -1))  # (K, 2, B)
    n_chunks = len(slices)
    r_batched, r_core, r_loop = [], [], []
    tot = {"ours": 0.0, "core": 0.0, "loop": 0.0, "fp": 0.0, "n_fp": 0, "n_ours": 0}
    for c, sl in enumerate(slices):
        zs = z[sl]
        st0 = pb.init_state(z[:, 0])
        lm, x, P = st0
        st_bl = (np.ascontiguousarray(lm.T), np.ascontiguousarray(np.moveaxis(x, 0, -1)),
                 np.ascontiguousarray(np.moveaxis(P, 0, -1)))
        imms = [pb.filterpy_imm(zs[i, 0]) for i in range(len(sl))]

        def loop_ours(zs=zs):
            for i in range(zs.shape[0]):
                _ours_steps(pb, pb.init_state(zs[i:i + 1, 0]), zs[i:i + 1], 1, K)

        order = [0, 1, 2, 3] if c % 2 == 0 else [2, 3, 0, 1]
        times = {}
        for o in order:
            if o == 0:
                times["ours"], _ = _timed(_ours_steps, pb, st0, z, 1, K)
            elif o == 1:
                times["core"], _ = _timed(_ours_core_steps, pb, st_bl, zbl, 1, K)
            elif o == 2:
                times["fp"], _ = _timed(_filterpy_steps, imms, zs, 1, K)
            else:
                times["loop"], _ = _timed(loop_ours)
        n_o, n_f = B * (K - 1), len(sl) * (K - 1)
        rate_fp = n_f / times["fp"]
        r_batched.append(n_o / times["ours"] / rate_fp)
        r_core.append(n_o / times["core"] / rate_fp)
        r_loop.append(n_f / times["loop"] / rate_fp)
        for k in ("ours", "core", "loop", "fp"):
            tot[k] += times[k]
        tot["n_fp"] += n_f
        tot["n_ours"] += n_o
    return {"ratio_median_of_chunks": float(np.median(r_batched)), "ratio_min": float(np.min(r_batched)),
            "ratio_max": float(np.max(r_batched)), "core_ratio_median": float(np.median(r_core)),
            "per_aircraft_calls_ratio_median": float(np.median(r_loop)), "n_chunks": n_chunks,
            "ours_updates_per_s": tot["n_ours"] / tot["ours"], "ours_core_updates_per_s": tot["n_ours"] / tot["core"],
            "ours_per_aircraft_calls_updates_per_s": tot["n_fp"] / tot["loop"],
            "filterpy_updates_per_s": tot["n_fp"] / tot["fp"], "aircraft": int(B), "steps": int(K - 1),
            "filterpy_aircraft_updates": int(tot["n_fp"])}


# ------------------------------------------------------------------------------ (b) full estimator
def adsb_fleet(rng, n_aircraft: int, n_steps: int) -> dict:
    """(B, K) ADS-B reports of maneuvering aircraft (table 3.1 errors), for the full estimator."""
    t, kin = maneuvering_kinematics(rng, n_aircraft, n_steps, climbs=True)
    pos = np.stack([kin["east"].T, kin["north"].T, kin["alt"].T], axis=-1)
    vel = np.stack([kin["v_east"].T, kin["v_north"].T], axis=-1)
    rep = measure_batch(rng, pos, vel, ADSBErrorModel())
    return {"t": t, **{k: np.ascontiguousarray(v.T) for k, v in rep.items()}}


def bench_full_estimator(rng, sizes_steps: dict, passes: int = 3) -> dict:
    """Aircraft-updates per second of ``FleetEstimator.update`` (median of ``passes``) per fleet size."""
    out = {}
    for B, K in sizes_steps.items():
        rep = adsb_fleet(rng, B, K)
        ids = [f"ac{i:05d}" for i in range(B)]
        cols = [rep[c] for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")]
        rates, n_mcps = [], 0
        for _ in range(passes):
            est = FleetEstimator(capacity=B)
            est.update(ids, rep["t"][0], *[c[:, 0] for c in cols])  # initialisation, not timed
            gc.collect()
            n_mcps = 0
            t0 = _clock()
            for k in range(1, K):
                u = est.update(ids, rep["t"][k], *[c[:, k] for c in cols])
                n_mcps += len(u.mcps)
            dt = _clock() - t0
            rates.append(B * (K - 1) / dt)
        out[str(B)] = {"updates_per_s": float(np.median(rates)), "passes": [float(r) for r in rates],
                       "ms_per_update_call": 1e3 * B / float(np.median(rates)), "steps_timed": int(K - 1),
                       "mcps_declared_per_pass": int(n_mcps)}
    return out


# ------------------------------------------------------------------------------ driver
def run_throughput(rng: np.random.Generator, quick: bool = False, sizes=None) -> dict:
    """The whole benchmark; returns the JSON dict.

    Parameters
    ----------
    rng : numpy.random.Generator
    quick : bool
        Fewer steps and chunks (a minute or two).
    sizes : dict, optional
        Override of the sizes (tests): ``single_steps``, ``single_chunk``, ``single_passes``,
        ``fleet_aircraft``, ``fleet_steps``, ``fleet_chunks``, ``fleet_chunk_aircraft`` (None: filterpy
        on the whole fleet; else on ``fleet_chunks`` × this many aircraft), ``check_aircraft``,
        ``full`` ({B: K}), ``full_passes``.
    """
    if quick:
        cfg = {"single_steps": 3000, "single_chunk": 500, "single_passes": 1, "fleet_aircraft": 1000,
               "fleet_steps": 100, "fleet_chunks": 3, "fleet_chunk_aircraft": 40, "check_aircraft": 10,
               "full": {1: 300, 100: 100, 1000: 40, 10000: 8}, "full_passes": 3}
    else:
        cfg = {"single_steps": 10_000, "single_chunk": 1000, "single_passes": 2, "fleet_aircraft": 1000,
               "fleet_steps": 100, "fleet_chunks": 10, "fleet_chunk_aircraft": None, "check_aircraft": 50,
               "full": {1: 2000, 100: 300, 1000: 100, 10000: 30}, "full_passes": 3}
    cfg.update(sizes or {})
    pb = Problem()
    with threadpool_limits(1):
        _, kin1 = maneuvering_kinematics(rng, 1, cfg["single_steps"] + 1)
        z1 = position_measurements(rng, kin1)
        _, kinB = maneuvering_kinematics(rng, cfg["fleet_aircraft"], cfg["fleet_steps"] + 1)
        zB = position_measurements(rng, kinB)
        agree1 = check_agreement(pb, z1, 1)
        agreeB = check_agreement(pb, zB, min(cfg["check_aircraft"], zB.shape[0]))
        if not (agree1["ok"] and agreeB["ok"]):
            raise RuntimeError(f"ours and filterpy disagree (tolerance {TOL}): {agree1}, {agreeB}")
        single = bench_single(pb, z1, cfg["single_chunk"], cfg["single_passes"])
        B = zB.shape[0]
        if cfg.get("fleet_chunk_aircraft"):  # quick: filterpy on n_chunks × chunk aircraft only
            sub = np.linspace(0, B - 1, min(B, cfg["fleet_chunks"] * cfg["fleet_chunk_aircraft"])).astype(int)
        else:
            sub = np.arange(B)
        fleet = bench_fleet(pb, zB, np.array_split(sub, cfg["fleet_chunks"]))
        full = bench_full_estimator(rng, cfg["full"], cfg["full_passes"])
    return {
        "filterpy_ratio": {"1": single["ratio_median_of_chunks"], str(B): fleet["ratio_median_of_chunks"]},
        "expected_min_ratio": {"1": EXPECTED_MIN_RATIO["1"], str(B): EXPECTED_MIN_RATIO["batched"]},
        "meets_expected": {"1": single["ratio_median_of_chunks"] >= EXPECTED_MIN_RATIO["1"],
                           str(B): fleet["ratio_median_of_chunks"] >= EXPECTED_MIN_RATIO["batched"]},
        "full_estimator_updates_per_s": {k: v["updates_per_s"] for k, v in full.items()},
        "standard_imm": {"1": single, str(B): fleet},
        "agreement": {"1": agree1, str(B): agreeB, "tolerance": TOL},
        "full_estimator": full,
        "problem": {"models": "CV (q=0.5^2) / CT Wiener acceleration (q=1.0^2)", "measurement": "2-D position",
                    "sigma_pos_m": SIGMA_POS, "Pi": PI_BENCH.tolist()},
        "timer": "process CPU time", "quick": bool(quick), "sizes": {k: (v if not isinstance(v, dict) else
                                                                        {str(a): b for a, b in v.items()})
                                                                    for k, v in cfg.items()},
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine(),
                    "cpus": os.cpu_count(), "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
    }


def print_table(res: dict) -> None:
    kB = [k for k in res["standard_imm"] if k != "1"][0]
    s1, sB = res["standard_imm"]["1"], res["standard_imm"][kB]
    print("(a) two-model CV / Wiener-acceleration IMM, 2-D position (aircraft-updates per second, CPU time)")
    print(f"{'case':<34}{'ours':>14}{'filterpy':>12}{'ratio':>9}  (chunk ratios: median [min, max])")
    print(f"{'1 aircraft x ' + str(s1['steps']) + ' steps':<34}{s1['ours_updates_per_s']:>14,.0f}"
          f"{s1['filterpy_updates_per_s']:>12,.0f}{s1['ratio_median_of_chunks']:>9.1f}"
          f"  [{s1['ratio_min']:.1f}, {s1['ratio_max']:.1f}], {s1['n_chunks']} chunks")
    print(f"{str(sB['aircraft']) + ' aircraft x ' + str(sB['steps']) + ' steps, batched':<34}"
          f"{sB['ours_updates_per_s']:>14,.0f}{sB['filterpy_updates_per_s']:>12,.0f}"
          f"{sB['ratio_median_of_chunks']:>9.1f}  [{sB['ratio_min']:.1f}, {sB['ratio_max']:.1f}], "
          f"{sB['n_chunks']} chunks")
    print(f"{'  batch-last core':<34}{sB['ours_core_updates_per_s']:>14,.0f}{'':>12}{sB['core_ratio_median']:>9.1f}")
    print(f"{'  one call per aircraft':<34}{sB['ours_per_aircraft_calls_updates_per_s']:>14,.0f}{'':>12}"
          f"{sB['per_aircraft_calls_ratio_median']:>9.1f}")
    a1, aB = res["agreement"]["1"], res["agreement"][kB]
    print(f"agreement with filterpy: max |dx| {max(a1['x_abs'], aB['x_abs']):.1e} m, max |dP| "
          f"{max(a1['P_abs'], aB['P_abs']):.1e}, max |dmu| {max(a1['mu_abs'], aB['mu_abs']):.1e} "
          f"({a1['n_updates_compared'] + aB['n_updates_compared']} updates)")
    print("expected ratio floors: " + ", ".join(
        f"{k} aircraft ≥ {res['expected_min_ratio'][k]:g}: {'met' if res['meets_expected'][k] else 'NOT MET'}"
        for k in res["expected_min_ratio"]))
    print("(b) full thesis estimator (FleetEstimator: both planes, correlated + quantized filters, CUSUMs)")
    print(f"{'aircraft':>9}{'updates/s':>14}{'ms/call':>10}{'steps':>7}  passes")
    for k, v in res["full_estimator"].items():
        print(f"{k:>9}{v['updates_per_s']:>14,.0f}{v['ms_per_update_call']:>10.2f}{v['steps_timed']:>7}  "
              + ", ".join(f"{p:,.0f}" for p in v["passes"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a run of a minute or two")
    size.add_argument("--smoke", action="store_true", help="the smallest run (seconds; tests)")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument("--seed", type=int, default=2014)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = run_throughput(np.random.default_rng(a.seed), quick=a.quick or a.smoke,
                         sizes=SMOKE_SIZES if a.smoke else None)
    res["wall_time_s"] = time.perf_counter() - t0
    res["seed"] = a.seed
    res["size"] = "smoke" if a.smoke else "quick" if a.quick else "full"
    print_table(res)
    if a.json:
        write_json(a.json, res, indent=2)
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
