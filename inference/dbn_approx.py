"""Approximate and deterministic inference engines of the hierarchical DBN (issue #9).

Every engine answers the question :func:`hier_intent.inference.dbn_exact.exact_posterior` answers exactly:
after each mode change point (MCP) event t of a flight, the posterior of behavior, previous and
next navigation state and goal, as an :class:`hier_intent.inference.dbn_exact.DBNPosterior`. The discrete
layers are the product chain of :mod:`hier_intent.dbn`: z = (b, n) with K = S + 1 values
(z = s < S: complying in navigation state s; z = S: non-complying), initial p(z_0)
(:meth:`DBNParameters.product_initial`), transitions A[i, j] = p(z_{t+1} = j | z_t = i)
(:meth:`DBNParameters.product_transition`) and emissions ℓ_t(z) = p(y_t | z)
(:func:`hier_intent.dbn.product_log_likelihood`). The SMC and SVI engines estimate the filtered
α̂_t(z) ≈ p(z_t | y_0..t), (T, K); :func:`hier_intent.inference.dbn_exact.posterior_marginals` turns it into
the four marginals exactly as for the exact engine.

Engines
-------
* :func:`smc_posterior` — sequential Monte Carlo over z.

  - ``engine="pyro"``: :class:`pyro.infer.SMCFilter`. The model's ``init``/``step`` sample
    z_t ~ p(z_0) or A[z_{t−1}] (site ``z``) and add log ℓ_t(z_t) by ``pyro.factor``; the guide is
    the **locally optimal proposal** q(z_t | z_{t−1}, y_t) ∝ A[z_{t−1}, z_t] ℓ_t(z_t). For a
    discrete state it is exact one-step (fully adapted): the incremental weight,
    p(y_t | z_{t−1}) = Σ_z A[z_{t−1}, z] ℓ_t(z), does not depend on the draw. The filter's
    systematic resampling when ESS < ``ess_threshold`` · N; estimate: the weighted particle
    histogram (:meth:`SMCFilter.get_empirical`'s weights and values).
  - ``engine="vectorised"``: the same filter in numpy (one (N, K) array operation per event,
    explicit ``numpy.random.Generator``), proposal ``"optimal"`` (default) or ``"bootstrap"``
    (z_t ~ A[z_{t−1}], weight ℓ_t(z_t)); estimate ``"histogram"`` (as the Pyro engine) or
    ``"rao-blackwell"`` (optimal proposal only): α̂_t = Σ_i W_i q(· | z_{t−1}^i, y_t), the
    conditional expectation of the histogram given the previous particles — the sampling step
    integrated out analytically, in the spirit of Liao et al.'s Rao–Blackwellised filter.

* :func:`svi_posterior` — variational filtering with :class:`pyro.infer.SVI` and
  ``TraceEnum_ELBO`` (every discrete site of the guide enumerated in parallel, so the ELBO and
  its gradient are exact sums, not Monte Carlo estimates). After each event t a guide over the
  events of a sliding window (w..t), w = max(0, t − window + 1), is fitted to the prefix
  y_0..t; the events before the window enter through the predictive
  p(z_w | y_0..w−1) ≈ Σ_i q_{w−1}(i) A[i, ·] of the filtered answer q_{w−1} at event w − 1
  (assumed-density filtering at the window edge; with ``window`` ≥ T the whole prefix is
  refitted at every event). Guides:

  - ``"mean-field"``: q(z_w..z_t) = Π_s q_s(z_s), one categorical per event (mean field across
    time: a real approximation, it ignores the correlation of consecutive states);
  - ``"structured"``: q(z_t) Π_{s<t} q(z_s | z_{s+1}), a backward Markov chain — the family of
    the exact posterior of a hidden Markov chain, so its error is optimisation error only.

  The filtered answer is the fitted q_t(z_t). Guides start from the prior predictive (they learn
  about y_t by SVI only; earlier sites from their previous fit). Structural zeros (an MCP of
  another kind than the state, an impossible transition) enter the *variational objective*
  with log-density :data:`LOG_BARRIER` instead of −inf, so that the ELBO of a guide with full
  support is finite; the optimum puts mass ≲ e^−700 there. :func:`svi_posteriors` fits many
  flights at once (a plate over flights; Adam is element-wise, so this equals fitting each
  flight alone).

* :func:`deterministic_posterior` — the thesis's path (docs/thesis.md §6), run by the existing
  :class:`hier_intent.inference.tracker.IntentTracker` (matching alg. 2, forward filter eq. 5.5, Q1
  eqs. 5.6–5.17, threshold classifier algs. 3–4, refinement eq. 5.27) and read at the report at
  which each MCP event is known: behavior one-hot from the classifier; if complying,
  previous = P(S(0)) of the thesis forward filter (``nav_start`` where it has no history),
  next = the (refined) P(s(1)), goal = P(S(0)) through the absorption table
  (:meth:`DBNParameters.goal_table`); if not complying, previous = next = 0 and goal = "none".

Context (issue #16): every engine takes ``prior=`` and ``context=`` and runs on each flight's
:meth:`hier_intent.dbn.DBNParameters.with_context` (batched SVI keeps one chain per flight in the
plate; the deterministic path gives the tracker the prior, :mod:`hier_intent.inference.context_tilt`).

Randomness: the numpy engines draw from the caller's ``numpy.random.Generator``; the Pyro SMC
engine draws from torch's global generator, seeded from ``rng`` inside ``torch.random.fork_rng``
(the caller's torch state is restored). SVI draws nothing. No hidden default seeds.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "smc_filter",
    "smc_filter_pyro",
    "smc_posterior",
    "svi_filter",
    "svi_posterior",
    "svi_posteriors",
    "deterministic_posterior",
    "deterministic_posteriors",
    "LOG_BARRIER",
    "PROPOSALS",
    "ESTIMATES",
    "GUIDES",
    "SMC_ENGINES",
]

#: Log-density of structural zeros in the variational objective only (log of the smallest
#: normal double, as ``hier_intent.inference.matching.LOG_Q0_MIN``).
LOG_BARRIER = float(np.log(np.finfo(float).tiny))
PROPOSALS = ("optimal", "bootstrap")
ESTIMATES = ("histogram", "rao-blackwell")
GUIDES = ("mean-field", "structured")
SMC_ENGINES = ("vectorised", "pyro")
_TINY = np.finfo(float).tiny


def _scaled(logl):
    """ℓ_t / max_z ℓ_t per event (scaling: nothing informative underflows), (T, K)."""
    ll = np.asarray(logl, float)
    if ll.ndim != 2 or ll.shape[0] == 0:
        raise ValueError(f"log-likelihoods must have shape (T ≥ 1, K), got {ll.shape}")
    if np.any(np.isnan(ll)) or np.any(ll == np.inf):
        raise ValueError("log-likelihoods must not be NaN or +inf")
    m = ll.max(axis=1)
    if np.any(m == -np.inf):
        raise ValueError(f"MCP event {int(np.flatnonzero(m == -np.inf)[0])} has zero likelihood under every state")
    return np.exp(ll - m[:, None])


def _event_log_lik(params, mcp_pos, mcp_cov, mcp_kind, t):
    """(T, K) log p(y_t | z) and the checked event times."""
    from hier_intent.dbn import product_log_likelihood

    ll = product_log_likelihood(params, mcp_pos, mcp_cov, mcp_kind)
    T = ll.shape[0]
    if T == 0:
        raise ValueError("no MCP events: nothing to filter")
    tt = np.asarray(t, float) if t is not None else np.arange(T, dtype=float)
    if tt.shape != (T,) or not np.all(np.isfinite(tt)):
        raise ValueError(f"t must be a finite ({T},) array of event times")
    return ll, tt


# ============================================================================ SMC
def _systematic(w, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: N indices from normalised weights w (N,)."""
    N = w.shape[0]
    c = np.cumsum(w)
    c[-1] = 1.0
    return np.searchsorted(c, (rng.random() + np.arange(N)) / N, side="right").clip(0, N - 1)


