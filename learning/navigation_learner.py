"""Learning a navigation model from tracks: MCPs → states → HMM → :class:`NavigationModel` (thesis ch. 4).

THESIS.md §5. :class:`NavigationModelLearner` glues the pieces, scikit-learn style:

1. **Observations** — :func:`inference.extraction.extract_mcps`: every track through the online
   estimator (IMM + CUSUM), typed MCPs (CV→CT, CH→CD, CD→CH) and goal events (runway thresholds,
   pattern entry points; :class:`inference.extraction.GoalEventRules`). MCPs flagged ``at_start``
   (change time within ``warmup_s`` of a track's start) are left out unless ``include_at_start``.
2. **States** — :class:`learning.clustering.NavigationStateClustering` (k-means per kind,
   ``n_clusters="thesis"|"auto"|dict``) ∪ the airport's goal states
   (:func:`hier_intent.navigation.goal_navigation_states`, not learned).
3. **Labels** — every MCP and goal event matched by thesis alg. 2
   (:func:`inference.extraction.label_mcps`), the same rule online inference applies, so the
   observation model O describes what the online matcher will see. One sequence per flight.
4. **HMM** — ``method``:

   * ``"em"``: :class:`learning.baum_welch.BaumWelchHMM`, fully connected uniform start →
     converge → prune π_ij < ``prune_threshold`` → renormalise → re-estimate;
   * ``"pyro-map"``: :class:`learning.pyro_hmm.PyroMAPHMM`, the same two phases by MAP with flat
     Dirichlet priors (= maximum likelihood), L-BFGS; ``n_iter_`` counts loss evaluations;
   * ``"pyro-vi"``: the EM fit first, then :class:`learning.pyro_hmm.PyroVIHMM` started from it
     (docs/navigation_model.md) on the EM structure. Sparse structure rule [choose]: keep π_ij
     when the lower end of its 90% posterior interval is ≥ ``vi_support`` (default 0.01: the
     data make it 95% sure that the transition has probability ≥ 1%); a row left empty keeps its
     largest posterior-mean entry. VI is then re-fitted on that structure (from the renormalised
     means) and the model holds the posterior means; the posterior s.d. and 90% interval of every
     stored transition go into ``learner["vi"]`` (aligned with the model's csr ``data``).

   The observation start is block-diagonal by kind: O[j, k] = the share of state j's Gaussian
   mass, over the training MCPs of j's kind, on the MCPs that alg. 2 labels k (as
   :meth:`NavigationStateClustering.observation_init`, with alg. 2 labels instead of nearest
   centroids); identity for goal states.

Goal states that no flight reaches (no event) cannot be learned: they are left out of the HMM fit
and put back as terminal states (self-transition 1, never entered, π0 = 0, observed exactly) —
a documented repair, listed in ``data_summary["unobserved_goal_states"]``. Without it their rows
would stay at the uniform start and add S successors each to the branching factor.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pandas as pd
import scipy.sparse as sp
from scipy.special import logsumexp
from sklearn.base import BaseEstimator
from threadpoolctl import threadpool_limits

from hier_intent.airports import Airport, load_airport
from hier_intent.model import TCPKind
from hier_intent.navigation import NavigationModel, goal_navigation_states
from inference.extraction import (
    GoalEventRules,
    MCPTable,
    extract_mcps,
    label_mcps,
    mcp_sequences,
)
from inference.hmm import log_likelihood

from .baum_welch import BaumWelchHMM
from .clustering import TCP_KINDS, NavigationStateClustering

__all__ = ["NavigationModelLearner", "observation_start", "METHODS"]

METHODS = ("em", "pyro-map", "pyro-vi")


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


def _vi_structure(mean, lower, support):
    """Entries with 90% lower bound ≥ support; an empty row keeps its largest mean entry."""
    keep = (lower >= support) & (mean > 0)
    for i in np.flatnonzero(~keep.any(axis=1)):
        keep[i, int(np.argmax(mean[i]))] = True
    P = np.where(keep, mean, 0.0)
    return P / P.sum(axis=1, keepdims=True)


class NavigationModelLearner(BaseEstimator):
    """Learn a :class:`hier_intent.navigation.NavigationModel` from tracks (module docstring).

    Parameters
    ----------
    airport : Airport or str
    rng : numpy.random.Generator or int
        Randomness of k-means (and of VI). An int is a seed (recorded in the model file).
    n_clusters : "thesis", "auto" or dict {TCPKind: k}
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
        Default :func:`inference.extraction.estimator_config_for` of the data.
    n_jobs : int or None
        Worker processes of the MCP extraction (None: every core).
    include_at_start : bool
        Use the MCPs flagged ``at_start`` (change time within ``warmup_s`` of a track's start).
    warmup_s : float, s
        :func:`inference.extraction.extract_mcps` (ignored when ``fit`` gets an MCPTable).
    goal_rules : GoalEventRules
    vi_support : float
        ``"pyro-vi"`` structure rule (module docstring).
    vi_steps, map_steps : int
        Adam steps of each VI fit; L-BFGS loss evaluations per MAP phase.
    progress : bool
        Progress bar of the MCP extraction.

    Attributes
    ----------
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
        Seconds spent in ``extraction``, ``clustering``, ``hmm``.
    """

    def __init__(self, airport, rng, n_clusters="thesis", method: str = "em",
                 prune_threshold: float = 1e-6, n_init: int = 10, k_max: int = 20,
                 tol: float = 1e-4, max_iter: int = 100, estimator_config=None, n_jobs: int | None = 1,
                 include_at_start: bool = False, warmup_s: float = 10.0,
                 goal_rules: GoalEventRules = GoalEventRules(),
                 vi_support: float = 0.01, vi_steps: int = 500, map_steps: int = 200,
                 progress: bool = False):
        self.airport = airport
        self.rng = rng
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

    # ------------------------------------------------------------------ helpers
    def _generator(self) -> tuple[np.random.Generator, int | None]:
        if isinstance(self.rng, np.random.Generator):
            return self.rng, None
        if isinstance(self.rng, (int, np.integer)) and not isinstance(self.rng, bool):
            return np.random.default_rng(int(self.rng)), int(self.rng)
        raise ValueError("rng must be a numpy.random.Generator or an integer seed")

    def _airport(self) -> Airport:
        return load_airport(self.airport) if isinstance(self.airport, str) else self.airport

    def _fit_em(self, seqs, S, O0):
        return BaumWelchHMM(S, tol=self.tol, max_iter=self.max_iter, prune_threshold=self.prune_threshold,
                            init_emissionprob=O0).fit(seqs)

    # ------------------------------------------------------------------ fit
    def fit(self, data, description: str | None = None):
        """Learn the model.

        Parameters
        ----------
        data : DataFrame, list of Track, or MCPTable
            Canonical reports, tracks, or an MCP table already extracted (for this airport).
        description : str, optional
            Where the data came from (stored in ``data_summary["source"]``).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Unknown method, data of another airport, no MCPs, too few MCPs for the requested k.
        """
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (self.prune_threshold is not None and 0.0 < float(self.prune_threshold) < 1.0):
            raise ValueError(f"prune_threshold must be in (0, 1), got {self.prune_threshold}")
        rng, seed = self._generator()
        ap = self._airport()
        timings = {}
        t0 = time.perf_counter()
        if isinstance(data, MCPTable):
            if data.airport != ap.name:
                raise ValueError(f"the MCP table is for airport {data.airport}, not {ap.name}")
            table = data
        else:
            table = extract_mcps(data, ap, config=self.estimator_config, n_jobs=self.n_jobs,
                                 progress=self.progress, rules=self.goal_rules, warmup_s=self.warmup_s)
        timings["extraction"] = time.perf_counter() - t0

        # ---- states
        t0 = time.perf_counter()
        tcp = table.tcp(self.include_at_start)
        if len(tcp) == 0:
            raise ValueError("no mode change points in the data: nothing to learn")
        clustering = NavigationStateClustering(rng, n_clusters=self.n_clusters, k_max=self.k_max,
                                               n_init=self.n_init)
        with threadpool_limits(limits=1):  # OpenMP k-means threads only spin on a shared machine
            clustering.fit(tcp[["east_m", "north_m", "alt_m"]].to_numpy(float), tcp["kind"].tolist())
        tcp_states = list(clustering.states_)
        states = tcp_states + goal_navigation_states(ap, start_index=len(tcp_states))
        S = len(states)
        timings["clustering"] = time.perf_counter() - t0

        # ---- labels and sequences (model indices)
        t0 = time.perf_counter()
        seqs, fids = mcp_sequences(table, states, include_at_start=self.include_at_start,
                                   return_flight_ids=True)
        if not seqs:
            raise ValueError("no flight has a matched observation: nothing to learn")
        rows = table.frame
        use = rows["kind"].isin([k.value for k in TCP_KINDS] + [TCPKind.GOAL.value])
        if not self.include_at_start:
            use &= ~rows["at_start"]
        rows = rows[use]
        labels, _ = label_mcps(rows, states)
        matched = labels >= 0
        observed = np.unique(np.concatenate(seqs))
        goal_idx = [s.index for s in states if s.kind == TCPKind.GOAL]
        unobserved_goals = [g for g in goal_idx if g not in set(observed.tolist())]
        active = np.array([i for i in range(S) if i not in set(unobserved_goals)], dtype=np.int64)
        remap = np.full(S, -1, dtype=np.int64)
        remap[active] = np.arange(active.size)
        seqs_r = [remap[s] for s in seqs]
        act_states = [states[i] for i in active]
        # re-index the active states 0..S'−1 for observation_start
        act_states = [replace(s, index=k) for k, s in enumerate(act_states)]
        O0 = observation_start(rows[matched], remap[labels[matched]], act_states)
        Sa = active.size

        # ---- HMM
        em = None
        vi_info = None
        if self.method == "em":
            hmm = self._fit_em(seqs_r, Sa, O0)
            em = hmm
            pi0, P, B = hmm.startprob_, hmm.transmat_.toarray(), hmm.emissionprob_.toarray()
            ll_full, ll_pruned = hmm.loglik_full_, hmm.loglik_
            n_iter, history = hmm.n_iter_, hmm.loglik_history_
            n_pruned, converged = hmm.n_pruned_, hmm.converged_
            iters = {"full": hmm.n_iter_full_, "pruned": hmm.n_iter_pruned_}
        elif self.method == "pyro-map":
            from .pyro_hmm import PyroMAPHMM
            hmm = PyroMAPHMM(Sa, prune_threshold=self.prune_threshold, init_emissionprob=O0,
                             n_steps=self.map_steps).fit(seqs_r)
            pi0, P, B = hmm.startprob_, hmm.transmat_.toarray(), hmm.emissionprob_.toarray()
            ll_full, ll_pruned = hmm.loglik_full_, hmm.loglik_
            n_iter, history = len(hmm.loss_history_), -hmm.loss_history_
            n_pruned, converged = hmm.n_pruned_, None
            iters = {"loss_evaluations": n_iter}
        else:  # pyro-vi
            from .pyro_hmm import PyroVIHMM
            em = self._fit_em(seqs_r, Sa, O0)
            vi_seed = int(rng.integers(0, 2**63 - 1))
            vi1 = PyroVIHMM(Sa, seed=vi_seed, n_steps=self.vi_steps, init_startprob=em.startprob_,
                            init_transmat=em.transmat_.toarray(),
                            init_emissionprob=em.emissionprob_.toarray()).fit(seqs_r)
            P_struct = _vi_structure(vi1.transmat_mean_, vi1.transmat_interval_[0], float(self.vi_support))
            hmm = PyroVIHMM(Sa, seed=vi_seed + 1, n_steps=self.vi_steps, init_startprob=vi1.startprob_mean_,
                            init_transmat=P_struct, init_emissionprob=vi1.emissionprob_mean_).fit(seqs_r)
            pi0, P, B = hmm.startprob_mean_, hmm.transmat_mean_, hmm.emissionprob_mean_
            ll_full, ll_pruned = em.loglik_full_, hmm.loglik_
            n_iter, history = em.n_iter_, em.loglik_history_
            n_pruned = int(np.count_nonzero(em.transmat_.toarray()) - np.count_nonzero(P))
            converged = em.converged_
            iters = {"full": em.n_iter_full_, "pruned": em.n_iter_pruned_, "vi_steps": 2 * int(self.vi_steps)}
            vi_info = {"loglik_em_pruned": em.loglik_, "loglik_vi_em_structure": vi1.loglik_,
                       "support": float(self.vi_support), "n_pruned_by_vi": int(
                           np.count_nonzero(em.transmat_.toarray()) - np.count_nonzero(P_struct)),
                       "elbo_final": float(hmm.elbo_history_[-1])}
        timings["hmm"] = time.perf_counter() - t0

        # ---- embed into the full state list (unobserved goals terminal)
        Pf = np.zeros((S, S))
        Pf[np.ix_(active, active)] = P
        Of = np.zeros((S, S))
        Of[np.ix_(active, active)] = B
        pif = np.zeros(S)
        pif[active] = pi0
        for g in unobserved_goals:
            Pf[g, g] = 1.0
            Of[g, g] = 1.0
        Pf /= Pf.sum(axis=1, keepdims=True)  # exact rows (float round-off of the fits)
        pif /= pif.sum()

        summary = table.summary()
        lengths = np.array([len(s) for s in seqs])
        summary.update({
            "source": description or "",
            "sequences": int(len(seqs)), "observations": int(lengths.sum()),
            "mean_sequence_length": float(lengths.mean()),
            "unmatched_rows": int((~matched).sum()),
            "at_start_excluded": int(table.frame["at_start"].sum()) if not self.include_at_start else 0,
            "unobserved_goal_states": [states[g].name for g in unobserved_goals],
            "estimator": table.config,
        })
        learner = {
            "method": self.method, "seed": seed,
            "n_clusters_requested": (self.n_clusters if isinstance(self.n_clusters, str)
                                     else {TCPKind(k).value: int(v) for k, v in dict(self.n_clusters).items()}),
            "n_clusters": {k.value: int(v) for k, v in clustering.n_clusters_.items()},
            "auto_k": {k.value: int(v) for k, v in clustering.auto_k_.items()},
            "k_max": self.k_max, "n_init": int(self.n_init), "prune_threshold": float(self.prune_threshold),
            "tol": self.tol, "max_iter": int(self.max_iter), "include_at_start": bool(self.include_at_start),
            "warmup_s": float(self.warmup_s),
            "matching": "thesis alg. 2 (log Q0 = log l_h + log l_v, states of the MCP's kind)",
            "iterations": iters, "converged": converged, "n_pruned": int(n_pruned),
            "log_likelihood_full": float(ll_full), "log_likelihood_pruned": float(ll_pruned),
            "log_likelihood_history": [float(v) for v in np.asarray(history)],
            "curve": {k.value: {"k": c["k"].tolist(), "mean_distance_m": c["mean_distance_m"].tolist()}
                      for k, c in clustering.curve_.items()},
            "goal_rules": {k: (None if v is None else float(v)) for k, v in vars(self.goal_rules).items()},
            "timings_s": timings,
        }
        if self.method == "pyro-vi":
            sd = np.zeros((S, S))
            lo = np.zeros((S, S))
            hi = np.zeros((S, S))
            sd[np.ix_(active, active)] = hmm.transmat_sd_
            lo[np.ix_(active, active)] = hmm.transmat_interval_[0]
            hi[np.ix_(active, active)] = hmm.transmat_interval_[1]
            csr = sp.csr_array(Pf)
            csr.eliminate_zeros()
            csr.sort_indices()
            r = np.repeat(np.arange(S), np.diff(csr.indptr))
            c = csr.indices
            vi_info.update({"transition_sd": sd[r, c].tolist(), "transition_interval_90": [
                lo[r, c].tolist(), hi[r, c].tolist()], "layout": "aligned with transitions.data"})
            learner["vi"] = vi_info
        from hier_intent import __version__
        learner["package_version"] = __version__
        model = NavigationModel(states=states, transitions=sp.csr_array(Pf), initial=pif,
                                observation=sp.csr_array(Of), airport=ap.name, learner=learner,
                                data_summary=summary)

        self.model_ = model
        self.mcps_ = table
        self.clustering_ = clustering
        self.hmm_ = hmm
        self.em_ = em if self.method == "pyro-vi" else None
        self.active_states_ = active
        self.sequences_ = seqs
        self.sequence_flights_ = fids
        self.loglik_full_ = float(ll_full)
        self.loglik_pruned_ = float(ll_pruned)
        self.loglik_history_ = np.asarray(history, float)
        self.n_iter_ = int(n_iter)
        self.branching_factor_ = float(model.branching_factor)
        self.curve_ = clustering.curve_
        self.timings_ = timings
        return self

    # ------------------------------------------------------------------ use
    def _check_fitted(self):
        if not hasattr(self, "model_"):
            raise ValueError("NavigationModelLearner is not fitted; call fit(data) first")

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
        """The ``navigation_model`` entry of the metrics JSON (INTERFACES.md)."""
        self._check_fitted()
        return {"n_states": int(self.model_.n_states), "branching_factor": float(self.branching_factor_),
                "em_iterations": int(self.n_iter_), "log_likelihood_full": float(self.loglik_full_),
                "log_likelihood_pruned": float(self.loglik_pruned_)}
