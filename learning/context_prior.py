"""Learning context priors (:mod:`hier_intent.priors`) from training transitions, with Pyro.

docs/priors.md, "Context priors"; thesis ch. 7 ("parameters that vary depending on time of
day, day of the week, or the season"). The navigation model's transitions P stay as learned
(:class:`hier_intent.learning.navigation_learner.NavigationModelLearner`); what is learned here is
the tilt w(x) of the destination states (and optionally v(x) of the goals, u(x) of the
behaviour) for the context x of each training transition.

**Likelihood.** For training transitions i_m → j_m with context x_m (M of them,
:meth:`NavigationModelLearner.transition_examples`), the tilted transition probability

.. math::  \\log P_x[i, j] = \\log P[i, j] + w_j(x) − \\operatorname{logsumexp}_{k ∈ A(s_i)}
           (\\log P[i, k] + w_k(x)),

in log space (−inf outside A(s_i), whose softmax weight and gradient are exactly 0).
Transitions with P[i, j] = 0 cannot be explained by any tilt and are left out
(``n_excluded_``): they come from label sequences whose consecutive labels are not a
transition of the pruned model (the HMM's hidden path differs from the labels there).

**Shrinkage toward the context-free model** (hierarchical, non-centred):

.. math::  τ_f \\sim \\text{HalfNormal}(σ_0), \\quad Z_{jf} \\sim N(0, 1), \\quad W_{jf} = τ_f Z_{jf},

one scale τ_f per feature (``group="feature"``, log-linear) or one for all (``"global"``,
per category: the categories share a scale, so a rare category borrows the others' scale and
its own few examples move it little). At the MAP the prior acts as the penalty Σ_f ‖W_f‖/σ_0
(a group lasso: min over τ of τ²/2σ_0² + ‖W_f‖²/2τ²), so a feature the data do not support is
shrunk to exactly the context-free model; the non-centred form has no MAP at the τ → 0 funnel.
Features are standardised on the training data (the stored prior has W in the features' own
units and the training mean as its reference x0).

**Selection** (``select_alpha``, default 0.01). The shrinkage alone does not stop a MAP fit
from spending S weights per feature on noise: with F = 4 per-flight features that carry no
information, on 1 652 transitions of 300 simulated flights (S = 63), the MAP moved the
held-out log score by −1.8 % (SVI by −0.02 %). So a column enters the fit only when the Rao
score test of "this column does not tilt" (:func:`score_test`, χ² with the rank of the
information; the column centred within each source state, so that a context that only goes
with which states a flight visits is not taken for a tilt) rejects at ``select_alpha / F``
(Bonferroni); the others keep exactly the context-free model (W = 0). On the same data no
feature enters (held-out change 0). A real tilt is far above the threshold (p < 1e-10 in the tests and the benchmark) and is then fitted
with the shrinkage prior below.

**Fits** (``method``): ``"map"`` — ``AutoDelta`` guide, ``Trace_ELBO`` loss minimised by L-BFGS
(:func:`hier_intent.learning.pyro_hmm.lbfgs_map`); ``"svi"`` — a mean-field ``AutoNormal`` guide
started at the MAP, Adam on the ELBO, point estimate the posterior mean of W (from
``n_samples`` draws of the guide) and its posterior s.d. recorded (``W_sd_``, the prior's ``sd``).
The goal and behaviour factors are fitted the same way (a softmax over goals with log P(g) as
offset; a two-class softmax with logit P(complying) as offset) from (x, y) pairs.

Randomness: only SVI draws (torch, seeded from ``rng``); the MAP fit is deterministic.
"""

from __future__ import annotations

import time

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro.infer import SVI, Trace_ELBO
from pyro.infer.autoguide import AutoDelta, AutoNormal, init_to_value
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp
from scipy.stats import chi2
from sklearn.base import BaseEstimator

from hier_intent.priors import LogLinearPrior, PerCategoryPrior, RunwayRulePrior, transition_log_likelihood
from hier_intent.learning.pyro_hmm import lbfgs_map, torch_threads

__all__ = ["LogLinearPriorLearner", "PerCategoryPriorLearner", "fit_runway_confidence", "fit_tilt", "group_means",
           "score_test", "TiltFit", "METHODS", "GROUPS"]