def _draw(probs, rng: np.random.Generator) -> np.ndarray:
    """One categorical draw per row of (N, K) non-negative weights (inverse CDF, one uniform per row)."""
    c = np.cumsum(probs, axis=1)
    u = rng.random(probs.shape[0]) * c[:, -1]
    return np.minimum((c < u[:, None]).sum(axis=1), probs.shape[1] - 1)


def smc_filter(init, A, logl, n_particles: int, rng: np.random.Generator, *, proposal: str = "optimal",
               estimate: str = "histogram", ess_threshold: float = 0.5) -> np.ndarray:
    """Vectorised particle filter on a discrete chain; filtered estimates α̂_t(z), (T, K).

    Parameters
    ----------
    init : (K,)
        p(z_0).
    A : (K, K)
        A[i, j] = p(z_{t+1} = j | z_t = i).
    logl : (T, K)
        log p(y_t | z).
    n_particles : int
        N ≥ 1.
    rng : numpy.random.Generator
    proposal : {"optimal", "bootstrap"}
        Locally optimal (exact one-step) or the transition prior (module docstring).
    estimate : {"histogram", "rao-blackwell"}
        Weighted particle counts, or the conditional expectation given the previous particles
        (optimal proposal only).
    ess_threshold : float in (0, 1]
        Resample (systematic) when ESS < ess_threshold · N.

    Raises
    ------
    ValueError
        Bad arguments, or every particle's weight is 0 (with the bootstrap proposal: an MCP no
        particle's state explains; with the optimal one: an event impossible under the model).
    """
    if proposal not in PROPOSALS:
        raise ValueError(f"proposal must be one of {PROPOSALS}, got {proposal!r}")
    if estimate not in ESTIMATES:
        raise ValueError(f"estimate must be one of {ESTIMATES}, got {estimate!r}")
    if estimate == "rao-blackwell" and proposal != "optimal":
        raise ValueError("the Rao–Blackwellised estimate needs the optimal proposal")
    N = int(n_particles)
    if N < 1:
        raise ValueError(f"n_particles must be ≥ 1, got {n_particles}")
    if not 0 < ess_threshold <= 1:
        raise ValueError(f"ess_threshold must lie in (0, 1], got {ess_threshold}")
    lik = _scaled(logl)
    T, K = lik.shape
    init = np.asarray(init, float)
    A = np.asarray(A, float)
    out = np.zeros((T, K))
    logw = np.zeros(N)
    z = None
    for k in range(T):
        prior = np.broadcast_to(init, (N, K)) if k == 0 else A[z]  # p(z_t | z_{t−1}^i), (N, K)
        if proposal == "optimal":
            u = prior * lik[k]  # A[z_i, ·] ℓ_t(·)
            zsum = u.sum(axis=1)  # incremental weight p(y_t | z_{t−1}^i)
            with np.errstate(divide="ignore"):
                logw = logw + np.log(zsum)
            if not logw.max() > -np.inf:
                raise ValueError(f"SMC failed at MCP event {k}: the event is impossible for every particle")
            w = np.exp(logw - logw.max())
            w /= w.sum()
            ok = zsum > 0
            if estimate == "rao-blackwell":
                out[k] = w[ok] @ (u[ok] / zsum[ok, None])  # Σ_i W_i q(· | z_i, y_t)
            z = np.zeros(N, np.int64)
            z[ok] = _draw(u[ok], rng)  # particles of weight 0 keep a dummy state until resampled
        else:
            z = _draw(prior, rng)
            with np.errstate(divide="ignore"):
                logw = logw + np.log(lik[k, z])
            if not logw.max() > -np.inf:
                raise ValueError(f"SMC failed at MCP event {k}: every particle has weight 0 (bootstrap proposal)")
            w = np.exp(logw - logw.max())
            w /= w.sum()
        if estimate == "histogram":
            out[k] = np.bincount(z, weights=w, minlength=K)
        if 1.0 / np.dot(w, w) < ess_threshold * N:
            z = z[_systematic(w, rng)]
            logw = np.zeros(N)
        else:
            with np.errstate(divide="ignore"):
                logw = np.log(w)
    return out


