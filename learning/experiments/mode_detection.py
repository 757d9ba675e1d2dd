"""Monte Carlo scenarios for the estimator (thesis §3.3.6, §3.4.2; docs/thesis.md §4), batched over runs.

Truth is exact kinematics at 1 Hz (piecewise-constant turn rate, vertical speed and longitudinal
acceleration; the rate changes at the phase boundaries, no ramps), measured by
:func:`hier_intent.measurement.measure_batch` (Gauss–Markov position/velocity errors, Laplace
altitude bias, white altitude noise, 25 ft quantization). Every run gets a random initial heading
(uniform) and a random turn direction.

* :func:`turn_scenario` — CV–CT–CV at a given airspeed and turn rate (20 s phases by default);
* :func:`climb_scenario` — CH–CD–CH at a given vertical speed;
* :func:`steady_scenario` — constant turn rate, vertical speed or longitudinal acceleration for a
  long run (steady-state false positives, NEES, position s.d.);
* :func:`run` — the estimator on a scenario (:func:`hier_intent.inference.estimation.estimate_tracks`);
* metrics: :func:`maneuver_detection` (detection probability, false detections, change-time
  errors), :func:`steady_state_false_positive_rate` (CUSUM vs argmax), :func:`nees`,
  :func:`position_sd`, :func:`time_to_first_detection`;
* :func:`run_mode_detection` — the thesis's mode-estimation experiments in one call
  (:func:`simulate_mode_detection`); their figures and text table are in
  :mod:`hier_intent.learning.experiments.mode_detection_report`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats

from hier_intent.measurement import measure_batch
from hier_intent.model import ADSBErrorModel, HorizontalMode, VerticalMode, mode_from_rates
from hier_intent.units import DEG, FPM, KT

from hier_intent.inference.estimation import BatchEstimate, EstimatorConfig, estimate_tracks

__all__ = [
    "Scenario",
    "kinematics",
    "turn_scenario",
    "climb_scenario",
    "steady_scenario",
    "run",
    "maneuver_detection",
    "steady_state_false_positive_rate",
    "per_run_rates",
    "nees",
    "position_sd",
    "time_to_first_detection",
    "tuning_report",
    "detection_curves",
    "steady_state_grid",
    "acceleration_false_turns",
    "terminal_flight",
    "flight_errors",
    "run_mode_detection",
    "simulate_mode_detection",
]


@dataclass
class Scenario:
    """B simulated runs of K reports: truth and ADS-B reports, arrays (B, K), SI units.

    Attributes
    ----------
    t : (K,) s
    east, north, alt, v_east, v_north, v_up, turn_rate, speed : (B, K) truth
    reports : dict of (B, K)
        ``east_m``, ``north_m``, ``alt_m``, ``v_east_mps``, ``v_north_mps``.
    plane : str
        Plane of the maneuver (``"horizontal"``, ``"vertical"``).
    change_times : tuple of float
        True mode change times (s), e.g. (20, 40) for CV–CT–CV with 20 s phases.
    info : dict
        The scenario's parameters.
    """

    t: np.ndarray
    east: np.ndarray
    north: np.ndarray
    alt: np.ndarray
    v_east: np.ndarray
    v_north: np.ndarray
    v_up: np.ndarray
    turn_rate: np.ndarray
    speed: np.ndarray
    reports: dict
    plane: str = "horizontal"
    change_times: tuple = ()
    info: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return self.east.shape[0]

    def true_modes(self):
        """(m_h, m_v) (B, K) by the documented thresholds (:func:`hier_intent.model.mode_from_rates`)."""
        return mode_from_rates(self.turn_rate, self.v_up)


def kinematics(t, speed0, heading0, turn_rate, accel, v_up, alt0=300.0):
    """Exact integration of piecewise-constant rates on the report grid.

    Parameters
    ----------
    t : (K,) s, uniformly spaced
    speed0, heading0 : (B,) m/s, rad
    turn_rate, accel, v_up : (B, K) rad/s, m/s², m/s — the rate in force over [t_k, t_{k+1})

    Returns
    -------
    dict of (B, K) arrays: east, north, alt, v_east, v_north, speed, heading
    """
    dt = np.diff(t)
    B, K = turn_rate.shape
    w, acc, vz = turn_rate[:, :-1], accel[:, :-1], v_up[:, :-1]
    psi = heading0[:, None] + np.concatenate([np.zeros((B, 1)), np.cumsum(w * dt, axis=1)], axis=1)
    V = speed0[:, None] + np.concatenate([np.zeros((B, 1)), np.cumsum(acc * dt, axis=1)], axis=1)
    half = 0.5 * w * dt
    sinc = np.sinc(half / np.pi)  # sin(x)/x, exact arc with ψ_mid
    psi_mid = psi[:, :-1] + half
    # with acceleration the arc length is (V + a dt/2) dt (exact for a = 0 or ω = 0)
    L = (V[:, :-1] + 0.5 * acc * dt) * dt * sinc
    de = L * np.sin(psi_mid)
    dn = L * np.cos(psi_mid)
    z0 = np.zeros((B, 1))
    east = np.concatenate([z0, np.cumsum(de, axis=1)], axis=1)
    north = np.concatenate([z0, np.cumsum(dn, axis=1)], axis=1)
    alt = alt0 + np.concatenate([z0, np.cumsum(vz * dt, axis=1)], axis=1)
    return {"east": east, "north": north, "alt": alt, "v_east": V * np.sin(psi), "v_north": V * np.cos(psi),
            "speed": V, "heading": psi}


def _measure(rng, kin, model, elevation_m):
    pos = np.stack([kin["east"].T, kin["north"].T, kin["alt"].T], axis=-1)  # (K, B, 3)
    vel = np.stack([kin["v_east"].T, kin["v_north"].T], axis=-1)
    rep = measure_batch(rng, pos, vel, model, elevation_m)
    return {k: v.T.copy() for k, v in rep.items()}


def _build(rng, t, speed, turn_rate, accel, v_up, model, elevation_m, plane, change_times, info, alt0=300.0):
    B = turn_rate.shape[0]
    heading0 = rng.uniform(0.0, 2.0 * np.pi, size=B)
    kin = kinematics(t, np.full(B, float(speed)), heading0, turn_rate, accel, v_up, alt0)
    rep = _measure(rng, kin, model, elevation_m)
    return Scenario(t, kin["east"], kin["north"], kin["alt"], kin["v_east"], kin["v_north"], v_up.copy(),
                    turn_rate.copy(), kin["speed"], rep, plane, tuple(change_times), info)


def turn_scenario(rng: np.random.Generator, n_runs: int, turn_rate_deg_s: float, speed_kt: float = 50.0,
                  phase_s: float = 20.0, model: ADSBErrorModel = ADSBErrorModel(),
                  elevation_m: float = 0.0) -> Scenario:
    """CV–CT–CV runs (thesis fig. 3-12): straight, a turn at ``turn_rate_deg_s`` (random direction
    per run), straight again; each phase ``phase_s`` long; reports at t = 0, 1, …, 3 phase_s."""
    t = np.arange(0.0, 3 * phase_s + 0.5)
    sign = rng.choice([-1.0, 1.0], size=n_runs)
    in_turn = (t >= phase_s) & (t < 2 * phase_s)
    w = sign[:, None] * np.where(in_turn, turn_rate_deg_s * DEG, 0.0)[None, :]
    z = np.zeros_like(w)
    return _build(rng, t, speed_kt * KT, w, z, z, model, elevation_m, "horizontal", (phase_s, 2 * phase_s),
                  {"turn_rate_deg_s": turn_rate_deg_s, "speed_kt": speed_kt, "phase_s": phase_s})


def climb_scenario(rng: np.random.Generator, n_runs: int, vertical_speed_fpm: float, speed_kt: float = 50.0,
                   phase_s: float = 20.0, model: ADSBErrorModel = ADSBErrorModel(),
                   elevation_m: float = 0.0, climb: bool | None = None) -> Scenario:
    """CH–CD–CH runs (thesis fig. 3-16): level, climb or descent at ``vertical_speed_fpm`` (random
    sign per run unless ``climb`` is given), level; straight flight at ``speed_kt``."""
    t = np.arange(0.0, 3 * phase_s + 0.5)
    if climb is None:
        sign = rng.choice([-1.0, 1.0], size=n_runs)
    else:
        sign = np.full(n_runs, 1.0 if climb else -1.0)
    in_cd = (t >= phase_s) & (t < 2 * phase_s)
    vz = sign[:, None] * np.where(in_cd, vertical_speed_fpm * FPM, 0.0)[None, :]
    z = np.zeros_like(vz)
    return _build(rng, t, speed_kt * KT, z, z, vz, model, elevation_m, "vertical", (phase_s, 2 * phase_s),
                  {"vertical_speed_fpm": vertical_speed_fpm, "speed_kt": speed_kt, "phase_s": phase_s},
                  alt0=600.0)


def steady_scenario(rng: np.random.Generator, n_runs: int, duration_s: float, turn_rate_deg_s: float = 0.0,
                    vertical_speed_fpm: float = 0.0, speed_kt: float = 50.0, accel_kt_s: float = 0.0,
                    model: ADSBErrorModel = ADSBErrorModel(), elevation_m: float = 0.0) -> Scenario:
    """Constant turn rate / vertical speed / longitudinal acceleration for ``duration_s`` seconds
    (thesis figs. 3-9–3-11, 3-15, 3-19). Each rate may be a scalar or one value per run (n_runs,).
    With acceleration the speed grows without limit (the estimator is linear; the runs test its
    response, not flyable trajectories)."""
    t = np.arange(0.0, float(duration_s) + 0.5)
    K = len(t)
    sign = rng.choice([-1.0, 1.0], size=n_runs)
    rate = np.broadcast_to(np.asarray(turn_rate_deg_s, float), (n_runs,))
    vs = np.broadcast_to(np.asarray(vertical_speed_fpm, float), (n_runs,))
    ac = np.broadcast_to(np.asarray(accel_kt_s, float), (n_runs,))
    w = np.broadcast_to((sign * rate * DEG)[:, None], (n_runs, K)).copy()
    vz = np.broadcast_to((vs * FPM)[:, None], (n_runs, K)).copy()
    acc = np.broadcast_to((ac * KT)[:, None], (n_runs, K)).copy()
    return _build(rng, t, speed_kt * KT, w, acc, vz, model, elevation_m, "steady", (),
                  {"turn_rate_deg_s": turn_rate_deg_s, "vertical_speed_fpm": vertical_speed_fpm,
                   "speed_kt": speed_kt, "accel_kt_s": accel_kt_s, "duration_s": duration_s},
                  alt0=600.0)


def run(scenario: Scenario, config: EstimatorConfig | None = None, store_covariances: bool = True,
        position_only: bool = False) -> BatchEstimate:
    """The estimator on every run of a scenario (lockstep batch)."""
    r = scenario.reports
    ve = None if position_only else r["v_east_mps"]
    vn = None if position_only else r["v_north_mps"]
    return estimate_tracks(scenario.t, r["east_m"], r["north_m"], r["alt_m"], ve, vn, config=config,
                           store_covariances=store_covariances)


def _plane_codes(plane):
    if plane == "horizontal":
        return int(HorizontalMode.CV), int(HorizontalMode.CT)
    return int(VerticalMode.CH), int(VerticalMode.CD)


def maneuver_detection(est: BatchEstimate, scenario: Scenario, plane: str | None = None,
                       min_delay_s: float = 3.0, grace_s: float = 10.0) -> dict:
    """Detection statistics of a two-change scenario (CV–CT–CV or CH–CD–CH), CUSUM MCPs.

    With true changes at T1 (into the maneuver) and T2 (out of it), per run:

    * start detected — the first MCP into the maneuver mode declared at
      T1 + ``min_delay_s`` ≤ t_detect ≤ T2 + ``grace_s`` (the CUSUM needs at least 3 reports after a
      change, eq. 3.80, so nothing declared earlier can be caused by the maneuver);
    * end detected — after a start detection, the first MCP out of the maneuver declared at
      t_detect ≥ T2 + ``min_delay_s``;
    * false detection — every other MCP of the plane in the run (e.g. a turn declared in straight
      flight, a turn end declared while still turning).

    Change-time errors are t_change − T of the detections (t_change = k_c, eq. 3.77).

    Returns
    -------
    dict
        ``p_detect_start``, ``p_detect_end`` (fractions of runs), ``false_detection_rate`` (fraction
        of runs with at least one false MCP), ``false_per_run``, ``start_time_error_s``,
        ``start_time_abs_error_s``, ``end_time_error_s``, ``end_time_abs_error_s`` (means over the
        detections, NaN if none), ``detect_delay_s`` (mean t_detect − T1), ``n_runs``.
    """
    plane = plane or scenario.plane
    base, man = _plane_codes(plane)
    T1, T2 = scenario.change_times
    B = len(est.mcps)
    start = np.zeros(B, bool)
    end = np.zeros(B, bool)
    false = np.zeros(B, int)
    e_start, e_end, delay = [], [], []
    for i, lst in enumerate(est.mcps):
        got_start = got_end = False
        for m in lst:
            if m.plane != plane:
                continue
            if not got_start and m.new_mode == man and T1 + min_delay_s <= m.t_detect <= T2 + grace_s:
                got_start = True
                e_start.append(m.t_change - T1)
                delay.append(m.t_detect - T1)
            elif got_start and not got_end and m.new_mode == base and m.t_detect >= T2 + min_delay_s:
                got_end = True
                e_end.append(m.t_change - T2)
            else:
                false[i] += 1
        start[i], end[i] = got_start, got_end
    mean = lambda v: float(np.mean(v)) if len(v) else float("nan")  # noqa: E731
    return {"p_detect_start": float(start.mean()), "p_detect_end": float(end.mean()),
            "false_detection_rate": float(np.mean(false > 0)), "false_per_run": float(false.mean()),
            "start_time_error_s": mean(e_start), "start_time_abs_error_s": mean(np.abs(e_start)),
            "end_time_error_s": mean(e_end), "end_time_abs_error_s": mean(np.abs(e_end)),
            "detect_delay_s": mean(delay), "n_runs": B}


def steady_state_false_positive_rate(est: BatchEstimate, scenario: Scenario, plane: str,
                                     warmup_s: float = 0.0) -> dict:
    """False mode changes per report in a steady-state run (thesis fig. 3-19), CUSUM vs argmax.

    The true mode is constant (by :func:`hier_intent.model.mode_from_rates`); every declared change
    counts as false, except a first change into the true mode (a detector starting in the other
    mode). Reports before ``warmup_s`` are not counted.

    Returns
    -------
    dict
        ``cusum``, ``argmax`` (changes per report, pooled over runs), ``true_mode``.
    """
    m_h, m_v = scenario.true_modes()
    true = (m_h if plane == "horizontal" else m_v)[:, -1]
    if not np.all((m_h if plane == "horizontal" else m_v) == true[:, None]):
        raise ValueError("the scenario's true mode is not constant")
    per_run = per_run_rates(est, scenario, plane, warmup_s, true)
    n_rep = float(np.sum(scenario.t >= warmup_s) * len(est.mcps))
    return {"cusum": float(per_run["cusum"].sum() * np.sum(scenario.t >= warmup_s) / n_rep),
            "argmax": float(per_run["argmax"].sum() * np.sum(scenario.t >= warmup_s) / n_rep),
            "true_mode": int(np.bincount(true).argmax()), "per_run": per_run}


def per_run_rates(est: BatchEstimate, scenario: Scenario, plane: str, warmup_s: float = 0.0, true=None) -> dict:
    """Per-run false mode changes per report (see :func:`steady_state_false_positive_rate`).

    Returns
    -------
    dict of (B,) arrays ``cusum`` and ``argmax``.
    """
    if true is None:
        m_h, m_v = scenario.true_modes()
        true = (m_h if plane == "horizontal" else m_v)[:, -1]
    t = scenario.t
    n_rep = float(np.sum(t >= warmup_s))
    B = len(est.mcps)
    n_cusum = np.zeros(B)
    for i, lst in enumerate(est.mcps):
        ms = [m for m in lst if m.plane == plane]
        for j, m in enumerate(ms):
            if j == 0 and m.new_mode == true[i]:
                continue
            if m.t_detect >= warmup_s:
                n_cusum[i] += 1
    ch = est.argmax_changed_h if plane == "horizontal" else est.argmax_changed_v
    am = est.argmax_h if plane == "horizontal" else est.argmax_v
    n_am = np.zeros(B)
    for i in range(ch.shape[0]):
        k = np.flatnonzero(ch[i])
        if len(k) and am[i, k[0]] == true[i]:
            k = k[1:]
        n_am[i] = np.sum(t[k] >= warmup_s)
    return {"cusum": n_cusum / n_rep, "argmax": n_am / n_rep}


def nees(est: BatchEstimate, scenario: Scenario, start_s: float = 0.0, components=(0, 1, 3, 4),
         alpha: float = 0.05) -> dict:
    """Normalised estimation error squared of the combined horizontal estimate.

    ε = eᵀ P⁻¹ e on ``components`` (default [ξ, ξ̇, η, η̇], n = 4 degrees of freedom).

    Returns
    -------
    dict
        ``fraction_inside_single`` — share of (run, report) pairs with ε inside the two-sided
        (1 − α) χ²_n band; ``fraction_inside_mean`` — share of reports whose mean over the B runs is
        inside the χ²_{nB}/B band (Bar-Shalom's Monte Carlo test; needs B ≥ 2);
        ``mean_nees``; ``band_single``, ``band_mean``; ``nees`` (B, K').
    """
    c = list(components)
    k = scenario.t >= start_s
    if any(i in (2, 5) for i in c):
        raise ValueError("NEES components must be positions/velocities (0, 1, 3, 4)")
    nan = np.full_like(scenario.east, np.nan)  # true acceleration is not part of the test
    truth = np.stack([scenario.east, scenario.v_east, nan, scenario.north, scenario.v_north, nan], axis=-1)
    e = (est.x_h - truth)[:, k][..., c]
    P = est.P_h[:, k][..., c, :][..., c]
    L = np.linalg.cholesky(P)
    z = np.linalg.solve(L, e[..., None])[..., 0]
    eps = np.sum(z * z, axis=-1)
    n = len(c)
    B = eps.shape[0]
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n)
    out = {"fraction_inside_single": float(np.mean((eps >= lo) & (eps <= hi))), "mean_nees": float(eps.mean()),
           "band_single": (float(lo), float(hi)), "nees": eps}
    if B >= 2:
        lo2, hi2 = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n * B) / B
        m = eps.mean(axis=0)
        out.update(fraction_inside_mean=float(np.mean((m >= lo2) & (m <= hi2))), band_mean=(float(lo2), float(hi2)))
    return out


def position_sd(est: BatchEstimate, scenario: Scenario, start_s: float = 0.0) -> dict:
    """Horizontal position accuracy after ``start_s``: the filter's s.d. and the actual errors.

    Returns
    -------
    dict
        ``filter_sd_m`` (mean of sqrt(P_ξξ), sqrt(P_ηη)), ``rms_error_m`` (per axis),
        ``velocity_inside_3sigma`` (share of velocity errors within 3 filter σ),
        ``velocity_rms_error_mps``.
    """
    k = scenario.t >= start_s
    ex = est.x_h[:, k, 0] - scenario.east[:, k]
    ey = est.x_h[:, k, 3] - scenario.north[:, k]
    sx = np.sqrt(est.P_h[:, k, 0, 0])
    sy = np.sqrt(est.P_h[:, k, 3, 3])
    evx = est.x_h[:, k, 1] - scenario.v_east[:, k]
    evy = est.x_h[:, k, 4] - scenario.v_north[:, k]
    svx = np.sqrt(est.P_h[:, k, 1, 1])
    svy = np.sqrt(est.P_h[:, k, 4, 4])
    inside = np.concatenate([(np.abs(evx) <= 3 * svx).ravel(), (np.abs(evy) <= 3 * svy).ravel()])
    return {"filter_sd_m": float(np.mean(np.concatenate([sx.ravel(), sy.ravel()]))),
            "rms_error_m": float(np.sqrt(np.mean(np.concatenate([ex.ravel() ** 2, ey.ravel() ** 2])))),
            "velocity_inside_3sigma": float(inside.mean()),
            "velocity_rms_error_mps": float(np.sqrt(np.mean(np.concatenate([evx.ravel() ** 2, evy.ravel() ** 2]))))}


def time_to_first_detection(est: BatchEstimate, plane: str, new_mode: int, t0: float = 0.0) -> np.ndarray:
    """Per run, time from ``t0`` to the first MCP into ``new_mode`` (NaN if none): the thesis's
    "average time to detect" (figs. 3-9–3-11, 3-15)."""
    out = np.full(len(est.mcps), np.nan)
    for i, lst in enumerate(est.mcps):
        for m in lst:
            if m.plane == plane and m.new_mode == new_mode and m.t_detect >= t0:
                out[i] = m.t_detect - t0
                break
    return out


def tuning_report(n_runs: int = 200, seed: int = 2014, config: EstimatorConfig | None = None,
                  turn_rates=(1.0, 1.5, 1.75, 2.0, 2.25, 2.5, 3.0, 4.0), climb_rates=(100, 150, 200, 300, 500, 1000),
                  steady_turn_rates=(0.0, 0.5, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0, 5.0),
                  steady_climb_rates=(0, 50, 100, 125, 150, 175, 200, 250, 300, 400, 500, 600),
                  steady_s: float = 10_000.0) -> dict:
    """The figures behind the tuned values (docs/estimation.md "Tuning"), in one call.

    Monte Carlo at 50 kt with the thesis's ADS-B errors: CV–CT–CV and CH–CD–CH detection statistics
    (:func:`maneuver_detection`) per rate, steady-state false changes per report of CUSUM and argmax
    (:func:`steady_state_false_positive_rate`, one ``steady_s`` run per rate), horizontal position
    s.d., velocity-in-3σ share and NEES in straight flight (:func:`position_sd`, :func:`nees`), and the
    time to a false turn under constant longitudinal acceleration (:func:`acceleration_false_turns`).

    Parameters
    ----------
    n_runs : int
        Runs per rate (200 in the thesis).
    seed : int
        Seed of the :class:`numpy.random.Generator` used for every scenario.
    config : EstimatorConfig, optional

    Returns
    -------
    dict
        ``turn`` / ``climb``: {rate: maneuver_detection dict}; ``steady_turn`` / ``steady_climb``:
        {rate: {"cusum", "argmax"}}; ``position``; ``nees``; ``acceleration``: {kt/s: mean time to
        the first CV→CT (s) or None, runs from 50 kt until 200 kt}.
    """
    rng = np.random.default_rng(seed)
    out: dict = {"turn": {}, "climb": {}}
    for rate in turn_rates:
        s = turn_scenario(rng, n_runs, rate, 50.0)
        out["turn"][float(rate)] = maneuver_detection(run(s, config, store_covariances=False), s)
    for vs in climb_rates:
        s = climb_scenario(rng, n_runs, vs)
        out["climb"][float(vs)] = maneuver_detection(run(s, config, store_covariances=False), s)
    tr = np.asarray(steady_turn_rates, float)
    s = steady_scenario(rng, len(tr), steady_s, turn_rate_deg_s=tr)
    h = per_run_rates(run(s, config, store_covariances=False), s, "horizontal", 60.0)
    out["steady_turn"] = {float(r): {"cusum": float(h["cusum"][i]), "argmax": float(h["argmax"][i])}
                          for i, r in enumerate(tr)}
    cr = np.asarray(steady_climb_rates, float)
    s = steady_scenario(rng, len(cr), steady_s, vertical_speed_fpm=cr)
    v = per_run_rates(run(s, config, store_covariances=False), s, "vertical", 60.0)
    out["steady_climb"] = {float(r): {"cusum": float(v["cusum"][i]), "argmax": float(v["argmax"][i])}
                           for i, r in enumerate(cr)}
    s = steady_scenario(rng, min(n_runs, 50), 1500.0)
    est = run(s, config)
    out["position"] = position_sd(est, s, start_s=300.0)
    ne = nees(est, s, start_s=300.0)
    out["nees"] = {k: v for k, v in ne.items() if k != "nees"}
    acc = acceleration_false_turns(rng, 20, (0.5, 1.0, 2.0), config)
    out["acceleration"] = {float(k): v["gate"]["mean_time_s"] for k, v in acc.items()}
    return out


# ====================================================================== the thesis's experiments (§3.3.6, §3.4.2)
#: Turn rates of the CV–CT–CV Monte Carlo (°/s), thesis figs. 3-13/3-14 span 0.5–6.
MC_TURN_RATES = (0.5, 1.0, 1.5, 1.75, 2.0, 2.25, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0)
#: Vertical speeds of the CH–CD–CH Monte Carlo (ft/min), figs. 3-17/3-18 span 50–1,000.
MC_CLIMB_RATES = (50, 100, 150, 200, 250, 300, 400, 500, 600, 800, 1000)
#: Constant turn rates of the steady-state runs (°/s), fig. 3-19 left (level, 50 kt, constant airspeed).
STEADY_TURN_RATES = (0.0, 0.5, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 3.0, 3.5, 4.0, 5.0)
#: Constant vertical speeds of the steady-state runs (ft/min), fig. 3-19 right (straight, 50 kt).
STEADY_CLIMB_RATES = (0, 50, 100, 125, 150, 175, 200, 250, 300, 400, 500, 600)
#: The vertical transition band (open interval, ft/min): steady climbs faster than the slowest the design
#: goals say are "rarely" detected (thesis: below 150 ft/min rarely; we take the 100 ft/min grid point)
#: and slower than the CD definition (> 200 ft/min, :func:`hier_intent.model.mode_from_rates`). There the
#: IMM's μ_CD sits near λ and, with λ_CH + λ_CD = 1.1 > 1 (table 3.2), neither CUSUM mode is stable.
VERTICAL_TRANSITION_BAND_FPM = (100.0, 200.0)
#: Longitudinal accelerations of the false-turn runs (kt/s), fig. 3-11 spans 0–3.
ACCELERATIONS_KT_S = (0.5, 1.0, 2.0, 3.0)
#: The terminal flight of figs. 3-20–3-22: 45° entry to the left downwind, missed approach, pattern, full stop.
TERMINAL_SEQUENCE = ("entry45", "missed_approach", "circuit", "full_stop")


def _rate_key(v: float) -> str:
    """JSON key of a rate: 1.0 → "1.0", 1.75 → "1.75" (turns); integers for ft/min (:func:`_fpm_key`)."""
    return str(float(v))


def _fpm_key(v: float) -> str:
    return str(int(round(float(v))))


def _fifty_percent_point(rates, p) -> float | None:
    """First rate where the detection probability curve crosses 0.5 (linear interpolation)."""
    r, p = np.asarray(rates, float), np.asarray(p, float)
    for i in range(1, len(r)):
        if p[i - 1] < 0.5 <= p[i]:
            return float(r[i - 1] + (0.5 - p[i - 1]) * (r[i] - r[i - 1]) / (p[i] - p[i - 1]))
    return None


def _nan_none(v):
    v = float(v)
    return v if np.isfinite(v) else None


def detection_curves(rng: np.random.Generator, kind: str, rates, n_runs: int, speed_kt: float = 50.0,
                     config: EstimatorConfig | None = None) -> dict:
    """:func:`maneuver_detection` per rate of CV–CT–CV (``kind="turn"``, °/s) or CH–CD–CH (``"climb"``,
    ft/min) runs, 20 s phases. Returns {key: dict} with NaN replaced by None."""
    out = {}
    for rate in rates:
        if kind == "turn":
            s = turn_scenario(rng, n_runs, rate, speed_kt)
            key = _rate_key(rate)
        else:
            s = climb_scenario(rng, n_runs, rate, speed_kt)
            key = _fpm_key(rate)
        d = maneuver_detection(run(s, config, store_covariances=False), s)
        out[key] = {k: (_nan_none(v) if isinstance(v, float) else v) for k, v in d.items()}
    return out


def steady_state_grid(rng: np.random.Generator, n_runs: int, duration_s: float, turn_rates=STEADY_TURN_RATES,
                      climb_rates=STEADY_CLIMB_RATES, config: EstimatorConfig | None = None,
                      warmup_s: float = 60.0) -> dict:
    """Steady-state false mode changes per report of CUSUM and argmax (thesis fig. 3-19), 50 kt.

    ``n_runs`` runs of ``duration_s`` per rate: level flight at each constant turn rate (horizontal plane
    scored) and straight flight at each constant vertical speed (vertical plane scored), constant airspeed
    throughout, all in one batch. Also the level / straight flight rates pooled over every run without
    motion in that plane (vertical plane over all level runs, horizontal over all straight runs).
    """
    tr = np.asarray(turn_rates, float)
    cr = np.asarray(climb_rates, float)
    w = np.concatenate([np.repeat(tr, n_runs), np.zeros(len(cr) * n_runs)])
    vs = np.concatenate([np.zeros(len(tr) * n_runs), np.repeat(cr, n_runs)])
    s = steady_scenario(rng, len(w), duration_s, turn_rate_deg_s=w, vertical_speed_fpm=vs)
    est = run(s, config, store_covariances=False)
    h = per_run_rates(est, s, "horizontal", warmup_s)
    v = per_run_rates(est, s, "vertical", warmup_s)
    nt = len(tr) * n_runs
    turn = {_rate_key(r): {"cusum": float(h["cusum"][i * n_runs:(i + 1) * n_runs].mean()),
                           "argmax": float(h["argmax"][i * n_runs:(i + 1) * n_runs].mean())}
            for i, r in enumerate(tr)}
    climb = {_fpm_key(r): {"cusum": float(v["cusum"][nt + i * n_runs:nt + (i + 1) * n_runs].mean()),
                           "argmax": float(v["argmax"][nt + i * n_runs:nt + (i + 1) * n_runs].mean())}
             for i, r in enumerate(cr)}
    level = {"cusum_horizontal": float(h["cusum"][nt:].mean()), "argmax_horizontal": float(h["argmax"][nt:].mean()),
             "cusum_vertical": float(v["cusum"][:nt].mean()), "argmax_vertical": float(v["argmax"][:nt].mean()),
             "straight_runs": int(len(w) - nt), "level_runs": int(nt)}
    return {"turn": turn, "climb": climb, "level_flight": level, "runs_per_rate": int(n_runs),
            "duration_s": float(duration_s), "warmup_s": float(warmup_s)}


def acceleration_false_turns(rng: np.random.Generator, n_runs: int, accels=ACCELERATIONS_KT_S,
                             config: EstimatorConfig | None = None, speed_kt: float = 50.0,
                             max_speed_kt: float = 200.0, max_duration_s: float = 300.0) -> dict:
    """Time until a false turn (first CV→CT MCP) under constant longitudinal acceleration (fig. 3-11).

    Level straight flight from ``speed_kt`` accelerating at each rate (kt/s) until ``max_speed_kt`` (the
    general-aviation speed range; faster speeds would trip the estimator's jump test), at most
    ``max_duration_s``. Run with the configuration and, for comparison, without the turn gate.

    Returns
    -------
    dict
        Per rate: ``duration_s``; for ``"gate"`` and ``"no_gate"``: ``fraction_with_false_turn``,
        ``min_time_s`` / ``median_time_s`` / ``mean_time_s`` to the first false turn (None if none),
        ``fraction_within_25_s``.
    """
    cfg = config if config is not None else EstimatorConfig.thesis()
    out = {}
    for acc in accels:
        dur = float(min(max_duration_s, (max_speed_kt - speed_kt) / acc))
        s = steady_scenario(rng, n_runs, dur, speed_kt=speed_kt, accel_kt_s=acc)
        row = {"duration_s": dur}
        for name, c in (("gate", cfg), ("no_gate", replace(cfg, min_turn_rate_rad_s=None))):
            tt = time_to_first_detection(run(s, c, store_covariances=False), "horizontal", int(HorizontalMode.CT))
            got = np.isfinite(tt)
            row[name] = {"fraction_with_false_turn": float(got.mean()),
                         "min_time_s": float(np.min(tt[got])) if got.any() else None,
                         "median_time_s": float(np.median(tt[got])) if got.any() else None,
                         "mean_time_s": float(np.mean(tt[got])) if got.any() else None,
                         "fraction_within_25_s": float(np.mean(got & (tt <= 25.0)))}
        out[_rate_key(acc)] = row
    return out


def terminal_flight(rng: np.random.Generator, airport: str = "thesis", sequence=TERMINAL_SEQUENCE,
                    error_model: ADSBErrorModel | None = None):
    """One simulated terminal flight (thesis fig. 3-20) and its ADS-B reports.

    Default error model: table 3.1 without the per-flight altitude bias (the thesis's figs. 3-21/3-22
    leave it out: "no information about this error is contained in the measurements").

    Returns
    -------
    (TrueTrajectory, DataFrame of reports, Airport)
    """
    from hier_intent.airports import load_airport
    from hier_intent.measurement import simulate_reports
    from hier_intent.simulator.core import simulate_operations

    ap = load_airport(airport)
    model = replace(ADSBErrorModel(), altitude_bias_scale_m=0.0) if error_model is None else error_model
    tr = simulate_operations(ap, 1, rng, sequences=[tuple(sequence)], id_prefix="terminal")[0]
    rep = simulate_reports([tr], rng, model, elevation_m=0.0)
    return tr, rep, ap


def flight_errors(est, truth) -> dict:
    """Estimation errors of one flight against its truth, with the filter's 1σ (figs. 3-5, 3-7, 3-21).

    Returns
    -------
    dict
        ``t``; per quantity (``east``, ``north``, ``v_east``, ``v_north``, ``alt``, ``v_up``): ``err``,
        ``sd`` arrays (K,) and ``inside_1sigma``, ``inside_3sigma`` (fractions), ``rms``; ``nees`` (K,)
        on [ξ, ξ̇, η, η̇] and ``nees_fraction_inside_95`` (χ²₄ band).
    """
    ok = np.isin(est.status, [0, 1, 2, 3, 4])
    out = {"t": est.t[ok]}
    spec = {"east": ("h", 0, truth.east), "north": ("h", 3, truth.north), "v_east": ("h", 1, truth.v_east),
            "v_north": ("h", 4, truth.v_north), "alt": ("v", 0, truth.alt), "v_up": ("v", 1, truth.v_up)}
    for name, (plane, i, tv) in spec.items():
        x = est.x_h if plane == "h" else est.x_v
        P = est.P_h if plane == "h" else est.P_v
        err = (x[:, i] - np.asarray(tv, float))[ok]
        sd = np.sqrt(P[:, i, i])[ok]
        out[name] = {"err": err, "sd": sd, "inside_1sigma": float(np.mean(np.abs(err) <= sd)),
                     "inside_3sigma": float(np.mean(np.abs(err) <= 3 * sd)), "rms": float(np.sqrt(np.mean(err ** 2)))}
    c = [0, 1, 3, 4]
    e = np.stack([out[n]["err"] for n in ("east", "v_east", "north", "v_north")], -1)
    Pc = est.P_h[ok][:, c][:, :, c]
    z = np.linalg.solve(np.linalg.cholesky(Pc), e[..., None])[..., 0]
    eps = np.sum(z * z, -1)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 4)
    out["nees"] = eps
    out["nees_fraction_inside_95"] = float(np.mean((eps >= lo) & (eps <= hi)))
    return out


def run_mode_detection(rng: np.random.Generator, quick: bool = False, figures_dir=None,
                       config: EstimatorConfig | None = None, sizes: dict | None = None) -> dict:
    """The thesis's mode-estimation experiments (§3.3.6, §3.4.2; docs/thesis.md §4) in one call.

    Monte Carlo with the thesis's ADS-B errors (table 3.1: Gauss–Markov position/velocity errors at the
    NACp 9 / NACv 2 limits, Laplace altitude bias, 25 ft quantization):

    * turn detection vs turn rate (CV–CT–CV, 20 s phases) at 50 and 100 kt (figs. 3-13, 3-14): start and
      end detection probability, false detection rate, change-time errors (on detected runs: the mean of
      t_change − T over the runs whose start / end was detected, :func:`maneuver_detection`), time to detect;
    * climb/descent detection vs vertical speed (CH–CD–CH, figs. 3-17, 3-18);
    * steady-state false positive rate of CUSUM vs argmax (:func:`steady_state_grid`, fig. 3-19);
    * time until a false turn under longitudinal acceleration, with and without the turn gate (fig. 3-11);
    * horizontal position s.d., velocity errors inside 3σ and NEES in steady straight flight (figs. 3-5, 3-7);
    * the IMM's errors with 1σ/3σ bounds and the MCPs on a simulated terminal flight (figs. 3-20–3-22).

    Parameters
    ----------
    rng : numpy.random.Generator
    quick : bool
        Fewer runs (50 per rate instead of 200; 2 × 3,000 s steady runs per rate instead of 4 × 10,000 s).
    figures_dir : str or Path, optional
        Also draw the figures and write them there as PNG
        (:func:`hier_intent.learning.experiments.mode_detection_report.mode_detection_figures`);
        their names are ``res["figures"]``.
    config : EstimatorConfig, optional
    sizes : dict, optional
        Overrides (tests): ``n_runs``, ``turn_rates``, ``climb_rates``, ``steady_runs``, ``steady_s``,
        ``steady_turn_rates``, ``steady_climb_rates``, ``accel_runs``, ``nees_runs``, ``nees_s``,
        ``terminal`` (bool).

    Returns
    -------
    dict
        ``mode_detection`` and ``imm`` (docs/interfaces.md keys, plus details) and ``details`` (every curve).
    """
    res, traces = simulate_mode_detection(rng, quick=quick, config=config, sizes=sizes)
    if figures_dir is not None:
        from .mode_detection_report import mode_detection_figures, save_figures

        res["figures"] = save_figures(mode_detection_figures(res, traces), figures_dir)
    return res



def simulate_mode_detection(rng: np.random.Generator, quick: bool = False, config: EstimatorConfig | None = None,
                            sizes: dict | None = None) -> tuple[dict, dict]:
    """The Monte Carlo of :func:`run_mode_detection` without figures: (result, traces).

    ``traces`` holds what only the figures need: ``nees_trace`` (runs, K) NEES of the straight
    runs from ``scored_from_s``, ``nees_t`` (K,) s, and ``terminal`` (the terminal flight's truth,
    estimate, errors and airport; None without one). Draws from ``rng`` in a fixed order.
    """
    sz = {"n_runs": 50 if quick else 200, "turn_rates": MC_TURN_RATES, "climb_rates": MC_CLIMB_RATES,
          "steady_runs": 2 if quick else 4, "steady_s": 3000.0 if quick else 10_000.0,
          "steady_turn_rates": STEADY_TURN_RATES, "steady_climb_rates": STEADY_CLIMB_RATES,
          "accel_runs": 20 if quick else 100, "nees_runs": 20 if quick else 50, "nees_s": 900.0 if quick else 1500.0,
          "terminal": True}
    sz.update(sizes or {})
    cfg = config if config is not None else EstimatorConfig.thesis()
    turn50 = detection_curves(rng, "turn", sz["turn_rates"], sz["n_runs"], 50.0, cfg)
    turn100 = detection_curves(rng, "turn", sz["turn_rates"], sz["n_runs"], 100.0, cfg)
    climb = detection_curves(rng, "climb", sz["climb_rates"], sz["n_runs"], 50.0, cfg)
    steady = steady_state_grid(rng, sz["steady_runs"], sz["steady_s"], sz["steady_turn_rates"],
                               sz["steady_climb_rates"], cfg)
    accel = acceleration_false_turns(rng, sz["accel_runs"], config=cfg)
    s = steady_scenario(rng, sz["nees_runs"], sz["nees_s"])
    est = run(s, cfg)
    start = min(300.0, sz["nees_s"] / 3)
    pos = position_sd(est, s, start_s=start)
    ne = nees(est, s, start_s=start)
    nees_trace = ne.pop("nees")
    terminal = None
    if sz["terminal"]:
        from hier_intent.inference.estimation import estimate_track
        tr, rep, ap = terminal_flight(rng)
        te = estimate_track(rep, config=cfg)
        fe = flight_errors(te, tr)
        terminal = {"truth": tr, "estimate": te, "errors": fe, "airport": ap}
    md = _mode_detection_metrics(turn50, turn100, climb, steady, accel, sz)
    imm = _imm_metrics(pos, ne, sz, start, terminal)
    res = {"mode_detection": md, "imm": imm,
           "details": {"turn_50kt": turn50, "turn_100kt": turn100, "climb": climb, "steady_state": steady,
                       "acceleration": accel, "sizes": {k: (list(v) if isinstance(v, tuple) else v)
                                                        for k, v in sz.items()}}}
    return res, {"nees_trace": nees_trace, "nees_t": s.t[s.t >= start], "terminal": terminal}


def _mode_detection_metrics(turn50: dict, turn100: dict, climb: dict, steady: dict, accel: dict, sz: dict) -> dict:
    """The ``mode_detection`` entry (docs/interfaces.md keys, plus details and the definitions) from the curves."""
    lo_b, hi_b = VERTICAL_TRANSITION_BAND_FPM
    in_band = {k for k in steady["climb"] if lo_b < float(k) < hi_b}
    sv = {k: v for k, v in steady["climb"].items() if k not in in_band}
    band = {k: v for k, v in steady["climb"].items() if k in in_band}
    ssfp = {"cusum_horizontal": max(v["cusum"] for v in steady["turn"].values()),
            "cusum_vertical": max(v["cusum"] for v in sv.values()),
            "argmax_horizontal": max(v["argmax"] for v in steady["turn"].values()),
            "argmax_vertical": max(v["argmax"] for v in sv.values())}
    if band:
        ssfp["cusum_vertical_transition_band"] = max(v["cusum"] for v in band.values())
        ssfp["argmax_vertical_transition_band"] = max(v["argmax"] for v in band.values())
    md = {
        "turn_detection_probability": {k: v["p_detect_start"] for k, v in turn50.items()},
        "turn_false_detection_rate": max(v["false_detection_rate"] for v in turn50.values()),
        "climb_detection_probability": {k: v["p_detect_start"] for k, v in climb.items()},
        "climb_false_detection_rate": max(v["false_detection_rate"] for v in climb.values()),
        "steady_state_false_positive_rate": ssfp,
        "turn_start_time_error_s": {k: v["start_time_abs_error_s"] for k, v in turn50.items()},
        "turn_start_time_error_signed_s": {k: v["start_time_error_s"] for k, v in turn50.items()},
        "turn_end_time_error_s": {k: v["end_time_abs_error_s"] for k, v in turn50.items()},
        "turn_end_detection_probability": {k: v["p_detect_end"] for k, v in turn50.items()},
        "turn_detect_delay_s": {k: v["detect_delay_s"] for k, v in turn50.items()},
        "turn_50pct_point_deg_s": _fifty_percent_point([float(k) for k in turn50],
                                                       [v["p_detect_start"] for v in turn50.values()]),
        "turn_detection_probability_100kt": {k: v["p_detect_start"] for k, v in turn100.items()},
        "turn_false_detection_rate_100kt": max(v["false_detection_rate"] for v in turn100.values()),
        "turn_50pct_point_deg_s_100kt": _fifty_percent_point([float(k) for k in turn100],
                                                             [v["p_detect_start"] for v in turn100.values()]),
        "climb_start_time_error_s": {k: v["start_time_abs_error_s"] for k, v in climb.items()},
        "climb_end_time_error_s": {k: v["end_time_abs_error_s"] for k, v in climb.items()},
        "climb_detect_delay_s": {k: v["detect_delay_s"] for k, v in climb.items()},
        "level_flight_false_positive_rate": {k: v for k, v in steady["level_flight"].items() if "_" in k
                                             and not k.endswith("runs")},
        "acceleration_time_to_false_turn_s": {k: v["gate"]["min_time_s"] for k, v in accel.items()},
        "acceleration_false_turn_fraction": {k: v["gate"]["fraction_with_false_turn"] for k, v in accel.items()},
        "acceleration_run_duration_s": {k: v["duration_s"] for k, v in accel.items()},
        "runs_per_rate": int(sz["n_runs"]),
        "definitions": {
            "detection": "first CV->CT (CH->CD) MCP declared in [T1 + 3 s, T2 + 10 s]; end: first MCP back "
                         "declared at >= T2 + 3 s; false: every other MCP of the plane; rates = fraction of runs",
            "change_time_error": "mean |t_change - T| over the runs whose start (end) was detected "
                                 "(turn_start_time_error_signed_s: signed mean)",
            "steady_state": "10,000 s (quick: 3,000 s) runs at 50 kt, constant airspeed: level flight at a "
                            "constant turn rate 0-5 deg/s (horizontal) and straight flight at a constant "
                            "vertical speed 0-600 ft/min (vertical); false mode changes per report after 60 s "
                            "(a first change into the true mode is not counted); the keys are the maximum "
                            "over the rates (thesis fig. 3-19), the vertical one without the transition band "
                            f"{VERTICAL_TRANSITION_BAND_FPM} ft/min (reported separately); "
                            "level_flight_false_positive_rate: no motion in the plane",
            "acceleration": "level straight flight from 50 kt at constant longitudinal acceleration until "
                            "200 kt (<= 300 s); time to the first CV->CT MCP, min over runs (None: none)",
        },
    }
    return md


def _imm_metrics(pos: dict, ne: dict, sz: dict, start: float, terminal: dict | None) -> dict:
    """The ``imm`` entry: steady straight flight (position s.d., velocity inside 3σ, NEES) and the terminal flight."""
    imm = {"horizontal_position_sd_m": pos["filter_sd_m"], "nees_fraction_inside_95": ne["fraction_inside_single"],
           "horizontal_position_rms_error_m": pos["rms_error_m"],
           "velocity_inside_3sigma": pos["velocity_inside_3sigma"],
           "velocity_rms_error_mps": pos["velocity_rms_error_mps"], "mean_nees": ne["mean_nees"],
           "nees_fraction_inside_95_mean_over_runs": ne.get("fraction_inside_mean"),
           "nees_band_single": ne["band_single"], "nees_band_mean": ne.get("band_mean"),
           "steady_runs": int(sz["nees_runs"]), "steady_run_s": float(sz["nees_s"]), "scored_from_s": start}
    if terminal is not None:
        fe = terminal["errors"]
        imm["terminal_flight"] = {
            "duration_s": float(fe["t"][-1] - fe["t"][0]), "operation": terminal["truth"].operation,
            **{f"{n}_inside_1sigma": fe[n]["inside_1sigma"] for n in ("east", "north", "v_east", "v_north", "alt",
                                                                       "v_up")},
            **{f"{n}_inside_3sigma": fe[n]["inside_3sigma"] for n in ("east", "north", "v_east", "v_north", "alt",
                                                                       "v_up")},
            **{f"{n}_rms": fe[n]["rms"] for n in ("east", "north", "v_east", "v_north", "alt", "v_up")},
            "nees_fraction_inside_95": fe["nees_fraction_inside_95"],
            "mcps": [{"plane": m.plane, "kind": None if m.kind is None else m.kind.value, "t_change": m.t_change,
                      "t_detect": m.t_detect} for m in terminal["estimate"].mcps],
        }
    return imm