#: ``method`` values of the learners.
METHODS = ("map", "svi")
#: ``group`` values: one shrinkage scale per feature, or one for all.
GROUPS = ("feature", "global")


class TiltFit(dict):
    """Result of :func:`fit_tilt`: ``W`` (K, F) point estimate, ``W_sd`` (K, F) or None,
    ``tau`` (F,) or (1,), ``selected`` (F,) bool, ``pvalue`` (F,), ``loss_history`` (list: the
    loss at each L-BFGS evaluation for MAP, the −ELBO at each step for SVI), ``n_iter`` (int,
    its length), ``seconds`` (float)."""


def _log_rows(P, src) -> np.ndarray:
    """log P[src] as a dense (M, S) array (−inf outside A)."""
    rows = P[np.asarray(src, np.int64)]
    rows = rows.toarray() if hasattr(rows, "toarray") else np.asarray(rows, float)
    with np.errstate(divide="ignore"):
        return np.log(rows)


def _tilt_model(base, y, X, sigma0: float, n_groups: int):
    """The Pyro model (module docstring): W = τ ⊙ Z, log-softmax likelihood of y given base + X Wᵀ."""
    K, F = base.shape[1], X.shape[1]

    def model():
        tau = pyro.sample("tau", dist.HalfNormal(torch.full((n_groups,), float(sigma0), dtype=base.dtype))
                          .to_event(1))
        z = pyro.sample("z", dist.Normal(torch.zeros((K, F), dtype=base.dtype), 1.0).to_event(2))
        logits = base + X @ (z * tau).T
        ll = logits.gather(1, y[:, None]).squeeze(1) - torch.logsumexp(logits, dim=1)
        pyro.factor("transitions", ll.sum())

    return model