class _PyroDBNModel:
    """The product chain of the DBN for :class:`pyro.infer.SMCFilter` (``init`` / ``step``)."""

    def __init__(self, init, A):
        import torch

        self.init_p = torch.as_tensor(np.asarray(init, float))
        self.A = torch.as_tensor(np.asarray(A, float))

    def init(self, state, lik):
        import pyro
        import pyro.distributions as dist

        z = pyro.sample("z", dist.Categorical(self.init_p))  # z_0 ~ p(z_0)
        pyro.factor("y", lik[z].log())  # log ℓ_0(z_0) (scaled)
        state["z"] = z

    def step(self, state, lik):
        import pyro
        import pyro.distributions as dist

        z = pyro.sample("z", dist.Categorical(self.A[state["z"]]))  # z_t ~ A[z_{t−1}]
        pyro.factor("y", lik[z].log())  # log ℓ_t(z_t) (scaled)
        state["z"] = z


class _PyroOptimalGuide:
    """Locally optimal proposal q(z_t | z_{t−1}, y_t) ∝ A[z_{t−1}, z_t] ℓ_t(z_t)."""

    def __init__(self, model: _PyroDBNModel):
        self.m = model

    @staticmethod
    def _sample(u):
        import pyro
        import pyro.distributions as dist

        s = u.sum(-1, keepdim=True)
        # rows of weight 0 (the event is impossible from that particle) get a uniform proposal:
        # their model log-probability is −inf, so they carry weight 0 into resampling
        q = (u / s.clamp_min(_TINY)).where(s > 0, 1.0 / u.shape[-1])
        pyro.sample("z", dist.Categorical(q))

    def init(self, state, lik):
        self._sample((self.m.init_p * lik).expand(state._num_particles, -1))

    def step(self, state, lik):
        self._sample(self.m.A[state["z"]] * lik)


