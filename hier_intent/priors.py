"""Context priors: how observed covariates (wind, time of day, runway, a user's column) change
the hierarchical model's probabilities (docs/priors.md; thesis ch. 7, "parameters that vary
depending on time of day, day of the week, or the season").

A context prior never replaces the learned navigation model Λ; it *tilts* it. For an aircraft
with context features x (one row of a design matrix ``X``, :mod:`hier_intent.context`):

* **navigation transitions** — a log-weight w_j(x) on each destination state j,

  .. math::  P_x[i, j] = \\frac{P[i, j]\\, e^{w_j(x)}}{\\sum_k P[i, k]\\, e^{w_k(x)}},

  so A(s_i) (which transitions exist) is unchanged and w ≡ 0 is the context-free model.
  Tilting the destination, not the (i, j) pair, keeps the number of parameters at S·F and the
  batched searches vectorised over aircraft (:func:`tilt_rows`).
* **goal** — a log-weight on each goal (the DBN's goal node, ``hier_intent.dbn``):
  P_x(g) ∝ P(g) e^{v_g(x)}.
* **behaviour** — a shift of the log-odds of a complying pilot: logit P_x(complying) =
  logit P(complying) + u(x).

Every method returns the tilt for N aircraft at once. Implementations:
:class:`NoContext` (the identity) and :class:`FunctionPrior` (a user's function) here; the rule,
log-linear and per-category priors, and their learners, are in this module and
:mod:`hier_intent.learning.context_prior`. A prior is saved inside the navigation model's file
(``learner["context_prior"]``, :meth:`ContextPrior.to_dict`) and read back by
:func:`prior_from_dict`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Callable, ClassVar

import numpy as np

__all__ = [
    "ContextPrior",
    "FunctionPrior",
    "NoContext",
    "PRIOR_KINDS",
    "prior_from_dict",
    "register_prior",
    "tilt_log_probs",
    "tilt_rows",
]

#: ``kind`` name → class, for :func:`prior_from_dict` (filled by :func:`register_prior`).
PRIOR_KINDS: dict[str, type] = {}


def register_prior(cls):
    """Class decorator: make ``cls`` readable by :func:`prior_from_dict` under ``cls.kind``."""
    if not getattr(cls, "kind", None):
        raise TypeError(f"{cls.__name__} needs a class attribute 'kind' to be registered")
    PRIOR_KINDS[cls.kind] = cls
    return cls


def _design(X, n_features: int, where: str) -> np.ndarray:
    X = np.asarray(X, float)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != n_features:
        raise ValueError(f"{where}: context features must have shape (N, {n_features}); got {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError(f"{where}: context features contain NaN or inf (fill or drop them first)")
    return X


class ContextPrior(ABC):
    """A tilt of the model's probabilities by context features (module docstring).

    Subclasses set ``kind`` (a class attribute, the name in the model file) and
    ``feature_names`` (the columns of ``X`` they read, in order), and override the methods
    whose factor they change; the defaults return the identity tilt (zeros).

    Attributes
    ----------
    feature_names : tuple of str
        Names of the columns of ``X`` (:func:`hier_intent.context.context_features`).
    n_states : int
        S, the navigation model's number of states.
    n_goals : int
        G, the number of goal states (the model's ``goal_states``).
    """

    kind: ClassVar[str] = ""

    def __init__(self, feature_names, n_states: int, n_goals: int = 0):
        self.feature_names = tuple(str(f) for f in feature_names)
        self.n_states = int(n_states)
        self.n_goals = int(n_goals)

    @property
    def n_features(self) -> int:
        """F, the number of context features read."""
        return len(self.feature_names)

    def check_features(self, X, where: str = "context prior") -> np.ndarray:
        """``X`` as a float array of shape (N, F); a 1-D row is one aircraft. One-line ValueError
        on a wrong width or a non-finite value."""
        return _design(X, self.n_features, where)

    def state_log_weights(self, X) -> np.ndarray:
        """w(x): (N, S) log-weights on destination navigation states (0: no change)."""
        return np.zeros((len(self.check_features(X)), self.n_states))

    def goal_log_weights(self, X) -> np.ndarray:
        """v(x): (N, G) log-weights on the goals (0: no change)."""
        return np.zeros((len(self.check_features(X)), self.n_goals))

    def behavior_log_odds(self, X) -> np.ndarray:
        """u(x): (N,) shift of the log-odds of a complying pilot (0: no change)."""
        return np.zeros(len(self.check_features(X)))

    def params_dict(self) -> dict:
        """The prior's own parameters as JSON-able values (overridden by parametrised priors)."""
        return {}

    def to_dict(self) -> dict:
        """JSON-able record: ``kind``, ``feature_names``, ``n_states``, ``n_goals``, ``params``."""
        return {"kind": self.kind, "feature_names": list(self.feature_names), "n_states": self.n_states,
                "n_goals": self.n_goals, "params": self.params_dict()}

    @classmethod
    def from_params(cls, feature_names, n_states: int, n_goals: int, params: dict) -> "ContextPrior":
        """Rebuild from :meth:`to_dict`'s fields (overridden by parametrised priors)."""
        return cls(feature_names, n_states, n_goals)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(features={list(self.feature_names)}, S={self.n_states}, G={self.n_goals})"


@register_prior
class NoContext(ContextPrior):
    """The context-free model: every tilt is zero."""

    kind = "none"

    def __init__(self, n_states: int, n_goals: int = 0, feature_names=()):
        super().__init__(feature_names, n_states, n_goals)

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        return cls(n_states, n_goals, feature_names)


class FunctionPrior(ContextPrior):
    """A user's prior given as functions of the design matrix.

    Parameters
    ----------
    feature_names : sequence of str
        Columns of ``X`` the functions read.
    n_states, n_goals : int
    states, goals, behavior : callable, optional
        ``states(X) -> (N, S)``, ``goals(X) -> (N, G)``, ``behavior(X) -> (N,)`` log tilts; a
        factor without a function is not changed. Shapes are checked.

    A function prior is not saved in a model file (its code is the user's); :meth:`to_dict`
    raises ``TypeError``.

    Examples
    --------
    >>> import numpy as np
    >>> prior = FunctionPrior(["hour"], n_states=3,
    ...                       states=lambda X: np.where(X >= 12, [0.0, 1.0, 0.0], 0.0))
    >>> prior.state_log_weights([[14.0]])
    array([[0., 1., 0.]])
    """

    kind = "function"

    def __init__(self, feature_names, n_states: int, n_goals: int = 0, *, states: Callable | None = None,
                 goals: Callable | None = None, behavior: Callable | None = None):
        super().__init__(feature_names, n_states, n_goals)
        self._fns = {"states": states, "goals": goals, "behavior": behavior}

    def _call(self, name: str, X, shape_tail: tuple, default: Callable) -> np.ndarray:
        X = self.check_features(X)
        fn = self._fns[name]
        if fn is None:
            return default(X)
        out = np.asarray(fn(X), float)
        want = (len(X), *shape_tail)
        if out.shape != want:
            out = np.broadcast_to(out, want).copy() if out.ndim <= len(want) else out
        if out.shape != want or not np.isfinite(out).all():
            raise ValueError(f"FunctionPrior.{name}: the function must return finite values of shape {want}")
        return out

    def state_log_weights(self, X):
        return self._call("states", X, (self.n_states,), super().state_log_weights)

    def goal_log_weights(self, X):
        return self._call("goals", X, (self.n_goals,), super().goal_log_weights)

    def behavior_log_odds(self, X):
        return self._call("behavior", X, (), super().behavior_log_odds)

    def to_dict(self) -> dict:
        raise TypeError("a FunctionPrior holds user code and is not saved in a model file; "
                        "subclass ContextPrior with params_dict/from_params to save one")


def prior_from_dict(d: dict) -> ContextPrior:
    """Rebuild a prior saved by :meth:`ContextPrior.to_dict` (one-line ValueError on an unknown kind)."""
    kind = d.get("kind")
    if kind not in PRIOR_KINDS:
        raise ValueError(f"unknown context prior kind {kind!r}; known: {sorted(PRIOR_KINDS)}")
    return PRIOR_KINDS[kind].from_params(d.get("feature_names", ()), int(d["n_states"]), int(d.get("n_goals", 0)),
                                         d.get("params", {}))


def tilt_log_probs(log_p, log_w) -> np.ndarray:
    """Normalised log of p · e^w along the last axis (log-sum-exp; −inf entries stay −inf).

    Parameters
    ----------
    log_p : (..., K)
        Log-probabilities (rows of a transition matrix, goal or behaviour priors).
    log_w : broadcastable to ``log_p``
        Log-weights (:meth:`ContextPrior.state_log_weights` and friends).

    Returns
    -------
    (..., K) log-probabilities that sum to one in probability space (a row that is all −inf
    stays all −inf).
    """
    a = np.asarray(log_p, float) + np.asarray(log_w, float)
    m = np.max(a, axis=-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        lse = m + np.log(np.sum(np.exp(a - m), axis=-1, keepdims=True))
    return np.where(np.isfinite(lse), a - lse, -np.inf)


def tilt_rows(P, rows, log_w) -> np.ndarray:
    """Rows of the tilted transition matrix P_x for a batch of (aircraft, state) pairs.

    Parameters
    ----------
    P : (S, S)
        Context-free transitions, ``P[i, j] = p(next = j | now = i)``.
    rows : (k,) int
        Current state i of each pair.
    log_w : (k, S)
        w(x) of the aircraft of each pair (:meth:`ContextPrior.state_log_weights`, indexed by
        aircraft).

    Returns
    -------
    (k, S)
        ``P_x[i, :]`` for each pair: P[i, j] e^{w_j} / Σ_k P[i, k] e^{w_k}; zero where P is zero;
        a row of P that is all zero stays zero.
    """
    Pr = np.asarray(P, float)[np.asarray(rows, np.int64)]
    w = np.asarray(log_w, float)
    if w.shape != Pr.shape:
        raise ValueError(f"tilt_rows: log_w must have shape {Pr.shape}; got {w.shape}")
    e = Pr * np.exp(w - np.max(w, axis=1, keepdims=True))
    z = e.sum(axis=1, keepdims=True)
    return np.divide(e, z, out=np.zeros_like(e), where=z > 0)
