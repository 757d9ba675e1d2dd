"""Learning a navigation model from tracks: MCPs → states → HMM → :class:`NavigationModel` (thesis ch. 4).

docs/thesis.md §5. :class:`NavigationModelLearner` glues the pieces, scikit-learn style:

1. **Observations** — :func:`hier_intent.inference.extraction.extract_mcps`: every track through the online
   estimator (IMM + CUSUM), typed MCPs (CV→CT, CH→CD, CD→CH) and goal events (runway thresholds,
   pattern entry points; :class:`hier_intent.inference.extraction.GoalEventRules`). MCPs flagged ``at_start``
   (change time within ``warmup_s`` of a track's start) are left out unless ``include_at_start``.
2. **States** — :class:`hier_intent.learning.clustering.NavigationStateClustering` (k-means per kind,
   ``n_clusters="thesis"|"auto"|dict``) ∪ the airport's goal states
   (:func:`hier_intent.navigation.goal_navigation_states`, not learned).
3. **Labels** — every MCP and goal event matched by thesis alg. 2
   (:func:`hier_intent.inference.extraction.label_mcps`), the same rule online inference applies, so the
   observation model O describes what the online matcher will see. One sequence per flight.
4. **HMM** — ``method``:

   * ``"em"``: :class:`hier_intent.learning.baum_welch.BaumWelchHMM`, fully connected uniform start →
     converge → prune π_ij < ``prune_threshold`` → renormalise → re-estimate;
   * ``"pyro-map"``: the fully connected phase by :class:`hier_intent.learning.pyro_hmm.PyroMAPHMM` (MAP with
     flat Dirichlet priors = maximum likelihood, L-BFGS, from the same uniform start), then
     pruning, then the re-estimation on the sparse structure by EM (Baum–Welch keeps the zeros),
     or with ``map_pruned="pyro"`` by ``PyroMAPHMM`` too (its likelihood stays finite with
     structural zeros; ``iterations["pruned_map"]`` = its loss evaluations). The default stays EM:
     a log-space likelihood (``DiscreteHMM``'s log-matrix products over impossible state pairs)
     gives NaN gradients on navigation data (block-diagonal O, pruned Π). ``n_iter_``
     = MAP loss evaluations + EM iterations (or + pruned-phase MAP loss evaluations);
   * ``"pyro-vi"``: the EM fit first, then :class:`hier_intent.learning.pyro_hmm.PyroVIHMM` started from EM's
     fully connected estimate (docs/navigation_model.md; its exact zeros floored at 1e-10/S so that
     no transition is structurally excluded and VI decides), flat Dirichlet priors. Sparse
     structure rule (a design choice): keep π_ij when the lower end of its 90% posterior interval is ≥
     ``vi_support`` (default 0.01: the data make it 95% sure that the transition has probability
     ≥ 1%); a row left empty keeps its largest posterior-mean entry; then, while a training
     flight has zero likelihood, the dropped transition with the largest expected count over those
     flights (under the fully connected posterior mean) is restored; the kept posterior means are
     renormalised (no re-fit, for the reason above). π0 and O are the posterior means. The
     posterior s.d. and 90% central interval of every stored transition, given the kept
     structure (row i restricted to its kept set A: π_ij ~ Beta(α_ij, α_iA − α_ij), whose mean is
     the stored π_ij), go into ``learner["vi"]`` (aligned with the model's csr ``data``).
     ``loglik_full_`` is that of the fully connected posterior mean, ``loglik_pruned_`` of the
     returned model; ``n_iter_`` = EM iterations.

   The observation start is block-diagonal by kind: O[j, k] = the share of state j's Gaussian
   mass, over the training MCPs of j's kind, on the MCPs that alg. 2 labels k (as
   :meth:`NavigationStateClustering.observation_init`, with alg. 2 labels instead of nearest
   centroids); identity for goal states.

**Which flights** (``behavior_filter``). The navigation model is the model of *complying*
traffic (docs/thesis.md §6: non-complying behaviour is what the classifier must reject). With labels
(simulated data), pass only the complying flights (what ``hier-intent reproduce`` does). Without
labels (TrajAir, real ADS-B) (a design choice):

* ``behavior_filter="goal-events"``: learn from the flights with at least one goal event (a
  crossing of a published goal state's gate — a runway threshold or a pattern entry point —
  :class:`hier_intent.inference.extraction.GoalEventRules`): such a flight is an airport operation. On the
  600 simulated training flights of docs/navigation_model.md this keeps 267 flights, 99.6% of
  them airport operations, 89% of all airport operations;
* ``behavior_filter="self-training"``: start from the goal-event flights (every flight if none
  has a goal event), classify every report of every training flight with the threshold
  classifier (algs. 3–4, ``self_training_params``, the model's inference settings), keep the
  flights with at least ``self_training_min_share`` of their reports classified complying,
  re-learn on their MCPs (the extraction is done once), and repeat ``self_training_iter`` times
  (stopping early when the kept set no longer changes). The kept flights per round go into
  ``learner["self_training"]``.

**Presets** (``preset``, :data:`LEARNER_PRESETS`). The defaults are the project's recommended
settings (``"recommended"``: k = 11 / 20 / 20, 8 exit states, 16 entry points at 3 σ, chosen on
validation data, docs/navigation_model.md); ``preset="thesis"`` gives the thesis's configuration
(k = 11 / 7 / 6, no exit or entry states). Explicit arguments override the preset.

**What the model file records for inference.** The estimator configuration the MCPs were
extracted with (its noise estimated from the training data when not given,
:data:`hier_intent.inference.config.ESTIMATOR_KEY`), the observation rules (``warmup_s``,
``include_at_start``, ``goal_rules``), the preset and its online-inference matching settings
(``inference``, :class:`hier_intent.inference.config.MatchingConfig`: the gate
:data:`hier_intent.inference.matching.MATCH_GATE_KEY` — an MCP matches a state only within that
many σ, :func:`hier_intent.inference.matching.match_gate_log_q0` —, the no-history rule, the start
states, the distance-term ceiling) and the learned entry points.
:meth:`hier_intent.inference.config.IntentConfig.from_model` restores them, so a model is inferred
with the estimator and rules it was learned with, on any batch of flights. The matching settings
do not change the learning (the training labels are alg. 2's, ungated), except the classification
of ``behavior_filter="self-training"``.

**Entry points** (``entry_points=k``; None: none). Where complying tracks *start* (first report:
arrivals entering the airspace, departures on the runway) is clustered like the exit events
(:func:`hier_intent.learning.clustering.exit_navigation_states`) into k points with a spread; the model file
records them in ``learner["entry_points"]`` (:data:`hier_intent.inference.matching.ENTRY_POINTS_KEY`) with
the gate g. Online, the classifier's start-of-track pseudo-observation (``start_state_min``)
then applies only to a track whose first report lies within g σ of an entry point — a track that
appears in the middle of the airspace has no start-of-track prior [a design choice; not in the thesis].

**Exit states** (``exit_states=k``; None: none, the thesis). Complying flights that depart end
where they leave the modelled region; without a state there, a departing aircraft past its last
level-off has no state ahead (Q1 low, the classifier rejects it). The *exit event* of a flight
(:func:`exit_events`) is its last report when that lies at ≥ ``exit_min_range_frac`` × the
airport's ``airspace_radius_m`` and flies outbound (radial speed > 0). The exit events of the
training flights are clustered (:func:`hier_intent.learning.clustering.exit_navigation_states`, k-means on
the horizontal position) into k states of kind ``goal`` named ``exit_i`` (fixed position and
spread from their members, observed exactly like goal states), each event is labelled with its
cluster and appended, last, to its flight's sequence (as goal events are), and Baum–Welch learns
the transitions into them. An exit state's row is set terminal (self-transition 1, so alg. 5
stops there; as a sequence's last observation its row does not enter p(Y | λ)). No training
flight with an exit event: no exit states (the record says ``n_events`` 0). The model file
lists them in ``learner["exit_states"]`` (:data:`hier_intent.navigation.EXIT_STATES_KEY`;
:attr:`NavigationModel.exit_states`); the file version is unchanged.

Goal states that no flight reaches (no event) cannot be learned: they are left out of the HMM fit
and put back as terminal states (self-transition 1, never entered, π0 = 0, observed exactly) —
a documented repair, listed in ``data_summary["unobserved_goal_states"]``. Without it their rows
would stay at the uniform start and add S successors each to the branching factor.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd
import scipy.sparse as sp
from scipy.special import logsumexp
from scipy.stats import beta as beta_dist
from sklearn.base import BaseEstimator
from threadpoolctl import threadpool_limits

from hier_intent.airports import Airport, load_airport
from hier_intent.model import TCPKind
from hier_intent.navigation import EXIT_PREFIX, EXIT_STATES_KEY, NavigationModel, goal_navigation_states
from hier_intent.units import time_seconds
from hier_intent.inference.extraction import (
    GoalEventRules,
    MCPTable,
    estimator_config_for,
    extract_mcps,
    label_mcps,
    mcp_sequences,
)
from hier_intent.inference.hmm import TimeMajorBatch, expected_counts, log_likelihood, pad_sequences

from .baum_welch import BaumWelchHMM, prune_transitions
from .clustering import TCP_KINDS, NavigationStateClustering, exit_navigation_states

__all__ = ["NavigationModelLearner", "observation_start", "subset_table", "sequence_rows", "exit_events", "track_starts", "METHODS",
           "BEHAVIOR_FILTERS", "LEARNER_PRESETS", "PRESET_PARAMS", "FROM_PRESET"]

METHODS = ("em", "pyro-map", "pyro-vi")
#: ``behavior_filter`` values of :class:`NavigationModelLearner`.
BEHAVIOR_FILTERS = (None, "goal-events", "self-training")


def subset_table(table: MCPTable, flight_ids) -> MCPTable:
    """The rows and flights of ``table`` whose flight id is in ``flight_ids`` (order kept)."""
    keep = set(str(f) for f in flight_ids)
    f = table.frame[table.frame["flight_id"].astype(str).isin(keep)].reset_index(drop=True)
    fl = table.flights[table.flights["flight_id"].astype(str).isin(keep)].reset_index(drop=True)
    return MCPTable(f, fl, table.airport, dict(table.config))


def sequence_rows(table: MCPTable, model, include_at_start: bool = False) -> tuple[list[np.ndarray], list[str]]:
    """Row positions in ``table.frame`` of every observation of
    :func:`hier_intent.inference.extraction.mcp_sequences` (same sequences, same order).

    The rows are the labelled ones that ``mcp_sequences`` keeps (label ≥ 0, not ``at_start``
    unless ``include_at_start``); the labels at them are checked to be its sequences.

    Returns
    -------
    rows : list of (T_l,) int
    flight_ids : list of str
    """
    seqs, fids = mcp_sequences(table, model, include_at_start=include_at_start, return_flight_ids=True)
    labels, _ = label_mcps(table.frame, model)
    keep = labels >= 0
    if not include_at_start:
        keep &= ~table.frame["at_start"].to_numpy(bool)
    pos = np.flatnonzero(keep)
    rows = np.split(pos, np.cumsum([len(s) for s in seqs])[:-1]) if seqs else []
    if len(pos) != sum(len(s) for s in seqs) or any(not np.array_equal(labels[r], s) for r, s in zip(rows, seqs)):
        raise RuntimeError("sequence_rows: the rows do not reproduce mcp_sequences")
    return rows, fids


def exit_events(data, airport: Airport, min_range_frac: float = 0.5) -> pd.DataFrame:
    """Exit events: the last report of every flight that leaves the modelled region outbound.

    A flight ends in an exit when its last report lies at ≥ ``min_range_frac`` ×
    ``airport.airspace_radius_m`` from the airport origin with a positive radial ground speed
    (flying away). The event is an observation of an exit state (module docstring).

    Parameters
    ----------
    data : DataFrame or list of Track
        Canonical reports (``flight_id``, ``t``, ``east_m``, ``north_m``, ``alt_m``,
        ``v_east_mps``, ``v_north_mps``) or tracks.
    airport : Airport
    min_range_frac : float

    Returns
    -------
    DataFrame
        Rows in :data:`hier_intent.inference.extraction.MCP_COLUMNS` (kind ``goal``, ``t_change`` =
        ``t_detect`` = the last report time, ``goal`` = "" until labelled), one per exiting flight.
    """
    if isinstance(data, pd.DataFrame):
        need = ["flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]
        miss = [c for c in need if c not in data.columns]
        if miss:
            raise ValueError(f"exit_events: the reports lack columns {miss}")
        last = data.sort_values(["flight_id", "t"], kind="stable").groupby("flight_id", sort=False).tail(1)
        fid = last["flight_id"].astype(str).to_numpy()
        t = last["t"].to_numpy(float)
        X = last[["east_m", "north_m", "alt_m"]].to_numpy(float)
        V = last[["v_east_mps", "v_north_mps"]].to_numpy(float)
    else:
        tracks = [tr for tr in data if len(tr)]
        fid = np.array([str(tr.flight_id) for tr in tracks], dtype=object)
        t = np.array([float(tr.t[-1]) for tr in tracks])
        X = np.array([[tr.east[-1], tr.north[-1], tr.alt[-1]] for tr in tracks], float).reshape(-1, 3)
        V = np.array([[tr.v_east[-1], tr.v_north[-1]] for tr in tracks], float).reshape(-1, 2)
    r = np.hypot(X[:, 0], X[:, 1])
    v_rad = (X[:, 0] * V[:, 0] + X[:, 1] * V[:, 1]) / np.maximum(r, 1e-9)
    out = (r >= float(min_range_frac) * airport.airspace_radius_m) & (v_rad > 0.0)
    n = int(out.sum())
    return pd.DataFrame({
        "flight_id": fid[out], "kind": [TCPKind.GOAL.value] * n, "plane": ["goal"] * n,
        "t_change": t[out], "t_detect": t[out], "east_m": X[out, 0], "north_m": X[out, 1], "alt_m": X[out, 2],
        "v_east_mps": V[out, 0], "v_north_mps": V[out, 1], "v_up_mps": np.zeros(n),
        "sd_h_m": np.zeros(n), "sd_v_m": np.zeros(n), "goal": [""] * n, "at_start": np.zeros(n, bool)})


def track_starts(data) -> np.ndarray:
    """(n, 3) m: the first report's position of every flight (reports table or tracks)."""
    if isinstance(data, pd.DataFrame):
        miss = [c for c in ("flight_id", "t", "east_m", "north_m", "alt_m") if c not in data.columns]
        if miss:
            raise ValueError(f"track_starts: the reports lack columns {miss}")
        first = data.sort_values(["flight_id", "t"], kind="stable").groupby("flight_id", sort=False).head(1)
        X = first[["east_m", "north_m", "alt_m"]].to_numpy(float)
    else:
        X = np.array([[tr.east[0], tr.north[0], tr.alt[0]] for tr in data if len(tr)], float).reshape(-1, 3)
    X = X[np.all(np.isfinite(X), axis=1)]
    if len(X) == 0:
        raise ValueError("track_starts: no finite first report")
    return X


