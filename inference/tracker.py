"""Streaming intent inference for a fleet: :class:`IntentTracker`, :func:`intent_pipeline`, :func:`predict_reports`.

The whole data path of one report per aircraft (docs/thesis.md §3–§6), each stage a named type::

    ReportBatch ──estimate──► FleetUpdate (IMM state + mode, CUSUM MCPs; hier_intent.inference.estimation)
      ──kinematics_from_estimates──► Kinematics (V, ψ, ψ̇, γ, modes)
      ──observe_navigation_states──► NavigationObservations (alg. 2 on each MCP, eq. 5.5)
      ──next_state_likelihood──► NextStateLikelihood (Q1, eqs. 5.6–5.16)
      ──classify_behavior──► BehaviorResult (algs. 3–4, refinement eq. 5.27)
      ──search_paths──► PathSet (algs. 5–6)
      ──predict──► Prediction (closed-form trajectories §5.4.2; mode-only propagation §5.4.1
                    for non-complying aircraft and aircraft without a path)

Every setting (estimator, classifier, search, trajectory, observation rules, matching) is one
frozen :class:`~hier_intent.inference.config.IntentConfig`, by default
:meth:`IntentConfig.from_model` — what the model file records it was learned with — so a flight's
predictions do not depend on which other flights a call holds.

:func:`intent_pipeline` is that chain as one function; :class:`IntentTracker` keeps the
per-aircraft memory (estimator slots, P(S(0)), k_man, a short position history to place MCPs in
3-D) and calls it. Everything is batched over the aircraft of a call.

Placing an MCP in 3-D: a horizontal MCP carries x̂_h(k_c), a vertical one x̂_v(k_c); the other
plane's estimate at k_c is read from the aircraft's last ``history_s`` reports (the report
nearest in time to k_c; CUSUM change times lag detection by a few reports).

Life cycle of the intent memory: reset (no history, k_man = 0) when the estimator
(re)initialises an aircraft on its first report or after a jump it could not follow
(``INITIALISED``, ``REINIT_JUMP``); kept across a gap (``REINIT_GAP``, the same flight). k_man
advances only on accepted reports (rejected reports leave the memory as it is).

A live feed (:class:`StreamPolicy`, the tracker's ``stream`` argument): a report whose time lies
more than ``max_clock_jump_s`` from the aircraft's last accepted report is rejected before the
estimator sees it (status ``REJECT_BAD_TIME``, :attr:`IntentUpdate.clock_jump`), so one bad
timestamp neither moves the aircraft's clock nor freezes it; ``confirm_reports`` consecutive,
mutually consistent such reports mean the clock really moved and restart the aircraft there. An
aircraft whose last accepted report is older than ``stale_after_s`` when a report arrives is
stale (:attr:`IntentUpdate.stale`): its outputs are invalid until a report is accepted.
:meth:`IntentTracker.evict_stale` (or ``evict_after_s``, automatically) removes aircraft that
left, so memory stays flat over a long run.
"""

from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pandas as pd

from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.priors import model_context_prior
from hier_intent.units import time_seconds

from .baselines import NO_INTENT_WINDOW_S, mode_only, state_only
from .classifier import COMPLYING, UNKNOWN, BehaviorResult, classify_behavior
from .config import DEFAULT_LOOKAHEAD_S, IntentConfig, recorded_estimator
from .estimation import EstimatorConfig, FleetEstimator, FleetUpdate, ReportStatus, SlotPool
from .matching import (
    KIND_CODES,
    GateArrays,
    Kinematics,
    MatchResult,
    ModelArrays,
    NextStateLikelihood,
    at_entry_point,
    goal_crossings,
    kinematics_from_estimates,
    match_navigation_states,
    next_state_likelihood,
    previous_state_step,
)
from .context_tilt import ContextTilts, report_context, tilt_next_state, tracker_prior
from .search import PathSet, search_paths
from .trajectory import TrajectorySet, build_trajectories, combine_paths

__all__ = ["ReportBatch", "IntentConfig", "IntentParams", "IntentMemory", "NavigationObservations", "Prediction",
           "IntentUpdate", "IntentTracker", "StreamPolicy", "intent_pipeline", "observe_navigation_states", "predict", "predict_reports",
           "PathPrediction", "search_intent_paths", "predict_paths", "resolve_config", "estimator_for_data",
           "classify_reports", "stream_reports", "method_predictions", "prediction_rows", "METHODS",
           "DEFAULT_LOOKAHEAD_S", "STAGES", "SOURCE_INTENT", "SOURCE_MODE_ONLY", "SOURCE_NONE"]

log = logging.getLogger(__name__)

#: Stages timed by :func:`intent_pipeline` (``timer`` argument).
STAGES = ("estimation", "matching", "next_state", "classification", "search", "trajectory")
#: :attr:`Prediction.source` codes.
SOURCE_INTENT, SOURCE_MODE_ONLY, SOURCE_NONE = 0, 1, -1

_RESET = (ReportStatus.INITIALISED, ReportStatus.REINIT_JUMP)
_INIT = (ReportStatus.INITIALISED, ReportStatus.REINIT_GAP, ReportStatus.REINIT_JUMP)
_ACCEPTED = (ReportStatus.UPDATED, ReportStatus.INITIALISED, ReportStatus.REINIT_GAP, ReportStatus.REINIT_JUMP,
             ReportStatus.PREDICTED)
#: ``table[status]`` = ``np.isin(status, codes)`` for the code sets above (a lookup: no per-call conversion).
_IS_RESET, _IS_INIT, _IS_ACCEPTED = (np.isin(np.arange(max(ReportStatus) + 1), c) for c in (_RESET, _INIT, _ACCEPTED))


@dataclass
class ReportBatch:
    """One ADS-B report of each of B aircraft (canonical columns, SI, ENU).

    Attributes
    ----------
    flight_ids : list of str (B)
    t : (B,) s
    east, north, alt : (B,) m
    v_east, v_north : (B,) m/s (NaN where the source has no velocity)
    """

    flight_ids: list
    t: np.ndarray
    east: np.ndarray
    north: np.ndarray
    alt: np.ndarray
    v_east: np.ndarray
    v_north: np.ndarray


#: The intent layer's parameters are part of :class:`~hier_intent.inference.config.IntentConfig`
#: (kept under this name for existing callers).
IntentParams = IntentConfig


#: Fields of :class:`IntentMemory` with their empty values (per aircraft).
_MEMORY_FIELDS = ("belief", "has_history", "k_man", "hist_t", "hist_pos", "t_init", "prev_t", "prev_pos",
                  "prev_vel", "goal_last", "goal_pending", "rejected")


@dataclass
class IntentMemory:
    """Per-aircraft intent state of B aircraft (rows of the tracker's slot arrays).

    Attributes
    ----------
    belief : (B, S)
        P(S(0)) (zeros without a history).
    has_history : (B,) bool
        A navigation-state history that has not been rejected.
    k_man : (B,) int64
        Reports since the last navigation state that did not fit (alg. 4).
    hist_t : (B, W) s
        Times of the last W estimates (NaN: empty); ``hist_pos`` (B, W, 3) m their positions.
    t_init : (B,) s
        Time of the last (re)initialisation by the estimator.
    prev_t, prev_pos, prev_vel : (B,), (B, 3), (B, 3)
        The previous accepted estimate (NaN: none), for the goal gates.
    goal_last : (B, G) s
        Time of each gate's last goal event (−inf: none).
    goal_pending : (B, G) s
        Crossing time of a goal event waiting for ``goal_delay_s`` (NaN: none).
    rejected : (B,) bool
        Some observation did not fit since the track (re)started (False: the aircraft is at the
        chain's start while it has no history, the classifier's start-of-track option).
    """

    belief: np.ndarray
    has_history: np.ndarray
    k_man: np.ndarray
    hist_t: np.ndarray
    hist_pos: np.ndarray
    t_init: np.ndarray
    prev_t: np.ndarray
    prev_pos: np.ndarray
    prev_vel: np.ndarray
    goal_last: np.ndarray
    goal_pending: np.ndarray
    rejected: np.ndarray

    @classmethod
    def empty(cls, B: int, S: int, W: int, G: int) -> "IntentMemory":
        return cls(np.zeros((B, S)), np.zeros(B, bool), np.zeros(B, np.int64), np.full((B, W), np.nan),
                   np.zeros((B, W, 3)), np.full(B, np.nan), np.full(B, np.nan), np.full((B, 3), np.nan),
                   np.full((B, 3), np.nan), np.full((B, G), -np.inf), np.full((B, G), np.nan), np.zeros(B, bool))

    def clear(self, rows) -> None:
        """Forget rows (a mask or indices): no history, k_man = 0, no position memory."""
        e = IntentMemory.empty(1, self.belief.shape[1], self.hist_t.shape[1], self.goal_last.shape[1])
        for f in _MEMORY_FIELDS:
            getattr(self, f)[rows] = getattr(e, f)[0]