def smc_filter_pyro(init, A, logl, n_particles: int, rng: np.random.Generator,
                    ess_threshold: float = 0.5) -> np.ndarray:
    """Filtered particle histograms α̂_t(z) of :class:`pyro.infer.SMCFilter` with the optimal proposal.

    The Pyro engine of :func:`smc_posterior` (module docstring): model ``init``/``step`` sample
    z_t ~ p(z_0) or A[z_{t−1}] and add log ℓ_t(z_t); the guide is the locally optimal proposal
    q(z_t | z_{t−1}, y_t) ∝ A[z_{t−1}, z_t] ℓ_t(z_t); the estimate is the weighted histogram.

    Parameters
    ----------
    init : (K,)
        p(z_0).
    A : (K, K)
        ``A[i, j] = p(z_{t+1} = j | z_t = i)``.
    logl : (T, K)
        log p(y_t | z_t) (scaled per event inside).
    n_particles : int
    rng : numpy.random.Generator
        Seeds torch's generator inside ``torch.random.fork_rng`` (the caller's torch state is restored).
    ess_threshold : float
        Resample when ESS < ``ess_threshold`` · N.

    Returns
    -------
    (T, K)
        α̂_t(z) ≈ p(z_t | y_0..t).

    Raises
    ------
    ValueError
        ``n_particles`` < 1, or the filter fails (every particle has weight 0).
    """
    import pyro
    import torch
    from pyro.infer import SMCFilter
    from pyro.infer.smcfilter import SMCFailed

    if int(n_particles) < 1:
        raise ValueError(f"n_particles must be ≥ 1, got {n_particles}")
    lik = torch.as_tensor(_scaled(logl))
    T, K = lik.shape
    out = np.zeros((T, K))
    model = _PyroDBNModel(init, A)
    guide = _PyroOptimalGuide(model)
    with torch.random.fork_rng(devices=[]), pyro.validation_enabled(False):
        torch.manual_seed(int(rng.integers(0, 2 ** 62)))
        smc = SMCFilter(model, guide, num_particles=int(n_particles), max_plate_nesting=0,
                        ess_threshold=ess_threshold)
        for k in range(T):
            try:
                with np.errstate(divide="ignore"):
                    (smc.init if k == 0 else smc.step)(lik[k])
            except SMCFailed as e:
                raise ValueError(f"SMC failed at MCP event {k}: {e}") from None
            emp = smc.get_empirical()["z"]  # Empirical(values, log_weights)
            lw = emp._log_weights
            w = torch.exp(lw - torch.logsumexp(lw, 0)).numpy()
            out[k] = np.bincount(emp._samples.numpy(), weights=w, minlength=K)
    return out


def smc_posterior(params, mcp_pos, mcp_cov, mcp_kind, t, n_particles: int, rng: np.random.Generator, *,
                  engine: str = "vectorised", proposal: str = "optimal", estimate: str = "histogram",
                  ess_threshold: float = 0.5, flight_id: str = "", prior=None, context=None):
    """Sequential Monte Carlo posterior of one flight's MCP events (module docstring).

    Parameters
    ----------
    params : hier_intent.dbn.DBNParameters
    mcp_pos : (T, 3) m
        ENU positions of the MCP / goal events.
    mcp_cov : (T, 3, 3) m²
        Their estimate covariances.
    mcp_kind : (T,)
        Kinds (TCPKind, values or codes).
    t : (T,) s
        Event times.
    n_particles : int
    rng : numpy.random.Generator
    engine : {"vectorised", "pyro"}
        The numpy filter (:func:`smc_filter`) or :class:`pyro.infer.SMCFilter` (optimal proposal,
        histogram estimate: ``proposal`` and ``estimate`` apply to the vectorised engine only).
    proposal, estimate, ess_threshold
        As :func:`smc_filter`.
    flight_id : str
    prior : hier_intent.priors.ContextPrior, optional
    context : (F,), optional
        The flight's context features: the filter runs on
        :meth:`hier_intent.dbn.DBNParameters.with_context`'s model (None: context-free).

    Returns
    -------
    hier_intent.inference.dbn_exact.DBNPosterior
    """
    from hier_intent.inference.dbn_exact import posterior_marginals

    params = params.with_context(prior, context)
    ll, tt = _event_log_lik(params, mcp_pos, mcp_cov, mcp_kind, t)
    init, A = params.product_initial(), params.product_transition()
    if engine == "vectorised":
        a = smc_filter(init, A, ll, n_particles, rng, proposal=proposal, estimate=estimate,
                       ess_threshold=ess_threshold)
    elif engine == "pyro":
        a = smc_filter_pyro(init, A, ll, n_particles, rng, ess_threshold)
    else:
        raise ValueError(f"engine must be one of {SMC_ENGINES}, got {engine!r}")
    return posterior_marginals(params, a, tt, None, flight_id)


# ============================================================================ SVI
def _barrier_log(p):
    """log p with exact zeros at :data:`LOG_BARRIER` (variational objective only)."""
    p = np.asarray(p, float)
    out = np.full(p.shape, LOG_BARRIER)
    np.log(p, out=out, where=p > 0)
    return np.maximum(out, LOG_BARRIER)


