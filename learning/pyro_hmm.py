"""Pyro fitting of the navigation-model HMM: MAP (EM-equivalent) and variational Bayes.

The same discrete HMM as :mod:`hier_intent.learning.baum_welch` (docs/thesis.md §5): start distribution π0,
transitions π_ij = p(next = j | now = i), observations φ_j(k) = p(label k | state j), with
Dirichlet priors on π0 and on every row of Π and Φ, each restricted to the row's allowed
(structurally non-zero) entries A::

    π0 ~ Dir_A(a0),  Π[i, :] ~ Dir_A(a_Π),  Φ[j, :] ~ Dir_A(a_Φ),
    Y^l | π0, Π, Φ ~ HMM (hidden chain summed out exactly).

``Dir_A(a)`` (:class:`MaskedDirichlet`) is the Dirichlet over the entries of A with the others
exactly 0 (docs/thesis.md §5 step 3: pruned transitions are structural zeros).

Likelihood: the hidden chain is summed out exactly by Rabiner's scaled forward recursion in
torch (:func:`forward_log_likelihood`), batched over all sequences (padded; no per-sequence
loop), entering the model as one ``pyro.factor`` per sequence::

    α̂_1 ∝ π0 ⊙ φ(y_1),  α̂_t ∝ (α̂_{t−1} Π) ⊙ φ(y_t),  c_t = normaliser,  log p(Y) = Σ_t log c_t.

It works with probabilities, so a structural zero is the number 0.0 in a product: it contributes
exactly zero probability, no logarithm of a parameter is ever taken, and the only logarithms
are log c_t with c_t = p(y_t | y_<t) > 0 for every sequence the structure allows (checked before
fitting). Gradients are therefore finite everywhere. (Why: a likelihood built on
``pyro.distributions.DiscreteHMM`` fed log Π with −inf entries, gave NaN gradients whenever a
start state could not produce the rest of a sequence — routine once Π is pruned and Φ is
block-diagonal — because ``torch.logsumexp`` over an all −inf row back-propagates
exp(−inf − (−inf)) = NaN, and 0 · NaN = NaN.)

* :class:`PyroMAPHMM` — MAP with ``AutoDelta`` point-estimate guides (``Trace_ELBO``, optimised by
  L-BFGS or Adam). The unconstrained parameters are logits on the allowed entries, mapped by a
  masked softmax (:class:`MaskedSoftmaxTransform`: masked entries exactly 0 with zero gradient).
  With the default flat priors (a = 1) the MAP estimate is the maximum-likelihood estimate that
  Baum–Welch (EM) converges to. Optional pruning as in the thesis (π < 1e-6 removed, re-fit by
  Pyro on the sparse structure).
* :class:`PyroVIHMM` — mean-field variational Bayes: a :class:`MaskedDirichlet` guide for π0 and
  every row of Π and Φ, fitted by ``Trace_ELBO`` (reparameterised Gamma samples). It gives the
  posterior mean, standard deviation and 90% interval of every transition (the Beta marginals of
  the Dirichlet rows): which transitions the data really supports.

Structural zeros: an entry that is exactly 0 in the initial parameters stays exactly 0 (as in
EM, which never revives a zero).

Randomness: MAP draws nothing (deterministic initial values, Delta guides). VI draws
Gamma samples from torch's global generator; :class:`PyroVIHMM` seeds it from its explicit
``seed`` argument inside ``torch.random.fork_rng`` (the caller's torch RNG state is restored
afterwards; there is no hidden default seed). Both fit inside a private Pyro parameter-store
scope, leaving the caller's parameter store untouched.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
import pyro
import pyro.distributions as dist
from pyro.distributions import TorchDistribution, constraints
from pyro.infer import SVI, Trace_ELBO
from pyro.infer.autoguide import AutoDelta, init_to_value
from scipy.stats import beta as beta_dist
from sklearn.base import BaseEstimator
from torch.distributions import biject_to, transform_to
from torch.distributions.transforms import Transform

from hier_intent.inference.hmm import PaddedSequences, expected_counts, log_likelihood, pad_sequences, TimeMajorBatch
from hier_intent.learning.baum_welch import initial_parameters, prune_transitions

__all__ = ["PyroMAPHMM", "PyroVIHMM", "MaskedDirichlet", "MaskedSoftmaxTransform",
           "forward_log_likelihood", "hmm_model"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32}


class MaskedSimplex(constraints.Constraint):
    """Probability vectors that are exactly 0 outside ``mask`` (last axis)."""

    event_dim = 1

    def __init__(self, mask):
        self.mask = torch.as_tensor(mask, dtype=torch.bool)
        super().__init__()

    def check(self, value):
        off = torch.where(self.mask, torch.zeros_like(value), value)
        return ((value >= 0).all(-1) & (off == 0).all(-1)
                & ((value.sum(-1) - 1).abs() < 1e-6))


class MaskedSoftmaxTransform(Transform):
    """x ↦ softmax over the allowed entries, exactly 0 elsewhere (last axis).

    θ_j = exp(x_j) / Σ_{k∈A} exp(x_k) for j ∈ A, θ_j = 0 otherwise. The masked x_j are inert:
    they enter as −inf (torch's softmax returns exactly 0 there, and its backward
    θ ⊙ (g − ⟨g, θ⟩) is exactly 0 there). Inverse: x_j = log θ_j on A, 0 elsewhere (θ_j > 0 on A
    required). Like softmax, bijective only up to a constant per row; no Jacobian (only used for
    point estimates, ``AutoDelta``).
    """

    domain = constraints.real_vector
    bijective = True

    def __init__(self, mask, cache_size=0):
        super().__init__(cache_size=cache_size)
        self.mask = torch.as_tensor(mask, dtype=torch.bool)
        self.codomain = MaskedSimplex(self.mask)

    def __eq__(self, other):
        return isinstance(other, MaskedSoftmaxTransform) and torch.equal(self.mask, other.mask)

    def with_cache(self, cache_size=1):
        return self if self._cache_size == cache_size else MaskedSoftmaxTransform(self.mask, cache_size)

    def _call(self, x):
        return torch.softmax(torch.where(self.mask, x, torch.full_like(x, -torch.inf)), dim=-1)

    def _inverse(self, y):
        return torch.where(self.mask, torch.log(torch.where(self.mask, y, torch.ones_like(y))),
                           torch.zeros_like(y))

    def log_abs_det_jacobian(self, x, y):
        raise NotImplementedError("MaskedSoftmaxTransform is for point estimates only (no Jacobian)")


@biject_to.register(MaskedSimplex)
@transform_to.register(MaskedSimplex)
def _masked_simplex_transform(constraint):
    return MaskedSoftmaxTransform(constraint.mask)


class MaskedDirichlet(TorchDistribution):
    """Dirichlet over the allowed entries A of the last axis, the other entries exactly 0.

    log p(θ) = log Γ(Σ_{j∈A} a_j) − Σ_{j∈A} log Γ(a_j) + Σ_{j∈A} (a_j − 1) log θ_j (the
    density of Dir(a_A) on the |A|-simplex). Reparameterised sampling: g_j ~ Gamma(a_j, 1) on A,
    g_j = 0 off A, θ = g / Σ g (Dir(a_A) exactly). Concentrations off A are ignored (and get
    exactly zero gradient).

    Parameters
    ----------
    concentration : Tensor (..., K)
        a > 0 on A.
    mask : BoolTensor broadcastable to (..., K)
        A; at least one True per row.
    """

    arg_constraints = {}
    has_rsample = True

    def __init__(self, concentration, mask, validate_args=None):
        self.concentration = concentration
        self.mask = torch.as_tensor(mask, dtype=torch.bool).expand(concentration.shape)
        if not bool(self.mask.any(-1).all()):
            raise ValueError("MaskedDirichlet: every row needs at least one allowed entry")
        super().__init__(concentration.shape[:-1], concentration.shape[-1:], validate_args=validate_args)

    @constraints.dependent_property(is_discrete=False, event_dim=1)
    def support(self):
        return MaskedSimplex(self.mask)

    def expand(self, batch_shape, _instance=None):
        shape = torch.Size(batch_shape) + self.event_shape
        return MaskedDirichlet(self.concentration.expand(shape), self.mask.expand(shape),
                               validate_args=False)

    def _allowed_conc(self):
        return torch.where(self.mask, self.concentration, torch.ones_like(self.concentration))

    def rsample(self, sample_shape=torch.Size()):
        shape = self._extended_shape(sample_shape)
        g = torch._standard_gamma(self._allowed_conc().expand(shape))  # reparameterised
        g = torch.where(self.mask.expand(shape), g, torch.zeros_like(g))
        return g / g.sum(-1, keepdim=True)

    def log_prob(self, value):
        if self._validate_args:
            self._validate_sample(value)
        a = self._allowed_conc()
        am1 = a - 1.0
        pos = value > 0
        logv = torch.log(torch.where(pos, value, torch.ones_like(value)))
        # (a − 1) log θ on A; at an allowed θ_j = 0 its exact limit (−inf, 0 or +inf)
        at_zero = torch.where(am1 > 0, -torch.inf, torch.where(am1 < 0, torch.inf, 0.0)).to(value.dtype)
        term = torch.where(self.mask, torch.where(pos, am1 * logv, at_zero), torch.zeros_like(value))
        norm = (torch.lgamma(torch.where(self.mask, a, torch.zeros_like(a)).sum(-1))
                - torch.where(self.mask, torch.lgamma(a), torch.zeros_like(a)).sum(-1))
        return norm + term.sum(-1)

    @property
    def mean(self):
        a = torch.where(self.mask, self.concentration, torch.zeros_like(self.concentration))
        return a / a.sum(-1, keepdim=True)


def _batch(seq: PaddedSequences):
    """(obs LongTensor (N, T), lengths LongTensor (N,)) of padded sequences."""
    return (torch.as_tensor(seq.obs, dtype=torch.long), torch.as_tensor(seq.lengths, dtype=torch.long))


def forward_log_likelihood(startprob, transmat, emissionprob, obs, lengths):
    """log p(Y^l | λ) per sequence by the scaled forward recursion, differentiable.

    Parameters
    ----------
    startprob : Tensor (S,)
    transmat : Tensor (S, S)
        P[i, j] = p(next = j | now = i); structural zeros are exact zeros.
    emissionprob : Tensor (S, M)
    obs : LongTensor (N, T)
        Right-padded labels (padding never read).
    lengths : LongTensor (N,)
        Sequence lengths ≥ 1.

    Returns
    -------
    Tensor (N,)
        Σ_t log c_t, c_t = p(y_t | y_<t) (Rabiner's scaling); −inf for a sequence the
        structure cannot produce.
    """
    e = emissionprob.T[obs]  # φ(y_t) per state, (N, T, S)
    a = startprob * e[:, 0]  # α_1
    c = a.sum(-1)
    alpha = a / c[:, None]
    ll = torch.log(c)
    one = torch.ones_like(c)
    for t in range(1, obs.shape[1]):
        live = t < lengths
        a = (alpha @ transmat) * e[:, t]  # α_t = (α̂_{t−1} Π) ⊙ φ(y_t), exact zeros stay 0
        c = torch.where(live, a.sum(-1), one)  # padded steps: c = 1, state unchanged
        alpha = torch.where(live[:, None], a / c[:, None], alpha)
        ll = ll + torch.log(c)
    return ll


def hmm_model(batch, conc_start, conc_trans, conc_emit, mask_start, mask_trans, mask_emit):
    """The Pyro model (module docstring). Sites: ``startprob``, ``transmat``, ``emissionprob``.

    Parameters
    ----------
    batch : (LongTensor (N, T), LongTensor (N,))
        Padded label sequences and their lengths.
    conc_start : Tensor (S,); conc_trans : Tensor (S, S); conc_emit : Tensor (S, M)
        Dirichlet prior concentrations (used on the allowed entries).
    mask_start, mask_trans, mask_emit : BoolTensor
        Allowed (structurally non-zero) entries.
    """
    obs, lengths = batch
    S = conc_trans.shape[0]
    start = pyro.sample("startprob", MaskedDirichlet(conc_start, mask_start))
    with pyro.plate("states", S, dim=-1):
        trans = pyro.sample("transmat", MaskedDirichlet(conc_trans, mask_trans))
        emit = pyro.sample("emissionprob", MaskedDirichlet(conc_emit, mask_emit))
    with pyro.plate("sequences", obs.shape[0], dim=-1):
        pyro.factor("y", forward_log_likelihood(start, trans, emit, obs, lengths))  # log p(Y^l | λ)


def lbfgs_map(model, guide, max_iter: int, *, max_eval: int, tolerance_grad: float,
              tolerance_change: float) -> list[float]:
    """MAP fit of an ``AutoDelta`` guide by L-BFGS (strong Wolfe) on the Pyro ``Trace_ELBO`` loss.

    Returns the loss (−log joint density, up to a constant) at every evaluation.
    """
    guide()  # creates the guide's parameters
    loss_fn = Trace_ELBO().differentiable_loss
    opt = torch.optim.LBFGS(list(guide.parameters()), lr=1.0, max_iter=int(max_iter), max_eval=int(max_eval),
                            tolerance_grad=tolerance_grad, tolerance_change=tolerance_change,
                            history_size=20, line_search_fn="strong_wolfe")
    losses: list[float] = []

    def closure():
        opt.zero_grad()
        loss = loss_fn(model, guide)
        loss.backward()
        losses.append(float(loss.detach()))
        return loss

    opt.step(closure)
    return losses


class torch_threads:
    """Context: torch intra-op threads set to n (None: unchanged), restored on exit."""

    def __init__(self, n):
        self.n = n

    def __enter__(self):
        self.prev = torch.get_num_threads()
        if self.n is not None:
            torch.set_num_threads(int(self.n))

    def __exit__(self, *exc):
        torch.set_num_threads(self.prev)
        return False


class _PyroHMMBase(BaseEstimator):
    """Shared set-up: data, priors, masks, initial values."""

    def _setup(self, sequences):
        S = int(self.n_states)
        if S < 1:
            raise ValueError(f"n_states must be ≥ 1, got {self.n_states}")
        if getattr(self, "optimizer", "adam") not in ("adam", "lbfgs"):
            raise ValueError(f'optimizer must be "lbfgs" or "adam", got {self.optimizer!r}')
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
        seq = pad_sequences(sequences)
        pi0, P, B, M = initial_parameters(S, self.n_symbols, self.init_startprob, self.init_transmat,
                                          self.init_emissionprob, seq.n_symbols)
        seq = pad_sequences(seq, M)
        for name in ("prior_start", "prior_transition", "prior_emission"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0")
        if int(self.n_steps) < 1 or not float(self.lr) > 0:
            raise ValueError("n_steps must be ≥ 1 and lr > 0")
        self._seq, self._M = seq, M
        return seq, pi0, P, B

    def _tensors(self, S, M, masks):
        dt = _DTYPES[self.dtype]
        conc = (torch.full((S,), float(self.prior_start), dtype=dt),
                torch.full((S, S), float(self.prior_transition), dtype=dt),
                torch.full((S, M), float(self.prior_emission), dtype=dt))
        return conc, tuple(torch.as_tensor(m) for m in masks)

    def _loglik(self, pi0, P, B) -> float:
        return float(log_likelihood(pi0, P, B, self._seq).sum())

    def _check_possible(self, pi0, P, B):
        """ValueError if a sequence has zero likelihood under the structure (zeros) of (π0, P, B)."""
        bad = np.flatnonzero(~np.isfinite(log_likelihood(pi0, P, B, self._seq)))
        if bad.size:
            raise ValueError(f"{bad.size} sequence(s) (first: #{bad[0]}) impossible under the structural "
                             "zeros of the initial parameters")


class PyroMAPHMM(_PyroHMMBase):
    """MAP fit of the navigation HMM with Pyro (``AutoDelta`` + ``Trace_ELBO`` + L-BFGS or Adam).

    Parameters
    ----------
    n_states : int
        S.
    n_symbols : int, optional
        M (default S, or the columns of ``init_emissionprob``).
    optimizer : "lbfgs" or "adam"
        ``"lbfgs"``: ``torch.optim.LBFGS`` (strong-Wolfe line search) on the ``AutoDelta``
        guide's unconstrained parameters, minimising ``Trace_ELBO().differentiable_loss``;
        it needs ~5× fewer loss evaluations than Adam for the same accuracy. ``"adam"``:
        ``SVI`` with ``pyro.optim.ClippedAdam``.
    n_steps : int
        Per phase: L-BFGS loss evaluations, or Adam steps.
    lr : float
        Initial Adam learning rate (decays geometrically to ``lr · lr_decay_total``); unused
        by L-BFGS.
    lr_decay_total : float
        Total Adam learning-rate decay over a phase.
    prune_threshold : float or None
        After the fully connected fit, prune π_ij below it, renormalise and re-fit on the
        sparse structure (as :class:`hier_intent.learning.baum_welch.BaumWelchHMM`; the re-fit is by Pyro
        too, its pruned entries exactly 0). ``None``: one phase.
    prior_start, prior_transition, prior_emission : float
        Dirichlet concentrations; 1 (flat) makes MAP = maximum likelihood.
    init_startprob, init_transmat, init_emissionprob : array_like, optional
        Initial values (defaults as Baum–Welch: uniform, uniform, 0.9-diagonal). Exact zeros
        are structural and kept.
    dtype : "float64" or "float32"
        Torch precision of the fit (the reported log-likelihood is always exact float64).
    num_threads : int or None
        Torch intra-op threads during the fit (restored afterwards). Default 1: the tensors
        are small, and on a shared machine thread synchronisation dominates. ``None`` keeps
        torch's setting.

    Attributes
    ----------
    startprob_ : ndarray (S,)
    transmat_ : scipy.sparse.csr_array (S, S)
    emissionprob_ : scipy.sparse.csr_array (S, M)
    transmat_full_ : ndarray (S, S)
        Fully connected estimate before pruning.
    loss_history_ : ndarray
        −(log joint) at every step (Adam) or loss evaluation (L-BFGS), both phases (the
        negative ELBO of a Delta guide).
    loglik_full_, loglik_ : float
        Exact log p(Y | θ) of the fully connected and of the returned estimate.
    n_eval_full_, n_eval_pruned_ : int
        Loss evaluations (L-BFGS) or steps (Adam) of the fully connected and pruned phases.
    n_pruned_ : int
    branching_factor_ : float
    """

    def __init__(self, n_states: int, n_symbols: int | None = None, optimizer: str = "lbfgs",
                 n_steps: int = 200, lr: float = 0.1, lr_decay_total: float = 0.1,
                 prune_threshold: float | None = None, prior_start: float = 1.0,
                 prior_transition: float = 1.0, prior_emission: float = 1.0,
                 init_startprob=None, init_transmat=None, init_emissionprob=None,
                 dtype: str = "float64", num_threads: int | None = 1):
        self.n_states = n_states
        self.n_symbols = n_symbols
        self.optimizer = optimizer
        self.n_steps = n_steps
        self.lr = lr
        self.lr_decay_total = lr_decay_total
        self.prune_threshold = prune_threshold
        self.prior_start = prior_start
        self.prior_transition = prior_transition
        self.prior_emission = prior_emission
        self.init_startprob = init_startprob
        self.init_transmat = init_transmat
        self.init_emissionprob = init_emissionprob
        self.dtype = dtype
        self.num_threads = num_threads

    def _phase(self, batch, pi0, P, B):
        S, M = B.shape
        self._check_possible(pi0, P, B)
        masks = (pi0 > 0, P > 0, B > 0)
        conc, tmask = self._tensors(S, M, masks)
        dt = _DTYPES[self.dtype]
        init = {"startprob": torch.as_tensor(pi0, dtype=dt), "transmat": torch.as_tensor(P, dtype=dt),
                "emissionprob": torch.as_tensor(B, dtype=dt)}

        def model():
            hmm_model(batch, *conc, *tmask)

        losses = []
        with torch_threads(self.num_threads), pyro.get_param_store().scope():
            guide = AutoDelta(model, init_loc_fn=init_to_value(values=init))
            n = int(self.n_steps)
            if self.optimizer == "adam":
                optim = pyro.optim.ClippedAdam({"lr": float(self.lr),
                                                "lrd": float(self.lr_decay_total) ** (1.0 / n)})
                svi = SVI(model, guide, optim, Trace_ELBO())
                for _ in range(n):
                    losses.append(svi.step())
            else:  # L-BFGS on the guide's unconstrained parameters, same Pyro objective
                losses += lbfgs_map(model, guide, n, max_eval=n, tolerance_grad=0.0, tolerance_change=1e-12)
            with torch.no_grad():
                est = guide.median()
                out = [est[k].to(torch.float64).numpy().copy()
                       for k in ("startprob", "transmat", "emissionprob")]
        if not all(np.all(np.isfinite(a)) for a in out) or not np.all(np.isfinite(losses)):
            raise FloatingPointError("non-finite Pyro MAP loss or estimate (try dtype='float64')")
        # exact zeros off the structure (softmax output), rows renormalised in float64
        out = [np.where(m, a, 0.0) / np.where(m, a, 0.0).sum(-1, keepdims=True) for a, m in zip(out, masks)]
        return (*out, losses)

    def fit(self, sequences):
        """Fit by MAP. ``sequences``: list of 1-D int label arrays (or PaddedSequences). Returns self."""
        seq, pi0, P, B = self._setup(sequences)
        batch = _batch(seq)
        pi0, P, B, losses = self._phase(batch, pi0, P, B)
        self.n_eval_full_ = len(losses)
        self.transmat_full_ = P.copy()
        self.loglik_full_ = self._loglik(pi0, P, B)
        if self.prune_threshold is not None:
            pruned = prune_transitions(P, float(self.prune_threshold))
            self.n_pruned_ = int(np.count_nonzero(P) - pruned.nnz)
            pi0, P, B, more = self._phase(batch, pi0, pruned.toarray(), B)
            losses += more
        else:
            self.n_pruned_ = 0
        self.n_eval_pruned_ = len(losses) - self.n_eval_full_
        self.loss_history_ = np.array(losses)
        self.startprob_ = pi0
        self.transmat_ = sp.csr_array(P)
        self.transmat_.eliminate_zeros()
        self.emissionprob_ = sp.csr_array(B)
        self.emissionprob_.eliminate_zeros()
        self.loglik_ = self._loglik(pi0, P, B)
        self.branching_factor_ = self.transmat_.nnz / P.shape[0]
        return self


def _dirichlet_summary(alpha, mask, level=0.9):
    """Mean, s.d. and central interval of each entry of Dirichlet rows over the allowed entries.

    Marginal of entry j of Dir(α) restricted to the allowed set A: Beta(α_j, α_A − α_j).
    """
    a = np.where(mask, alpha, 0.0)
    a0 = a.sum(axis=-1, keepdims=True)
    mean = a / a0
    sd = np.sqrt(a * (a0 - a) / (a0**2 * (a0 + 1.0)))
    lo = np.zeros_like(a)
    hi = np.zeros_like(a)
    b = np.broadcast_to(a0, a.shape) - a
    ok = mask & (b > 0)
    q = (1.0 - level) / 2.0
    lo[ok] = beta_dist.ppf(q, a[ok], b[ok])
    hi[ok] = beta_dist.ppf(1.0 - q, a[ok], b[ok])
    single = mask & ~(b > 0)  # the only allowed entry of its row: exactly 1
    lo[single] = hi[single] = 1.0
    return mean, sd, np.stack([lo, hi])


class PyroVIHMM(_PyroHMMBase):
    """Variational Bayes for the navigation HMM: mean-field Dirichlet guides (``Trace_ELBO``).

    Parameters
    ----------
    n_states, n_symbols
        As :class:`PyroMAPHMM`.
    seed : int or numpy.random.Generator
        Seed of torch's generator for the Dirichlet samples (a Generator is used to draw the
        integer seed). Required: there is no default.
    n_steps : int
        Adam steps.
    lr, lr_decay_total : float
        Adam learning rate on the log-concentrations and its total decay.
    num_particles : int
        Samples per ELBO gradient estimate.
    prior_start, prior_transition, prior_emission : float
        Dirichlet prior concentrations.
    init_startprob, init_transmat, init_emissionprob : array_like, optional
        A point estimate θ0 (e.g. a Baum–Welch or MAP fit) to start from: the guide
        concentrations start at the conjugate update α = α_prior + E[counts | Y, θ0] (one
        variational-EM step), which SVI then optimises. Defaults as Baum–Welch. Exact zeros are
        structural and kept.
    interval : float
        Probability of the reported central posterior intervals (0.9).
    dtype : "float64" or "float32"
    num_threads : int or None
        As :class:`PyroMAPHMM`.

    Attributes
    ----------
    startprob_concentration_ : ndarray (S,)
    transmat_concentration_ : ndarray (S, S)
    emissionprob_concentration_ : ndarray (S, M)
        Fitted guide concentrations.
    startprob_mean_, transmat_mean_, emissionprob_mean_ : ndarray
        Posterior means.
    transmat_sd_, emissionprob_sd_ : ndarray
        Posterior standard deviations.
    transmat_interval_ : ndarray, shape (2, S, S)
        Lower and upper ends of the central ``interval`` posterior interval of each π_ij.
    elbo_history_ : ndarray
        ELBO estimate per step.
    loglik_ : float
        Exact log p(Y | posterior mean).
    """

    def __init__(self, n_states: int, seed, n_symbols: int | None = None, n_steps: int = 500,
                 lr: float = 0.02, lr_decay_total: float = 0.1, num_particles: int = 1,
                 prior_start: float = 1.0, prior_transition: float = 1.0,
                 prior_emission: float = 1.0, init_startprob=None, init_transmat=None,
                 init_emissionprob=None, interval: float = 0.9, dtype: str = "float64",
                 num_threads: int | None = 1):
        self.n_states = n_states
        self.seed = seed
        self.n_symbols = n_symbols
        self.n_steps = n_steps
        self.lr = lr
        self.lr_decay_total = lr_decay_total
        self.num_particles = num_particles
        self.prior_start = prior_start
        self.prior_transition = prior_transition
        self.prior_emission = prior_emission
        self.init_startprob = init_startprob
        self.init_transmat = init_transmat
        self.init_emissionprob = init_emissionprob
        self.interval = interval
        self.dtype = dtype
        self.num_threads = num_threads

    def _torch_seed(self) -> int:
        if isinstance(self.seed, np.random.Generator):
            return int(self.seed.integers(0, 2**63 - 1))
        if isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool):
            return int(self.seed)
        raise ValueError("seed must be an int or a numpy.random.Generator (no default)")

    def fit(self, sequences):
        """Fit the variational posterior. ``sequences``: list of 1-D int label arrays. Returns self."""
        seed = self._torch_seed()
        seq, pi0, P, B = self._setup(sequences)
        S, M = B.shape
        masks = (pi0 > 0, P > 0, B > 0)
        conc, tmask = self._tensors(S, M, masks)
        dt = _DTYPES[self.dtype]
        self._check_possible(pi0, P, B)
        batch = _batch(seq)
        # Conjugate start: α = α_prior + expected counts under θ0 (exact forward–backward).
        _, c_start, c_trans, c_emit = expected_counts(pi0, P, B, TimeMajorBatch(seq))
        init = [np.where(m, float(p) + c, float(p)) for m, p, c in
                zip(masks, (self.prior_start, self.prior_transition, self.prior_emission),
                    (c_start, c_trans, c_emit))]

        def model():
            hmm_model(batch, *conc, *tmask)

        def guide():
            a_s = pyro.param("q_start", torch.as_tensor(init[0], dtype=dt),
                             constraint=dist.constraints.positive)
            a_t = pyro.param("q_trans", torch.as_tensor(init[1], dtype=dt),
                             constraint=dist.constraints.positive)
            a_e = pyro.param("q_emit", torch.as_tensor(init[2], dtype=dt),
                             constraint=dist.constraints.positive)
            pyro.sample("startprob", MaskedDirichlet(a_s, tmask[0]))
            with pyro.plate("states", S, dim=-1):
                pyro.sample("transmat", MaskedDirichlet(a_t, tmask[1]))
                pyro.sample("emissionprob", MaskedDirichlet(a_e, tmask[2]))

        elbo = []
        with torch_threads(self.num_threads), torch.random.fork_rng(devices=[]), \
                pyro.get_param_store().scope():
            torch.manual_seed(seed)
            n = int(self.n_steps)
            optim = pyro.optim.ClippedAdam({"lr": float(self.lr),
                                            "lrd": float(self.lr_decay_total) ** (1.0 / n)})
            svi = SVI(model, guide, optim, Trace_ELBO(num_particles=int(self.num_particles)))
            for _ in range(n):
                elbo.append(-svi.step())
            store = pyro.get_param_store()
            a_s, a_t, a_e = (store[k].detach().to(torch.float64).numpy().copy()
                             for k in ("q_start", "q_trans", "q_emit"))
        self.elbo_history_ = np.array(elbo)
        self.startprob_concentration_ = np.where(masks[0], a_s, 0.0)
        self.transmat_concentration_ = np.where(masks[1], a_t, 0.0)
        self.emissionprob_concentration_ = np.where(masks[2], a_e, 0.0)
        self.startprob_mean_, _, _ = _dirichlet_summary(a_s, masks[0], self.interval)
        self.transmat_mean_, self.transmat_sd_, self.transmat_interval_ = _dirichlet_summary(
            a_t, masks[1], self.interval)
        self.emissionprob_mean_, self.emissionprob_sd_, _ = _dirichlet_summary(
            a_e, masks[2], self.interval)
        self.loglik_ = self._loglik(self.startprob_mean_, self.transmat_mean_, self.emissionprob_mean_)
        return self