@dataclass
class NavigationObservations:
    """Navigation states observed at this call: matched MCPs and goal events.

    Attributes
    ----------
    row : (M,) int64
        Aircraft row (in the call's order) of each observation.
    kind : (M,) int8
        :data:`hier_intent.inference.matching.KIND_CODES` (3 = a goal event).
    t_change : (M,) s
        MCP change time k_c, or the goal-gate crossing time.
    position : (M, 3) m
        The MCP's 3-D position at k_c (NaN for goal events).
    state : (M,) int64
        Observed navigation state y_s(0): alg. 2's match, the goal state of a goal event; −1 = none.
    fits : (M,) bool
        eq. 5.5 gave a non-zero P(S(0)) (False: the history is rejected).
    misfit : (B,) bool
        Per aircraft: some observation of this call did not fit (alg. 4 resets k_man).
    n_at_start : int
        MCPs ignored because they fell within ``warmup_s`` of a (re)initialisation.
    """

    row: np.ndarray
    kind: np.ndarray
    t_change: np.ndarray
    position: np.ndarray
    state: np.ndarray
    fits: np.ndarray
    misfit: np.ndarray
    n_at_start: int = 0


@dataclass
class Prediction:
    """Predicted positions of B aircraft at Q look-ahead times.

    Attributes
    ----------
    lookahead_s : (Q,) s
    mean : (B, Q, 3) m
        Probability-weighted mean over the aircraft's paths where it has paths, else the
        mode-only propagation (NaN without an estimate).
    most_likely : (B, Q, 3) m
        The most likely path (first segment most likely), else mode-only.
    source : (B,) int8
        :data:`SOURCE_INTENT`, :data:`SOURCE_MODE_ONLY` (non-complying or no path with
        P ≥ p_min; the thesis trusts it for :data:`~hier_intent.inference.baselines.NO_INTENT_WINDOW_S`
        = 40 s) or :data:`SOURCE_NONE`.
    paths : TrajectorySet
        Per-path positions (each point with its path probability), rows as ``PathSet``.
    state_only, mode_only : (B, Q, 3) m
        The two propagation baselines (§5.4.1), for every aircraft.
    """

    lookahead_s: np.ndarray
    mean: np.ndarray
    most_likely: np.ndarray
    source: np.ndarray
    paths: TrajectorySet
    state_only: np.ndarray
    mode_only: np.ndarray


@dataclass
class IntentUpdate:
    """Result of :meth:`IntentTracker.update`, rows in the order of the call's flight ids.

    Attributes
    ----------
    flight_ids : list of str
    t : (B,) s
    status : (B,) int8
        Estimator :class:`~hier_intent.inference.estimation.ReportStatus`.
    valid : (B,) bool
        The aircraft has a state estimate (all other fields are meaningless where False).
    estimate : FleetUpdate
        IMM estimates, modes and the MCPs of this call.
    kinematics : Kinematics
    observations : NavigationObservations
    next_state : NextStateLikelihood
        Unnormalised log Q1 and its parts.
    behavior : BehaviorResult
        Behavior (:data:`~hier_intent.inference.classifier.UNKNOWN` where not valid), threshold, ŝ(0),
        ŝ(1), Q1(ŝ(1)), refined P(s(1)).
    prev_state : (B, S)
        P(S(0)) after this call (zeros without a history).
    has_history : (B,) bool
    paths : PathSet
        Paths with probabilities, search costs, informed flags.
    prediction : Prediction
    stale : (B,) bool
        The report was not accepted and the aircraft's last accepted report is older than the
        stale timeout (:class:`StreamPolicy`): ``valid`` is False.
    clock_jump : (B,) bool
        The report's time was rejected as a clock jump (:class:`StreamPolicy`; status
        ``REJECT_BAD_TIME``, ``valid`` False; the aircraft's clock did not move).
    """

    flight_ids: list
    t: np.ndarray
    status: np.ndarray
    valid: np.ndarray
    estimate: FleetUpdate
    kinematics: Kinematics
    observations: NavigationObservations
    next_state: NextStateLikelihood
    behavior: BehaviorResult
    prev_state: np.ndarray
    has_history: np.ndarray
    paths: PathSet
    prediction: Prediction
    stale: np.ndarray | None = None
    clock_jump: np.ndarray | None = None

    @property
    def p_next(self) -> np.ndarray:
        """(B, S) P(s(1)) (refined where it applies)."""
        return self.behavior.p_next


@contextmanager
def _timed(timer, stage):
    if timer is None:
        yield
        return
    t0 = time.perf_counter()
    yield
    timer[stage] = timer.get(stage, 0.0) + time.perf_counter() - t0


# ====================================================================== stages
def _mcp_arrays(est: FleetUpdate, row_of: dict):
    """Navigation MCPs of this call as arrays (a loop over MCPs: events, not reports)."""
    rows, kinds, tc, planes, xs = [], [], [], [], []
    for m in est.mcps:
        if m.kind is None or m.kind == TCPKind.GOAL:
            continue
        rows.append(row_of[m.flight_id])
        kinds.append(KIND_CODES[m.kind])
        tc.append(m.t_change)
        horizontal = m.plane == "horizontal"
        planes.append(horizontal)
        s = m.state
        xs.append((s[0], s[3], np.nan) if horizontal else (np.nan, np.nan, s[0]))
    return (np.asarray(rows, np.int64), np.asarray(kinds, np.int8), np.asarray(tc, float),
            np.asarray(planes, bool), np.asarray(xs, float).reshape(-1, 3))


def observe_navigation_states(ma: ModelArrays, memory: IntentMemory, est: FleetUpdate, gates: GateArrays,
                              params: IntentConfig) -> NavigationObservations:
    """Observed navigation states of this call → P(S(0)) (alg. 2, eq. 5.5), updating ``memory``.

    Observations: the call's MCPs of a TCP kind (not within ``warmup_s`` of the aircraft's
    (re)initialisation), each placed in 3-D (module docstring) and matched by alg. 2; and the
    goal events that are due (pending for ``goal_delay_s``, or older than one of the aircraft's
    new MCPs). Per aircraft they are applied in order of change time (ties: MCPs before goal
    events, as the learner's sequences). A misfit rejects the history (alg. 4).
    """
    B = len(est.flight_ids)
    misfit = np.zeros(B, bool)
    if est.mcps:
        rows, kinds, tc, horizontal, pos = _mcp_arrays(est, {f: i for i, f in enumerate(est.flight_ids)})
    else:
        rows, kinds, tc, horizontal, pos = (np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros(0),
                                            np.zeros(0, bool), np.zeros((0, 3)))
    n_at_start = 0
    if len(rows) and not params.include_at_start:
        keep = ~(tc - memory.t_init[rows] <= params.warmup_s)
        n_at_start = int((~keep).sum())
        rows, kinds, tc, horizontal, pos = rows[keep], kinds[keep], tc[keep], horizontal[keep], pos[keep]
    if len(rows):
        # the other plane's estimate at k_c from the position history (nearest report in time)
        ht = memory.hist_t[rows]
        j = np.argmin(np.where(np.isfinite(ht), np.abs(ht - tc[:, None]), np.inf), axis=1)
        near = memory.hist_pos[rows, j]
        pos = np.where(horizontal[:, None], np.column_stack([pos[:, :2], near[:, 2]]),
                       np.column_stack([near[:, :2], pos[:, 2]]))
    # due goal events
    G = gates.n_gates
    if G and np.isfinite(memory.goal_pending).any():
        t_now = np.asarray(est.t, float)
        latest = np.full(B, -np.inf)
        if len(rows):
            np.maximum.at(latest, rows, tc)
        pend = memory.goal_pending
        due = np.isfinite(pend) & ((pend <= (t_now - params.goal_delay_s)[:, None]) | (pend <= latest[:, None]))
        gr, gg = np.nonzero(due)
        g_t = pend[gr, gg]
        memory.goal_pending[gr, gg] = np.nan
    else:
        gr = gg = np.zeros(0, np.int64)
        g_t = np.zeros(0)
    n_mcp = len(rows)
    all_rows = np.concatenate([rows, gr]).astype(np.int64)
    M = len(all_rows)
    state = np.full(M, -1, np.int64)
    fits = np.zeros(M, bool)
    all_kind = np.concatenate([kinds, np.full(len(gr), KIND_CODES[TCPKind.GOAL], np.int8)])
    all_t = np.concatenate([tc, g_t])
    all_pos = np.concatenate([pos, np.full((len(gr), 3), np.nan)])
    if M:
        is_goal = np.arange(M) >= n_mcp
        order = np.lexsort((is_goal, all_t, all_rows))
        rows_o = all_rows[order]
        rank = np.arange(M) - np.searchsorted(rows_o, rows_o)  # occurrence within the aircraft
        rank_of = np.empty(M, np.int64)
        rank_of[order] = rank
        for r in range(int(rank.max()) + 1):
            sel = np.flatnonzero(rank_of == r)
            rr = all_rows[sel]
            mcp = sel[sel < n_mcp]
            lab = np.full(len(sel), -1, np.int64)
            if len(mcp):
                res = match_navigation_states(ma, all_pos[mcp], all_kind[mcp])
                lab[sel < n_mcp] = res.state
            goal_sel = sel >= n_mcp
            lab[goal_sel] = gates.state[gg[sel[goal_sel] - n_mcp]]
            match = MatchResult(lab, np.zeros((len(sel), 0)))
            upd = previous_state_step(ma, memory.belief[rr], memory.has_history[rr], match)
            memory.belief[rr] = np.where(upd.fits[:, None], upd.belief, 0.0)
            memory.has_history[rr] = upd.fits
            misfit[rr] |= ~upd.fits
            state[sel] = lab
            fits[sel] = upd.fits
    return NavigationObservations(all_rows, all_kind, all_t, all_pos, state, fits, misfit, n_at_start)