def _fit_window(log_pred0, log_A, log_lik, guide: str, init_logits, n_steps: int, lr: float):
    """One SVI fit of the window's guide for F flights (a plate over flights).

    Parameters
    ----------
    log_pred0 : (F, K)
        Barrier-log of p(z_w) (initial distribution, or the predictive from q_{w−1}).
    log_A : (K, K) or (F, K, K)
        Barrier-log of the transitions (shared, or per flight).
    log_lik : (F, W, K)
        Barrier-log of the scaled ℓ_s, s = w..t.
    guide : {"mean-field", "structured"}
    init_logits : dict of arrays
        Mean-field: ``"q"`` (F, W, K). Structured: ``"last"`` (F, K) for q(z_t) and ``"back"``
        (F, W − 1, K, K) for q(z_s | z_{s+1}) (rows indexed by z_{s+1}).

    Returns
    -------
    dict of fitted logits (same keys) and ``"marginal"`` (F, K) = q(z_t).
    """
    import pyro
    import pyro.distributions as dist
    import torch
    from pyro.infer import SVI, TraceEnum_ELBO, config_enumerate
    from pyro.ops.indexing import Vindex

    F, W, K = log_lik.shape
    lp0 = torch.as_tensor(log_pred0)
    lA = torch.as_tensor(log_A)
    ll = torch.as_tensor(log_lik)

    def model():
        with pyro.plate("flights", F, dim=-1):
            z = None
            for s in pyro.markov(range(W)):
                logits = lp0 if s == 0 else (Vindex(lA)[z] if lA.dim() == 2 else Vindex(lA)[torch.arange(F), z])
                z = pyro.sample(f"z_{s}", dist.Categorical(logits=logits))
                pyro.factor(f"y_{s}", Vindex(ll)[torch.arange(F), s, z])  # log ℓ_s(z_s)

    if guide == "mean-field":
        q0 = torch.as_tensor(init_logits["q"])

        @config_enumerate
        def guide_fn():
            q = pyro.param("q", q0.clone())
            with pyro.plate("flights", F, dim=-1):
                for s in pyro.markov(range(W)):
                    pyro.sample(f"z_{s}", dist.Categorical(logits=q[:, s]))  # q_s(z_s)
    else:
        last0 = torch.as_tensor(init_logits["last"])
        back0 = torch.as_tensor(init_logits["back"])
        idx = torch.arange(F)

        @config_enumerate
        def guide_fn():
            last = pyro.param("last", last0.clone())
            back = pyro.param("back", back0.clone()) if W > 1 else None
            with pyro.plate("flights", F, dim=-1):
                z = pyro.sample(f"z_{W - 1}", dist.Categorical(logits=last))  # q(z_t)
                for s in reversed(range(W - 1)):  # q(z_s | z_{s+1})
                    z = pyro.sample(f"z_{s}", dist.Categorical(logits=Vindex(back)[idx, s, z, :]))

    store = pyro.get_param_store()
    with store.scope():
        store.clear()
        svi = SVI(model, guide_fn, pyro.optim.Adam({"lr": lr}),
                  TraceEnum_ELBO(max_plate_nesting=1, strict_enumeration_warning=False))
        for _ in range(int(n_steps)):
            svi.step()
        out = {k: store[k].detach().numpy().copy() for k in (("q",) if guide == "mean-field" else
                                                             (("last", "back") if W > 1 else ("last",)))}
    if guide == "mean-field":
        out["marginal"] = _softmax(out["q"][:, -1])
    else:
        out["marginal"] = _softmax(out["last"])
    return out


