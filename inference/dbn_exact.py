"""Exact inference over the discrete layers of the DBN (:mod:`hier_intent.dbn`; docs/thesis.md §5, §6).

The question every engine answers, after each MCP event t of a flight (reports between two
events carry the last answer): the filtered posterior of

* behaviour, p(b_t | y_0..t), (2,) over :data:`hier_intent.dbn.BEHAVIORS`;
* previous navigation state, p(b_t = C, n_t = s | y_0..t), (S,) (the thesis's ŝ(0), §6;
  sums to p(complying));
* next navigation state, p(b_{t+1} = C, n_{t+1} = s | y_0..t), (S,) (one-step predictive of the
  chain; sums to the predictive p(complying));
* goal, p(g_t | y_0..t), (G + 1,), last entry "none" (non-complying, or no goal reachable).

Engines (they must agree to rounding):

* :func:`exact_posterior` — the scaled forward algorithm on the product chain z = (b, n) with
  K = S + 1 values (:meth:`DBNParameters.product_transition`): the forward-filter kernel
  :func:`hier_intent.inference.hmm.forward_filter` on emission likelihoods scaled by their
  maximum over z (log p(y_t | z) − max_z, so nothing underflows; the maximum is added back to the
  log-evidence). Batched over flights (:func:`exact_posterior_batch`): O(N K²) per event.
* :func:`enumerate_posterior` — Pyro: ``TraceEnum_ELBO.compute_marginals`` on
  :func:`hier_intent.dbn.dbn_model` with the first t + 1 events observed and event t + 1 latent
  (exact variable elimination by ``pyro.ops.contract``), once per t.
* :func:`brute_force_posterior` — every joint path z_0..z_t by ``itertools.product`` (K^T paths;
  tiny models only): the oracle.

Context (issue #16): every engine takes ``prior=`` (a :class:`hier_intent.priors.ContextPrior`) and
``context=`` (the flight's features, an observed covariate of :func:`hier_intent.dbn.dbn_model`) and
answers for the model :meth:`DBNParameters.with_context` gives that flight; ``prior=None`` is the
context-free model, bit for bit.

:func:`posteriors_for_tracks` runs the library's estimator (``hier_intent.inference.extraction.extract_mcps``:
IMM + CUSUM + goal events, the same data path as learning) and the exact engine per flight.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import pandas as pd

from hier_intent.dbn import DBNParameters, context_parameters, flight_context_rows, product_log_likelihood

from .hmm import forward_filter

__all__ = [
    "DBNPosterior",
    "exact_posterior",
    "exact_posterior_batch",
    "enumerate_posterior",
    "brute_force_posterior",
    "mcp_arrays",
    "posteriors_for_tracks",
    "total_variation",
    "posterior_marginals",
]


@dataclass
class DBNPosterior:
    """Filtered posteriors of one flight, one row per MCP event (module docstring).

    Attributes
    ----------
    t : (T,) s
        Event times (:func:`posteriors_for_tracks`: the time the event is known).
    behavior : (T, 2)
        p(b_t | y_0..t).
    previous : (T, S)
        p(b_t = C, n_t = s | y_0..t).
    next : (T, S)
        p(b_{t+1} = C, n_{t+1} = s | y_0..t).
    goal : (T, G + 1)
        p(g_t | y_0..t), last column "none".
    log_evidence : (T,)
        log p(y_t | y_0..t−1) (its cumulative sum is the log-likelihood).
    flight_id : str
    """

    t: np.ndarray
    behavior: np.ndarray
    previous: np.ndarray
    next: np.ndarray
    goal: np.ndarray
    log_evidence: np.ndarray | None = None
    flight_id: str = ""

    def __len__(self) -> int:
        return int(self.behavior.shape[0])

    @property
    def p_complying(self) -> np.ndarray:
        """(T,) p(b_t = complying | y_0..t)."""
        return self.behavior[:, 0]

    def row_at(self, times) -> np.ndarray:
        """Row in force at each report time: the last event with ``t ≤ time`` (−1 before the first).

        Reports between two events carry the earlier event's posterior.
        """
        return np.searchsorted(self.t, np.asarray(times, dtype=float), side="right") - 1


def posterior_marginals(params: DBNParameters, filtered, t=None, log_evidence=None, flight_id="") -> DBNPosterior:
    """The four marginals from filtered product-state posteriors p(z_t | y_0..t), (T, K)."""
    f = np.asarray(filtered, dtype=float)
    S = params.n_states
    A = params.product_transition()
    pred = f @ A                                               # p(z_{t+1} | y_0..t)
    behavior = np.stack([f[:, :S].sum(axis=1), f[:, S]], axis=1)
    goal = f @ params.goal_table()                             # Σ_z p(z_t | y) p(g | z)
    tt = np.arange(f.shape[0], dtype=float) if t is None else np.asarray(t, dtype=float)
    return DBNPosterior(t=tt, behavior=behavior, previous=f[:, :S].copy(), next=pred[:, :S].copy(),
                        goal=goal, log_evidence=None if log_evidence is None else np.asarray(log_evidence, float),
                        flight_id=flight_id)


def _check_times(t, T):
    tt = np.arange(T, dtype=float) if t is None else np.asarray(t, dtype=float)
    if tt.shape != (T,) or not np.all(np.isfinite(tt)):
        raise ValueError(f"t must be a finite ({T},) array of event times")
    if T > 1 and np.any(np.diff(tt) < 0):
        raise ValueError("event times t must be non-decreasing")
    return tt


def exact_posterior_batch(params: DBNParameters, log_lik, lengths=None, *, prior=None,
                          context=None) -> tuple[np.ndarray, np.ndarray]:
    """Scaled forward algorithm on the product chain, N flights in lockstep.

    An adapter of the forward-filter kernel :func:`hier_intent.inference.hmm.forward_filter` (initial
    p(z_0), transitions A of :meth:`DBNParameters.product_transition`), which adds the checks below.

    Parameters
    ----------
    params : DBNParameters
    log_lik : (N, T, K)
        log p(y_t | z_t) (:func:`hier_intent.dbn.product_log_likelihood`); padded steps ignored.
    lengths : (N,) int, optional
        Events per flight (default T each).
    prior : hier_intent.priors.ContextPrior, optional
        Context prior (:meth:`DBNParameters.with_context`); None: the context-free model.
    context : (N, F), optional
        Each flight's context features (with ``prior``); the flights are then filtered one at a
        time, each with its own initial distribution and transitions.

    Returns
    -------
    filtered : (N, T, K)
        p(z_t | y_0..t) (0 on padded steps).
    log_evidence : (N, T)
        log p(y_t | y_0..t−1) (0 on padded steps).

    Raises
    ------
    ValueError
        If an event is impossible under the model (every z has zero probability), e.g. with a
        behaviour prior or chain that forbids non-compliance and an MCP that fits no state.
    """
    ll = np.asarray(log_lik, dtype=float)
    if ll.ndim != 3 or ll.shape[2] != params.n_product:
        raise ValueError(f"log_lik must have shape (N, T, {params.n_product}), got {ll.shape}")
    N, T, _ = ll.shape
    if prior is None:
        filt, logev = forward_filter(params.product_initial(), params.product_transition(), ll, lengths)  # eq. 5.5 on z
    else:
        filt, logev = _context_forward(params, ll, lengths, prior, context)
    valid = np.arange(T)[None, :] < (np.full(N, T) if lengths is None else np.asarray(lengths))[:, None]
    dead = valid & (ll.max(axis=2, initial=-np.inf) == -np.inf)
    if dead.any():
        i, t = np.argwhere(dead)[0]
        raise ValueError(f"MCP event {t} of flight {i} has zero likelihood under every state")
    bad = valid & (logev == -np.inf)
    if bad.any():
        i, t = np.argwhere(bad)[0]
        raise ValueError(f"MCP event {t} is impossible under the model for flight {i}")
    return filt, logev


def _context_forward(params: DBNParameters, ll, lengths, prior, context):
    """:func:`forward_filter` of each flight with its own :meth:`DBNParameters.with_context` parameters."""
    N, T, K = ll.shape
    per = context_parameters(params, prior, context)
    if len(per) != N:
        raise ValueError(f"context has {len(per)} rows for {N} flights")
    L = np.full(N, T, np.int64) if lengths is None else np.asarray(lengths, np.int64)
    if L.shape != (N,):
        raise ValueError(f"lengths must be ({N},) integers in 0..{T}")
    filt, logev = np.zeros((N, T, K)), np.zeros((N, T))
    for i, p in enumerate(per):
        f, e = forward_filter(p.product_initial(), p.product_transition(), ll[i:i + 1], L[i:i + 1])
        filt[i], logev[i] = f[0], e[0]
    return filt, logev


def exact_posterior(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind, t=None, *, flight_id: str = "",
                    prior=None, context=None) -> DBNPosterior:
    """Exact filtered posteriors of one flight's T MCP events (forward algorithm; module docstring).

    Parameters
    ----------
    params : DBNParameters
    mcp_pos : (T, 3) m
    mcp_cov : (T, 3, 3) m²
    mcp_kind : (T,) kinds or codes
    t : (T,) s, optional
        Event times (default 0, 1, …).
    flight_id : str
    prior : hier_intent.priors.ContextPrior, optional
    context : (F,), optional
        The flight's context features: the posterior of :meth:`DBNParameters.with_context`'s model.

    Returns
    -------
    DBNPosterior
    """
    params = params.with_context(prior, context)
    ll = product_log_likelihood(params, mcp_pos, mcp_cov, mcp_kind)
    T = ll.shape[0]
    tt = _check_times(t, T)
    filt, logev = exact_posterior_batch(params, ll[None])
    return posterior_marginals(params, filt[0], tt, logev[0], flight_id)


def enumerate_posterior(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind, t=None, *,
                        flight_id: str = "", prior=None, context=None) -> DBNPosterior:
    """The same posteriors by Pyro enumeration of :func:`hier_intent.dbn.dbn_model` (module docstring).

    For each event t: ``TraceEnum_ELBO(max_plate_nesting=0).compute_marginals`` of the model with
    T' = t + 2 events, the first t + 1 observed. ``z_t`` gives behaviour and previous state,
    ``z_{t+1}`` the next state, ``g_t`` the goal. O(T²) contractions: for tests and small T.
    ``prior`` and ``context`` (F,) are passed to the model as its observed covariate.
    """
    import pyro
    import torch
    from pyro.infer import TraceEnum_ELBO

    from hier_intent.dbn import dbn_model

    pos = np.asarray(mcp_pos, dtype=float)
    T = pos.shape[0] if pos.ndim == 2 else -1
    # validate (raises the same ValueErrors as the exact engine)
    product_log_likelihood(params, mcp_pos, mcp_cov, mcp_kind)
    tt = _check_times(t, T)
    S, G = params.n_states, params.n_goals
    K = S + 1
    f = np.zeros((T, K))
    pred = np.zeros((T, K))
    goal = np.zeros((T, G + 1))

    def guide(*args, **kwargs):
        pass

    elbo = TraceEnum_ELBO(max_plate_nesting=0)
    # bound here: Pyro's own wrapper of the model takes a positional argument named "context"
    model = functools.partial(dbn_model, prior=prior, context=context) if prior is not None else dbn_model
    with pyro.get_param_store().scope():
        for k in range(T):
            m = elbo.compute_marginals(model, guide, params, mcp_pos, mcp_cov, mcp_kind, T=k + 2,
                                       n_observed=k + 1)
            with torch.no_grad():
                f[k] = m[f"z_{k}"].probs.numpy()
                pred[k] = m[f"z_{k + 1}"].probs.numpy()
                goal[k] = m[f"g_{k}"].probs.numpy()
    post = posterior_marginals(params.with_context(prior, context), f, tt, None, flight_id)
    post.next = pred[:, :S].copy()
    post.goal = goal
    return post


def brute_force_posterior(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind, t=None, *, flight_id: str = "",
                          max_paths: int = 2_000_000, prior=None, context=None) -> DBNPosterior:
    """The oracle: sum over every joint path z_0..z_t (``itertools.product``), per t.

    p(z_0..z_t, y_0..t) = p(z_0) Π A[z_{i−1}, z_i] Π p(y_i | z_i); marginals by summing paths,
    in log space (``np.logaddexp``). K^T paths: tiny models only. With ``prior`` and ``context``
    (F,): the paths of :meth:`DBNParameters.with_context`'s model.

    Raises
    ------
    ValueError
        If K^T exceeds ``max_paths``.
    """
    params = params.with_context(prior, context)
    ll = product_log_likelihood(params, mcp_pos, mcp_cov, mcp_kind)
    T, K = ll.shape
    tt = _check_times(t, T)
    if K ** T > max_paths:
        raise ValueError(f"{K}^{T} paths exceed max_paths={max_paths}")
    with np.errstate(divide="ignore"):
        log_init = np.log(params.product_initial())
        log_A = np.log(params.product_transition())
    f = np.zeros((T, K))
    logev = np.zeros(T)
    prev_log_z = 0.0
    for k in range(T):
        acc = np.full(K, -np.inf)  # log Σ over paths ending in z_k = j
        for path in itertools.product(range(K), repeat=k + 1):
            lp = log_init[path[0]] + ll[0, path[0]]
            for i in range(1, k + 1):
                lp += log_A[path[i - 1], path[i]] + ll[i, path[i]]
            acc[path[-1]] = np.logaddexp(acc[path[-1]], lp)
        log_z = np.logaddexp.reduce(acc)
        f[k] = np.exp(acc - log_z)
        logev[k] = log_z - prev_log_z
        prev_log_z = log_z
    return posterior_marginals(params, f, tt, logev, flight_id)


# ============================================================================ tracks
def mcp_arrays(frame: pd.DataFrame):
    """MCP arrays of one flight's rows of an ``MCPTable.frame`` (kinds, positions, covariances).

    Returns
    -------
    pos : (T, 3) m
        (east_m, north_m, alt_m) at k_c.
    cov : (T, 3, 3) m²
        diag(sd_h², sd_h², sd_v²) (the table keeps the per-axis s.d.s).
    kind : (T,) str
    t : (T,) s
        Time each event is known: the running maximum of ``t_detect`` (events are in
        ``t_change`` order, and the posterior after event t needs events 0..t).
    """
    pos = frame[["east_m", "north_m", "alt_m"]].to_numpy(float)
    sd_h, sd_v = frame["sd_h_m"].to_numpy(float), frame["sd_v_m"].to_numpy(float)
    cov = np.zeros((len(frame), 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = sd_h ** 2
    cov[:, 2, 2] = sd_v ** 2
    t = np.maximum.accumulate(frame["t_detect"].to_numpy(float)) if len(frame) else np.zeros(0)
    return pos, cov, frame["kind"].to_numpy(), t


def posteriors_for_tracks(params: DBNParameters, reports, *, estimator_config=None, airport=None,
                          include_at_start: bool = False, mcps=None, n_jobs: int = 1, prior=None,
                          context=None) -> dict[str, DBNPosterior]:
    """Exact posteriors of every flight of a reports table, through the library's estimator.

    ``hier_intent.inference.extraction.extract_mcps`` (IMM + CUSUM, goal events; the path the learner uses)
    gives each flight's MCPs; like :func:`hier_intent.inference.extraction.mcp_sequences`, ``at_start`` MCPs
    are left out unless ``include_at_start``. Flights with no MCP event get an empty posterior
    (T = 0). Flights are filtered together (:func:`exact_posterior_batch`).

    Parameters
    ----------
    params : DBNParameters
    reports : DataFrame
        Canonical reports table (or a list of ``hier_intent.io.Track``).
    estimator_config : EstimatorConfig, optional
        Default ``estimator_config_for(reports)``.
    airport : Airport or str, optional
        Default ``params.airport``.
    include_at_start : bool
    mcps : MCPTable, optional
        Already extracted MCPs of these reports (skips the estimator).
    n_jobs : int
    prior : hier_intent.priors.ContextPrior, optional
        Context prior (:meth:`DBNParameters.with_context`); None: the context-free model.
    context : context frame, DataFrame or dict, optional
        Per-flight context features, by flight id (:func:`hier_intent.dbn.flight_context_rows`);
        needed with ``prior``.

    Returns
    -------
    dict flight_id → DBNPosterior
    """
    from .extraction import extract_mcps

    if mcps is None:
        ap = params.airport if airport is None else airport
        if not ap:
            raise ValueError("no airport: pass airport= or build params with one")
        mcps = extract_mcps(reports, ap, config=estimator_config, n_jobs=n_jobs)
    f = mcps.frame
    if not include_at_start:
        f = f[~f["at_start"].to_numpy(bool)]
    ids = [str(x) for x in mcps.flights["flight_id"]]
    groups = {str(k): g for k, g in f.groupby("flight_id", sort=False)}
    per = {fid: mcp_arrays(groups[fid]) if fid in groups else None for fid in ids}
    S, G = params.n_states, params.n_goals
    lengths = np.array([0 if per[fid] is None else len(per[fid][0]) for fid in ids], np.int64)
    T = int(lengths.max(initial=0))
    ll = np.zeros((len(ids), T, S + 1))
    for i, fid in enumerate(ids):
        if per[fid] is not None:
            pos, cov, kind, _ = per[fid]
            ll[i, :lengths[i]] = product_log_likelihood(params, pos, cov, kind)
    out = {}
    X = None if prior is None else flight_context_rows(context, ids, prior.feature_names)
    per_params = context_parameters(params, prior, X) if prior is not None else [params] * len(ids)
    if T:
        filt, logev = exact_posterior_batch(params, ll, lengths, prior=prior, context=X)
    for i, fid in enumerate(ids):
        n = lengths[i]
        if n == 0:
            out[fid] = DBNPosterior(np.zeros(0), np.zeros((0, 2)), np.zeros((0, S)), np.zeros((0, S)),
                                    np.zeros((0, G + 1)), np.zeros(0), fid)
        else:
            out[fid] = posterior_marginals(per_params[i], filt[i, :n], per[fid][3], logev[i, :n], fid)
    return out


def _with_nc(p: np.ndarray) -> np.ndarray:
    """(T, S) sub-distribution → (T, S + 1) distribution (the non-complying mass appended)."""
    return np.concatenate([p, np.clip(1.0 - p.sum(axis=1, keepdims=True), 0.0, None)], axis=1)


def total_variation(a: DBNPosterior, b: DBNPosterior) -> dict[str, float]:
    """Mean over events of the total variation distance ½ Σ |p − q| per marginal.

    ``previous`` and ``next`` are compared as distributions over S + 1 values (the
    non-complying mass appended). Returns ``behavior``, ``previous``, ``next``, ``goal`` and
    ``mean`` (of the four); NaN for T = 0.

    Raises
    ------
    ValueError
        If the two posteriors have different shapes.
    """
    out = {}
    for name in ("behavior", "previous", "next", "goal"):
        p, q = np.asarray(getattr(a, name), float), np.asarray(getattr(b, name), float)
        if p.shape != q.shape:
            raise ValueError(f"{name}: shapes {p.shape} and {q.shape} differ")
        if name in ("previous", "next"):
            p, q = _with_nc(p), _with_nc(q)
        out[name] = float(0.5 * np.abs(p - q).sum(axis=1).mean()) if p.shape[0] else float("nan")
    out["mean"] = float(np.mean([out[k] for k in ("behavior", "previous", "next", "goal")]))
    return out