def detect_goal_events(memory: IntentMemory, gates: GateArrays, t, kin: Kinematics, rows) -> None:
    """Test the gates between the previous and this estimate (rows: accepted, valid); new events
    become pending (:class:`IntentConfig` ``goal_delay_s``); the previous estimate moves on."""
    if not rows.any():
        return
    ok = rows & np.isfinite(memory.prev_t)
    if gates.n_gates and ok.any():
        cr = goal_crossings(gates, memory.prev_t, memory.prev_pos, memory.prev_vel, t, kin.position,
                            kin.velocity, ok, memory.goal_last)
        ev, tcross = cr.event, cr.t
        if ev.any():
            memory.goal_pending[ev] = tcross[ev]  # ≤ 1 pending per gate: min_separation ≫ goal_delay_s
            memory.goal_last[ev] = tcross[ev]
    memory.prev_t[rows] = t[rows]
    memory.prev_pos[rows] = kin.position[rows]
    memory.prev_vel[rows] = kin.velocity[rows]


@dataclass
class PathPrediction:
    """Predicted positions of B aircraft from their paths (§5.4.2), as :func:`predict` forms them.

    Attributes
    ----------
    mean : (B, Q, 3) m
        Probability-weighted mean over the aircraft's paths (eq. 5.1); ``fallback`` where it has none.
    most_likely : (B, Q, 3) m
        The path whose first segment is most likely; ``fallback`` where it has none.
    combined : TrajectorySet
        :func:`hier_intent.inference.trajectory.combine_paths` of the paths (``most_likely_path``:
        each aircraft's most likely path row, −1: none).
    trajectories : TrajectorySet-like
        :func:`hier_intent.inference.trajectory.build_trajectories` of the paths (``end_time``,
        ``searched_end_time``, …).
    positions : (n, Q, 3) m
        Each path's position at the look-ahead times.
    """

    mean: np.ndarray
    most_likely: np.ndarray
    combined: TrajectorySet
    trajectories: object
    positions: np.ndarray


def search_intent_paths(ma: ModelArrays, p_next, kin: Kinematics, active, config: IntentConfig,
                        goals=None, log_w=None) -> PathSet:
    """The tracker's path search (algs. 5–6) for B aircraft: :func:`hier_intent.inference.search.search_paths`
    from P(s(1)) ``p_next`` (B, S) with the trajectory model's speed and ``config.search``.

    ``active`` (B,) bool: aircraft searched (the tracker: valid and classified complying);
    ``goals`` (B,) int, optional: known goal state per aircraft (−1: none) → informed search.
    ``log_w`` (B, S), optional: context tilt per aircraft (:mod:`hier_intent.inference.context_tilt`).
    """
    return search_paths(ma, p_next, kin.position, config.trajectory.speed(kin.speed), config.search,
                        active=active, goal=goals, log_w=log_w)


def predict_paths(ma: ModelArrays, paths: PathSet, kin: Kinematics, config: IntentConfig,
                  fallback) -> PathPrediction:
    """Trajectories of every path (§5.4.2) combined per aircraft (eq. 5.1), the tracker's prediction.

    Parameters
    ----------
    ma : ModelArrays
    paths : PathSet
    kin : Kinematics
    config : IntentConfig
        ``trajectory`` and ``lookahead_s`` (Q look-ahead times).
    fallback : (B, Q, 3) m
        The no-intent prediction of an aircraft without a path: the mode-only propagation (§5.4.1),
        also the residual candidate of :func:`~hier_intent.inference.trajectory.combine_paths` when
        ``trajectory.residual_candidate``.
    """
    la = config.lookahead
    tp = config.trajectory
    traj = build_trajectories(ma, paths, kin, tp)
    pos = traj.positions(la)
    ts = combine_paths(paths, pos, traj.within_path(la), la, residual=fallback if tp.residual_candidate else None,
                       residual_window_s=tp.residual_window_s)  # §5.4.1 candidate
    has = paths.n_paths > 0
    mean = np.where(has[:, None, None], ts.mean, fallback)
    most = np.where(has[:, None, None], ts.most_likely, fallback)
    return PathPrediction(mean, most, ts, traj, pos)


def predict(ma: ModelArrays, paths: PathSet, kin: Kinematics, behavior: BehaviorResult, valid,
            params: IntentConfig) -> Prediction:
    """Trajectories of every path (§5.4.2, :func:`predict_paths`) and the propagation baselines (§5.4.1)."""
    la = params.lookahead
    so = state_only(kin, la)
    mo = mode_only(kin, la)
    pp = predict_paths(ma, paths, kin, params, mo)
    has = paths.n_paths > 0
    source = np.where(~valid, SOURCE_NONE, np.where(has, SOURCE_INTENT, SOURCE_MODE_ONLY)).astype(np.int8)
    return Prediction(la, pp.mean, pp.most_likely, source, pp.combined, so, mo)