def score_test(base, y, X, groups=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rao score test of "column f does not tilt the outcomes", for each column of ``X`` on its own.

    At W = 0 the score of column f is g_f = Σ_m x̃_mf (e_{y_m} − p_m) (p_m = softmax of
    ``base[m]``) and its covariance the expected information I_f = Σ_m x̃_mf² (diag p_m −
    p_m p_mᵀ) (also for examples of one flight: the terms are martingale differences). Under
    no tilt T_f = g_fᵀ I_f⁺ g_f is χ² with rank(I_f) degrees of freedom.

    x̃ is x centred within each of ``groups`` (the transitions' source states): the efficient
    score with each source row's outcome law as a nuisance. Then Σ_m x̃_mf p_m = 0 within a
    row, so g_f does not depend on ``base`` at all and a context that only correlates with
    *which* states a flight visits (wind with the runway's states) does not reject "no tilt"
    merely because the label transitions' frequencies differ from P. Without ``groups``, x is
    used as given (rows of ``base`` that are all the same: goals, behaviour).

    Parameters
    ----------
    base : (M, K)
        Context-free log-probabilities (−inf: impossible).
    y : (M,) int
    X : (M, F)
    groups : (M,) int, optional
        Row group of each example (the source state i of a transition i → j).

    Returns
    -------
    stat, df, pvalue : (F,) arrays
    """
    b = np.asarray(base, float)
    p = np.exp(b - logsumexp(b, axis=1, keepdims=True))
    resid = -p
    resid[np.arange(len(b)), np.asarray(y, np.int64)] += 1.0
    X = np.asarray(X, float)
    if groups is not None:
        X = X - group_means(X, groups)
    stat, df = np.zeros(X.shape[1]), np.zeros(X.shape[1])
    for f in range(X.shape[1]):
        x = X[:, f:f + 1]
        g = (x * resid).sum(axis=0)
        xp = x * p
        info = np.diag((x * xp).sum(axis=0)) - xp.T @ xp
        ev, vec = np.linalg.eigh(info)
        keep = ev > 1e-9 * max(float(ev.max()), 1e-300)
        proj = vec[:, keep].T @ g
        stat[f], df[f] = float((proj ** 2 / ev[keep]).sum()), int(keep.sum())
    pv = np.where(df > 0, chi2.sf(stat, np.maximum(df, 1)), 1.0)
    return stat, df, pv


def group_means(X, groups) -> np.ndarray:
    """(M, F) mean of the rows of ``X`` (M, F) over each row's group ``groups`` (M,) int ≥ 0."""
    X = np.asarray(X, float)
    g = np.asarray(groups, np.int64)
    if g.shape != (len(X),):
        raise ValueError(f"groups must have shape ({len(X)},); got {g.shape}")
    n = np.bincount(g)
    sums = np.zeros((len(n), X.shape[1]))
    np.add.at(sums, g, X)
    return (sums / np.maximum(n, 1)[:, None])[g]


def fit_tilt(base, y, X, *, method: str = "map", sigma0: float = 0.3, group: str = "feature",
             select_alpha: float | None = 0.01, svi_steps: int = 1000, lr: float = 0.02, n_samples: int = 200,
             seed: int = 0, max_iter: int = 200, num_threads: int | None = 1, groups=None) -> TiltFit:
    """Fit a log-linear tilt of categorical outcomes (the one Pyro fit every learner here calls).

    Parameters
    ----------
    base : (M, K)
        Context-free log-probabilities of the K outcomes for each example (−inf: impossible).
    y : (M,) int
        Observed outcome of each example (finite ``base[m, y[m]]``).
    X : (M, F)
        Context features (already standardised by the caller, if wanted).
    method : "map" or "svi"
    sigma0 : float
        Scale of the half-normal prior of the shrinkage scales τ.
    group : "feature" or "global"
        One τ per feature, or one for all.
    select_alpha : float or None
        Columns enter the fit only when :func:`score_test` rejects "no tilt" at level
        ``select_alpha / F`` (Bonferroni over the F columns); the others keep W = 0 exactly
        (None: every column enters). Module docstring, "Selection".
    svi_steps, lr, n_samples : int, float, int
        SVI: Adam steps and learning rate; guide draws for the posterior mean and s.d.
    seed : int
        Torch seed of SVI.
    max_iter : int
        L-BFGS iterations of the MAP fit.
    num_threads : int or None
        Torch intra-op threads during the fit (None: unchanged).
    groups : (M,) int, optional
        Source state of each example, for the selection test (:func:`score_test`).

    Returns
    -------
    TiltFit
        ``W`` (K, F) maximises (MAP) or is the posterior mean of (SVI) log p(y | base + X Wᵀ) +
        log p(W) on the selected columns, 0 on the others; ``W_sd`` (SVI; 0 on unselected
        columns), ``tau``, ``selected`` (F,) bool, ``pvalue`` (F,), ``loss_history``,
        ``n_iter``, ``seconds``.
    """
    if method not in METHODS or group not in GROUPS:
        raise ValueError(f"method must be one of {METHODS} and group one of {GROUPS}; got {method!r}, {group!r}")
    t0 = time.perf_counter()
    X = np.asarray(X, float)
    K, F = np.shape(base)[1], X.shape[1]
    pv = score_test(base, y, X, groups)[2] if select_alpha is not None else np.zeros(F)
    sel = pv < (float(select_alpha) / max(F, 1) if select_alpha is not None else np.inf)
    out = TiltFit(W=np.zeros((K, F)), W_sd=np.zeros((K, F)) if method == "svi" else None,
                  tau=np.zeros(F if group == "feature" else 1), selected=sel, pvalue=pv, loss_history=[], n_iter=0)
    if sel.any():
        fit = _pyro_fit(base, y, X[:, sel], method, sigma0, group, svi_steps, lr, n_samples, seed, max_iter,
                        num_threads)
        out["W"][:, sel] = fit["W"]
        if method == "svi":
            out["W_sd"][:, sel] = fit["W_sd"]
        if group == "feature":
            out["tau"][sel] = fit["tau"]
        else:
            out["tau"] = fit["tau"]
        out.update(loss_history=fit["loss_history"], n_iter=fit["n_iter"])
    out["seconds"] = time.perf_counter() - t0
    return out


def _pyro_fit(base, y, X, method, sigma0, group, svi_steps, lr, n_samples, seed, max_iter, num_threads) -> dict:
    """The MAP (and SVI) fit of :func:`fit_tilt` on the selected columns."""
    dt = torch.float64
    b, yy, XX = torch.as_tensor(base, dtype=dt), torch.as_tensor(y, dtype=torch.int64), torch.as_tensor(X, dtype=dt)
    K, F = b.shape[1], XX.shape[1]
    G = F if group == "feature" else 1
    model = _tilt_model(b, yy, XX, sigma0, G)
    init = {"tau": torch.full((G,), 0.5 * float(sigma0), dtype=dt), "z": torch.zeros((K, F), dtype=dt)}
    with torch_threads(num_threads), torch.random.fork_rng(devices=[]), pyro.get_param_store().scope():
        torch.manual_seed(int(seed))
        guide = AutoDelta(model, init_loc_fn=init_to_value(values=init))
        losses = lbfgs_map(model, guide, max_iter, max_eval=int(1.25 * max_iter), tolerance_grad=1e-7,
                           tolerance_change=1e-10)
        est = {k: v.detach() for k, v in guide.median().items()}
        out = {"W": (est["z"] * est["tau"]).numpy().copy(), "W_sd": None, "tau": est["tau"].numpy().copy(),
               "loss_history": losses, "n_iter": len(losses)}
        if method == "svi":
            out.update(_svi(model, est, svi_steps, lr, n_samples))
    return out


def _svi(model, start: dict, n_steps: int, lr: float, n_samples: int) -> dict:
    """Mean-field SVI from the MAP ``start``: posterior mean and s.d. of W = τ ⊙ Z, and −ELBO per step."""
    guide = AutoNormal(model, init_loc_fn=init_to_value(values=start), init_scale=0.01)
    svi = SVI(model, guide, pyro.optim.Adam({"lr": float(lr)}), Trace_ELBO())
    loss = [float(svi.step()) for _ in range(int(n_steps))]  # −ELBO
    with torch.no_grad():
        draws = []
        for _ in range(int(n_samples)):
            s = guide()
            draws.append((s["z"] * s["tau"]).numpy())
    draws = np.stack(draws)
    return {"W": draws.mean(axis=0), "W_sd": draws.std(axis=0, ddof=1), "loss_history": loss,
            "n_iter": len(loss)}


def _standardise(X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X − μ) / s, μ, s (s = 1 for a constant column)."""
    mu = X.mean(axis=0)
    s = X.std(axis=0)
    s = np.where(s > 0, s, 1.0)
    return (X - mu) / s, mu, s


def _check_examples(X, src, dst, S: int, where: str):
    X = np.asarray(X, float)
    if X.ndim == 1:
        X = X[:, None]
    src, dst = np.asarray(src, np.int64).ravel(), np.asarray(dst, np.int64).ravel()
    if not (len(X) == len(src) == len(dst)) or len(src) == 0:
        raise ValueError(f"{where}: X, src and dst must have the same non-zero length; got "
                         f"{len(X)}, {len(src)}, {len(dst)}")
    if ((src < 0) | (src >= S) | (dst < 0) | (dst >= S)).any():
        raise ValueError(f"{where}: src and dst must be state indices in 0..{S - 1}")
    if not np.isfinite(X).all():
        raise ValueError(f"{where}: context features contain NaN or inf")
    return X, src, dst


def _transition_base(P, X, src, dst):
    """log P[src] of the explicable transitions (P[i, j] > 0), with their X, dst and src; and the
    count left out."""
    base = _log_rows(P, src)
    ok = np.isfinite(base[np.arange(len(dst)), dst])
    return base[ok], dst[ok], X[ok], src[ok], int((~ok).sum())


def _n_goals(goals) -> int:
    """G of a ``goals`` tuple: ``len(goal_prob)`` (G,), or its columns (N, G)."""
    pg = np.asarray(goals[2], float)
    return pg.shape[1] if pg.ndim == 2 else len(pg.ravel())


def _outcome_base(log_p, n: int) -> np.ndarray:
    """(n, K) rows of the fixed context-free log-probabilities ``log_p`` (K,)."""
    return np.broadcast_to(np.asarray(log_p, float), (n, len(log_p))).copy()


class _TiltLearner(BaseEstimator):
    """Shared fitting of the three factors (transitions, goals, behaviour) by :func:`fit_tilt`."""

    def _seed(self) -> int:
        r = self.rng
        if isinstance(r, np.random.Generator):
            return int(r.integers(0, 2**31 - 1))
        if isinstance(r, (int, np.integer)) and not isinstance(r, bool):
            return int(r)
        raise ValueError("rng must be a numpy.random.Generator or an integer seed")

    def _fit(self, base, y, X, group: str, seed: int, groups=None) -> TiltFit:
        return fit_tilt(base, y, X, method=self.method, sigma0=self.sigma0, group=group,
                        select_alpha=self.select_alpha, svi_steps=self.svi_steps, lr=self.lr,
                        n_samples=self.n_samples, seed=seed, max_iter=self.max_iter, num_threads=self.num_threads,
                        groups=groups)

    def _fit_goals(self, goals, Z_of, group: str, seed: int, groups=None):
        """``goals = (Xg, g, goal_prob)`` → (V (G, F'), sd or None); None → zeros.

        ``goal_prob`` (G,): one context-free P(g) for every example. Or (N, G): each example's own
        context-free goal law (e.g. the first-passage probabilities h[s, ·] from the state a leg
        starts in, :func:`hier_intent.dbn.absorption_probabilities`), renormalised over the goals:
        the likelihood is then that of the goal reached given that one is reached, and examples
        with ``goal_prob[n, g_n] = 0`` are left out (no tilt explains them). g in 0..G−1.
        """
        Xg, g, pg = goals
        pg, g = np.asarray(pg, float), np.asarray(g, np.int64).ravel()
        Z = Z_of(Xg)
        if pg.ndim == 2:
            if pg.shape[0] != len(g) or len(Z) != len(g) or not np.isfinite(pg).all() or (pg < 0).any():
                raise ValueError(f"goals: a per-example goal_prob must be ({len(g)}, G), finite, ≥ 0; got {pg.shape}")
            if ((g < 0) | (g >= pg.shape[1])).any():
                raise ValueError(f"goals: every goal reached must be in 0..{pg.shape[1] - 1}")
            ok = pg[np.arange(len(g)), g] > 0
            if not ok.any():
                raise ValueError("goals: no example's goal has P(g) > 0 under its goal_prob row")
            with np.errstate(divide="ignore"):
                base = np.log(pg[ok] / pg[ok].sum(axis=1, keepdims=True))
            fit = self._fit(base, g[ok], Z[ok], group, seed, None if groups is None else np.asarray(groups)[ok])
            self.n_goal_examples_, self.goal_selected_, self.goal_pvalues_ = int(ok.sum()), fit["selected"], \
                fit["pvalue"]
            return fit["W"], fit["W_sd"]
        pg = pg.ravel()
        if ((g < 0) | (g >= len(pg))).any() or not (pg[g] > 0).all() or not np.isfinite(pg).all():
            raise ValueError(f"goals: every goal reached must be in 0..{len(pg) - 1} with P(g) > 0")
        with np.errstate(divide="ignore"):
            base = _outcome_base(np.log(pg), len(g))
        fit = self._fit(base, g, Z, group, seed, groups)
        self.n_goal_examples_, self.goal_selected_, self.goal_pvalues_ = len(g), fit["selected"], fit["pvalue"]
        return fit["W"], fit["W_sd"]

    def _fit_behavior(self, behavior, Z_of, group: str, seed: int):
        """``behavior = (Xb, complying (bool), p_complying)`` → (a (F',), sd or None)."""
        Xb, yb, p = behavior
        if not 0.0 < float(p) < 1.0:
            raise ValueError(f"behavior: p_complying must be in (0, 1), got {p}")
        base = _outcome_base(np.log([1.0 - float(p), float(p)]), len(yb))
        fit = self._fit(base, np.asarray(yb, bool).astype(np.int64), Z_of(Xb), group, seed)
        sd = None if fit["W_sd"] is None else np.hypot(fit["W_sd"][0], fit["W_sd"][1])  # mean-field: independent
        return fit["W"][1] - fit["W"][0], sd


class LogLinearPriorLearner(_TiltLearner):
    """Learn a :class:`hier_intent.priors.LogLinearPrior` (module docstring), scikit-learn style.

    Parameters
    ----------
    method : "map" or "svi"
    sigma0 : float
        Half-normal scale of the per-feature shrinkage scales τ_f (standardised features). At the
        MAP the penalty is Σ_f ‖W_f‖/σ0; 0.3 (default) biases a weight learned from thousands of
        transitions by ≲ 0.01 and keeps a context seen a few times within a few tenths of zero.
    group : "feature" or "global"
    select_alpha : float or None
        A feature enters only when the score test of "no tilt" rejects at ``select_alpha / F``
        (:func:`fit_tilt`; None: every feature).
    svi_steps, lr, n_samples : int, float, int
        SVI settings (:func:`fit_tilt`).
    max_iter : int
        L-BFGS iterations of the MAP fit.
    rng : int or numpy.random.Generator
        Seed of SVI's draws.
    num_threads : int or None
        Torch threads of the fit.

    Attributes
    ----------
    prior_ : LogLinearPrior
    W_, W_sd_ : (S, F)
        Weights in the features' units (``W_sd_`` None for MAP); ``V_``, ``a_`` likewise (zeros
        when the factor was not fitted).
    x0_, scale_ : (F,)
        Training mean and s.d. of the features.
    tau_ : (F,) or (1,)
        The shrinkage scales τ at the MAP (0 for a feature that did not enter).
    selected_, pvalues_ : (F,)
        Features that entered the fit, and their score-test p-values (transitions factor).
    n_excluded_ : int
        Transitions left out (P[i, j] = 0).
    n_iter_ : int
        L-BFGS evaluations (MAP) or SVI steps, transitions factor.
    loss_history_ : list
        The loss at each of them (MAP: −log joint; SVI: −ELBO), transitions factor.
    fit_seconds_ : float
        Time of the transitions factor's fit.
    """

    def __init__(self, method: str = "map", sigma0: float = 0.3, group: str = "feature",
                 select_alpha: float | None = 0.01, svi_steps: int = 1000, lr: float = 0.02, n_samples: int = 200,
                 max_iter: int = 200, rng=0, num_threads: int | None = 1):
        self.method = method
        self.sigma0 = sigma0
        self.group = group
        self.select_alpha = select_alpha
        self.svi_steps = svi_steps
        self.lr = lr
        self.n_samples = n_samples
        self.max_iter = max_iter
        self.rng = rng
        self.num_threads = num_threads

    def fit(self, X, src, dst, transitions, feature_names=None, goals=None, behavior=None, n_goals=None):
        """Fit the tilts.

        Parameters
        ----------
        X : (M, F)
            Context of each training transition.
        src, dst : (M,) int
            Training transitions i → j (:meth:`NavigationModelLearner.transition_examples`).
        transitions : (S, S) array or sparse
            The context-free P (``model.transitions``).
        feature_names : sequence of str, optional
            Default ``x0``, ``x1``, ….
        goals : tuple (Xg (N, F), g (N,) int in 0..G−1, goal_prob (G,)), optional
            Fit the goal tilt V from (context, goal reached) pairs; goal_prob the context-free P(g).
        behavior : tuple (Xb (N, F), complying (N,) bool, p_complying float), optional
            Fit the behaviour tilt a.
        n_goals : int, optional
            G of the prior when ``goals`` is not given (zero goal weights; default 0), e.g. the
            model's ``len(goal_states)``.

        Returns
        -------
        self
        """
        S = transitions.shape[0]
        X, src, dst = _check_examples(X, src, dst, S, "LogLinearPriorLearner.fit")
        if goals is not None and n_goals is not None and int(n_goals) != _n_goals(goals):
            raise ValueError(f"LogLinearPriorLearner.fit: n_goals={n_goals} but goals has {_n_goals(goals)}")
        names = [f"x{k}" for k in range(X.shape[1])] if feature_names is None else list(feature_names)
        if len(names) != X.shape[1]:
            raise ValueError(f"LogLinearPriorLearner.fit: {len(names)} feature names for {X.shape[1]} columns")
        seed = self._seed()
        Xs, mu, s = _standardise(X)
        self.x0_, self.scale_ = mu, s
        base, y, Xk, sk, self.n_excluded_ = _transition_base(transitions, Xs, src, dst)
        if len(y) == 0:
            raise ValueError("LogLinearPriorLearner.fit: no training transition is a transition of P")
        fit = self._fit(base, y, Xk, self.group, seed, groups=sk)
        self.W_ = fit["W"] / s
        self.W_sd_ = None if fit["W_sd"] is None else fit["W_sd"] / s
        self.n_iter_, self.loss_history_, self.fit_seconds_ = fit["n_iter"], fit["loss_history"], fit["seconds"]
        self.tau_, self.selected_, self.pvalues_ = fit["tau"], fit["selected"], fit["pvalue"]
        self.feature_names_, self.n_goal_examples_, self.goal_selected_, self.goal_pvalues_ = names, 0, None, None
        G = int(n_goals or 0) if goals is None else _n_goals(goals)
        self.V_, self.V_sd_ = np.zeros((G, X.shape[1])), None
        if goals is not None:
            self.fit_goals(*goals, _rebuild=False)
        self.a_, self.a_sd_ = np.zeros(X.shape[1]), None
        if behavior is not None:
            self.a_, a_sd = self._fit_behavior(behavior, self._z_of, self.group, seed + 2)
            self.a_, self.a_sd_ = self.a_ / s, (None if a_sd is None else a_sd / s)
        return self._build_prior()

    def _z_of(self, A) -> np.ndarray:
        """Features standardised as the transitions' (training mean and s.d.)."""
        return (np.asarray(A, float).reshape(-1, len(self.x0_)) - self.x0_) / self.scale_

    def _build_prior(self):
        sd = {k: v for k, v in (("W", self.W_sd_), ("V", self.V_sd_), ("a", self.a_sd_)) if v is not None}
        self.prior_ = LogLinearPrior(self.feature_names_, self.W_.shape[0], self.V_.shape[0], W=self.W_, V=self.V_,
                                     a=self.a_, x0=self.x0_, sd=sd)
        return self

    def fit_goals(self, Xg, g, goal_prob, groups=None, *, _rebuild: bool = True):
        """Fit (or refit) the goal tilt V of a fitted learner, keeping W and a; rebuilds ``prior_``.

        Parameters
        ----------
        Xg : (N, F)
            Context of each goal example (the transitions' features, standardised alike).
        g : (N,) int
            Goal reached by each example.
        goal_prob : (G,) or (N, G)
            The context-free P(g) of all examples, or each example's own goal law. Per example,
            the fit is the likelihood of the goal reached given where the example starts and that
            it reaches a goal, P_x(g | s) ∝ h'[s, g] e^{v_g(x)}, so a goal law that the state tilt
            w already explains is the base (fit V after W, with h' of the w-tilted chain) and V is
            only what w leaves out. V is identified up to a constant per feature (the shrinkage
            picks the smallest).
        groups : (N,) int, optional
            Selection test centred within these groups (e.g. the start state of each example).

        Returns
        -------
        self
            ``V_``, ``V_sd_`` (SVI), ``goal_selected_``, ``goal_pvalues_``, ``n_goal_examples_``.
        """
        if not hasattr(self, "W_"):
            raise ValueError("LogLinearPriorLearner.fit_goals: fit the transitions first")
        V, sd = self._fit_goals((Xg, g, goal_prob), self._z_of, self.group, self._seed() + 1, groups)
        self.V_, self.V_sd_ = V / self.scale_, (None if sd is None else sd / self.scale_)
        return self._build_prior() if _rebuild else self


class PerCategoryPriorLearner(_TiltLearner):
    """Learn a :class:`hier_intent.priors.PerCategoryPrior` (module docstring): one log-tilt row per
    category, all categories sharing one shrinkage scale τ, so that a rare category stays near
    the context-free model.

    Parameters
    ----------
    method, sigma0, select_alpha, svi_steps, lr, n_samples, max_iter, rng, num_threads
        As :class:`LogLinearPriorLearner` (the test is per category: a category enters when its
        examples reject "no tilt" at ``select_alpha / C``).

    Attributes
    ----------
    prior_ : PerCategoryPrior
    categories_ : (C,) float
        The codes seen in training (one code column) or the columns (one-hot group).
    table_, table_sd_ : (C, S)
    counts_ : (C,) int
        Explicable training transitions per category.
    selected_, pvalues_ : (C,)
        Categories that entered the fit, and their score-test p-values.
    n_excluded_, n_iter_, loss_history_, fit_seconds_
        As :class:`LogLinearPriorLearner`.
    """

    def __init__(self, method: str = "map", sigma0: float = 0.3, select_alpha: float | None = 0.01,
                 svi_steps: int = 1000, lr: float = 0.02, n_samples: int = 200, max_iter: int = 200, rng=0,
                 num_threads: int | None = 1):
        self.method = method
        self.sigma0 = sigma0
        self.select_alpha = select_alpha
        self.svi_steps = svi_steps
        self.lr = lr
        self.n_samples = n_samples
        self.max_iter = max_iter
        self.rng = rng
        self.num_threads = num_threads

    def fit(self, X, src, dst, transitions, feature_names=("category",), goals=None, behavior=None, n_goals=None):
        """Fit the table from the category of each training transition.

        Parameters
        ----------
        X : (M,) or (M, 1) codes, or (M, C) one-hot rows
        src, dst : (M,) int
        transitions : (S, S) array or sparse
        feature_names : sequence of str
            One name (a code column) or C names (the one-hot group's columns).
        goals, behavior : tuple, optional
            As :meth:`LogLinearPriorLearner.fit`, with ``X`` of the same form.
        n_goals : int, optional
            G of the prior when ``goals`` is not given (zero goal tables; default 0).

        Returns
        -------
        self
        """
        S = transitions.shape[0]
        X, src, dst = _check_examples(X, src, dst, S, "PerCategoryPriorLearner.fit")
        names = list(feature_names)
        if len(names) != X.shape[1]:
            raise ValueError(f"PerCategoryPriorLearner.fit: {len(names)} feature names for {X.shape[1]} columns")
        shell = PerCategoryPrior(names, S, categories=None if len(names) > 1 else np.unique(X[:, 0]),
                                 state_table=np.zeros((X.shape[1], S)) if len(names) > 1 else None)
        C = shell.n_categories

        def one_hot(A):
            idx = shell.category_index(np.asarray(A, float).reshape(-1, len(names)))
            return (idx[:, None] == np.arange(C)[None, :]).astype(float)

        seed = self._seed()
        base, y, H, sk, self.n_excluded_ = _transition_base(transitions, one_hot(X), src, dst)
        if len(y) == 0:
            raise ValueError("PerCategoryPriorLearner.fit: no training transition is a transition of P")
        fit = self._fit(base, y, H, "global", seed, groups=sk)
        self.categories_ = shell.categories
        self.table_, self.table_sd_ = fit["W"].T, (None if fit["W_sd"] is None else fit["W_sd"].T)
        self.counts_ = H.sum(axis=0).astype(np.int64)
        self.selected_, self.pvalues_ = fit["selected"], fit["pvalue"]
        self.n_iter_, self.loss_history_, self.fit_seconds_ = fit["n_iter"], fit["loss_history"], fit["seconds"]
        G = int(n_goals or 0) if goals is None else _n_goals(goals)
        gt = np.zeros((C, G)) if goals is None else self._fit_goals(goals, one_hot, "global", seed + 1)[0].T
        bt = np.zeros(C) if behavior is None else self._fit_behavior(behavior, one_hot, "global", seed + 2)[0]
        self.prior_ = PerCategoryPrior(names, S, G, categories=None if len(names) > 1 else self.categories_,
                                       state_table=self.table_, goal_table=gt, behavior_table=bt,
                                       counts=self.counts_)
        return self


def fit_runway_confidence(prior: RunwayRulePrior, X, src, dst, transitions,
                          bounds=(1e-6, 1.0 - 1e-9)) -> RunwayRulePrior:
    """The runway rule with its confidence c fitted by maximum likelihood on training transitions.

    Maximises Σ_m log P_x[i_m, j_m] (:func:`hier_intent.priors.transition_log_likelihood`) over
    c ∈ ``bounds`` (a bounded 1-D search; the upper bound keeps the rule soft, so one
    transition against the wind does not make the likelihood −inf).

    Parameters
    ----------
    prior : RunwayRulePrior
        The state labels, runways and calm threshold (its own c is ignored).
    X : (M, 2)
        Wind of each transition (m/s, east/north).
    src, dst : (M,) int
    transitions : (S, S) array or sparse

    Returns
    -------
    RunwayRulePrior
        A copy with the fitted ``confidence``.
    """
    X, src, dst = _check_examples(X, src, dst, prior.n_states, "fit_runway_confidence")
    fav = prior.favoured_runway(X)
    ok = np.isfinite(transition_log_likelihood(transitions, src, dst, np.zeros((len(src), prior.n_states))))

    def nll(c):
        w = prior.weight_table(c)[fav[ok]]
        return -float(transition_log_likelihood(transitions, src[ok], dst[ok], w).sum())

    res = minimize_scalar(nll, bounds=bounds, method="bounded", options={"xatol": 1e-6})
    d = prior.to_dict()
    d["params"]["confidence"] = float(res.x)
    return RunwayRulePrior.from_params(d["feature_names"], d["n_states"], d["n_goals"], d["params"])