def _softmax(x):
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def svi_filter(init, A, logls, *, guide: str = "mean-field", window: int = 2, n_steps: int = 100,
               lr: float = 0.5, progress: bool = False) -> list[np.ndarray]:
    """Variational filtering of many flights (module docstring); filtered q_t(z_t) per flight.

    Parameters
    ----------
    init : (K,) or (N, K)
        p(z_0), shared or one row per flight (a context prior, :func:`svi_posteriors`).
    A : (K, K) or (N, K, K)
        Transitions, shared or per flight.
    logls : list of (T_f, K)
        log ℓ of each flight's events.
    guide : {"mean-field", "structured"}
    window : int
        Events refitted after each new event (≥ 1; 1: a one-event guide on the predictive).
    n_steps : int
        Adam steps per event.
    lr : float
        Adam learning rate.
    progress : bool
        tqdm bar over event indices.

    Returns
    -------
    list of (T_f, K)
    """
    from tqdm.auto import tqdm

    if guide not in GUIDES:
        raise ValueError(f"guide must be one of {GUIDES}, got {guide!r}")
    if int(n_steps) < 1 or int(window) < 1:
        raise ValueError(f"n_steps and window must be ≥ 1, got {n_steps}, {window}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0, got {lr}")
    liks = [_scaled(l) for l in logls]
    loglik = [_barrier_log(l) for l in liks]
    lengths = np.array([l.shape[0] for l in liks], np.int64)
    init, A, per_flight = _flight_chains(init, A, len(liks))
    log_A = _barrier_log(A)
    K = A.shape[-1]
    outs = [np.zeros((L, K)) for L in lengths]
    # per flight: the guide's logits of the window (warm start of the next fit); outs[f][s] is the
    # filtered q_s(z_s | y_0..s), the answer at event s and the prior of the window edge later
    state: list[dict | None] = [None] * len(liks)
    W0 = int(window)
    for t in tqdm(range(int(lengths.max(initial=0))), desc=f"svi ({guide})", unit="event", disable=not progress):
        live = np.flatnonzero(lengths > t)
        w = max(0, t - W0 + 1)
        W = t - w + 1
        Af = (lambda f: A[f]) if per_flight else (lambda f: A)
        init_f = (lambda f: init[f]) if per_flight else (lambda f: init)
        if w == 0:
            p0 = np.stack([init_f(f) for f in live]) if per_flight else np.broadcast_to(init, (len(live), K))
        else:
            p0 = np.stack([outs[f][w - 1] @ Af(f) for f in live])  # p(z_w | y_0..w−1) from the filtered q_{w−1}
        ll = np.stack([loglik[f][w:t + 1] for f in live])
        pred_t = np.stack([(init_f(f) if t == 0 else outs[f][t - 1] @ Af(f)) for f in live])  # prior of the new event
        new_logits = np.log(np.maximum(pred_t, _TINY))
        if guide == "mean-field":
            q = np.zeros((len(live), W, K))
            for i, f in enumerate(live):
                if W > 1:
                    q[i, :W - 1] = state[f]["q"][-(W - 1):]
            q[:, W - 1] = new_logits
            init_logits = {"q": q}
        else:
            back = np.zeros((len(live), max(W - 1, 0), K, K))
            for i, f in enumerate(live):
                if W > 2:
                    back[i, :W - 2] = state[f]["back"][-(W - 2):]
                if W > 1:  # q(z_{t−1} | z_t) ∝ q_{t−1}(z_{t−1}) A[z_{t−1}, z_t]: Bayes reversal of the prior
                    joint = outs[f][t - 1][:, None] * Af(f)  # (z_{t−1}, z_t)
                    back[i, W - 2] = np.log(np.maximum(joint.T, _TINY))
            init_logits = {"last": new_logits, "back": back}
        fit = _fit_window(_barrier_log(p0), log_A[live] if per_flight else log_A, ll, guide, init_logits, n_steps, lr)
        for i, f in enumerate(live):
            if guide == "mean-field":
                state[f] = {"q": fit["q"][i]}
            else:
                state[f] = {"back": fit["back"][i] if W > 1 else np.zeros((0, K, K))}
            outs[f][t] = fit["marginal"][i]
    return outs


def _flight_chains(init, A, n_flights: int):
    """``init``, ``A`` as float arrays and whether they are per flight ((N, K), (N, K, K)) or shared."""
    init, A = np.asarray(init, float), np.asarray(A, float)
    per_flight = A.ndim == 3
    if per_flight and (A.shape[0] != n_flights or init.shape != A.shape[:2]):
        raise ValueError(f"per-flight chains need init (N, K) and A (N, K, K) for N = {n_flights} flights, "
                         f"got {init.shape} and {A.shape}")
    if not per_flight and init.ndim != 1:
        raise ValueError(f"init must be (K,) with a shared A (K, K), got {init.shape}")
    return init, A, per_flight


def svi_posterior(params, mcp_pos, mcp_cov, mcp_kind, t, *, guide: str = "mean-field", n_steps: int = 100,
                  rng: np.random.Generator | None = None, window: int = 2, lr: float = 0.5, flight_id: str = "",
                  prior=None, context=None):
    """Variational posterior of one flight's MCP events (module docstring).

    Parameters
    ----------
    params, mcp_pos, mcp_cov, mcp_kind, t
        As :func:`smc_posterior`.
    guide : {"mean-field", "structured"}
    n_steps : int
        Adam steps per event.
    rng : numpy.random.Generator, optional
        Not drawn from (exact enumerated ELBO, deterministic initial values); accepted for the
        engines' common signature.
    window : int
        Events refitted after each new one (:func:`svi_filter`).
    lr : float
    flight_id : str
    prior, context
        As :func:`smc_posterior`.

    Returns
    -------
    hier_intent.inference.dbn_exact.DBNPosterior
    """
    from hier_intent.inference.dbn_exact import posterior_marginals

    params = params.with_context(prior, context)
    ll, tt = _event_log_lik(params, mcp_pos, mcp_cov, mcp_kind, t)
    a = svi_filter(params.product_initial(), params.product_transition(), [ll], guide=guide, window=window,
                   n_steps=n_steps, lr=lr)[0]
    return posterior_marginals(params, a, tt, None, flight_id)