def intent_pipeline(reports: ReportBatch, estimator: FleetEstimator, memory: IntentMemory, ma: ModelArrays,
                    gates: GateArrays, params: IntentConfig, goals=None, timer: dict | None = None, *,
                    last_accepted_t=None, stale_after_s: float | None = None, clock_jump=None,
                    log_w=None) -> IntentUpdate:
    """The whole chain for one report of each of B aircraft (module docstring).

    Parameters
    ----------
    reports : ReportBatch
    estimator : FleetEstimator
        Holds the aircraft's IMM and CUSUM states (updated).
    memory : IntentMemory
        The aircraft's intent memory, rows in the order of ``reports.flight_ids`` (updated in
        place; the caller writes it back to its slots).
    ma : ModelArrays
    gates : GateArrays
        The model's goal states as gates (goal events are observations).
    params : IntentConfig
    goals : (B,) int, optional
        Known goal state per aircraft (−1: none) → informed search (alg. 6).
    timer : dict, optional
        Accumulates seconds per stage (:data:`STAGES`).
    last_accepted_t : (B,) s, optional
        Time of each aircraft's last accepted report before this call (NaN: none); with
        ``stale_after_s``, a report not accepted more than ``stale_after_s`` after it is stale.
    stale_after_s : float, s, optional
    clock_jump : (B,) bool, optional
        Reports rejected as clock jumps by the caller (their time is passed as NaN).
    log_w : (B, S), optional
        Context tilt w(x) per aircraft (:mod:`hier_intent.inference.context_tilt`): P(s(1)) and
        the path search use it; None (default): the context-free chain.

    Returns
    -------
    IntentUpdate
        Stale and clock-jump rows are not valid (no classification, no paths, no prediction).
    """
    with _timed(timer, "estimation"):  # IMM state and mode, CUSUM MCPs (ch. 3)
        est = estimator.update(reports.flight_ids, reports.t, reports.east, reports.north, reports.alt,
                               reports.v_east, reports.v_north)
        kin = kinematics_from_estimates(est.x_h, est.x_v, est.mode_h, est.mode_v)
        valid = np.isfinite(kin.position).all(axis=1) & np.isfinite(kin.velocity).all(axis=1)
        accepted = _IS_ACCEPTED[est.status]
        B = len(reports.flight_ids)
        stale = np.zeros(B, bool)
        if last_accepted_t is not None and stale_after_s is not None:
            with np.errstate(invalid="ignore"):
                stale = ~accepted & (np.asarray(reports.t, float) - last_accepted_t > stale_after_s)
        jump = np.zeros(B, bool) if clock_jump is None else np.asarray(clock_jump, bool)
        valid &= ~stale & ~jump
        kin = _finite(kin, valid)
        reset = _IS_RESET[est.status]
        if reset.any():
            memory.clear(reset)
        init = _IS_INIT[est.status]
        memory.t_init[init] = reports.t[init]
        # a track (re)started away from every learned entry point has no start-of-track prior
        # (hier_intent.inference.matching.at_entry_point; no entry points: every start qualifies)
        if reset.any() and ma.entry is not None:
            first = np.column_stack([reports.east, reports.north, reports.alt])[reset]
            memory.rejected[reset] |= ~at_entry_point(ma, first)
        _remember(memory, reports.t, kin.position, accepted & valid)
    with _timed(timer, "matching"):  # alg. 2 on each MCP and goal events, eq. 5.5
        detect_goal_events(memory, gates, reports.t, kin, accepted & valid)
        obs = observe_navigation_states(ma, memory, est, gates, params)
        memory.k_man[:] = np.where(obs.misfit, 0, np.where(accepted, memory.k_man + 1, memory.k_man))
        memory.rejected |= obs.misfit
    with _timed(timer, "next_state"):  # eqs. 5.6–5.16
        nxt = next_state_likelihood(ma, kin)
    with _timed(timer, "classification"):  # algs. 3–4, eq. 5.27
        beh = classify_behavior(ma, nxt.log_q1, memory.belief, memory.has_history, memory.k_man, params.classifier,
                                at_start=~memory.rejected)
        beh.behavior[~valid] = UNKNOWN
        if log_w is not None:  # context prior on s(1) (aircraft with a zero tilt unchanged)
            tilted = np.asarray(log_w).any(axis=1)
            beh.p_next[tilted] = tilt_next_state(beh.p_next[tilted], np.asarray(log_w)[tilted])
    with _timed(timer, "search"):  # algs. 5–6
        active = valid & (beh.behavior == COMPLYING) & params.search_paths
        paths = search_intent_paths(ma, beh.p_next, kin, active, params, goals, log_w)
    with _timed(timer, "trajectory"):  # §5.4
        pred = predict(ma, paths, kin, beh, valid, params)
    return IntentUpdate(list(reports.flight_ids), np.asarray(reports.t, float), est.status, valid, est, kin, obs,
                        nxt, beh, memory.belief.copy(), memory.has_history.copy(), paths, pred, stale, jump)


def _finite(kin: Kinematics, valid) -> Kinematics:
    """Zero the kinematics of aircraft without an estimate (their outputs are flagged invalid)."""
    if valid.all():
        return kin
    bad = ~valid
    for f in ("position", "velocity"):
        getattr(kin, f)[bad] = 0.0
    for f in ("speed", "heading", "turn_rate", "gamma"):
        getattr(kin, f)[bad] = 0.0
    return kin


def _remember(memory: IntentMemory, t, position, rows) -> None:
    """Append this report's estimate to the position history (overwrite the oldest entry)."""
    if not rows.any():
        return
    r = np.flatnonzero(rows)
    ht = memory.hist_t[r]
    j = np.argmin(np.where(np.isfinite(ht), ht, -np.inf), axis=1)  # the oldest (or an empty) entry
    memory.hist_t[r, j] = np.asarray(t, float)[r]
    memory.hist_pos[r, j] = position[r]


# ====================================================================== tracker
#: Default of :attr:`StreamPolicy.max_clock_jump_s`, s.
DEFAULT_MAX_CLOCK_JUMP_S = 3600.0
#: Default of :attr:`StreamPolicy.stale_after_s`, s: five reports of a 1-Hz ADS-B feed missed or rejected.
DEFAULT_STALE_AFTER_S = 5.0
#: Default of :meth:`IntentTracker.evict_stale`'s age without ``StreamPolicy.evict_after_s``, s.
DEFAULT_EVICT_AFTER_S = 300.0


@dataclass(frozen=True)
class StreamPolicy:
    """How :class:`IntentTracker` treats a live feed's clock, silent tracks and aircraft that leave.

    Attributes
    ----------
    max_clock_jump_s : float or None, s
        A report whose time differs from the aircraft's last accepted report by more than this
        (forward or backward) is a clock jump: rejected before the estimator (status
        ``REJECT_BAD_TIME``, ``IntentUpdate.clock_jump``), the aircraft's clock and state
        unchanged. None: no check (a jump forward is then a gap re-initialisation and every
        later real report is rejected as out of order).
    confirm_reports : int
        This many consecutive clock-jump reports of one aircraft, each later than the previous
        by at most the estimator's ``max_gap_s``, mean its clock really moved: the aircraft
        restarts (forgotten and re-initialised) at the last of them.
    stale_after_s : float, s
        A report that is not accepted more than this after the aircraft's last accepted report
        is stale (``IntentUpdate.stale``, ``valid`` False); :meth:`IntentTracker.stale_ids` lists
        the aircraft without an accepted report for this long before a given time. Keep it below
        the estimator's ``max_gap_s``: a report after a longer silence re-initialises the track
        (accepted), so only a run of rejected reports or silence can be stale.
    evict_after_s : float or None, s
        When set, each :meth:`IntentTracker.update` evicts the aircraft not in the call whose
        last report is older than this before the call's newest accepted report (one clock for
        every aircraft: a live feed, not :func:`stream_reports`'s replay). None: evict only by
        :meth:`IntentTracker.evict_stale`.
    """

    max_clock_jump_s: float | None = DEFAULT_MAX_CLOCK_JUMP_S
    confirm_reports: int = 3
    stale_after_s: float = DEFAULT_STALE_AFTER_S
    evict_after_s: float | None = None

    def __post_init__(self):
        if self.stale_after_s is None:
            raise ValueError("StreamPolicy.stale_after_s must be a positive number of seconds, got None")
        for name in ("max_clock_jump_s", "stale_after_s", "evict_after_s"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"StreamPolicy.{name} must be a positive number of seconds or None, got {v!r}")
        if int(self.confirm_reports) < 1:
            raise ValueError(f"StreamPolicy.confirm_reports must be ≥ 1, got {self.confirm_reports!r}")


#: Per-slot clock arrays of :class:`IntentTracker`: last accepted report time, last report time
#: (not a clock jump), the last clock-jump candidate's time and the run length of candidates.
_CLOCK_FIELDS = ("t_accepted", "t_seen", "jump_t", "jump_n")