def _with_exit_events(table: MCPTable, events: pd.DataFrame) -> MCPTable:
    """``table`` with the labelled exit events appended as goal events, last in their flights."""
    order = {f: i for i, f in enumerate(table.flights["flight_id"].astype(str))}
    f = pd.concat([table.frame, events[list(table.frame.columns)]], ignore_index=True)
    code = f["flight_id"].astype(str).map(order).to_numpy()
    f = f.iloc[np.argsort(code, kind="stable")].reset_index(drop=True)
    f = f.astype({"flight_id": object, "kind": object, "plane": object, "goal": object, "at_start": bool})
    return MCPTable(f, table.flights, table.airport, dict(table.config))


def observation_start(frame: pd.DataFrame, labels: np.ndarray, states) -> np.ndarray:
    """Baum–Welch start of O from alg. 2 labels (module docstring), shape (S, S), rows sum to 1.

    Parameters
    ----------
    frame : DataFrame
        The training rows (``kind``, ``east_m``, ``north_m``, ``alt_m``).
    labels : (n,) int
        Their state labels (≥ 0).
    states : sequence of NavigationState
        Indices 0..S−1.
    """
    S = len(states)
    O = np.zeros((S, S))
    X = frame[["east_m", "north_m", "alt_m"]].to_numpy(float)
    kinds = frame["kind"].to_numpy()
    for j, s in enumerate(states):
        if s.kind == TCPKind.GOAL:
            O[j, j] = 1.0
            continue
        rows = np.flatnonzero(kinds == s.kind.value)
        if rows.size == 0:
            raise ValueError(f"state {s.name} has no MCPs of its kind {s.kind.value}")
        d = X[rows] - np.asarray(s.mean, float)
        logn = -0.5 * (d[:, 0] ** 2 + d[:, 1] ** 2) / s.var_h - 0.5 * d[:, 2] ** 2 / s.var_v
        tot = logsumexp(logn)
        lab = labels[rows]
        for k in np.unique(lab):
            O[j, k] = np.exp(logsumexp(logn[lab == k]) - tot)
        O[j] /= O[j].sum()
    return O