def svi_posteriors(params, events: dict, *, guide: str = "mean-field", n_steps: int = 100, window: int = 2,
                   lr: float = 0.5, progress: bool = False, prior=None, context=None) -> dict:
    """:func:`svi_posterior` of many flights in one batched fit per event index.

    Parameters
    ----------
    params : DBNParameters
    events : dict flight_id → (mcp_pos, mcp_cov, mcp_kind, t)
        At least one event per flight.
    prior : hier_intent.priors.ContextPrior, optional
    context : context frame, DataFrame, dict or (N, F) array, optional
        Per-flight context features (:func:`hier_intent.dbn.flight_context_rows`; an array in
        ``events`` order). Each flight keeps its own initial distribution and transitions in the
        batched fit (:func:`svi_filter`).

    Returns
    -------
    dict flight_id → DBNPosterior
    """
    from hier_intent.dbn import context_parameters, flight_context_rows
    from hier_intent.inference.dbn_exact import posterior_marginals

    ids = list(events)
    lls, ts = zip(*[_event_log_lik(params, *events[f]) for f in ids]) if ids else ((), ())
    if prior is None or not ids:
        per = [params] * len(ids)
        init, A = params.product_initial(), params.product_transition()
    else:
        per = context_parameters(params, prior, flight_context_rows(context, ids, prior.feature_names))
        init = np.stack([p.product_initial() for p in per])
        A = np.stack([p.product_transition() for p in per])
    alphas = svi_filter(init, A, list(lls), guide=guide, window=window, n_steps=n_steps, lr=lr, progress=progress)
    return {f: posterior_marginals(p, a, tt, None, f) for f, p, a, tt in zip(ids, per, alphas, ts)}


# ============================================================================ deterministic
def deterministic_posteriors(model, params, reports: pd.DataFrame, event_times: dict, *,
                             estimator_config=None, p_cl_min: float | None = None, tau_cl: float | None = None,
                             timer: dict | None = None, progress: bool = False, prior=None,
                             context=None) -> dict:
    """The thesis's path as DBN posteriors for many flights (module docstring).

    Runs :func:`hier_intent.inference.tracker.stream_reports` with an
    :class:`~hier_intent.inference.tracker.IntentTracker` (``search=False``: no path search) over
    every report of the flights and reads its state at the first report at or after each event
    time (the report at which the event is known; an event after the flight's last report is read
    at that report).

    Parameters
    ----------
    model : NavigationModel
    params : DBNParameters
        Of ``model`` (``nav_start``, the goal table).
    reports : DataFrame
        Canonical reports (other flights are ignored).
    event_times : dict flight_id → (T_f,) s
        Non-decreasing times of the events (e.g. ``DBNPosterior.t`` of the exact engine).
    estimator_config : EstimatorConfig, "auto" or None
        None (default): the estimator the model records, or for a model that records none the
        one chosen from ``reports`` (with a warning) — the rule of
        :func:`hier_intent.inference.tracker.resolve_config`, as :func:`~hier_intent.inference.tracker.predict_reports`;
        ``"auto"``: re-estimated from ``reports`` (:func:`hier_intent.inference.tracker.estimator_for_data`).
    p_cl_min, tau_cl : float, optional
        Classifier parameters (algs. 3–4); None: the configuration's
        (:class:`hier_intent.inference.classifier.ClassifierParams` defaults, 1e-4 and 10 reports).
    timer : dict, optional
        Filled with the tracker's seconds per stage (:data:`hier_intent.inference.tracker.STAGES`) and
        ``"reports"``, the number of reports processed.
    progress : bool
    prior : hier_intent.priors.ContextPrior, optional
        Context prior: the tracker tilts P(s(1)) and its chain by it
        (:mod:`hier_intent.inference.context_tilt`), and the answers use each flight's
        :meth:`hier_intent.dbn.DBNParameters.with_context` (``nav_start``, goal table).
    context : context frame, DataFrame, dict or (N, F) array, optional
        Per-flight context features (:func:`hier_intent.dbn.flight_context_rows`; an array in
        ``event_times`` order).

    Returns
    -------
    dict flight_id → DBNPosterior

    Raises
    ------
    ValueError
        No reports for the flights, a model that does not match ``params``, or a flight whose
        state could not be read at its events (no report with a state estimate).
    """
    from hier_intent.inference.dbn_exact import DBNPosterior
    from hier_intent.inference.tracker import IntentTracker, resolve_config

    if model.n_states != params.n_states:
        raise ValueError(f"the DBN parameters have {params.n_states} navigation states, the model {model.n_states}")
    ev = {str(f): np.asarray(v, float) for f, v in event_times.items()}
    for f, v in ev.items():
        if v.ndim != 1 or (len(v) > 1 and np.any(np.diff(v) < 0)):
            raise ValueError(f"event times of flight {f} must be a non-decreasing 1-D array")
    sub = reports[reports["flight_id"].astype(str).isin(list(ev))]
    if len(sub) == 0:
        raise ValueError("no reports for the flights of event_times")
    trk = IntentTracker(model, resolve_config(model, None, sub, estimator_config=estimator_config, p_cl_min=p_cl_min,
                                              tau_cl=tau_cl, search=False), prior=prior)
    params_of = {f: params for f in ev}
    if prior is not None:
        from hier_intent.dbn import context_parameters, flight_context_rows

        X = flight_context_rows(context, list(ev), prior.feature_names)
        trk.set_context(list(ev), X)
        params_of = dict(zip(ev, context_parameters(params, prior, X), strict=True))
    if timer is not None:
        trk.timer = {}
    res, n_rep = _read_at_events(trk, params_of, sub, ev, progress)
    post = {}
    for f, r in res.items():
        if not r["done"].all():
            raise ValueError(f"flight {f}: no report with a state estimate at or after its events")
        post[f] = DBNPosterior(t=ev[f], behavior=r["behavior"], previous=r["previous"], next=r["next"],
                               goal=r["goal"], flight_id=f)
    if timer is not None:
        timer.update(trk.timer)
        timer["reports"] = n_rep
    return post