class IntentTracker:
    """Streaming intent inference and trajectory prediction for a fleet of aircraft.

    Parameters
    ----------
    model : NavigationModel
    config : IntentConfig or EstimatorConfig, optional
        Every inference setting (:class:`~hier_intent.inference.config.IntentConfig`). Default
        :meth:`IntentConfig.from_model` of the model: the estimator, observation rules and
        matching settings the model was learned with (a model without a ``learner`` record: the
        thesis's). An :class:`EstimatorConfig` replaces only the estimator of that default.
    capacity : int
        Initial number of aircraft slots (grows by doubling).
    **overrides
        Single settings on top of ``config`` (:meth:`IntentConfig.replace_settings`: ``p_min``,
        ``horizon_s``, ``lookahead_s``, ``p_cl_min``, ``tau_cl``, ``p_min_informed``,
        ``horizon_informed_s``, ``trajectory``, ``history_s``, ``warmup_s``, ``include_at_start``,
        ``goal_rules``, …; ``search=False`` is ``search_paths=False``: behavior classification only).
    stream : StreamPolicy, optional
        Clock-jump, stale and eviction rules of a live feed (default :class:`StreamPolicy`()).
    prior : hier_intent.priors.ContextPrior, optional
        Context prior (:mod:`hier_intent.inference.context_tilt`); default the one the model file
        carries (:func:`hier_intent.priors.model_context_prior`), else none. An aircraft uses it once its context is
        given (``update(..., context=)`` or :meth:`set_context`); without context it is inferred
        as without a prior.

    Attributes
    ----------
    config : IntentConfig
        The settings in use (also ``params``).
    stream : StreamPolicy
    counts : dict
        ``clock_jump`` (reports rejected), ``clock_restart`` (aircraft restarted at a new clock),
        ``stale`` (stale reports) and ``evicted`` (aircraft evicted) since construction.

    Examples
    --------
    >>> from hier_intent.faa_pattern import faa_pattern_model
    >>> trk = IntentTracker(faa_pattern_model("thesis"))
    >>> out = trk.update(["a"], 0.0, [-4000.0], [1389.0], [305.0], [40.0], [0.0])
    >>> out.behavior.behavior.tolist()
    [0]
    """

    def __init__(self, model: NavigationModel, config: IntentConfig | EstimatorConfig | None = None, *,
                 capacity: int = 64, stream: StreamPolicy | None = None, prior=None, **overrides):
        self.model = model
        self.config = resolve_config(model, config, **overrides)
        self.params = self.config
        self.ma = ModelArrays.from_model(model, self.config.matching)
        self.gates = GateArrays.for_model(self.ma, self.params.goal_rules)
        self.estimator = FleetEstimator(self.config.estimator, capacity=capacity)
        self._W = int(np.ceil(self.params.history_s))
        self._goal_index = {self.ma.names[g]: int(g) for g in self.ma.goals}
        self._mem: IntentMemory | None = None
        self._clock: dict = {}
        self.timer: dict | None = None
        self.stream = stream if stream is not None else StreamPolicy()
        if not isinstance(self.stream, StreamPolicy):
            raise ValueError(f"stream must be a StreamPolicy, got {type(self.stream).__name__}")
        self.counts = {"clock_jump": 0, "clock_restart": 0, "stale": 0, "evicted": 0}
        self._pool = SlotPool(self._grow_memory, capacity)
        self.prior = prior if prior is not None else tracker_prior(model)
        self._tilts = ContextTilts(self.prior, self.ma.P, self.ma.goals) if self.prior is not None else None

    # ------------------------------------------------------------------ slots
    def _grow_memory(self, old, cap):
        new = IntentMemory.empty(cap, self.ma.n_states, self._W, self.gates.n_gates)
        clock = {f: np.full(cap, 0 if f == "jump_n" else np.nan) for f in _CLOCK_FIELDS}
        if old:
            for f in _MEMORY_FIELDS:
                getattr(new, f)[:old] = getattr(self._mem, f)
            for f in _CLOCK_FIELDS:
                clock[f][:old] = self._clock[f][:old]
        self._mem = new
        self._clock = clock

    def _slots_for(self, ids):
        if not self._pool.same_as_last(ids) and len(set(ids)) != len(ids):
            raise ValueError("flight_ids of one update must be distinct")
        slots, fresh = self._pool.assign(ids)
        if fresh.size:
            self._mem.clear(fresh)
            for f in _CLOCK_FIELDS:
                self._clock[f][fresh] = 0 if f == "jump_n" else np.nan
        return slots

    @property
    def stale_after_s(self) -> float:
        """The stale timeout in use, s (:attr:`StreamPolicy.stale_after_s`)."""
        return float(self.stream.stale_after_s)

    def _clock_jumps(self, slots, t):
        """(jump, restart) masks of a call's reports (:class:`StreamPolicy`); updates the candidate runs."""
        c, pol = self._clock, self.stream
        B = len(slots)
        if pol.max_clock_jump_s is None:
            return np.zeros(B, bool), np.zeros(B, bool)
        ta, ct, cn = c["t_accepted"][slots], c["jump_t"][slots], c["jump_n"][slots]
        with np.errstate(invalid="ignore"):
            jump = np.isfinite(t) & (np.abs(t - ta) > pol.max_clock_jump_s)
            step = t - ct
            run = jump & (cn > 0) & (step > 0) & (step <= self.config.estimator.max_gap_s)
        n = np.where(jump, np.where(run, cn + 1, 1), 0)
        restart = jump & (n >= int(pol.confirm_reports))
        c["jump_t"][slots] = np.where(jump, t, np.nan)
        c["jump_n"][slots] = np.where(restart, 0, n)
        return jump & ~restart, restart

    @property
    def flight_ids(self) -> list:
        return list(self._pool.slot)

    def __len__(self) -> int:
        return len(self._pool.slot)

    @property
    def capacity(self) -> int:
        """Aircraft slots allocated (grows by doubling; slots of removed aircraft are reused)."""
        return int(self._pool.capacity)

    def remove(self, flight_ids) -> None:
        """Forget aircraft (estimator, intent memory and context); a str is one id. Unknown ids raise ``KeyError``."""
        ids = [flight_ids] if isinstance(flight_ids, str) else list(flight_ids)
        self.estimator.remove(ids)
        self._pool.release(ids)
        if self._tilts is not None:
            self._tilts.pop(ids)

    def set_context(self, flight_ids, context) -> None:
        """Give aircraft their context features; every later update of them uses the tilt.

        Parameters
        ----------
        flight_ids : str or sequence of str
        context : (B, F) or (F,) array, or a per-flight context
            Rows in ``flight_ids`` order (one row: every aircraft), a context frame (``X`` and
            ``index`` of flight ids), a DataFrame indexed by flight id, or a dict id → row
            (:func:`hier_intent.dbn.flight_context_rows`).

        Raises
        ------
        ValueError
            No context prior, a flight without a row, or features of the wrong width.
        """
        if self._tilts is None:
            raise ValueError("this tracker has no context prior: pass prior= (the model file carries none)")
        ids = [flight_ids] if isinstance(flight_ids, str) else [str(f) for f in flight_ids]
        self._tilts.set(ids, context)

    def last_report_times(self) -> dict:
        """Id → time of the aircraft's last accepted report (NaN: none yet), s."""
        t = self._clock["t_accepted"]
        return {f: float(t[s]) for f, s in self._pool.slot.items()}

    def stale_ids(self, now: float) -> list:
        """Ids of the aircraft without an accepted report in the last :attr:`stale_after_s` before
        ``now`` (s, the feed's clock): their last prediction is out of date."""
        t = self._clock["t_accepted"]
        with np.errstate(invalid="ignore"):
            return [f for f, s in self._pool.slot.items() if not (now - t[s] <= self.stale_after_s)]

    def evict_stale(self, now: float, older_than_s: float | None = None) -> list:
        """Remove the aircraft that left: no report (other than a clock jump) for ``older_than_s``
        before ``now`` (s, the feed's clock; default :attr:`StreamPolicy.evict_after_s`, else
        :data:`DEFAULT_EVICT_AFTER_S`). Their slots are reused, so memory stays flat over a long
        feed. Returns the evicted ids (a later report of one starts a new track)."""
        age = older_than_s if older_than_s is not None else self.stream.evict_after_s
        age = DEFAULT_EVICT_AFTER_S if age is None else float(age)
        seen = self._clock["t_seen"]
        with np.errstate(invalid="ignore"):
            gone = [f for f, s in self._pool.slot.items() if not (now - seen[s] <= age)]
        if gone:
            self.remove(gone)
            self.counts["evicted"] += len(gone)
        return gone

    def goal_indices(self, goals, B: int) -> np.ndarray | None:
        """(B,) goal-state indices from names / indices / None per aircraft (or one for all)."""
        if goals is None:
            return None
        if isinstance(goals, (str, int, np.integer)):
            goals = [goals] * B
        goals = list(goals)
        if len(goals) != B:
            raise ValueError(f"{len(goals)} goals for {B} aircraft")
        out = np.full(B, -1, np.int64)
        for i, g in enumerate(goals):
            if g is None or (isinstance(g, str) and g == ""):
                continue
            if isinstance(g, (int, np.integer)):
                if int(g) not in self._goal_index.values():
                    raise ValueError(f"state {g} is not a goal state of the model")
                out[i] = int(g)
            elif g in self._goal_index:
                out[i] = self._goal_index[g]
            else:
                raise ValueError(f"unknown goal {g!r}; the model's goal states: {sorted(self._goal_index)}")
        return out

    # ------------------------------------------------------------------ update
    def update(self, flight_ids, t, east, north, alt, v_east=None, v_north=None, goals=None,
               context=None) -> IntentUpdate:
        """Process one report of each of several aircraft (unknown ids start new tracks).

        Parameters
        ----------
        flight_ids : str, or sequence of str (B), distinct
            A single str is one aircraft (``update("N123", t, ...)``).
        t : float or (B,) s
        east, north, alt : (B,) m
        v_east, v_north : (B,) m/s, optional
        goals : str, int, or sequence of (str | int | None), optional
            A known goal state per aircraft (a goal-state name such as ``"threshold_27"`` or
            its index; None: unknown) → informed search (alg. 6) with fallback.
        context : (B, F) or (F,), optional
            Context features of these aircraft (:meth:`set_context`), kept for their later updates.

        Returns
        -------
        IntentUpdate

            ``stale`` and ``clock_jump`` flag the rows :class:`StreamPolicy` invalidated.

        Raises
        ------
        ValueError
            Duplicate ids, mismatched shapes, or a goal that is not a goal state of the model.
        """
        if isinstance(flight_ids, (str, bytes)):
            flight_ids = [flight_ids]  # one aircraft, not one per character
        ids = flight_ids if isinstance(flight_ids, list) else list(flight_ids)
        B = len(ids)
        g = self.goal_indices(goals, B)
        col = lambda v: np.full(B, np.nan) if v is None else np.broadcast_to(np.asarray(v, float), (B,))  # noqa: E731
        t_in = np.array(col(t), dtype=float)
        slots = self._slots_for(ids)
        jump, restart = self._clock_jumps(slots, t_in)
        if context is not None:
            self.set_context(ids, context)
        if restart.any():  # the clock really moved: start these aircraft afresh at the new time
            kept = self._tilts.get([ids[i] for i in np.flatnonzero(restart)]) if self._tilts is not None else None
            self.remove([ids[i] for i in np.flatnonzero(restart)])
            if kept and self._tilts is not None:
                self._tilts.restore(kept)  # the aircraft keeps its context
            self.counts["clock_restart"] += int(restart.sum())
            slots = self._slots_for(ids)
        t_acc = self._clock["t_accepted"][slots]
        rep = ReportBatch(ids, np.where(jump, np.nan, t_in), col(east), col(north), col(alt), col(v_east),
                          col(v_north))
        contiguous = B > 0 and slots[-1] - slots[0] == B - 1 and np.all(np.diff(slots) == 1)
        sel = slice(int(slots[0]), int(slots[-1]) + 1) if contiguous else slots
        mem = IntentMemory(*(getattr(self._mem, f)[sel] for f in _MEMORY_FIELDS))
        out = intent_pipeline(rep, self.estimator, mem, self.ma, self.gates, self.params, g, self.timer,
                              last_accepted_t=t_acc, stale_after_s=self.stale_after_s, clock_jump=jump,
                              log_w=None if self._tilts is None else self._tilts.log_w(ids))
        if not contiguous:  # gathered copies: write back (contiguous slots are views, updated in place)
            for f in _MEMORY_FIELDS:
                getattr(self._mem, f)[slots] = getattr(mem, f)
        out.t = t_in
        self._after_update(slots, t_in, out)
        return out

    def conflict_probabilities(self, update: IntentUpdate, errors, rng: np.random.Generator, **kwargs) -> pd.DataFrame:
        """Pairwise P(loss of separation within T) of the aircraft of ``update`` (tracked together).

        ``errors``: fitted forecast errors (:class:`hier_intent.learning.forecast_errors.ForecastErrorLearner`,
        kinds ``intent``, ``mode_only``, ``cv``); ``kwargs``: ``horizon_s`` (120), ``sep_h_m`` (0.5 NM),
        ``sep_v_m`` (500 ft), ``airborne_m`` (100), ``n_samples``. Returns the table of
        :func:`hier_intent.inference.conflict.update_conflicts` (the two aircraft treated as independent).
        """
        from .conflict import update_conflicts

        return update_conflicts(update, errors, rng, **kwargs)

    def _after_update(self, slots, t, out: IntentUpdate) -> None:
        """Advance the per-aircraft clocks and counts after a call; automatic eviction (``evict_after_s``)."""
        acc = _IS_ACCEPTED[out.status]
        none = np.zeros(len(t), bool)
        jump = none if out.clock_jump is None else out.clock_jump
        stale = none if out.stale is None else out.stale
        seen = np.isfinite(t) & ~jump
        c = self._clock
        c["t_accepted"][slots[acc]] = t[acc]
        c["t_seen"][slots[seen]] = t[seen]
        self.counts["clock_jump"] += int(jump.sum())
        self.counts["stale"] += int(stale.sum())
        if self.stream.evict_after_s is not None and acc.any():
            now = float(np.max(t[acc]))
            here = set(out.flight_ids)
            seen_t = c["t_seen"]
            with np.errstate(invalid="ignore"):
                gone = [f for f, s in self._pool.slot.items()
                        if f not in here and not (now - seen_t[s] <= self.stream.evict_after_s)]
            if gone:
                self.remove(gone)
                self.counts["evicted"] += len(gone)


