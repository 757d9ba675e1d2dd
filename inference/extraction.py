"""Mode change points and goal events of whole data sets: the observations of the navigation model.

docs/thesis.md §5 ("learning, from L training trajectories run through §3–§4") and thesis §4.5: every
track goes through the *same* estimator the online path runs (:func:`hier_intent.inference.estimation.estimate_tracks`,
IMM + CUSUM, alg. 1), and its typed mode change points (MCPs) become the observed navigation
states of that flight, in time order:

* TCP kinds (:class:`hier_intent.model.TCPKind`): CV→CT (turn start), CH→CD (climb/descent start),
  CD→CH (climb/descent end). CT→CV is *not* a TCP (thesis §4.1.1): it is counted per flight
  (``n_ct_cv``) and not listed.
* Goal events: the flight passes a goal state of the airport (:meth:`Airport.goal_states`) —
  see :class:`GoalEventRules` for the rule. They are observations of the goal states.

An MCP whose change time k_c lies within ``warmup_s`` (10 s) of the first report of a track (or of
a re-initialisation after a gap or a jump) is kept but flagged ``at_start`` (a design choice): the CUSUM
starts in the stationary mode with the vertical speed at 0 ± 1,000 ft/min, so a maneuver already
under way at the first report is declared at or a few reports after it — k_c then marks the start
of observation, not of a maneuver. (Measured: CH→CD MCPs come 7–9× more often in the first 10 s
of a track than later, on simulated and on TrajAir data.)

Parallelism: flights are sorted by length (longest first, ties in input order) and cut into
chunks of ``chunk_size`` flights; each chunk runs as one batched :func:`estimate_tracks` call
(flights in lockstep by report index). The chunks depend only on the input, never on ``n_jobs``,
so the result is identical for any number of worker processes.

Matching (:func:`label_mcps`) is thesis alg. 2: among the states of the MCP's kind, maximise
Q0(s | y_m) = ℓ_h ℓ_v, ℓ = exp(−Δ²/(2σ²)) (eqs. 5.2–5.4), computed as log Q0 so that no MCP is lost
to underflow; "none" only when the model has no state of the kind (or, for a goal event, no
state of that name). It calls the online matcher, :func:`hier_intent.inference.matching.match_states`,
without a gate; goal events come from the online rule too
(:func:`hier_intent.inference.matching.goal_crossings`), so the learner's observations are the
tracker's (tests/test_one_path_matching.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from hier_intent.airports import load_airport
from hier_intent.io import Track, tracks_from_reports
from hier_intent.model import ADSBErrorModel, NavigationState, TCPKind
from hier_intent.parallel import map_tasks

from .changepoints import CusumParams
from .estimation import (
    AltitudeMeasurement,
    EstimatorConfig,
    HorizontalMeasurement,
    ReportStatus,
    estimate_tracks,
)
from .matching import (
    KIND_CODES,
    NO_GATE,
    GateArrays,
    GoalEventRules,
    GoalGate,
    goal_crossings,
    goal_gates,
    match_states,
    separated,
)

__all__ = [
    "MCP_COLUMNS",
    "FLIGHT_COLUMNS",
    "MCPTable",
    "GoalEventRules",
    "GoalGate",
    "goal_gates",
    "detect_goal_events",
    "estimator_config_for",
    "estimator_config_summary",
    "extract_mcps",
    "label_mcps",
    "mcp_sequences",
    "RESAMPLED_CUSUM_H",
]

#: Columns of :attr:`MCPTable.frame` (one row per MCP or goal event). SI units, ENU about the airport.
MCP_COLUMNS = (
    "flight_id",   # str
    "kind",        # TCPKind value: "CV->CT", "CH->CD", "CD->CH" or "goal"
    "plane",       # "horizontal", "vertical" or "goal"
    "t_change",    # s, change time k_c (alg. 1, eq. 3.77); goal: interpolated crossing time
    "t_detect",    # s, report at which the change was declared; goal: first report past the gate
    "east_m", "north_m", "alt_m",                # estimated position at k_c (both planes' IMMs)
    "v_east_mps", "v_north_mps", "v_up_mps",     # estimated velocity at k_c
    "sd_h_m",      # m, sqrt of the mean of the east/north position variances at k_c
    "sd_v_m",      # m, altitude s.d. at k_c
    "goal",        # goal-state name for goal events, "" otherwise
    "at_start",    # bool: k_c within warmup_s of the track's start or a re-initialisation (module)
)

#: Columns of :attr:`MCPTable.flights` (one row per input flight, input order).
FLIGHT_COLUMNS = ("flight_id", "n_reports", "duration_s", "n_rejected", "n_reinit", "n_tcp",
                  "n_goal_events", "n_ct_cv", "n_at_start")

_TCP_VALUES = (TCPKind.TURN_START.value, TCPKind.CLIMB_DESCENT_START.value,
               TCPKind.CLIMB_DESCENT_END.value)
_REJECTED = (ReportStatus.REJECT_OUT_OF_ORDER, ReportStatus.REJECT_DUPLICATE, ReportStatus.REJECT_OUTLIER,
             ReportStatus.REJECT_BAD_TIME, ReportStatus.REJECT_NO_POSITION)
_INIT = (ReportStatus.INITIALISED, ReportStatus.REINIT_GAP, ReportStatus.REINIT_JUMP)


#: Horizontal CUSUM sensitivities for resampled position-only sources (a design choice) (λ_CV, λ_CT;
#: τ = 3 λ as table 3.2). On TrajAir the positions jitter along the track (1-s steps of 15–75 m at
#: 38 m/s: timing jitter of the raw fixes), so the CV and CT models explain straight flight about
#: equally well (mean μ_CT ≈ 0.45) and with table 3.2 (0.7, 0.3) the CUSUM stays in CT for 85%
#: of straight flight and declares only 10% of the turns. Calibrated on the 60 longest tracks of
#: TrajAir 7days1/train against turns of a smoothed track (Savitzky–Golay, 15 s; ≥ 2 °/s for
#: ≥ 8 s above 25 m/s; ~31–41 per flight-hour): with (0.35, 0.7) and σ_p = 4.5 m, 78% of those
#: turns get a CV→CT MCP within 10 s, 33 CV→CT MCPs per hour, CT during 7% of straight flight.
RESAMPLED_CUSUM_H = CusumParams((0.35, 0.7))


# ============================================================================ goal events
def detect_goal_events(t, position, velocity, gates, rules: GoalEventRules = GoalEventRules()) -> list[dict]:
    """Goal events of one flight (:class:`GoalEventRules`): :func:`goal_crossings` on every pair of
    consecutive estimates, the same rule the tracker applies online pair by pair.

    Gates are crossed in time order; a crossing within ``min_separation_s`` of the gate's previous
    event is no event (:func:`separated`, the tracker's ``goal_last`` memory).

    Parameters
    ----------
    t : (K,) s
    position : (K, 3) m
        Estimated ENU positions (NaN rows are skipped).
    velocity : (K, 3) m/s
        Estimated ENU velocities.
    gates : list of GoalGate
    rules : GoalEventRules

    Returns
    -------
    list of dict
        ``goal``, ``t_change`` (interpolated crossing time), ``t_detect`` (the report after the
        crossing), ``position`` (3,), ``velocity`` (3,), ``k`` (index of the report after), in
        time order.
    """
    t = np.asarray(t, float)
    pos = np.asarray(position, float)
    vel = np.asarray(velocity, float)
    ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(vel), axis=1) & np.isfinite(t)
    idx = np.flatnonzero(ok)
    out: list[dict] = []
    if idx.size < 2:
        return out
    t, pos, vel = t[idx], pos[idx], vel[idx]
    ga = GateArrays.from_gates(gates, rules)
    n = idx.size - 1
    cr = goal_crossings(ga, t[:-1], pos[:-1], vel[:-1], t[1:], pos[1:], vel[1:], np.ones(n, bool),
                        np.full((n, ga.n_gates), -np.inf))
    for g in range(ga.n_gates):
        last = -np.inf
        for k in np.flatnonzero(cr.event[:, g]):  # time order
            if not separated(cr.t[k, g], last, ga.min_separation):
                continue
            last = cr.t[k, g]
            out.append({"goal": ga.names[g], "t_change": float(cr.t[k, g]), "t_detect": float(t[k + 1]),
                        "position": cr.position[k, g], "velocity": cr.velocity[k, g], "k": int(idx[k + 1])})
    out.sort(key=lambda e: (e["t_change"], e["goal"]))
    return out


# ============================================================================ estimator config
def _as_tracks(data) -> list[Track]:
    if isinstance(data, pd.DataFrame):
        return tracks_from_reports(data)
    tracks = list(data)
    for i, tr in enumerate(tracks):
        if not isinstance(tr, Track):
            raise ValueError(f"item {i} is a {type(tr).__name__}, not a hier_intent.io.Track")
    return tracks


def _on_grid(d, quantum, tol=1e-3) -> np.ndarray:
    r = d / quantum
    return np.abs(r - np.round(r)) < tol


def estimator_config_for(data, error_model: ADSBErrorModel | None = None) -> EstimatorConfig:
    """The estimator configuration for a data set (a design choice) (documented rule).

    * Velocity on at least half of the reports → :meth:`EstimatorConfig.thesis` of ``error_model``
      (position + velocity, Gauss–Markov errors, 25-ft quantized altitude; table 3.1).
    * Otherwise position only, and:

      - altitude on the 25-ft grid (≥ 95% of the non-zero altitude steps are multiples of
        25 ft): raw ADS-B without velocity → ``HorizontalMeasurement.position_only`` (Gauss–Markov)
        and the quantized altitude filter;
      - altitude off the grid: a resampled source (TrajAir interpolates to 1 s) →
        ``HorizontalMeasurement.position_white(σ_p)``, an unquantized altitude
        (``AltitudeMeasurement(quantum_m=0, white_var_m2=σ_z²)``) and the horizontal CUSUM
        :data:`RESAMPLED_CUSUM_H`, with σ estimated from the data:
        σ² = mean((Δ²x)²) / 6 over the second differences of 1-s positions (var Δ²v = 6 σ² for
        white noise v; the motion adds little at 1 s) without the largest 1% (maneuvers,
        glitches), pooled over flights and both horizontal axes, floored at 3 m (σ_p) and at the
        quantization error of the raw 25-ft reports, σ_z² ≥ (25 ft)²/12 (it survives the
        resampling). (A MAD estimate would be biased low: resampled tracks repeat the same 1-s
        step between the raw fixes, so many second differences are exactly 0.)

    Parameters
    ----------
    data : DataFrame or list of Track
    error_model : ADSBErrorModel, optional
        Default ``ADSBErrorModel()``.

    Returns
    -------
    EstimatorConfig
    """
    em = ADSBErrorModel() if error_model is None else error_model
    tracks = _as_tracks(data)
    if not tracks:
        raise ValueError("no flights in the data")
    n = sum(len(tr) for tr in tracks)
    n_vel = sum(int(np.sum(np.isfinite(tr.v_east) & np.isfinite(tr.v_north))) for tr in tracks)
    if n_vel >= 0.5 * n:
        return EstimatorConfig.thesis(em)
    q = em.altitude_quantum_m
    steps = np.concatenate([np.diff(tr.alt) for tr in tracks])
    steps = steps[np.isfinite(steps) & (steps != 0.0)]
    quantized = steps.size == 0 or np.mean(_on_grid(steps, q)) >= 0.95
    if quantized:
        return EstimatorConfig.thesis(em, h_meas=HorizontalMeasurement.position_only(em))
    sp, sz = _resampled_noise_sd(tracks, q)
    return EstimatorConfig.thesis(em, h_meas=HorizontalMeasurement.position_white(sp),
                                  v_meas=AltitudeMeasurement(quantum_m=0.0, white_var_m2=sz ** 2),
                                  cusum_h=RESAMPLED_CUSUM_H)


def _resampled_noise_sd(tracks, quantum_m) -> tuple[float, float]:
    """(σ_p, σ_z) m of a resampled source (:func:`estimator_config_for`): σ² = mean((Δ²x)²) / 6 over
    the second differences of three consecutive 1-s reports, without the largest 1%, pooled over
    flights (and both horizontal axes); floored at 3 m and at (25 ft)/√12 (``quantum_m``)."""
    d2h, d2z = [], []
    for tr in tracks:
        one_s = np.diff(tr.t) == 1.0
        ok2 = one_s[1:] & one_s[:-1]  # three consecutive 1-s reports
        if ok2.any():
            for v in (tr.east, tr.north):
                d2h.append(np.diff(v, 2)[ok2])
            d2z.append(np.diff(tr.alt, 2)[ok2])

    def robust_sd(parts, floor):
        if not parts:
            return floor
        x = np.abs(np.concatenate(parts))
        x = x[np.isfinite(x)]
        if x.size < 10:
            return floor
        x = x[x <= np.percentile(x, 99.0)]
        return max(float(np.sqrt(np.mean(x * x) / 6.0)), floor)

    return robust_sd(d2h, 3.0), robust_sd(d2z, quantum_m / np.sqrt(12.0))


def estimator_config_summary(config: EstimatorConfig) -> dict:
    """A JSON-able description of the measurement side of a configuration (for model files)."""
    h, v = config.h_meas, config.v_meas
    return {"horizontal_measurement": h.kind, "h_correlation": list(map(float, h.correlation)),
            "h_stationary_var": list(map(float, h.stationary_var)),
            "h_white_var": list(map(float, h.white_var)), "altitude_quantum_m": float(v.quantum_m),
            "altitude_white_var_m2": float(v.white_var_m2), "cusum_h_lambda": list(config.cusum_h.lam),
            "cusum_v_lambda": list(config.cusum_v.lam), "max_gap_s": float(config.max_gap_s)}


# ============================================================================ the table
@dataclass
class MCPTable:
    """Typed MCPs and goal events of a data set (:func:`extract_mcps`).

    Attributes
    ----------
    frame : DataFrame
        One row per MCP or goal event, columns :data:`MCP_COLUMNS`; flights in input order,
        within a flight in order of ``t_change`` (ties: goal events last, then by kind).
    flights : DataFrame
        One row per input flight, columns :data:`FLIGHT_COLUMNS` (counts of reports, rejected
        reports, re-initialisations, TCP MCPs, goal events, dropped CT→CV changes, ``at_start``
        MCPs).
    airport : str
    config : dict
        How it was extracted: ``estimator`` (:func:`estimator_config_summary`), ``warmup_s``,
        ``goal_rules`` (:class:`GoalEventRules` fields).
    """

    frame: pd.DataFrame
    flights: pd.DataFrame
    airport: str
    config: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def n_flights(self) -> int:
        return len(self.flights)

    @property
    def hours(self) -> float:
        """Flight-hours observed, Σ (last − first report time) / 3600."""
        return float(self.flights["duration_s"].sum() / 3600.0)

    def tcp(self, include_at_start: bool = False) -> pd.DataFrame:
        """Rows of the TCP kinds (``at_start`` rows only if asked)."""
        m = self.frame["kind"].isin(_TCP_VALUES)
        if not include_at_start:
            m &= ~self.frame["at_start"]
        return self.frame[m]

    def goal_events(self) -> pd.DataFrame:
        """Rows of the goal events."""
        return self.frame[self.frame["kind"] == TCPKind.GOAL.value]

    def counts(self) -> dict:
        """Rows per kind (``at_start`` TCP rows counted separately as ``"at_start"``)."""
        f = self.frame
        out = {k: int(((f["kind"] == k) & ~f["at_start"]).sum()) for k in _TCP_VALUES}
        out["goal"] = int((f["kind"] == TCPKind.GOAL.value).sum())
        out["at_start"] = int(f["at_start"].sum())
        out["ct_cv_dropped"] = int(self.flights["n_ct_cv"].sum())
        return out

    def summary(self) -> dict:
        """JSON-able summary: flights, reports, hours, rows per kind, goal events per goal."""
        ge = self.goal_events()
        return {"flights": self.n_flights, "reports": int(self.flights["n_reports"].sum()),
                "hours": self.hours, "rejected_reports": int(self.flights["n_rejected"].sum()),
                "mcps": self.counts(),
                "goal_events": {str(k): int(v) for k, v in ge["goal"].value_counts().sort_index().items()}}


# ============================================================================ extraction
def _pad(tracks, attr):
    K = max(len(tr) for tr in tracks)
    out = np.full((len(tracks), K), np.nan)
    for i, tr in enumerate(tracks):
        out[i, :len(tr)] = getattr(tr, attr)
    return out


def _chunk_payload(tracks):
    """Picklable arrays of a chunk of flights."""
    return ([tr.flight_id for tr in tracks], [len(tr) for tr in tracks],
            {a: _pad(tracks, a) for a in ("t", "east", "north", "alt", "v_east", "v_north")})


def _process_chunk(task):
    """Estimate a chunk of flights in one batched run; return per-flight (rows, flight-row).

    ``task`` = (payload of :func:`_chunk_payload`, EstimatorConfig, gates, GoalEventRules, warmup_s)."""
    payload, config, gates, rules, warmup_s = task
    ids, lengths, a = payload
    with threadpool_limits(limits=1):
        be = estimate_tracks(a["t"], a["east"], a["north"], a["alt"], a["v_east"], a["v_north"],
                             config=config, flight_ids=ids, store_covariances=True)
    results = []
    for i, fid in enumerate(ids):
        K = lengths[i]
        t = be.t[i, :K]
        st = be.status[i, :K]
        xh, xv, Ph, Pv = be.x_h[i, :K], be.x_v[i, :K], be.P_h[i, :K], be.P_v[i, :K]
        init_t = t[np.isin(st, _INIT)]
        rows = []
        n_ct_cv = 0
        for m in be.mcps[i]:
            if m.kind is None:  # CT→CV: not a TCP (thesis §4.1.1)
                n_ct_cv += 1
                continue
            k = int(np.searchsorted(t, m.t_change))
            if k >= K or t[k] != m.t_change:
                raise RuntimeError(f"flight {fid}: MCP change time {m.t_change} is not a report time")
            j = np.searchsorted(init_t, m.t_change, side="right") - 1
            at_start = bool(j >= 0 and m.t_change - init_t[j] <= warmup_s)
            rows.append((fid, m.kind.value, m.plane, m.t_change, m.t_detect, xh[k, 0], xh[k, 3], xv[k, 0],
                         xh[k, 1], xh[k, 4], xv[k, 1], np.sqrt(0.5 * (Ph[k, 0, 0] + Ph[k, 3, 3])),
                         np.sqrt(Pv[k, 0, 0]), "", at_start))
        n_tcp = len(rows)
        pos = np.column_stack([xh[:, 0], xh[:, 3], xv[:, 0]])
        vel = np.column_stack([xh[:, 1], xh[:, 4], xv[:, 1]])
        events = detect_goal_events(t, pos, vel, gates, rules)
        for e in events:
            k = e["k"]
            rows.append((fid, TCPKind.GOAL.value, "goal", e["t_change"], e["t_detect"], *e["position"],
                         *e["velocity"], np.sqrt(0.5 * (Ph[k, 0, 0] + Ph[k, 3, 3])), np.sqrt(Pv[k, 0, 0]),
                         e["goal"], False))
        order = {TCPKind.TURN_START.value: 0, TCPKind.CLIMB_DESCENT_START.value: 1,
                 TCPKind.CLIMB_DESCENT_END.value: 2, TCPKind.GOAL.value: 3}
        rows.sort(key=lambda r: (r[3], order[r[1]], r[13]))
        n_rej = int(np.isin(st, _REJECTED).sum())
        n_re = int(np.isin(st, (ReportStatus.REINIT_GAP, ReportStatus.REINIT_JUMP)).sum())
        frow = (fid, K, float(t[-1] - t[0]) if K else 0.0, n_rej, n_re, n_tcp, len(events), n_ct_cv,
                int(sum(r[14] for r in rows)))
        results.append((rows, frow))
    return results


def _check_n_jobs(n_jobs) -> None:
    """``n_jobs`` of :func:`extract_mcps`: a positive integer, or None / 0 / −1 for every core."""
    if n_jobs is None or n_jobs == -1 or n_jobs == 0:
        return
    if not (isinstance(n_jobs, (int, np.integer)) and n_jobs >= 1):
        raise ValueError(f"n_jobs must be a positive integer, or None / 0 / -1 for all cores, got {n_jobs!r}")


def extract_mcps(data, airport, *, config: EstimatorConfig | None = None, n_jobs: int | None = 1,
                 chunk_size: int = 32, progress: bool = False,
                 rules: GoalEventRules = GoalEventRules(), warmup_s: float = 10.0) -> MCPTable:
    """Typed MCPs and goal events of every flight (module docstring).

    Parameters
    ----------
    data : DataFrame or list of Track
        A canonical reports table (validated: strictly increasing times per flight) or tracks.
    airport : Airport or str
        Its goal states define the goal events.
    config : EstimatorConfig, optional
        Default :func:`estimator_config_for` of the data.
    n_jobs : int or None
        Worker processes (``None``, 0 or −1: every available core). The result does not depend on it.
    chunk_size : int
        Flights per batched estimator run.
    progress : bool
        tqdm progress bar over flights.
    rules : GoalEventRules
    warmup_s : float, s
        MCPs this close after a track's (re-)initialisation are flagged ``at_start`` (module).

    Returns
    -------
    MCPTable

    Raises
    ------
    ValueError
        No flights, a flight without reports, bad ``n_jobs`` / ``chunk_size``.
    """
    from tqdm.auto import tqdm

    ap = load_airport(airport) if isinstance(airport, str) else airport
    tracks = _flight_tracks(data)
    _check_n_jobs(n_jobs)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be ≥ 1, got {chunk_size}")
    warmup = float(warmup_s)
    if not warmup >= 0.0:
        raise ValueError(f"warmup_s must be ≥ 0, got {warmup_s}")
    cfg = estimator_config_for(tracks) if config is None else config
    gates = goal_gates(ap, rules)
    # longest first (stable): chunks of similar lengths, little padding; independent of n_jobs
    order = sorted(range(len(tracks)), key=lambda i: -len(tracks[i]))
    chunks = [order[c:c + int(chunk_size)] for c in range(0, len(order), int(chunk_size))]
    tasks = [(_chunk_payload([tracks[i] for i in ch]), cfg, gates, rules, warmup) for ch in chunks]
    bar = tqdm(total=len(tracks), desc="MCP extraction", unit="flight", disable=not progress)
    try:
        results = map_tasks(_process_chunk, tasks, n_jobs, on_done=lambda i, _res: bar.update(len(chunks[i])))
    finally:
        bar.close()
    per_flight = {i: r for ch, res in zip(chunks, results) for i, r in zip(ch, res)}
    frame, flights = _tables([per_flight[i] for i in range(len(tracks))])
    settings = {"estimator": estimator_config_summary(cfg), "warmup_s": warmup,
                "goal_rules": {k: (None if v is None else float(v)) for k, v in vars(rules).items()}}
    return MCPTable(frame=frame, flights=flights, airport=ap.name, config=settings)


def _flight_tracks(data) -> list[Track]:
    """The tracks of :func:`extract_mcps`' input: at least one, none empty, unique flight ids."""
    tracks = _as_tracks(data)
    if not tracks:
        raise ValueError("no flights in the data")
    for tr in tracks:
        if len(tr) == 0:
            raise ValueError(f"flight {tr.flight_id} has no reports")
    if len({tr.flight_id for tr in tracks}) != len(tracks):
        raise ValueError("flight ids must be unique")
    return tracks


def _tables(per_flight) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The MCP and flight tables (:data:`MCP_COLUMNS`, :data:`FLIGHT_COLUMNS`) of the per-flight
    (rows, flight row) results of :func:`_process_chunk`, in input order."""
    rows = [r for rs, _ in per_flight for r in rs]
    frame = pd.DataFrame.from_records(rows, columns=list(MCP_COLUMNS))
    frame = frame.astype({"flight_id": object, "kind": object, "plane": object, "goal": object, "at_start": bool})
    for c in MCP_COLUMNS[3:13]:
        frame[c] = frame[c].astype(float)
    return frame, pd.DataFrame.from_records([f for _, f in per_flight], columns=list(FLIGHT_COLUMNS))


# ============================================================================ matching and sequences
def _states_of(model) -> list[NavigationState]:
    if hasattr(model, "states"):
        return list(model.states)
    if hasattr(model, "states_"):
        return list(model.states_)
    states = list(model)
    for s in states:
        if not isinstance(s, NavigationState):
            raise ValueError("states must be NavigationState objects (or a model / fitted clustering)")
    return states


def label_mcps(frame, model, log_q0_min: float = NO_GATE) -> tuple[np.ndarray, np.ndarray]:
    """Match every row (MCP or goal event) to a navigation state (thesis alg. 2, in log space).

    For an MCP of kind κ: :func:`hier_intent.inference.matching.match_states`, the matcher the
    tracker runs online — argmax over the states s of kind κ of
    log Q0(s | y_m) = −|Δx_h|²/(2 σ_h²(s)) − Δz²/(2 σ_v²(s)) (eqs. 5.2–5.4; σ_h² = ``var_h``, the
    per-axis horizontal variance, σ_v² = ``var_v``); ties go to the lower index. The learner labels
    without a gate (:data:`~hier_intent.inference.matching.NO_GATE`, the default). For a goal
    event: the state of kind goal with the event's goal name (log Q0 = 0).

    Parameters
    ----------
    frame : DataFrame or MCPTable
        Rows with columns ``kind``, ``east_m``, ``north_m``, ``alt_m``, ``goal``.
    model : NavigationModel, fitted NavigationStateClustering, or sequence of NavigationState
    log_q0_min : float
        The matching gate of the TCP MCPs (default :data:`~hier_intent.inference.matching.NO_GATE`;
        a model's online gate is ``ModelArrays.log_q0_min``).

    Returns
    -------
    labels : (n,) int64
        State indices; −1 where nothing matches (no state of the kind within the gate, or an
        unknown goal).
    log_q : (n,) float
        log Q0 of the match (−inf where none).
    """
    f = frame.frame if isinstance(frame, MCPTable) else frame
    states = _states_of(model)
    n = len(f)
    labels = np.full(n, -1, dtype=np.int64)
    logq = np.full(n, -np.inf)
    if n == 0:
        return labels, logq
    kinds = f["kind"].to_numpy()
    unknown = ~np.isin(kinds, _TCP_VALUES + (TCPKind.GOAL.value,))
    if unknown.any():
        raise ValueError(f"unknown MCP kinds {sorted(set(kinds[unknown]))}")
    rows = np.flatnonzero(np.isin(kinds, _TCP_VALUES))
    if rows.size:
        code = {k.value: c for k, c in KIND_CODES.items()}
        res = match_states(np.array([np.asarray(s.mean, float) for s in states]).reshape(-1, 3),
                           np.array([s.var_h for s in states], float), np.array([s.var_v for s in states], float),
                           np.array([KIND_CODES[s.kind] for s in states], np.int64),
                           f[["east_m", "north_m", "alt_m"]].to_numpy(float)[rows],
                           np.array([code[k] for k in kinds[rows]], np.int64), log_q0_min)
        ok = res.matched
        labels[rows[ok]] = res.state[ok]
        logq[rows[ok]] = res.log_q0[np.flatnonzero(ok), res.state[ok]]
    goal_rows = np.flatnonzero(kinds == TCPKind.GOAL.value)
    if goal_rows.size:
        by_name = {s.name: s.index for s in states if s.kind == TCPKind.GOAL}
        names = f["goal"].to_numpy()
        for r in goal_rows:
            j = by_name.get(names[r])
            if j is not None:
                labels[r] = j
                logq[r] = 0.0
    return labels, logq


def mcp_sequences(table: MCPTable, model, *, include_at_start: bool = False,
                  return_flight_ids: bool = False):
    """Observation sequences of matched navigation-state labels, one per flight with ≥ 1 match.

    The HMM's observations (docs/thesis.md §5): per flight, in time order (the table's order), the
    :func:`label_mcps` label of every TCP MCP and goal event. Rows that match no state (label −1)
    and, unless ``include_at_start``, ``at_start`` MCPs give no observation; flights left without
    any observation give no sequence.

    Parameters
    ----------
    table : MCPTable
    model : NavigationModel, fitted NavigationStateClustering, or sequence of NavigationState
    include_at_start : bool
    return_flight_ids : bool

    Returns
    -------
    list of (T_l,) int64 arrays [, list of str flight ids]
    """
    f = table.frame
    labels, _ = label_mcps(f, model)
    keep = labels >= 0
    if not include_at_start:
        keep &= ~f["at_start"].to_numpy(bool)
    fid = f["flight_id"].to_numpy()[keep]
    lab = labels[keep]
    seqs, ids = [], []
    if lab.size:
        codes, uniq = pd.factorize(fid, sort=False)  # flights in table order
        starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
        if len(starts) != len(uniq):
            raise ValueError("table rows of a flight are not contiguous")
        for a, b, u in zip(starts, np.r_[starts[1:], lab.size], uniq):
            seqs.append(lab[a:b].copy())
            ids.append(str(u))
    return (seqs, ids) if return_flight_ids else seqs