def _thesis_answer(params, out, i):
    """The four marginals the thesis's path gives at report i of a tracker update (module docstring):
    behavior one-hot; if complying previous = P(S(0)) (``nav_start`` without history), next = P(s(1)),
    goal through the absorption table; otherwise zeros and goal "none"."""
    from hier_intent.inference.classifier import COMPLYING

    S, G = params.n_states, params.n_goals
    if out.behavior.behavior[i] == COMPLYING:
        prev = out.prev_state[i] if out.has_history[i] else np.asarray(params.nav_start, float)
        return (1.0, 0.0), prev, out.behavior.p_next[i], prev @ params.goal_table()[:S]
    return (0.0, 1.0), 0.0, 0.0, np.r_[np.zeros(G), 1.0]


def _read_at_events(trk, params_of: dict, sub, ev, progress):
    """Stream ``sub`` through the tracker and record :func:`_thesis_answer` (with the flight's
    parameters ``params_of[flight]``) at the first report at or after each event time (at the
    flight's last report for later events). Returns the per-flight arrays (``behavior``,
    ``previous``, ``next``, ``goal``, ``done``) and the number of reports."""
    from hier_intent.inference.tracker import stream_reports

    params = next(iter(params_of.values()))
    S, G = params.n_states, params.n_goals
    res = {f: {"behavior": np.zeros((len(v), 2)), "previous": np.zeros((len(v), S)), "next": np.zeros((len(v), S)),
               "goal": np.zeros((len(v), G + 1)), "done": np.zeros(len(v), bool)} for f, v in ev.items()}
    n_of = sub["flight_id"].astype(str).value_counts().to_dict()
    due_t = {f: (v[0] if len(v) else np.inf) for f, v in ev.items()}
    n_rep = 0
    for k, fids, out in stream_reports(trk, sub, progress=progress):
        n_rep += len(fids)
        due = out.valid & (np.array([due_t[f] for f in fids]) <= out.t + 1e-9)
        end = out.valid & (np.array([n_of[f] for f in fids]) == k + 1)
        for i in np.flatnonzero(due | end):  # events are rare: a loop over them, not over reports
            f = fids[i]
            r = res[f]
            sel = ~r["done"] & ((ev[f] <= out.t[i] + 1e-9) | end[i])
            if sel.any():
                for name, v in zip(("behavior", "previous", "next", "goal"), _thesis_answer(params_of[f], out, i),
                                   strict=True):
                    r[name][sel] = v
                r["done"][sel] = True
            rest = ev[f][~r["done"]]
            due_t[f] = rest[0] if len(rest) else np.inf
    return res, n_rep


def deterministic_posterior(model, params, reports: pd.DataFrame, t, **kwargs):
    """:func:`deterministic_posteriors` of one flight (``reports`` of that flight, event times ``t``)."""
    ids = reports["flight_id"].astype(str).unique()
    if len(ids) != 1:
        raise ValueError(f"deterministic_posterior takes the reports of one flight, got {len(ids)} flights")
    return deterministic_posteriors(model, params, reports, {ids[0]: np.asarray(t, float)}, **kwargs)[ids[0]]