# ====================================================================== batch API
def resolve_config(model: NavigationModel, config: IntentConfig | EstimatorConfig | None = None,
                   reports: pd.DataFrame | None = None, **overrides) -> IntentConfig:
    """The :class:`IntentConfig` of a call: ``config`` (default :meth:`IntentConfig.from_model`) with overrides.

    Parameters
    ----------
    model : NavigationModel
    config : IntentConfig or EstimatorConfig, optional
        An :class:`EstimatorConfig` replaces the estimator of the model's configuration.
    reports : DataFrame, optional
        The data of the call: for ``estimator="auto"``, and for a model that records no estimator.
    **overrides
        :meth:`IntentConfig.replace_settings` names; also ``search`` (bool: ``search_paths``) and
        ``estimator_config`` (= ``estimator``; None: the configuration's). ``estimator="auto"``
        re-estimates the estimator from ``reports`` (:func:`estimator_for_data`) — the result then
        depends on the batch, which the default (the model's recorded estimator) does not.

    Notes
    -----
    The estimator, unless ``config`` is an :class:`IntentConfig` or one is given: the model's
    recorded one (:func:`hier_intent.inference.config.recorded_estimator`), so a flight's result
    does not depend on the other flights of ``reports``. A model that records none (the FAA-pattern
    model, model files written before the record, a learner fitted on an MCP table) gets, with
    ``reports``, the estimator chosen from them (:func:`estimator_for_data`, as the learner chooses
    it), with a logged warning: its results then depend on the table; learning the model with this
    version records the estimator. Without ``reports``: :meth:`EstimatorConfig.thesis`.
    """
    if isinstance(overrides.get("search"), (bool, np.bool_)):
        overrides["search_paths"] = bool(overrides.pop("search"))
    if "estimator_config" in overrides:
        est = overrides.pop("estimator_config")
        if est is not None:
            overrides["estimator"] = est
    if isinstance(config, EstimatorConfig):
        overrides.setdefault("estimator", config)
        config = None
    if isinstance(overrides.get("estimator"), str):
        if overrides["estimator"] != "auto" or reports is None:
            raise ValueError('estimator must be an EstimatorConfig, or "auto" with the reports it is estimated from')
        overrides["estimator"] = estimator_for_data(reports)
    if config is None:
        cfg = IntentConfig.from_model(model, **overrides)  # invalid settings fail first
        if "estimator" not in overrides and reports is not None and recorded_estimator(model) is None:
            log.warning("the model records no estimator: the estimator is chosen from the reports given, so "
                        "predictions depend on the table (learn the model with this version to fix that)")
            cfg = cfg.replace_settings(estimator=estimator_for_data(reports))
        return cfg
    if not isinstance(config, IntentConfig):
        raise ValueError(f"config must be an IntentConfig, got {type(config).__name__}")
    return config.replace_settings(**overrides)