def _vi_structure(mean, lower, support, startprob, emission, seqs):
    """Sparse transitions from VI (module docstring): returns (P, number of restored transitions).

    Keep the entries whose 90% lower bound is ≥ ``support``; a row left empty keeps its largest
    mean. Then, while a training sequence has zero likelihood, restore the dropped transition with
    the largest expected count over those sequences under the fully connected posterior mean.
    """
    keep = (lower >= support) & (mean > 0)
    for i in np.flatnonzero(~keep.any(axis=1)):
        keep[i, int(np.argmax(mean[i]))] = True
    n_restored = 0
    M = emission.shape[1]
    while True:
        P = np.where(keep, mean, 0.0)
        P /= P.sum(axis=1, keepdims=True)
        bad = ~np.isfinite(log_likelihood(startprob, P, emission, pad_sequences(seqs, M)))
        if not bad.any():
            return P, n_restored
        failing = pad_sequences([seqs[i] for i in np.flatnonzero(bad)], M)
        _, _, trans, _ = expected_counts(startprob, mean, emission, TimeMajorBatch(failing))
        trans = np.where(keep, 0.0, trans)
        if not trans.max() > 0:
            raise RuntimeError("VI structure: no transition explains the failing sequences")
        keep[np.unravel_index(int(np.argmax(trans)), trans.shape)] = True
        n_restored += 1


#: Value of a :class:`NavigationModelLearner` parameter that takes its preset's value.
FROM_PRESET = "preset"

#: Learning settings of the presets (:class:`NavigationModelLearner` ``preset``); the matching
#: settings recorded for online inference are :meth:`hier_intent.inference.config.MatchingConfig.preset`.
LEARNER_PRESETS: dict[str, dict[str, Any]] = {
    # the project's settings (docs/navigation_model.md; chosen on validation sets of separate simulations):
    # k per kind: the thesis's 11 turn starts; 20 climb/descent starts and 20 level-offs — learned
    # from complying flights only, the vertical kinds' within-cluster distance keeps falling to
    # k = 20; TPR at FPR ≤ 0.05 (τ_cl = 0) 0.64 with 11/20/20 vs 0.61 with the thesis's 11/7/6.
    # Exit states k = 8 (the departure directions): val400 TPR 0.759 → 0.831. Entry points k = 16
    # within 3 σ: validation TPR 0.822 → 0.873.
    "recommended": {"n_clusters": {TCPKind.TURN_START: 11, TCPKind.CLIMB_DESCENT_START: 20,
                                   TCPKind.CLIMB_DESCENT_END: 20},
                    "exit_states": 8, "entry_points": 16, "entry_gate_sigma": 3.0},
    # the thesis: k = 11 / 7 / 6 (§4.2), no exit states, no entry points
    "thesis": {"n_clusters": "thesis", "exit_states": None, "entry_points": None, "entry_gate_sigma": 3.0},
}
#: The parameters :data:`LEARNER_PRESETS` sets (plus ``inference``: the recorded matching settings).
PRESET_PARAMS = ("n_clusters", "exit_states", "entry_points", "entry_gate_sigma", "inference")


