"""Behavior classification (thesis algs. 3–4, eqs. 5.20–5.27), batched over aircraft.

Per report and aircraft:

* alg. 4 — k_man counts the reports since the last observed navigation state that did not fit
  the model (initially 0; reset to 0, and the navigation history rejected, when one does not
  fit); p_man = exp(−k_man / τ_cl) (eq. 5.25; with τ_cl = 0, p_man = 1 at k_man = 0 and 0
  after); p_thresh = max(p_man, p_cl_min) (eq. 5.26). Alg. 4 (thesis p. 116, lines 3–5) also sets
  k_man ← 0 at **every** update while max P(S(0)) = 0 — before the first observed navigation
  state and from a rejection until a new history starts — so p_man = 1 there: an aircraft with
  no valid navigation history is not classified complying ("we are certain that a pilot is not
  navigating using a previously observed path"). :func:`effective_k_man` applies that rule
  (``ClassifierParams.no_history_resets``; default None = what the model file records,
  :data:`hier_intent.inference.matching.NO_HISTORY_KEY`, False for a model without the record — the
  models ``hier-intent reproduce`` learns record True) to the tracker's counter, which counts
  from the last rejection (documented difference: once a new history starts, the count includes
  the reports without a history, so p_man decays from the rejection, not from the new history's
  start). ``no_history_resets=False`` is the earlier reading (k_man reset only at a rejection).
* alg. 3 — ŝ(0) = argmax P(S(0)) when a history exists (eq. 5.23); ŝ(1) = argmax Q1 over the
  states reachable from ŝ(0) (eq. 5.24; over all states without a history); reject H0
  (complying) when Q1(ŝ(1)) < p_thresh (eq. 5.21). The test uses the **unnormalised** Q1
  (docs/thesis.md §6 note: the normalised P(s(1)) is ≥ 1/S, so the thesis's sweep of p_cl_min over
  1e-12…1 only makes sense for Q1);
* refinement (§5.2.5, eq. 5.27) — if complying and ŝ(0) is defined, the states not reachable
  from ŝ(0) get probability 0 and P(s(1)) is renormalised (in log space).
* start of track (extension (a design choice), docs/behavior_classifier.md; off for the thesis) — with
  the model's ``start_state_min`` π_start (:func:`hier_intent.inference.matching.start_state_mask`), an
  aircraft that has observed no navigation state and had no history rejected since its track
  started (``at_start``) is at the chain's start: its "previous state" is the HMM's initial
  distribution π0, ŝ(1) is taken among the start states {π0 ≥ π_start} (eq. 5.24 with A(ŝ(0))
  replaced by them), alg. 4's no-history rule does not apply to it (k_man counts from the
  track's start, so p_man = exp(−k_man/τ_cl) as with a history) and, if complying, P(s(1)) is
  refined to the start states (eq. 5.27). After a rejection the thesis's rule holds (p_man = 1).
  :attr:`BehaviorResult.prior` marks the reports with a history or this pseudo-observation.

:func:`classification_rates` re-applies the decision rule to recorded (Q1(ŝ(1)), k_man) pairs
for a grid of (p_cl_min, τ_cl): the decision is the only place the two parameters enter, so a
ROC sweep needs one pass of the tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .matching import ModelArrays, log_normalise

__all__ = ["ClassifierParams", "BehaviorResult", "p_man", "effective_k_man", "classify_behavior", "classification_rates",
           "COMPLYING", "NON_COMPLYING", "UNKNOWN"]

#: Behavior codes of :attr:`BehaviorResult.behavior`.
COMPLYING, NON_COMPLYING, UNKNOWN = 1, 0, -1


@dataclass(frozen=True)
class ClassifierParams:
    """Parameters of algs. 3–4.

    Attributes
    ----------
    p_cl_min : float
        Floor of the threshold, p_cl_min ∈ [0, 1] (eq. 5.26). Default 1e-4 (thesis §6.1.1:
        FPR < 0.05 at TPR ≈ 0.83 with τ_cl = 0; "of order 1e-4" with τ_cl = 10 s).
    tau_cl : float, reports
        Time constant τ_cl of p_man (eq. 5.25), in reports (= s at 1 Hz). Default 10.
    no_history_resets : bool or None
        Alg. 4 lines 3–5: k_man = 0 (p_man = 1) while there is no valid navigation history
        (:func:`effective_k_man`; module docstring). None (default): the model's record
        (``ModelArrays.no_history_resets``).
    start_of_track : bool or None
        The start-of-track pseudo-observation (module docstring). None (default): on when the
        model records start states (``ModelArrays.start``); False: the thesis; True requires
        them.
    """

    p_cl_min: float = 1e-4
    tau_cl: float = 10.0
    no_history_resets: bool | None = None
    start_of_track: bool | None = None

    def __post_init__(self):
        if not (0.0 <= self.p_cl_min <= 1.0):
            raise ValueError(f"p_cl_min must lie in [0, 1], got {self.p_cl_min}")
        if not (self.tau_cl >= 0.0 and np.isfinite(self.tau_cl)):
            raise ValueError(f"tau_cl must be finite and ≥ 0, got {self.tau_cl}")


def p_man(k_man, tau_cl: float):
    """p_man = exp(−k_man / τ_cl) (eq. 5.25); for τ_cl = 0: 1 at k_man = 0, else 0."""
    k = np.asarray(k_man, float)
    if tau_cl == 0:
        return np.where(k > 0, 0.0, 1.0)
    return np.exp(-k / tau_cl)


def effective_k_man(k_man, has_history, no_history_resets: bool = True):
    """k_man as alg. 4 uses it: 0 wherever max P(S(0)) = 0 (no valid history), else ``k_man``.

    Parameters
    ----------
    k_man : array of int
        Reports since the last rejection (the tracker's counter).
    has_history : array of bool, or None
        A non-rejected navigation history exists (None: the rule is not applied).
    no_history_resets : bool
        False returns ``k_man`` unchanged (the reset only at a rejection).
    """
    k = np.asarray(k_man)
    if not no_history_resets or has_history is None:
        return k
    return np.where(np.asarray(has_history, bool), k, 0)


@dataclass
class BehaviorResult:
    """Alg. 3 on N aircraft.

    Attributes
    ----------
    behavior : (N,) int8
        :data:`COMPLYING` (1) or :data:`NON_COMPLYING` (0).
    p_thresh : (N,)
        max(p_man, p_cl_min) (eq. 5.26).
    p_man : (N,)
        From :func:`effective_k_man` (eq. 5.25).
    k_man : (N,) int64
        The tracker's counter (reports since the last rejection), as given.
    s0 : (N,) int64
        ŝ(0) (eq. 5.23), −1 where undefined (no history).
    s1 : (N,) int64
        ŝ(1) (eq. 5.24).
    log_q1_best : (N,)
        log Q1(ŝ(1)), unnormalised (compared with log p_thresh).
    p_next : (N, S)
        P(s(1) | ŝ(0), x̂, m̂) after refinement (eq. 5.27) where complying with a history, else
        P(s(1) | x̂, m̂) (eq. 5.17).
    refined : (N,) bool
        The refinement applied.
    prior : (N,) bool
        A valid history or the start-of-track pseudo-observation (where alg. 4's no-history
        rule does not apply); equals ``has_history`` without the start-of-track option.
    """

    behavior: np.ndarray
    p_thresh: np.ndarray
    p_man: np.ndarray
    k_man: np.ndarray
    s0: np.ndarray
    s1: np.ndarray
    log_q1_best: np.ndarray
    p_next: np.ndarray
    refined: np.ndarray
    prior: np.ndarray | None = None

    @property
    def complying(self) -> np.ndarray:
        return self.behavior == COMPLYING

    @property
    def q1_best(self) -> np.ndarray:
        """Q1(ŝ(1)) (may be 0 in double precision where log_q1_best < −745)."""
        return np.exp(self.log_q1_best)


def classify_behavior(ma: ModelArrays, log_q1, belief, has_history, k_man,
                      params: ClassifierParams, at_start=None) -> BehaviorResult:
    """Algs. 3–4 and the refinement (eqs. 5.21–5.27), given this report's k_man.

    Parameters
    ----------
    ma : ModelArrays
    log_q1 : (N, S)
        log Q1 (:func:`hier_intent.inference.matching.next_state_likelihood`).
    belief : (N, S)
        P(S(0)) (rows of aircraft without a history are ignored).
    has_history : (N,) bool
        A non-rejected navigation history exists (max P(S(0)) > 0).
    k_man : (N,) int
        Reports since the last navigation state that did not fit (alg. 4, already updated for
        this report by the caller).
    params : ClassifierParams
    at_start : (N,) bool, optional
        No history has been rejected (no observation failed to fit) since the track started:
        the start-of-track pseudo-observation applies where there is no history (module
        docstring). None: nowhere.

    Returns
    -------
    BehaviorResult
    """
    log_q1 = np.asarray(log_q1, float)
    N, S = log_q1.shape
    has_history = np.asarray(has_history, bool)
    k_man = np.asarray(k_man, np.int64)
    use_start = ma.start is not None if params.start_of_track is None else bool(params.start_of_track)
    if use_start and ma.start is None:
        raise ValueError("start_of_track needs a model with start states (learner start_state_min)")
    start = np.zeros(N, bool)
    if use_start and at_start is not None:
        start = ~has_history & np.asarray(at_start, bool)
    prior = has_history | start
    rule = ma.no_history_resets if params.no_history_resets is None else bool(params.no_history_resets)
    pm = p_man(effective_k_man(k_man, prior, rule), params.tau_cl)  # alg. 4
    p_thresh = np.maximum(pm, params.p_cl_min)  # eq. 5.26
    s0 = np.where(has_history, np.argmax(np.asarray(belief, float), axis=1), -1)  # eq. 5.23
    reach = np.ones((N, S), bool)
    if has_history.any():
        reach[has_history] = ma.reach[s0[has_history]]
    if start.any():
        reach[start] = ma.start  # s(1) ~ π0: the start states
    masked = np.where(reach, log_q1, -np.inf)
    s1 = np.argmax(masked, axis=1)  # eq. 5.24
    best = masked[np.arange(N), s1]
    with np.errstate(divide="ignore"):
        complying = best >= np.log(p_thresh)  # eq. 5.21 (reject H0 when Q1(ŝ(1)) < p_thresh)
    refined = complying & prior
    log_p = np.where(refined[:, None], masked, log_q1)  # eq. 5.27: zero unreachable states
    lp, _ = log_normalise(log_p)
    return BehaviorResult(np.where(complying, 1, 0).astype(np.int8), p_thresh, pm, k_man, s0.astype(np.int64),
                          s1.astype(np.int64), best, np.exp(lp), refined, prior)


def classification_rates(log_q1_best, k_man, positive, p_cl_min_grid, tau_cl_grid, has_history=None,
                         no_history_resets: bool = True) -> list[dict]:
    """True/false positive rates of alg. 3 over a (p_cl_min, τ_cl) grid from recorded reports.

    Parameters
    ----------
    log_q1_best : (R,)
        log Q1(ŝ(1)) per report (:attr:`BehaviorResult.log_q1_best`).
    k_man : (R,) int
    positive : (R,) bool
        True for reports of complying flights (thesis §7: every report of an airport-operations
        flight).
    p_cl_min_grid, tau_cl_grid : sequences of float
    has_history : (R,) bool, optional
        Recorded "valid history" per report (or :attr:`BehaviorResult.prior` with the
        start-of-track option): with ``no_history_resets`` the alg. 4 rule of
        :func:`effective_k_man` is applied (as :func:`classify_behavior` does). Without it, the
        recorded ``k_man`` is used as is.
    no_history_resets : bool

    Returns
    -------
    list of dict
        ``{"p_cl_min", "tau_cl_s", "tpr", "fpr"}`` per grid point (NaN rate where a class is empty).
    """
    lq = np.asarray(log_q1_best, float)
    k = np.asarray(effective_k_man(k_man, has_history, no_history_resets), float)
    pos = np.asarray(positive, bool)
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    out = []
    for tau in tau_cl_grid:
        pm = p_man(k, float(tau))
        for p in p_cl_min_grid:
            with np.errstate(divide="ignore"):
                comp = lq >= np.log(np.maximum(pm, float(p)))
            tpr = float((comp & pos).sum() / n_pos) if n_pos else float("nan")
            fpr = float((comp & ~pos).sum() / n_neg) if n_neg else float("nan")
            out.append({"p_cl_min": float(p), "tau_cl_s": float(tau), "tpr": tpr, "fpr": fpr})
    return out