def _prepare(reports: pd.DataFrame):
    """Sorted per-flight arrays of a reports table: (ids, starts, counts, columns, times)."""
    missing = [c for c in ("flight_id", "t", "east_m", "north_m", "alt_m") if c not in reports.columns]
    if missing:
        raise ValueError(f"reports table lacks columns {missing}")
    if len(reports) == 0:
        raise ValueError("the reports table is empty: nothing to predict")

    df = pd.DataFrame({"flight_id": reports["flight_id"].astype(str).to_numpy(),
                       "_t": time_seconds(reports["t"])})
    for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"):
        df[c] = reports[c].to_numpy(float) if c in reports.columns else np.nan
    df = df.sort_values(["flight_id", "_t"], kind="stable")
    fl = df["flight_id"].to_numpy()
    starts = np.flatnonzero(np.r_[True, fl[1:] != fl[:-1]])
    counts = np.diff(np.r_[starts, len(df)])
    cols = {c: df[c].to_numpy(float) for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")}
    return fl[starts].tolist(), starts, counts, cols, df["_t"].to_numpy(float)


def estimator_for_data(reports: pd.DataFrame) -> EstimatorConfig:
    """:func:`hier_intent.inference.extraction.estimator_config_for` of a reports table (the rule the
    learner applies: position + velocity ADS-B, position-only raw ADS-B, or a resampled source,
    whose noise is estimated from the table — so the result depends on which flights it holds)."""
    from .extraction import estimator_config_for

    d = pd.DataFrame({"flight_id": reports["flight_id"].astype(str).to_numpy(), "t": time_seconds(reports["t"])})
    for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"):
        d[c] = reports[c].to_numpy(float) if c in reports.columns else np.nan
    d = d.sort_values(["flight_id", "t"], kind="stable").drop_duplicates(["flight_id", "t"])
    return estimator_config_for(d)


def stream_reports(tracker: "IntentTracker", reports: pd.DataFrame, goal=None, progress: bool = False):
    """Feed a reports table to a tracker; yields ``(k, flight_ids, IntentUpdate)`` per batch.

    Flights are independent, so the k-th reports of all flights form one batched
    :meth:`IntentTracker.update` (k = 0, 1, …): the result equals flight-by-flight streaming.

    Parameters
    ----------
    tracker : IntentTracker
    reports : DataFrame
        Canonical reports table.
    goal : str or dict, optional
        A goal-state name for every flight, or ``{flight_id: name}``.
    progress : bool
    """
    ids, starts, counts, cols, tt = _prepare(reports)
    goal_of = None
    if goal is not None:
        gmap = goal if isinstance(goal, dict) else {f: goal for f in ids}
        goal_of = [gmap.get(f) for f in ids]
        tracker.goal_indices(goal_of, len(ids))  # validate the names before any work
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=int(counts.sum()), unit="report", desc="intent")
    try:
        for k in range(int(counts.max())):
            live = np.flatnonzero(counts > k)
            r = starts[live] + k
            fids = [ids[i] for i in live]
            out = tracker.update(fids, tt[r], cols["east_m"][r], cols["north_m"][r], cols["alt_m"][r],
                                 cols["v_east_mps"][r], cols["v_north_mps"][r],
                                 goals=None if goal_of is None else [goal_of[i] for i in live])
            if bar is not None:
                bar.update(len(r))
            yield k, fids, out
    finally:
        if bar is not None:
            bar.close()


def predict_reports(model: NavigationModel, reports: pd.DataFrame, config: IntentConfig | None = None, *,
                    goal=None, every: int = 1, airport: str | None = None, progress: bool = False,
                    prior=None, context=None, **overrides) -> pd.DataFrame:
    """Run the streaming inference over every report of every flight of a reports table.

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
        Canonical reports table (``flight_id``, ``t``, ``east_m``, ``north_m``, ``alt_m``, optional
        ``v_east_mps``, ``v_north_mps``).
    config : IntentConfig, optional
        Default :meth:`IntentConfig.from_model`: the estimator the model was learned with, so a
        flight's predictions do not depend on the other flights of the table (a model that
        records none: the estimator chosen from this table, with a warning; :func:`resolve_config`).
    goal : str or dict, optional
        A known goal-state name for every flight, or ``{flight_id: name}`` (informed search).
    every : int
        Write predictions for every N-th report of each flight (all reports are processed).
    airport : str, optional
        The data's airport; must match ``model.airport``.
    progress : bool
    prior : hier_intent.priors.ContextPrior, optional
        Context prior (default: the one the model file carries, else none;
        :mod:`hier_intent.inference.context_tilt`).
    context : context frame or DataFrame, optional
        Per-flight context features: an object with ``X`` (N, F) and ``index`` (N flight ids),
        as :mod:`hier_intent.context` builds, or a DataFrame of the prior's feature columns indexed
        by flight id. Default (with a prior): the prior's ``feature_names`` read from the reports'
        own columns, first value per flight (a column the reports lack is a one-line ValueError).
    **overrides
        Settings on top of ``config`` (:func:`resolve_config`): ``p_min``, ``horizon_s``,
        ``lookahead_s`` (a sequence or ``"start:stop:step"`` / ``"a,b,c"``), ``p_cl_min``,
        ``tau_cl``, ``p_min_informed``, ``estimator`` (``"auto"``: re-estimated from this table), ….

    Returns
    -------
    DataFrame
        One row per (flight, report time, path, look-ahead): ``flight_id``, ``t``,
        ``report_index``, ``path`` (0 = most probable), ``lookahead_s``, ``east_m``, ``north_m``,
        ``alt_m``, ``path_probability``, ``first_probability``, ``most_likely``, ``within_path``,
        ``source`` (``"intent"`` or ``"mode_only"``), ``path_states`` (the searched path: state
        names joined by ``">"``), ``path_continuation`` (the states the chain continuation
        appended, :func:`hier_intent.inference.search.continue_paths`), ``informed``, ``behavior``,
        ``p_thresh``, ``q1_best`` (unnormalised Q1(ŝ(1))),
        ``log_q1_best``, ``k_man``, ``s0``, ``s1``, ``has_history``, ``n_paths``, ``states_tested``,
        ``states_added``. Aircraft without a path (non-complying, or no path with P ≥ p_min) get
        one mode-only row per look-ahead with probability 1 and ``within_path`` = look-ahead ≤
        40 s (§5.4.1). Reports that give no estimate (e.g. a first report without position)
        produce no rows; ``attrs["summary"]`` counts them.

    Raises
    ------
    ValueError
        Missing columns, no reports, a model for another airport, an unknown goal, every < 1.
    """
    if int(every) < 1:
        raise ValueError(f"every must be ≥ 1, got {every}")
    if airport is not None and airport != model.airport:
        raise ValueError(f"the model is for airport {model.airport!r} but the data are from {airport!r}")
    _prepare(reports)  # bad tables fail before any work
    trk = IntentTracker(model, resolve_config(model, config, reports, **overrides), prior=prior)
    if trk.prior is not None:
        encoder = model_context_prior(model)[1] if prior is None else None  # the model's own prior: its encoder
        ctx = report_context(reports, trk.prior, encoder) if context is None else context
        trk.set_context(reports["flight_id"].astype(str).unique().tolist(), ctx)
    la = trk.config.lookahead
    names = np.array(trk.ma.names + ("",), dtype=object)  # index −1 → ""
    parts: list[dict] = []
    n_reports = n_valid = n_comp = 0
    n_flights = 0
    for k, fids, out in stream_reports(trk, reports, goal=goal, progress=progress):
        n_flights = max(n_flights, len(fids))
        n_reports += len(fids)
        n_valid += int(out.valid.sum())
        n_comp += int((out.behavior.behavior == COMPLYING).sum())
        if k % int(every) == 0:
            parts.append(prediction_rows(out, np.asarray(fids, dtype=object), k, names, la))
    if n_valid == 0:
        raise ValueError("no report gave a state estimate (every track is empty or lacks positions)")
    res = pd.concat([pd.DataFrame(p) for p in parts if len(p["t"])], ignore_index=True)
    res.attrs["summary"] = {"flights": n_flights, "reports": n_reports, "reports_with_estimate": n_valid,
                            "complying_reports": n_comp, "airport": model.airport,
                            "p_min": trk.config.search.p_min, "horizon_s": trk.config.search.t_max}
    return res