class NavigationModelLearner(BaseEstimator):
    """Learn a :class:`hier_intent.navigation.NavigationModel` from tracks (module docstring).

    Parameters
    ----------
    airport : Airport or str
    rng : numpy.random.Generator or int
        Randomness of k-means (and of VI). An int is a seed (recorded in the model file).
    preset : "recommended" or "thesis"
        The settings every parameter left at ``"preset"`` takes (:data:`LEARNER_PRESETS`):
        ``"recommended"`` (default) — the project's settings, chosen on validation data
        (k = 11 / 20 / 20, 8 exit states, 16 entry points at 3 σ, and the recommended matching
        settings for online inference); ``"thesis"`` — the thesis's configuration (k = 11 / 7 / 6,
        no exit states, no entry points, the thesis's alg. 2). Explicit arguments override it.
        Recorded in the model file (``learner["preset"]``).
    n_clusters : "thesis", "auto", dict {TCPKind: k} or "preset"
        :class:`NavigationStateClustering`.
    method : "em", "pyro-map" or "pyro-vi"
    prune_threshold : float
        Transitions below it are pruned after the fully connected phase (1e-6, thesis).
    n_init : int
        k-means restarts.
    k_max : int
        Largest k of the within-cluster-distance curve (and of ``"auto"``).
    tol, max_iter : float, int
        Baum–Welch convergence (:class:`BaumWelchHMM`).
    estimator_config : EstimatorConfig, optional
        Default :func:`hier_intent.inference.extraction.estimator_config_for` of the data (its noise
        estimated from the training data). Recorded in the model file
        (:data:`hier_intent.inference.config.ESTIMATOR_KEY`), so online inference
        (:meth:`hier_intent.inference.config.IntentConfig.from_model`) runs the same estimator on any batch.
    n_jobs : int or None
        Worker processes of the MCP extraction (None: every core).
    include_at_start : bool
        Use the MCPs flagged ``at_start`` (change time within ``warmup_s`` of a track's start).
    warmup_s : float, s
        :func:`hier_intent.inference.extraction.extract_mcps` (ignored when ``fit`` gets an MCPTable).
    goal_rules : GoalEventRules
    vi_support : float
        ``"pyro-vi"`` structure rule (module docstring).
    vi_steps, map_steps : int
        Adam steps of each VI fit; L-BFGS loss evaluations per MAP phase.
    map_pruned : "em" or "pyro"
        ``"pyro-map"``: which fit re-estimates the pruned structure (module docstring).
    progress : bool
        Progress bar of the MCP extraction.
    behavior_filter : None, "goal-events" or "self-training"
        Which training flights the model is learned from (module docstring; None: all given).
    self_training_iter : int
        Re-learning rounds of ``"self-training"``.
    self_training_min_share : float
        A flight is kept when at least this share of its reports is classified complying.
    self_training_params : dict
        ``p_cl_min``, ``tau_cl`` of the classification (default: :class:`~hier_intent.inference.classifier.ClassifierParams`).
    inference : MatchingConfig, dict or "preset"
        The online-inference matching settings recorded in the model file for
        :meth:`hier_intent.inference.config.IntentConfig.from_model` (gate, no-history rule, start
        states, distance-term ceiling: :class:`hier_intent.inference.config.MatchingConfig`; a dict
        overrides single fields of the preset's). Inference-only: they do not change the learning,
        except the classification of ``"self-training"``, which runs the model as inference will.
    exit_states : int, None or "preset"
        k of the learned exit states (module docstring, "Exit states"; None: none, the thesis).
        Needs the reports or tracks (not an MCPTable).
    exit_min_range_frac : float
        A track ends in an exit when its last report lies at ≥ this fraction of the airport's
        ``airspace_radius_m`` from the airport and flies outbound (radial speed > 0).
    entry_points : int, None or "preset"
        k of the learned track-start points (module docstring, "Entry points"; None: none — the
        start-of-track pseudo-observation applies wherever a track starts). Needs the reports or
        tracks.
    entry_gate_sigma : float or "preset"
        g: a track starts at an entry point when Δh²/σ_h² + Δz²/σ_v² ≤ g² for one of them.

    Attributes
    ----------
    settings_ : dict
        The resolved values of :data:`PRESET_PARAMS` (``inference``: a MatchingConfig).
    model_ : NavigationModel
    mcps_ : MCPTable
    clustering_ : NavigationStateClustering
    hmm_ : BaumWelchHMM or PyroMAPHMM or PyroVIHMM
        The final HMM fit (on the states that the data reach, ``active_states_``).
    em_ : BaumWelchHMM or None
        The EM fit VI started from (``"pyro-vi"``).
    active_states_ : ndarray of int
        Model indices of the states in the HMM fit.
    sequences_ : list of ndarray
        Label sequences (model indices), one per flight with an observation.
    sequence_flights_ : list of str
    sequence_table_ : MCPTable
        The table ``sequences_`` were labelled from (with the exit events; :func:`sequence_rows`).
    loglik_full_, loglik_pruned_ : float
        log p(Y | λ) of the fully connected and of the returned (pruned) model.
    loglik_history_ : ndarray
        EM history, both phases (``"em"``, ``"pyro-vi"``); MAP: −loss per evaluation.
    n_iter_ : int
        EM iterations over both phases (``"pyro-map"``: loss evaluations).
    branching_factor_ : float
        Of ``model_`` (mean |A(s)|).
    curve_ : dict {TCPKind: dict(k, mean_distance_m, inertia_m2)}
        Within-cluster distance vs k (thesis fig. 4-1).
    timings_ : dict
        Seconds spent in ``extraction``, ``clustering``, ``hmm`` (and ``self_training``).
    training_flights_ : list of str
        The flights the final model was learned from.
    self_training_ : list of dict
        Per round of ``"self-training"``: ``n_flights`` kept, ``changed`` (empty otherwise).
    """

    #: Fitted attributes (set by :meth:`fit`).
    model_: NavigationModel
    settings_: dict[str, Any]
    exit_events_: pd.DataFrame | None

    def __init__(self, airport, rng, preset: str = "recommended", n_clusters=FROM_PRESET, method: str = "em",
                 prune_threshold: float = 1e-6, n_init: int = 10, k_max: int = 20,
                 tol: float = 1e-4, max_iter: int = 100, estimator_config=None, n_jobs: int | None = 1,
                 include_at_start: bool = False, warmup_s: float = 10.0,
                 goal_rules: GoalEventRules = GoalEventRules(),
                 vi_support: float = 0.01, vi_steps: int = 500, map_steps: int = 200,
                 progress: bool = False, behavior_filter: str | None = None, self_training_iter: int = 2,
                 self_training_min_share: float = 0.5, self_training_params: dict | None = None,
                 inference=FROM_PRESET, map_pruned: str = "em", exit_states=FROM_PRESET,
                 exit_min_range_frac: float = 0.5, entry_points=FROM_PRESET, entry_gate_sigma=FROM_PRESET):
        self.airport = airport
        self.rng = rng
        self.preset = preset
        self.n_clusters = n_clusters
        self.method = method
        self.prune_threshold = prune_threshold
        self.n_init = n_init
        self.k_max = k_max
        self.tol = tol
        self.max_iter = max_iter
        self.estimator_config = estimator_config
        self.n_jobs = n_jobs
        self.include_at_start = include_at_start
        self.warmup_s = warmup_s
        self.goal_rules = goal_rules
        self.vi_support = vi_support
        self.vi_steps = vi_steps
        self.map_steps = map_steps
        self.progress = progress
        self.behavior_filter = behavior_filter
        self.self_training_iter = self_training_iter
        self.self_training_min_share = self_training_min_share
        self.self_training_params = self_training_params
        self.inference = inference
        self.map_pruned = map_pruned
        self.exit_states = exit_states
        self.exit_min_range_frac = exit_min_range_frac
        self.entry_points = entry_points
        self.entry_gate_sigma = entry_gate_sigma

    # ------------------------------------------------------------------ helpers
    def _generator(self) -> tuple[np.random.Generator, int | None]:
        if isinstance(self.rng, np.random.Generator):
            return self.rng, None
        if isinstance(self.rng, (int, np.integer)) and not isinstance(self.rng, bool):
            return np.random.default_rng(int(self.rng)), int(self.rng)
        raise ValueError("rng must be a numpy.random.Generator or an integer seed")

    def _airport(self) -> Airport:
        return load_airport(self.airport) if isinstance(self.airport, str) else self.airport

    def resolved_settings(self) -> dict:
        """The values of :data:`PRESET_PARAMS`: each explicit argument, else the preset's.

        Raises
        ------
        ValueError
            An unknown preset or an invalid ``inference``.
        """
        from hier_intent.inference.config import MatchingConfig

        if self.preset not in LEARNER_PRESETS:
            raise ValueError(f"preset must be one of {', '.join(LEARNER_PRESETS)}, got {self.preset!r}")
        out = dict(LEARNER_PRESETS[self.preset])
        for name in PRESET_PARAMS[:-1]:
            v = getattr(self, name)
            if not (isinstance(v, str) and v == FROM_PRESET):
                out[name] = v
        inf = self.inference
        base = MatchingConfig.preset(self.preset)
        if isinstance(inf, str) and inf == FROM_PRESET:
            inf = base
        elif isinstance(inf, dict):
            inf = replace(base, **inf)
        elif not isinstance(inf, MatchingConfig):
            raise ValueError(f"inference must be a MatchingConfig, a dict of its fields or 'preset', got {inf!r}")
        out["inference"] = inf
        return out

    def _fit_em(self, seqs, S, O0):
        return BaumWelchHMM(S, tol=self.tol, max_iter=self.max_iter, prune_threshold=self.prune_threshold,
                            init_emissionprob=O0).fit(seqs)

    # ------------------------------------------------------------------ fit
    def fit(self, data, description: str | None = None, track_ends=None):
        """Learn the model.

        Parameters
        ----------
        data : DataFrame, list of Track, or MCPTable
            Canonical reports, tracks, or an MCP table already extracted (for this airport).
        description : str, optional
            Where the data came from (stored in ``data_summary["source"]``).
        track_ends : DataFrame, optional
            With an MCPTable: reports holding at least the first and last report of every
            flight, for the exit events and entry points
            (:func:`hier_intent.learning.partitioned.learn_from_files`).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Unknown method or preset, data of another airport, no MCPs, too few MCPs for the
            requested k, exit states or entry points (the recommended preset's) from an MCPTable.
        """
        if track_ends is not None and (not isinstance(data, MCPTable) or self.behavior_filter == "self-training"):
            raise ValueError("track_ends goes with an MCPTable (and not with behavior_filter='self-training')")
        ends = data if track_ends is None else track_ends
        self.settings_ = self._check(ends)
        rng, seed = self._generator()
        ap = self._airport()
        self._learn_track_ends(ends, ap, rng)
        timings = {}
        t0 = time.perf_counter()
        table, self.estimator_ = self._extract(data, ap)
        timings["extraction"] = time.perf_counter() - t0
        all_flights = [str(f) for f in table.flights["flight_id"]]
        kept = all_flights
        if self.behavior_filter in ("goal-events", "self-training"):
            with_goal = set(table.goal_events()["flight_id"].astype(str))
            kept = [f for f in all_flights if f in with_goal]
            if not kept:
                if self.behavior_filter == "goal-events":
                    raise ValueError("behavior_filter='goal-events': no training flight has a goal event")
                kept = all_flights  # self-training from every flight
        self._fit_table(subset_table(table, kept) if len(kept) < len(all_flights) else table, ap, rng, seed,
                        description, timings)
        rounds = []
        if self.behavior_filter == "goal-events":
            rec = dict(self.model_.learner)
            rec["goal_event_filter"] = {"n_flights_all": len(all_flights), "n_flights_kept": len(kept)}
            self.model_ = replace(self.model_, learner=rec)
            self.mcps_ = table
        if self.behavior_filter == "self-training":
            rounds = self._self_train(data, table, kept, all_flights, ap, rng, seed, description, timings)
        self.self_training_ = rounds
        self.timings_ = timings
        return self

    def _check(self, data) -> dict:
        """Validate the parameters against the data; the resolved settings (:meth:`resolved_settings`)."""
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (self.prune_threshold is not None and 0.0 < float(self.prune_threshold) < 1.0):
            raise ValueError(f"prune_threshold must be in (0, 1), got {self.prune_threshold}")
        if self.map_pruned not in ("em", "pyro"):
            raise ValueError(f'map_pruned must be "em" or "pyro", got {self.map_pruned!r}')
        if self.behavior_filter not in BEHAVIOR_FILTERS:
            raise ValueError(f"behavior_filter must be one of {BEHAVIOR_FILTERS}, got {self.behavior_filter!r}")
        st = self.resolved_settings()
        if self.behavior_filter == "self-training":
            if not isinstance(data, pd.DataFrame):
                raise ValueError("behavior_filter='self-training' needs the reports table (it classifies every report)")
            if int(self.self_training_iter) < 1 or not (0.0 < float(self.self_training_min_share) <= 1.0):
                raise ValueError("self_training_iter must be ≥ 1 and self_training_min_share in (0, 1]")
        hint = " (the preset's; pass exit_states=None / entry_points=None, or preset='thesis')"
        if st["exit_states"] is not None:
            if isinstance(data, MCPTable):
                raise ValueError("exit_states needs the reports or tracks (the last report of each flight), "
                                 "not an MCPTable" + ("" if self.exit_states != FROM_PRESET else hint))
            if int(st["exit_states"]) < 1 or not (0.0 < float(self.exit_min_range_frac) <= 1.0):
                raise ValueError("exit_states must be ≥ 1 and exit_min_range_frac in (0, 1]")
        if st["entry_points"] is not None:
            if isinstance(data, MCPTable):
                raise ValueError("entry_points needs the reports or tracks (the first report of each flight), "
                                 "not an MCPTable" + ("" if self.entry_points != FROM_PRESET else hint))
            if int(st["entry_points"]) < 1 or not float(st["entry_gate_sigma"]) > 0:
                raise ValueError("entry_points must be ≥ 1 and entry_gate_sigma > 0")
        return st

    def _learn_track_ends(self, data, ap: Airport, rng) -> None:
        """Exit events (``exit_events_``) and the entry points (``entry_points_``) of the data."""
        st = self.settings_
        self.exit_events_ = (None if st["exit_states"] is None
                             else exit_events(data, ap, float(self.exit_min_range_frac)))
        self.entry_points_ = None
        if st["entry_points"] is not None:
            first = track_starts(data)
            ent, _ = exit_navigation_states(first, int(st["entry_points"]), rng, n_init=self.n_init, prefix="entry_")
            self.entry_points_ = {"k": int(st["entry_points"]), "gate_sigma": float(st["entry_gate_sigma"]),
                                  "n_tracks": int(len(first)), "mean_m": [[float(v) for v in e.mean] for e in ent],
                                  "var_h_m2": [float(e.var_h) for e in ent], "var_v_m2": [float(e.var_v) for e in ent]}

    def _extract(self, data, ap: Airport):
        """The MCP table of the data and the estimator configuration it was extracted with (None:
        an MCPTable given without ``estimator_config``)."""
        if isinstance(data, MCPTable):
            if data.airport != ap.name:
                raise ValueError(f"the MCP table is for airport {data.airport}, not {ap.name}")
            return data, self.estimator_config
        cfg = estimator_config_for(data) if self.estimator_config is None else self.estimator_config
        table = extract_mcps(data, ap, config=cfg, n_jobs=self.n_jobs, progress=self.progress,
                             rules=self.goal_rules, warmup_s=self.warmup_s)
        return table, cfg

    def _self_train(self, data, table, kept, all_flights, ap, rng, seed, description, timings) -> list:
        """The rounds of ``behavior_filter="self-training"`` (module docstring); refits ``model_``."""
        t0 = time.perf_counter()
        rounds = [{"round": 0, "n_flights": len(kept), "changed": len(kept) < len(all_flights),
                   "start": "goal-event flights" if len(kept) < len(all_flights) else "every flight"}]
        for r in range(int(self.self_training_iter)):
            share = self._complying_share(data)
            new = sorted(share.index[share >= float(self.self_training_min_share)])
            changed = set(new) != set(kept)
            rounds.append({"round": r + 1, "n_flights": len(new), "changed": bool(changed)})
            if not new:
                raise ValueError("self-training: no training flight is classified complying")
            if not changed:
                break
            kept = new
            self._fit_table(subset_table(table, kept), ap, rng, seed, description, timings)
        timings["self_training"] = time.perf_counter() - t0
        rec = dict(self.model_.learner)
        rec["self_training"] = {"rounds": rounds, "min_share": float(self.self_training_min_share),
                                "params": self._st_params(), "n_flights_all": int(table.n_flights),
                                "n_flights_kept": len(kept)}
        rec["timings_s"] = timings
        self.model_ = replace(self.model_, learner=rec)
        self.mcps_ = table
        return rounds

    def _st_params(self) -> dict:
        from hier_intent.inference.classifier import ClassifierParams

        d = ClassifierParams()
        p = {"p_cl_min": d.p_cl_min, "tau_cl": d.tau_cl}
        p.update(dict(self.self_training_params or {}))
        return {k: float(v) for k, v in p.items()}

    def _complying_share(self, reports: pd.DataFrame) -> pd.Series:
        """Share of each training flight's reports that ``model_`` classifies complying."""
        from hier_intent.inference.classifier import COMPLYING
        from hier_intent.inference.tracker import classify_reports

        p = self._st_params()
        with threadpool_limits(limits=1):
            rec = classify_reports(self.model_, reports, p_cl_min=p["p_cl_min"], tau_cl=p["tau_cl"])
        comp = (rec["behavior"].to_numpy() == COMPLYING).astype(float)
        return pd.Series(comp, index=rec["flight_id"].astype(str).to_numpy()).groupby(level=0).mean()

    def _states(self, table: MCPTable, ap: Airport, rng):
        """Navigation states: k-means of the TCP MCPs per kind, the airport's goal states and the
        exit states; returns (clustering, states, exit indices, n exit events, table with the exit
        events appended)."""
        tcp = table.tcp(self.include_at_start)
        if len(tcp) == 0:
            raise ValueError("no mode change points in the data: nothing to learn")
        clustering = NavigationStateClustering(rng, n_clusters=self.settings_["n_clusters"], k_max=self.k_max,
                                               n_init=self.n_init)
        with threadpool_limits(limits=1):  # OpenMP k-means threads only spin on a shared machine
            clustering.fit(tcp[["east_m", "north_m", "alt_m"]].to_numpy(float), tcp["kind"].tolist())
        tcp_states = list(clustering.states_)
        states = tcp_states + goal_navigation_states(ap, start_index=len(tcp_states))
        ev = self.exit_events_ if self.settings_["exit_states"] is not None else None
        if ev is not None:
            ev = ev[ev["flight_id"].astype(str).isin(set(table.flights["flight_id"].astype(str)))]
        if ev is None or not len(ev):  # no exiting flight: no exit states (recorded, n_events 0)
            return clustering, states, [], 0, table
        ex_states, ex_lab = exit_navigation_states(ev[["east_m", "north_m", "alt_m"]].to_numpy(float),
                                                   int(self.settings_["exit_states"]), rng, start_index=len(states),
                                                   n_init=self.n_init, prefix=EXIT_PREFIX)
        names = np.array([x.name for x in ex_states], dtype=object)
        ev = ev.assign(goal=names[ex_lab - len(states)])
        return (clustering, states + ex_states, [s.index for s in ex_states], int(len(ev)),
                _with_exit_events(table, ev))

    def _sequences(self, table: MCPTable, states) -> dict:
        """Label sequences (alg. 2), the states the data reach and the start of O (module docstring).

        Returns
        -------
        dict
            ``seqs``, ``fids``, ``matched`` (rows with a label), ``unobserved_goals``, ``active``
            (model indices in the fit), ``seqs_r`` (sequences re-indexed to the active states), ``O0``.
        """
        seqs, fids = mcp_sequences(table, states, include_at_start=self.include_at_start, return_flight_ids=True)
        if not seqs:
            raise ValueError("no flight has a matched observation: nothing to learn")
        rows = table.frame
        use = rows["kind"].isin([k.value for k in TCP_KINDS] + [TCPKind.GOAL.value])
        if not self.include_at_start:
            use &= ~rows["at_start"]
        rows = rows[use]
        labels, _ = label_mcps(rows, states)
        matched = labels >= 0
        observed = set(np.unique(np.concatenate(seqs)).tolist())
        unobserved = [s.index for s in states if s.kind == TCPKind.GOAL and s.index not in observed]
        S = len(states)
        active = np.array([i for i in range(S) if i not in set(unobserved)], dtype=np.int64)
        remap = np.full(S, -1, dtype=np.int64)
        remap[active] = np.arange(active.size)
        # re-index the active states 0..S'−1 for observation_start
        act_states = [replace(states[i], index=k) for k, i in enumerate(active)]
        O0 = observation_start(rows[matched], remap[labels[matched]], act_states)
        return {"seqs": seqs, "fids": fids, "matched": matched, "unobserved_goals": unobserved, "active": active,
                "seqs_r": [remap[s] for s in seqs], "O0": O0}

    def _fit_hmm(self, seqs_r, Sa: int, O0, rng) -> dict:
        """The HMM of ``method`` on the active states (module docstring, item 4).

        Returns
        -------
        dict
            ``pi0``, ``P``, ``B`` (dense), ``ll_full``, ``ll_pruned``, ``n_iter``, ``history``,
            ``n_pruned``, ``converged``, ``iters``, ``hmm`` (the final fit), ``em`` (the EM fit of
            ``pyro-vi`` / the pruned EM of ``pyro-map``), ``vi`` (``pyro-vi`` record, else None).
        """
        if self.method == "em":
            hmm = self._fit_em(seqs_r, Sa, O0)
            return {"pi0": hmm.startprob_, "P": hmm.transmat_.toarray(), "B": hmm.emissionprob_.toarray(),
                    "ll_full": hmm.loglik_full_, "ll_pruned": hmm.loglik_, "n_iter": hmm.n_iter_,
                    "history": hmm.loglik_history_, "n_pruned": hmm.n_pruned_, "converged": hmm.converged_,
                    "iters": {"full": hmm.n_iter_full_, "pruned": hmm.n_iter_pruned_}, "hmm": hmm, "em": hmm,
                    "vi": None}
        if self.method == "pyro-map":
            return self._fit_pyro_map(seqs_r, Sa, O0)
        return self._fit_pyro_vi(seqs_r, Sa, O0, rng)

    def _fit_pyro_map(self, seqs_r, Sa: int, O0) -> dict:
        """``pyro-map``: phase 1 by Pyro MAP (fully connected); phase 2 (re-estimation on the pruned
        structure) by EM or, ``map_pruned="pyro"``, by Pyro MAP (module docstring)."""
        from .pyro_hmm import PyroMAPHMM

        hmm = PyroMAPHMM(Sa, prune_threshold=None, init_emissionprob=O0, n_steps=self.map_steps).fit(seqs_r)
        P_full = hmm.transmat_.toarray()
        pruned = prune_transitions(P_full, float(self.prune_threshold))
        n_pruned = int(np.count_nonzero(P_full) - pruned.nnz)
        if self.map_pruned == "pyro":  # re-fit the sparse structure by Pyro MAP as well
            m2 = PyroMAPHMM(Sa, prune_threshold=None, init_startprob=hmm.startprob_, init_transmat=pruned,
                            init_emissionprob=hmm.emissionprob_.toarray(), n_steps=self.map_steps).fit(seqs_r)
            return {"pi0": m2.startprob_, "P": m2.transmat_.toarray(), "B": m2.emissionprob_.toarray(),
                    "ll_full": hmm.loglik_, "ll_pruned": m2.loglik_,
                    "n_iter": len(hmm.loss_history_) + len(m2.loss_history_),
                    "history": np.concatenate([-hmm.loss_history_, -m2.loss_history_]), "n_pruned": n_pruned,
                    "converged": len(m2.loss_history_) < int(self.map_steps),  # L-BFGS stopped before its budget
                    "iters": {"map_loss_evaluations": len(hmm.loss_history_), "pruned_map": len(m2.loss_history_)},
                    "hmm": hmm, "em": None, "vi": None}
        em2 = BaumWelchHMM(Sa, tol=self.tol, max_iter=self.max_iter, prune_threshold=None,
                           init_startprob=hmm.startprob_, init_transmat=pruned,
                           init_emissionprob=hmm.emissionprob_).fit(seqs_r)
        return {"pi0": em2.startprob_, "P": em2.transmat_.toarray(), "B": em2.emissionprob_.toarray(),
                "ll_full": hmm.loglik_, "ll_pruned": em2.loglik_, "n_iter": len(hmm.loss_history_) + em2.n_iter_,
                "history": np.concatenate([-hmm.loss_history_, em2.loglik_history_]), "n_pruned": n_pruned,
                "converged": em2.converged_,
                "iters": {"map_loss_evaluations": len(hmm.loss_history_), "pruned_em": em2.n_iter_},
                "hmm": hmm, "em": em2, "vi": None}

    def _fit_pyro_vi(self, seqs_r, Sa: int, O0, rng) -> dict:
        """``pyro-vi``: EM, then VI from EM's fully connected estimate, the VI structure rule."""
        from .pyro_hmm import PyroVIHMM

        em = self._fit_em(seqs_r, Sa, O0)
        vi_seed = int(rng.integers(0, 2**63 - 1))
        floor = 1e-10 / Sa  # no structural zero: VI decides which transitions the data support
        P0 = np.maximum(em.transmat_full_, floor)
        s0 = np.maximum(em.startprob_, floor)
        hmm = PyroVIHMM(Sa, seed=vi_seed, n_steps=self.vi_steps, init_startprob=s0 / s0.sum(),
                        init_transmat=P0 / P0.sum(axis=1, keepdims=True),
                        init_emissionprob=em.emissionprob_.toarray()).fit(seqs_r)
        pi0, B = hmm.startprob_mean_, hmm.emissionprob_mean_
        P, n_restored = _vi_structure(hmm.transmat_mean_, hmm.transmat_interval_[0], float(self.vi_support), pi0, B,
                                      seqs_r)
        vi = {"em_log_likelihood_full": em.loglik_full_, "em_log_likelihood_pruned": em.loglik_,
              "support": float(self.vi_support), "elbo_final": float(hmm.elbo_history_[-1]),
              "n_kept": int(np.count_nonzero(P)), "n_restored": int(n_restored), "em_nnz": int(em.transmat_.nnz)}
        return {"pi0": pi0, "P": P, "B": B, "ll_full": hmm.loglik_,
                "ll_pruned": float(log_likelihood(pi0, P, B, seqs_r).sum()), "n_iter": em.n_iter_,
                "history": em.loglik_history_, "n_pruned": int(Sa * Sa - np.count_nonzero(P)),
                "converged": em.converged_,
                "iters": {"em_full": em.n_iter_full_, "em_pruned": em.n_iter_pruned_, "vi_steps": int(self.vi_steps)},
                "hmm": hmm, "em": em, "vi": vi}

    @staticmethod
    def _embed(fit: dict, S: int, active, unobserved_goals, exit_idx):
        """(π0, Π, O) on the full state list: unobserved goals and exit states terminal."""
        Pf = np.zeros((S, S))
        Pf[np.ix_(active, active)] = fit["P"]
        Of = np.zeros((S, S))
        Of[np.ix_(active, active)] = fit["B"]
        pif = np.zeros(S)
        pif[active] = fit["pi0"]
        for g in unobserved_goals:
            Pf[g, g] = 1.0
            Of[g, g] = 1.0
        for e in exit_idx:  # terminal: a track's last observation, its row never enters p(Y | λ)
            Pf[e] = 0.0
            Pf[e, e] = 1.0
        Pf /= Pf.sum(axis=1, keepdims=True)  # exact rows (float round-off of the fits)
        return pif / pif.sum(), Pf, Of

    @staticmethod
    def _vi_posterior(fit: dict, S: int, active, Pf) -> dict:
        """``pyro-vi``: posterior s.d. and 90% interval of every stored transition (module docstring),
        row i restricted to its kept set A: π_ij ~ Beta(α_ij, α_iA − α_ij), whose mean is the stored π_ij."""
        P = fit["P"]
        alpha = np.where(P > 0, fit["hmm"].transmat_concentration_, 0.0)
        a_row = alpha.sum(axis=1, keepdims=True)
        b_ = a_row - alpha
        sd_a = np.sqrt(alpha * b_ / (a_row ** 2 * (a_row + 1.0)))
        lo_a = np.where(P > 0, 1.0, 0.0)
        hi_a = lo_a.copy()
        two = (P > 0) & (b_ > 0)
        lo_a[two] = beta_dist.ppf(0.05, alpha[two], b_[two])
        hi_a[two] = beta_dist.ppf(0.95, alpha[two], b_[two])
        full = []
        for a in (sd_a, lo_a, hi_a):
            x = np.zeros((S, S))
            x[np.ix_(active, active)] = a
            full.append(x)
        csr = sp.csr_array(Pf)
        csr.eliminate_zeros()
        csr.sort_indices()
        r = np.repeat(np.arange(S), np.diff(csr.indptr))
        c = csr.indices
        return {**fit["vi"], "transition_sd": full[0][r, c].tolist(),
                "transition_interval_90": [full[1][r, c].tolist(), full[2][r, c].tolist()],
                "layout": "aligned with transitions.data"}

    def _record(self, fit: dict, clustering, seed, timings, states, exit_idx, n_exit_events, ap: Airport) -> dict:
        """The model file's ``learner`` record (learning settings, fit diagnostics, and the inference
        settings :meth:`hier_intent.inference.config.IntentConfig.from_model` reads)."""
        from hier_intent import __version__
        from hier_intent.inference.config import learner_record

        nc = self.settings_["n_clusters"]
        learner = {
            "method": self.method, "seed": seed,
            "n_clusters_requested": (nc if isinstance(nc, str) else {TCPKind(k).value: int(v) for k, v in dict(nc).items()}),
            "n_clusters": {k.value: int(v) for k, v in clustering.n_clusters_.items()},
            "auto_k": {k.value: int(v) for k, v in clustering.auto_k_.items()},
            "k_max": self.k_max, "n_init": int(self.n_init), "prune_threshold": float(self.prune_threshold),
            "tol": self.tol, "max_iter": int(self.max_iter),
            "matching": "thesis alg. 2 (log Q0 = log l_h + log l_v, states of the MCP's kind)",
            "iterations": fit["iters"], "converged": fit["converged"], "n_pruned": int(fit["n_pruned"]),
            "log_likelihood_full": float(fit["ll_full"]), "log_likelihood_pruned": float(fit["ll_pruned"]),
            "log_likelihood_history": [float(v) for v in np.asarray(fit["history"])],
            "curve": {k.value: {"k": c["k"].tolist(), "mean_distance_m": c["mean_distance_m"].tolist()}
                      for k, c in clustering.curve_.items()},
            "timings_s": timings,
        }
        matching = replace(self.settings_["inference"], entry_points=self.entry_points_)
        learner.update(learner_record(self.estimator_, self.preset, self.warmup_s, self.include_at_start,
                                      self.goal_rules, matching))
        learner["behavior_filter"] = self.behavior_filter
        if self.settings_["exit_states"] is not None:
            learner[EXIT_STATES_KEY] = {"names": [states[e].name for e in exit_idx],
                                        "k": int(self.settings_["exit_states"]),
                                        "min_range_frac": float(self.exit_min_range_frac),
                                        "min_range_m": float(self.exit_min_range_frac * ap.airspace_radius_m),
                                        "n_events": n_exit_events}
        learner["package_version"] = __version__
        return learner

    def _summary(self, table: MCPTable, seq: dict, states, description) -> dict:
        """The model file's ``data_summary``."""
        summary = table.summary()
        summary["training_flights"] = int(table.n_flights)
        lengths = np.array([len(s) for s in seq["seqs"]])
        summary.update({
            "source": description or "",
            "sequences": int(len(seq["seqs"])), "observations": int(lengths.sum()),
            "mean_sequence_length": float(lengths.mean()),
            "unmatched_rows": int((~seq["matched"]).sum()),
            "at_start_excluded": int(table.frame["at_start"].sum()) if not self.include_at_start else 0,
            "unobserved_goal_states": [states[g].name for g in seq["unobserved_goals"]],
            "extraction": table.config,
        })
        return summary

    def _fit_table(self, table: MCPTable, ap: Airport, rng, seed, description, timings) -> None:
        """Clustering, labels and HMM on an MCP table (the body of :meth:`fit`); sets the fitted attributes."""
        t0 = time.perf_counter()
        clustering, states, exit_idx, n_exit_events, table = self._states(table, ap, rng)
        S = len(states)
        timings["clustering"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        seq = self._sequences(table, states)
        active = seq["active"]
        fit = self._fit_hmm(seq["seqs_r"], active.size, seq["O0"], rng)
        timings["hmm"] = time.perf_counter() - t0
        pif, Pf, Of = self._embed(fit, S, active, seq["unobserved_goals"], exit_idx)
        learner = self._record(fit, clustering, seed, timings, states, exit_idx, n_exit_events, ap)
        if self.method == "pyro-vi":
            learner["vi"] = self._vi_posterior(fit, S, active, Pf)
        model = NavigationModel(states=states, transitions=sp.csr_array(Pf), initial=pif,
                                observation=sp.csr_array(Of), airport=ap.name, learner=learner,
                                data_summary=self._summary(table, seq, states, description))
        self.model_ = model
        self.mcps_ = table
        self.clustering_ = clustering
        self.hmm_ = fit["hmm"]
        self.em_ = fit["em"] if self.method == "pyro-vi" else None
        self.active_states_ = active
        self.sequences_ = seq["seqs"]
        self.sequence_flights_ = seq["fids"]
        self.sequence_table_ = table
        self.loglik_full_ = float(fit["ll_full"])
        self.loglik_pruned_ = float(fit["ll_pruned"])
        self.loglik_history_ = np.asarray(fit["history"], float)
        self.n_iter_ = int(fit["n_iter"])
        self.branching_factor_ = float(model.branching_factor)
        self.curve_ = clustering.curve_
        self.training_flights_ = [str(f) for f in table.flights["flight_id"]]

    # ------------------------------------------------------------------ use
    def _check_fitted(self):
        if not hasattr(self, "model_"):
            raise ValueError("NavigationModelLearner is not fitted; call fit(data) first")

    def transition_examples(self, X, flight_ids=None, reports=None):
        """Training transitions i → j of ``sequences_`` with their context, for the context priors.

        Consecutive labels of each training sequence (the HMM's observations, labelled by thesis
        alg. 2 in :meth:`fit`) are the transitions; each takes one row of ``X``:

        * **per flight** (``flight_ids`` given): ``X`` (n, F) rows aligned with ``flight_ids``
          (n,); every transition of a flight takes its flight's row;
        * **per report** (``reports`` given): ``X`` (n, F) rows aligned with ``reports`` (columns
          ``flight_id``, ``t``: float seconds or timezone-aware timestamps,
          :func:`hier_intent.units.time_seconds`, the clock of the MCPs' ``t_detect``); a transition takes
          the row of its flight's last report at or before the detection of its source MCP
          (the first report when none is earlier).

        Parameters
        ----------
        X : (n, F)
        flight_ids : (n,) str, optional
        reports : DataFrame, optional

        Returns
        -------
        src, dst : (M,) int
            Model state indices (``P[i, j]`` may be 0: labels are observations, see
            :mod:`hier_intent.learning.context_prior`).
        X : (M, F)
            The context of each transition.

        Raises
        ------
        ValueError
            Not fitted, neither or both of ``flight_ids`` / ``reports``, a length mismatch, or a
            training flight without a row.
        """
        self._check_fitted()
        X = np.asarray(X, float)
        X = X[:, None] if X.ndim == 1 else X
        if (flight_ids is None) == (reports is None):
            raise ValueError("transition_examples: give flight_ids (per-flight context) or reports (per-report)")
        n = len(flight_ids) if reports is None else len(reports)
        if len(X) != n:
            raise ValueError(f"transition_examples: X has {len(X)} rows for {n} "
                             f"{'flight ids' if reports is None else 'reports'}")
        seqs = self.sequences_
        src = np.concatenate([s[:-1] for s in seqs]).astype(np.int64)
        dst = np.concatenate([s[1:] for s in seqs]).astype(np.int64)
        if reports is None:
            pos = {str(f): k for k, f in enumerate(flight_ids)}
            missing = [f for f in self.sequence_flights_ if f not in pos]
            if missing:
                raise ValueError(f"transition_examples: no context row for {len(missing)} training flights, "
                                 f"e.g. {missing[:3]}")
            row = np.array([pos[f] for f in self.sequence_flights_], np.int64)
            rows = np.repeat(row, [len(s) - 1 for s in seqs])
        else:
            rows = self._source_report_rows(reports)
        return src, dst, X[rows]

    def _source_report_rows(self, reports: pd.DataFrame) -> np.ndarray:
        """Row of ``reports`` giving the context of each transition's source MCP (:meth:`transition_examples`)."""
        miss = [c for c in ("flight_id", "t") if c not in reports.columns]
        if miss:
            raise ValueError(f"transition_examples: the reports lack columns {miss}")
        obs_rows, _ = sequence_rows(self.sequence_table_, self.model_, self.include_at_start)
        src_rows = np.concatenate([r[:-1] for r in obs_rows])
        frame = self.sequence_table_.frame
        t_rep = time_seconds(reports["t"])  # the clock of the MCP table (POSIX seconds for timestamps)
        q = pd.DataFrame({"flight_id": frame["flight_id"].astype(str).to_numpy()[src_rows],
                          "t": frame["t_detect"].to_numpy(float)[src_rows], "q": np.arange(len(src_rows))})
        r = pd.DataFrame({"flight_id": reports["flight_id"].astype(str).to_numpy(), "t": t_rep,
                          "row": np.arange(len(reports))}).sort_values("t", kind="stable")
        q = q.sort_values("t", kind="stable")
        back = pd.merge_asof(q, r, on="t", by="flight_id", direction="backward")
        fwd = pd.merge_asof(q, r, on="t", by="flight_id", direction="forward")
        row = back["row"].fillna(fwd["row"])
        if row.isna().any():
            bad = sorted(set(back.loc[row.isna(), "flight_id"]))
            raise ValueError(f"transition_examples: no report for {len(bad)} training flights, e.g. {bad[:3]}")
        out = np.empty(len(q), np.int64)
        out[back["q"].to_numpy()] = row.to_numpy(np.int64)
        return out

    def set_context_prior(self, prior, encoder: dict | None = None):
        """Record a fitted context prior (and the context encoder's record) in ``model_``'s file
        record (:func:`hier_intent.priors.with_context_prior`); returns self."""
        from hier_intent.priors import with_context_prior

        self._check_fitted()
        self.model_ = with_context_prior(self.model_, prior, encoder)
        return self

    def score(self, data=None) -> float:
        """Total log-likelihood of label sequences under ``model_`` (default: the training ones).

        ``data``: an MCPTable (labelled with ``model_``'s states) or a list of label sequences.
        """
        self._check_fitted()
        m = self.model_
        if data is None:
            seqs = self.sequences_
        elif isinstance(data, MCPTable):
            seqs = mcp_sequences(data, m, include_at_start=self.include_at_start)
        else:
            seqs = list(data)
        return float(log_likelihood(m.initial, m.transitions, m.observation, seqs).sum())

    def metrics(self) -> dict:
        """The ``navigation_model`` entry of the metrics JSON (docs/interfaces.md)."""
        self._check_fitted()
        return {"n_states": int(self.model_.n_states), "branching_factor": float(self.branching_factor_),
                "em_iterations": int(self.n_iter_), "log_likelihood_full": float(self.loglik_full_),
                "log_likelihood_pruned": float(self.loglik_pruned_)}