def classify_reports(model: NavigationModel, reports: pd.DataFrame, config: IntentConfig | None = None, *,
                     progress: bool = False, **overrides) -> pd.DataFrame:
    """Behavior classification of every report (algs. 2–4), without path search or prediction.

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
        Canonical reports table.
    config : IntentConfig, optional
        As :func:`predict_reports` (its ``classifier`` setting fills ``behavior``; any other
        setting: re-apply the rule to ``log_q1_best`` and ``k_man``).
    progress : bool
    **overrides
        As :func:`predict_reports` (e.g. ``p_cl_min``, ``tau_cl``).

    Returns
    -------
    DataFrame
        One row per report with an estimate: ``flight_id``, ``t``, ``behavior`` (1 complying, 0
        not), ``log_q1_best``, ``k_man``, ``p_thresh``, ``has_history``, ``s0``, ``s1`` (indices,
        −1 undefined), ``n_mcp_matched`` (navigation MCPs matched at this report), ``has_prior``
        (a history or the start-of-track pseudo-observation, :attr:`BehaviorResult.prior`). Feed
        ``log_q1_best`` and ``k_man`` to :func:`hier_intent.inference.classifier.classification_rates` for a
        ROC sweep over (p_cl_min, τ_cl).
    """
    _prepare(reports)
    trk = IntentTracker(model, resolve_config(model, config, reports, **overrides).replace_settings(search_paths=False))
    parts = []
    for _k, fids, out in stream_reports(trk, reports, progress=progress):
        v = out.valid
        beh = out.behavior
        nm = np.bincount(out.observations.row[out.observations.state >= 0], minlength=len(fids))
        parts.append({"flight_id": np.asarray(fids, dtype=object)[v], "t": out.t[v], "behavior": beh.behavior[v],
                      "log_q1_best": beh.log_q1_best[v], "k_man": beh.k_man[v], "p_thresh": beh.p_thresh[v],
                      "has_history": out.has_history[v], "s0": beh.s0[v], "s1": beh.s1[v],
                      "n_mcp_matched": nm[v], "has_prior": beh.prior[v]})
    return pd.concat([pd.DataFrame(p) for p in parts], ignore_index=True)


#: Methods of :func:`method_predictions`.
METHODS = ("state_only", "mode_only", "intent_mean", "intent_most_likely")


def method_predictions(model: NavigationModel, reports: pd.DataFrame, config: IntentConfig | None = None, *,
                       goal=None, every: int = 1, progress: bool = False, **overrides) -> pd.DataFrame:
    """Per report and look-ahead, the prediction of each method (for scoring against truth).

    Methods (:data:`METHODS`): ``state_only`` and ``mode_only`` (§5.4.1, for every aircraft),
    ``intent_mean`` (probability-weighted mean over the paths) and ``intent_most_likely`` (the
    path whose first segment is most likely) — both fall back to mode-only where the aircraft has
    no path (non-complying, or no path with P ≥ p_min), as the tracker's :class:`Prediction`.
    Parameters as :func:`predict_reports`.

    Returns
    -------
    DataFrame
        ``flight_id``, ``t``, ``lookahead_s``, ``method``, ``east_m``, ``north_m``, ``alt_m``,
        ``behavior`` (1/0), ``n_paths``, ``informed``; reports with an estimate only, every N-th
        report of each flight.

    Raises
    ------
    ValueError
        As :func:`predict_reports` (every < 1, bad tables), or no report gave a state estimate.
    """
    if int(every) < 1:
        raise ValueError(f"every must be ≥ 1, got {every}")
    _prepare(reports)
    trk = IntentTracker(model, resolve_config(model, config, reports, **overrides))
    la = trk.config.lookahead
    parts = []
    Q = len(la)
    for k, fids, out in stream_reports(trk, reports, goal=goal, progress=progress):
        if k % int(every):
            continue
        v = np.flatnonzero(out.valid)
        if not len(v):
            continue
        pr = out.prediction
        fa = np.asarray(fids, dtype=object)[v]
        for name, arr in (("state_only", pr.state_only), ("mode_only", pr.mode_only), ("intent_mean", pr.mean),
                          ("intent_most_likely", pr.most_likely)):
            x = arr[v]
            parts.append(pd.DataFrame({
                "flight_id": np.repeat(fa, Q), "t": np.repeat(out.t[v], Q), "lookahead_s": np.tile(la, len(v)),
                "method": name, "east_m": x[..., 0].ravel(), "north_m": x[..., 1].ravel(), "alt_m": x[..., 2].ravel(),
                "behavior": np.repeat(out.behavior.behavior[v], Q), "n_paths": np.repeat(out.paths.n_paths[v], Q),
                "informed": np.repeat(out.paths.informed[v], Q)}))
    if not parts:
        raise ValueError("no report gave a state estimate")
    return pd.concat(parts, ignore_index=True)


def prediction_rows(out: IntentUpdate, fids, k: int, names, la) -> dict:
    """Output rows of one update as columns (the rows of :func:`predict_reports`, whose docstring
    names them): ``fids`` (B,) object flight ids of the update, ``k`` the report index written,
    ``names`` the model's state names with ``""`` appended (index −1), ``la`` (Q,) look-ahead s."""
    Q = len(la)
    ps = out.paths
    pr = out.prediction
    beh = out.behavior
    valid = out.valid
    has = ps.n_paths > 0
    # intent rows: one per (path, look-ahead)
    n = len(ps)
    a_p = ps.aircraft
    path_idx = np.arange(n) - ps.offsets[a_p]
    ml = np.zeros(n, bool)
    mlp = pr.paths.most_likely_path
    ml[mlp[mlp >= 0]] = True
    searched = ps.n_searched
    assert searched is not None  # PathSet.__post_init__ fills it
    state_str = _joined([">".join(names[s] for s in ps.states[i, :searched[i]]) for i in range(n)])
    cont_str = _joined([">".join(names[s] for s in ps.states[i, searched[i]:ps.length[i]]) for i in range(n)])
    # mode-only rows: valid aircraft without paths
    mo = np.flatnonzero(valid & ~has)
    a_all = np.concatenate([a_p, mo])
    npath = len(a_all)
    pos = np.concatenate([pr.paths.path_positions.reshape(n, Q, 3), pr.mode_only[mo]], axis=0)
    within = np.concatenate([pr.paths.within_path.reshape(n, Q),
                             np.broadcast_to(la[None, :] <= NO_INTENT_WINDOW_S, (len(mo), Q))], axis=0)
    rep = lambda v: np.repeat(v, Q)  # noqa: E731
    src = np.concatenate([np.full(n, "intent", dtype=object), np.full(len(mo), "mode_only", dtype=object)])
    bname = np.where(beh.behavior[a_all] == COMPLYING, "complying", "non-complying").astype(object)
    return {
        "flight_id": rep(fids[a_all]) if npath else np.zeros(0, dtype=object),
        "t": rep(out.t[a_all]),
        "report_index": np.full(npath * Q, k, np.int64),
        "path": rep(np.concatenate([path_idx, np.zeros(len(mo), np.int64)])),
        "lookahead_s": np.tile(la, npath),
        "east_m": pos[..., 0].ravel(), "north_m": pos[..., 1].ravel(), "alt_m": pos[..., 2].ravel(),
        "path_probability": rep(np.concatenate([ps.probability, np.ones(len(mo))])),
        "first_probability": rep(np.concatenate([ps.first_probability, np.ones(len(mo))])),
        "most_likely": rep(np.concatenate([ml, np.ones(len(mo), bool)])),
        "within_path": within.ravel(),
        "source": rep(src),
        "path_states": rep(np.concatenate([state_str, np.full(len(mo), "", dtype=object)])),
        "path_continuation": rep(np.concatenate([cont_str, np.full(len(mo), "", dtype=object)])),
        "informed": rep(ps.informed[a_all]),
        "behavior": rep(bname),
        "p_thresh": rep(beh.p_thresh[a_all]),
        "q1_best": rep(np.exp(beh.log_q1_best[a_all])),
        "log_q1_best": rep(beh.log_q1_best[a_all]),
        "k_man": rep(beh.k_man[a_all]),
        "s0": rep(names[beh.s0[a_all]]),
        "s1": rep(names[beh.s1[a_all]]),
        "has_history": rep(out.has_history[a_all]),
        "n_paths": rep(ps.n_paths[a_all]),
        "states_tested": rep(ps.n_tested[a_all]),
        "states_added": rep(ps.n_added[a_all]),
    }


def _joined(texts: list[str]) -> np.ndarray:
    """``texts`` as a 1-D object array (one string per path)."""
    out = np.empty(len(texts), dtype=object)
    out[:] = texts
    return out
