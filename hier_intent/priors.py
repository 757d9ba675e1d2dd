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
:class:`NoContext` (the identity), :class:`FunctionPrior` (a user's function),
:class:`RunwayRulePrior` (land into the wind, with a confidence), :class:`LogLinearPrior`
(w(x) = W (x − x0)), :class:`PerCategoryPrior` (a log-tilt table per category) and
:class:`CombinedPrior` (several priors, their tilts added) here; their
learners are in :mod:`hier_intent.learning.context_prior`. A prior is saved inside the navigation model's file
(``learner["context_prior"]``, :meth:`ContextPrior.to_dict`) and read back by
:func:`prior_from_dict`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import replace
from typing import Callable, ClassVar

import numpy as np

from hier_intent.airports import into_wind
from hier_intent.units import KT

__all__ = [
    "CALM_WIND_MPS",
    "CombinedPrior",
    "CONTEXT_ENCODER_KEY",
    "CONTEXT_PRIOR_KEY",
    "ContextPrior",
    "FunctionPrior",
    "LogLinearPrior",
    "NoContext",
    "PRIOR_KINDS",
    "PRIOR_VERSION",
    "PerCategoryPrior",
    "RunwayRulePrior",
    "WIND_FEATURES",
    "model_context_prior",
    "prior_from_dict",
    "register_prior",
    "runway_state_labels",
    "tilt_log_probs",
    "tilt_rows",
    "transition_log_likelihood",
    "with_context_prior",
]

#: ``kind`` name → class, for :func:`prior_from_dict` (filled by :func:`register_prior`).
PRIOR_KINDS: dict[str, type] = {}
#: ``version`` of the record :meth:`ContextPrior.to_dict` writes (a record without one is version 1).
PRIOR_VERSION = 1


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
        """JSON-able, versioned record: ``kind``, ``version`` (:data:`PRIOR_VERSION`), ``feature_names``,
        ``n_states``, ``n_goals``, ``params``."""
        return {"kind": self.kind, "version": PRIOR_VERSION, "feature_names": list(self.feature_names),
                "n_states": self.n_states, "n_goals": self.n_goals, "params": self.params_dict()}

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

    Notes
    -----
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
    """Rebuild a prior saved by :meth:`ContextPrior.to_dict` (one-line ValueError on an unknown kind
    or a version other than :data:`PRIOR_VERSION`; a record without a version is version 1)."""
    kind = d.get("kind")
    if kind not in PRIOR_KINDS:
        raise ValueError(f"unknown context prior kind {kind!r}; known: {sorted(PRIOR_KINDS)}")
    if d.get("version", 1) != PRIOR_VERSION:
        raise ValueError(f"context prior record version {d.get('version')!r}; this package reads {PRIOR_VERSION}")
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
        a row of P that is all zero (or whose successors all have w = −inf) stays zero.

    Notes
    -----
    The shift before ``exp`` is the largest w_j over the row's successors (P[i, j] > 0), not
    over every state: a large weight on an unreachable state must not underflow the reachable
    ones to zero (as :func:`tilt_log_probs`, in probability space).
    """
    Pr = np.asarray(P, float)[np.asarray(rows, np.int64)]
    w = np.asarray(log_w, float)
    if w.shape != Pr.shape:
        raise ValueError(f"tilt_rows: log_w must have shape {Pr.shape}; got {w.shape}")
    m = np.max(np.where(Pr > 0, w, -np.inf), axis=1, keepdims=True) if w.size else np.zeros((len(w), 1))
    e = Pr * np.exp(np.minimum(w - np.where(np.isfinite(m), m, 0.0), 0.0))  # ≤ 0 on the successors
    z = e.sum(axis=1, keepdims=True)
    return np.divide(e, z, out=np.zeros_like(e), where=z > 0)


def transition_log_likelihood(P, src, dst, log_w) -> np.ndarray:
    """log P_x[i, j] of observed transitions i → j under the tilted model (log space).

    Parameters
    ----------
    P : (S, S) array or sparse
        Context-free transitions.
    src, dst : (M,) int
        Source state i and destination state j of each transition.
    log_w : (M, S)
        w(x) of each transition's context (:meth:`ContextPrior.state_log_weights`).

    Returns
    -------
    (M,) float
        log P[i, j] + w_j − log Σ_k P[i, k] e^{w_k}; −inf where P[i, j] = 0.
    """
    src = np.asarray(src, np.int64)
    dst = np.asarray(dst, np.int64)
    rows = P[src].toarray() if hasattr(P, "toarray") else np.asarray(P, float)[src]
    with np.errstate(divide="ignore"):
        lp = tilt_log_probs(np.log(rows), log_w)
    return lp[np.arange(len(src)), dst]


# ---------------------------------------------------------------------------------- parametrised
def _array(value, shape: tuple, name: str) -> np.ndarray:
    """``value`` as a float array of ``shape`` (zeros when None); one-line ValueError otherwise."""
    if value is None:
        return np.zeros(shape)
    a = np.array(value, dtype=float)
    if a.size == 0 and 0 in shape:
        a = a.reshape(shape)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {a.shape}")
    return a


@register_prior
class LogLinearPrior(ContextPrior):
    """Log-linear tilts: w(x) = W (x − x0), v(x) = V (x − x0), u(x) = a · (x − x0).

    Parameters
    ----------
    feature_names : sequence of str
        The F columns of ``X``.
    n_states, n_goals : int
    W : (S, F), optional
        Destination-state weights (log-tilt per unit of each feature); zero: context-free.
    V : (G, F), optional
        Goal weights.
    a : (F,), optional
        Behaviour weights (shift of the log-odds of complying per unit of each feature).
    x0 : (F,), optional
        Reference context, where every tilt is zero (default 0: w = W x). The learners put the
        training mean here, so the tilt is measured from the average context the
        context-free model was learned on.
    sd : dict, optional
        Posterior standard deviations of ``W``, ``V``, ``a`` (same shapes; set by SVI), kept
        in the model file for the record; not used by the tilts.

    Examples
    --------
    >>> prior = LogLinearPrior(["hour_sin"], n_states=2, W=[[1.0], [0.0]])
    >>> prior.state_log_weights([[0.5], [-1.0]])
    array([[ 0.5,  0. ],
           [-1. ,  0. ]])
    """

    kind = "log-linear"

    def __init__(self, feature_names, n_states: int, n_goals: int = 0, *, W=None, V=None, a=None, x0=None,
                 sd: dict | None = None):
        super().__init__(feature_names, n_states, n_goals)
        F = self.n_features
        self.W = _array(W, (self.n_states, F), "LogLinearPrior W")
        self.V = _array(V, (self.n_goals, F), "LogLinearPrior V")
        self.a = _array(a, (F,), "LogLinearPrior a")
        self.x0 = _array(x0, (F,), "LogLinearPrior x0")
        shapes = {"W": self.W.shape, "V": self.V.shape, "a": self.a.shape}
        if set(sd or {}) - set(shapes):
            raise ValueError(f"LogLinearPrior sd: keys must be among {sorted(shapes)}; got {sorted(sd or {})}")
        self.sd = {k: _array(v, shapes[k], f"LogLinearPrior sd[{k!r}]") for k, v in dict(sd or {}).items()}
        if not all(np.isfinite(v).all() for v in (self.W, self.V, self.a, self.x0)):
            raise ValueError("LogLinearPrior: W, V, a and x0 must be finite")

    def _centred(self, X) -> np.ndarray:
        return self.check_features(X) - self.x0

    def state_log_weights(self, X):
        return self._centred(X) @ self.W.T

    def goal_log_weights(self, X):
        return self._centred(X) @ self.V.T

    def behavior_log_odds(self, X):
        return self._centred(X) @ self.a

    def params_dict(self) -> dict:
        return {"W": self.W.tolist(), "V": self.V.tolist(), "a": self.a.tolist(), "x0": self.x0.tolist(),
                "sd": {k: v.tolist() for k, v in self.sd.items()}}

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        p = dict(params)
        return cls(feature_names, n_states, n_goals, W=p.get("W"), V=p.get("V"), a=p.get("a"), x0=p.get("x0"),
                   sd=p.get("sd"))


@register_prior
class PerCategoryPrior(ContextPrior):
    """One log-tilt table per category of a categorical context (a shrunk mixture over categories).

    The context is either one column of integer codes (``feature_names`` of length 1, codes
    listed in ``categories``) or a one-hot group (``feature_names`` of length C, one column per
    category, each row at most one 1). A code not in ``categories`` (or a one-hot row of
    zeros) is an unseen category: zero tilt, the context-free model.

    Parameters
    ----------
    feature_names : sequence of str
    n_states, n_goals : int
    categories : (C,) numbers, optional
        The codes of the table's rows (one column of codes; default 0..C−1). With a one-hot
        group the categories are its columns, in order.
    state_table : (C, S), optional
        w for each category (zero: context-free).
    goal_table : (C, G), optional
    behavior_table : (C,), optional
    counts : (C,) int, optional
        Training examples per category (recorded by the learner; not used by the tilts).

    Examples
    --------
    >>> prior = PerCategoryPrior(["weekday"], 2, categories=[0, 6], state_table=[[0.0, 1.0], [2.0, 0.0]])
    >>> prior.state_log_weights([[6.0], [3.0]])     # code 3 is unseen: no tilt
    array([[2., 0.],
           [0., 0.]])
    """

    kind = "per-category"

    def __init__(self, feature_names, n_states: int, n_goals: int = 0, *, categories=None, state_table=None,
                 goal_table=None, behavior_table=None, counts=None):
        super().__init__(feature_names, n_states, n_goals)
        if self.n_features == 0:
            raise ValueError("PerCategoryPrior needs a code column or a one-hot group of columns")
        self.one_hot = self.n_features > 1
        if self.one_hot:
            if categories is not None and len(categories) != self.n_features:
                raise ValueError("PerCategoryPrior: a one-hot group has one category per column")
            cats = np.arange(self.n_features, dtype=float)
        elif categories is not None:
            cats = np.asarray(categories, float).ravel()
        elif state_table is not None:
            cats = np.arange(len(state_table), dtype=float)
        else:
            raise ValueError("PerCategoryPrior: give the categories (or a state table)")
        if len(np.unique(cats)) != len(cats) or not np.isfinite(cats).all():
            raise ValueError("PerCategoryPrior: categories must be distinct finite codes")
        C = len(cats)
        self.categories = cats
        self.state_table = _array(state_table, (C, self.n_states), "PerCategoryPrior state_table")
        self.goal_table = _array(goal_table, (C, self.n_goals), "PerCategoryPrior goal_table")
        self.behavior_table = _array(behavior_table, (C,), "PerCategoryPrior behavior_table")
        self.counts = np.zeros(C, np.int64) if counts is None else np.asarray(counts, np.int64).reshape(C)

    @property
    def n_categories(self) -> int:
        """C, the number of categories with a table row."""
        return len(self.categories)

    def category_index(self, X) -> np.ndarray:
        """(N,) int: the table row of each aircraft's category, −1 for an unseen one."""
        X = self.check_features(X)
        if self.one_hot:
            if not np.isin(X, (0.0, 1.0)).all() or (X.sum(axis=1) > 1).any():
                raise ValueError(f"PerCategoryPrior: the one-hot columns {list(self.feature_names)} must be 0/1 "
                                 "with at most one 1 per row")
            return np.where(X.sum(axis=1) == 1, np.argmax(X, axis=1), -1)
        order = np.argsort(self.categories)
        srt = self.categories[order]
        pos = np.clip(np.searchsorted(srt, X[:, 0]), 0, len(srt) - 1)
        return np.where(srt[pos] == X[:, 0], order[pos], -1)

    def _lookup(self, table: np.ndarray, X) -> np.ndarray:
        padded = np.concatenate([table, np.zeros((1, *table.shape[1:]))])  # row −1: unseen → 0
        return padded[self.category_index(X)]

    def state_log_weights(self, X):
        return self._lookup(self.state_table, X)

    def goal_log_weights(self, X):
        return self._lookup(self.goal_table, X)

    def behavior_log_odds(self, X):
        return self._lookup(self.behavior_table, X)

    def params_dict(self) -> dict:
        return {"categories": self.categories.tolist(), "state_table": self.state_table.tolist(),
                "goal_table": self.goal_table.tolist(), "behavior_table": self.behavior_table.tolist(),
                "counts": self.counts.tolist()}

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        p = dict(params)
        return cls(feature_names, n_states, n_goals, categories=None if len(feature_names) > 1 else p["categories"],
                   state_table=p.get("state_table"), goal_table=p.get("goal_table"),
                   behavior_table=p.get("behavior_table"), counts=p.get("counts"))


#: A wind below this speed (m/s) is calm and the runway rule gives no tilt: a METAR reports
#: calm (``00000KT``) below 1 kt.
CALM_WIND_MPS = 1.0 * KT
#: Default wind columns of the runway rule (m/s; the vector the air moves *toward*): the ``wind``
#: group of :class:`hier_intent.context.ContextEncoder`.
WIND_FEATURES = ("wind_east_ms", "wind_north_ms")


@register_prior
class RunwayRulePrior(ContextPrior):
    """Land into the wind (ICAO), as a prior with a confidence c instead of a switch.

    Each state is labelled with the runway configuration it belongs to (``""``: shared by
    every configuration, e.g. an arrival from far out; :func:`runway_state_labels`). The
    favoured configuration of an aircraft is the runway end with the largest headwind
    −w·d (w the wind vector blowing toward (east, north), d the landing direction, as
    :meth:`hier_intent.airports.Airport.runway_for_wind`). With R configurations the favoured
    runway's states weigh c and each other runway's (1 − c)/(R − 1); as log-weights relative
    to the larger of the two (so shared states keep their context-free weight),

    * for c ≥ 1/R: w_j = 0 for the favoured runway's states, log((1 − c) / ((R − 1) c)) for
      the other runways' states;
    * for c < 1/R: w_j = log((R − 1) c / (1 − c)) for the favoured runway's states, 0 for the others;
    * w_j = 0 for shared states, and for every state when the wind is calm
      (‖w‖ < ``calm_mps``, default :data:`CALM_WIND_MPS`).

    In a row of P whose successors are one state of each runway with equal P, P_x puts c on
    the favoured one. c = 1/R is exactly no tilt; c = 1 is the switch (the other runways' states
    get probability 0, e^{−inf}, and P is renormalised over the rest). c is set, or fitted by
    :func:`hier_intent.learning.context_prior.fit_runway_confidence`.

    Parameters
    ----------
    state_runways : (S,) str
        Runway configuration of each state, ``""`` for shared states.
    runway_directions : dict {name: (2,) unit vector (east, north)}
        Landing direction of each configuration (:meth:`from_airport` reads them).
    confidence : float in [0, 1]
        c, the probability mass kept on the favoured configuration.
    calm_mps : float, m/s
    feature_names : (2,) str
        The wind columns of ``X`` (east, north), m/s.
    n_goals : int
    """

    kind = "runway-rule"

    def __init__(self, state_runways, runway_directions: dict, confidence: float = 0.9,
                 calm_mps: float = CALM_WIND_MPS, feature_names=WIND_FEATURES, n_goals: int = 0):
        labels = np.array([str(r) for r in state_runways], dtype=object)
        super().__init__(feature_names, len(labels), n_goals)
        if self.n_features != 2:
            raise ValueError("RunwayRulePrior reads two wind columns (east, north)")
        self.runways = tuple(str(r) for r in runway_directions)
        if len(self.runways) < 2:
            raise ValueError("RunwayRulePrior needs at least two runway configurations")
        D = np.array([np.asarray(runway_directions[r], float) for r in runway_directions]).reshape(-1, 2)
        self.directions = D / np.linalg.norm(D, axis=1, keepdims=True)
        unknown = sorted(set(labels) - set(self.runways) - {""})
        if unknown:
            raise ValueError(f"RunwayRulePrior: states labelled with unknown runways {unknown}; known {self.runways}")
        if not 0.0 <= float(confidence) <= 1.0:
            raise ValueError(f"RunwayRulePrior: confidence must be in [0, 1], got {confidence}")
        self.state_runways = labels
        self.confidence = float(confidence)
        self.calm_mps = float(calm_mps)

    @classmethod
    def from_airport(cls, airport, state_runways, confidence: float = 0.9, **kwargs) -> "RunwayRulePrior":
        """The rule at an :class:`~hier_intent.airports.Airport`: one configuration per runway end."""
        return cls(state_runways, {e.name: e.direction for e in airport.runway_ends}, confidence, **kwargs)

    def favoured_runway(self, X) -> np.ndarray:
        """(N,) int: index in ``runways`` of the runway end landing into the wind, −1 when calm."""
        X = self.check_features(X)
        return np.where(np.hypot(X[:, 0], X[:, 1]) < self.calm_mps, -1, into_wind(self.directions, X))

    def weight_table(self, confidence: float | None = None) -> np.ndarray:
        """(R + 1, S) w for each favoured runway (row r) and for calm wind (last row, zeros)."""
        c = self.confidence if confidence is None else float(confidence)
        R = len(self.runways)
        member = self.state_runways[None, :] == np.array(self.runways, dtype=object)[:, None]  # (R, S)
        shared = self.state_runways == ""
        with np.errstate(divide="ignore"):
            w_fav, w_other = np.log(c), np.log((1.0 - c) / (R - 1))
        top = max(w_fav, w_other)  # finite: c and (1 − c)/(R − 1) are not both 0
        w_fav, w_other = w_fav - top, w_other - top
        table = np.where(member, w_fav, np.where(shared[None, :], 0.0, w_other))
        return np.concatenate([table, np.zeros((1, self.n_states))])

    def state_log_weights(self, X):
        return self.weight_table()[self.favoured_runway(X)]

    def params_dict(self) -> dict:
        return {"state_runways": [str(r) for r in self.state_runways],
                "runway_directions": {r: d.tolist() for r, d in zip(self.runways, self.directions)},
                "confidence": self.confidence, "calm_mps": self.calm_mps}

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        p = dict(params)
        if len(p["state_runways"]) != n_states:
            raise ValueError(f"runway-rule prior: {len(p['state_runways'])} state labels for {n_states} states")
        return cls(p["state_runways"], p["runway_directions"], p["confidence"], p.get("calm_mps", CALM_WIND_MPS),
                   feature_names, n_goals)


def runway_state_labels(sequences, flight_runways, n_states: int, min_share: float = 0.9,
                        min_flights: int = 2) -> np.ndarray:
    """Label states with the runway configuration of the training flights that visit them.

    A state belongs to runway r when at least ``min_flights`` flights with a known runway visit
    it and a share ≥ ``min_share`` of them used r (each flight counted once per state);
    otherwise it is shared (``""``): used by every configuration, or too rarely visited to say.

    Parameters
    ----------
    sequences : list of (T_l,) int
        State sequences of the training flights (``NavigationModelLearner.sequences_``).
    flight_runways : (L,) str
        Runway configuration of each sequence's flight (``""`` or None: unknown, not counted).
    n_states : int
    min_share : float in (0.5, 1]
    min_flights : int

    Returns
    -------
    (S,) object array of str
    """
    if len(sequences) != len(flight_runways):
        raise ValueError(f"runway_state_labels: {len(sequences)} sequences but {len(flight_runways)} runway labels")
    rw = np.array(["" if r is None else str(r) for r in flight_runways], dtype=object)
    names = sorted(set(rw) - {""})
    out = np.full(n_states, "", dtype=object)
    if not names or not sequences:
        return out
    code = np.array([names.index(r) if r else -1 for r in rw])
    lengths = np.array([len(s) for s in sequences])
    flight = np.repeat(np.arange(len(sequences)), lengths)
    state = np.concatenate([np.asarray(s, np.int64) for s in sequences])
    pairs = np.unique(np.stack([flight, state], axis=1), axis=0)  # each flight once per state
    pairs = pairs[code[pairs[:, 0]] >= 0]
    counts = np.zeros((n_states, len(names)))
    np.add.at(counts, (pairs[:, 1], code[pairs[:, 0]]), 1.0)
    tot = counts.sum(axis=1)
    best = np.argmax(counts, axis=1)
    share = np.divide(counts.max(axis=1), tot, out=np.zeros(n_states), where=tot > 0)
    ok = (tot >= min_flights) & (share >= min_share)
    out[ok] = np.array(names, dtype=object)[best[ok]]
    return out


@register_prior
class CombinedPrior(ContextPrior):
    """Several priors on one design matrix: their tilts add (their factors e^w multiply).

    Each part reads its own ``feature_names``, taken by name from the combined ``X`` (whose
    columns are ``feature_names``: by default the parts' names in order of first appearance), so
    e.g. the runway rule on the wind columns and a log-linear prior on the time-of-day columns
    share one :class:`hier_intent.context.ContextFrame`.

    Parameters
    ----------
    parts : sequence of ContextPrior
        The same S; G either 0 (no goal tilt) or the same G.
    feature_names : sequence of str, optional

    Examples
    --------
    >>> a = LogLinearPrior(["tod_sin"], 2, W=[[1.0], [0.0]])
    >>> b = LogLinearPrior(["weekend"], 2, W=[[0.0], [2.0]])
    >>> CombinedPrior([a, b]).state_log_weights([[0.5, 1.0]])
    array([[0.5, 2. ]])
    """

    kind = "combined"

    def __init__(self, parts, feature_names=None):
        parts = list(parts)
        if not parts:
            raise ValueError("CombinedPrior needs at least one part")
        names = list(dict.fromkeys(f for p in parts for f in p.feature_names)) if feature_names is None \
            else [str(f) for f in feature_names]
        G = max(p.n_goals for p in parts)
        if len({p.n_states for p in parts}) != 1 or any(p.n_goals not in (0, G) for p in parts):
            raise ValueError("CombinedPrior: the parts must have the same number of states (and of goals, or none)")
        super().__init__(names, parts[0].n_states, G)
        missing = sorted({f for p in parts for f in p.feature_names} - set(names))
        if missing:
            raise ValueError(f"CombinedPrior: features {missing} of a part are not columns {names}")
        self.parts = parts
        self._columns = [[names.index(f) for f in p.feature_names] for p in parts]

    def _sum(self, method: str, X, width: int | None) -> np.ndarray:
        X = self.check_features(X)
        out = np.zeros((len(X),) if width is None else (len(X), width))
        for part, cols in zip(self.parts, self._columns):
            if width is None or getattr(part, "n_goals" if method == "goal_log_weights" else "n_states") == width:
                out = out + getattr(part, method)(X[:, cols])
        return out

    def state_log_weights(self, X):
        return self._sum("state_log_weights", X, self.n_states)

    def goal_log_weights(self, X):
        return self._sum("goal_log_weights", X, self.n_goals)

    def behavior_log_odds(self, X):
        return self._sum("behavior_log_odds", X, None)

    def params_dict(self) -> dict:
        return {"parts": [p.to_dict() for p in self.parts]}

    @classmethod
    def from_params(cls, feature_names, n_states, n_goals, params):
        return cls([prior_from_dict(d) for d in params["parts"]], feature_names)


# ---------------------------------------------------------------------------------- model file
#: Key of the fitted prior's :meth:`ContextPrior.to_dict` in a navigation model's ``learner`` record.
CONTEXT_PRIOR_KEY = "context_prior"
#: Key of the context encoder's record (``hier_intent.context.ContextEncoder.to_dict``) beside it.
CONTEXT_ENCODER_KEY = "context_encoder"


def with_context_prior(model, prior: ContextPrior, encoder: dict | None = None):
    """A copy of a navigation model whose ``learner`` record holds ``prior`` (and ``encoder``).

    Parameters
    ----------
    model : NavigationModel
    prior : ContextPrior
        Saved by :meth:`ContextPrior.to_dict` under :data:`CONTEXT_PRIOR_KEY`; its S and G must
        be the model's.
    encoder : dict, optional
        The context encoder's record, stored as given under :data:`CONTEXT_ENCODER_KEY`
        (None: the key is removed).

    Returns
    -------
    NavigationModel
        The file version is unchanged: a file without the key is read as :class:`NoContext`.
    """
    if prior.n_states != model.n_states:
        raise ValueError(f"context prior has {prior.n_states} states; the model has {model.n_states}")
    G = len(model.goal_states or ())
    if prior.n_goals not in (0, G):
        raise ValueError(f"context prior has {prior.n_goals} goals; the model has {G}")
    learner = dict(model.learner)
    learner[CONTEXT_PRIOR_KEY] = prior.to_dict()
    learner.pop(CONTEXT_ENCODER_KEY, None)
    if encoder is not None:
        learner[CONTEXT_ENCODER_KEY] = dict(encoder)
    return replace(model, learner=learner)


def model_context_prior(model) -> tuple[ContextPrior, dict | None]:
    """The context prior and encoder record of a navigation model (:func:`with_context_prior`).

    Returns ``(prior, encoder)``: a model without a recorded prior gives
    ``NoContext(S, G)`` and None.
    """
    rec = model.learner.get(CONTEXT_PRIOR_KEY)
    G = len(model.goal_states or ())
    if rec is None:
        return NoContext(model.n_states, G), None
    prior = prior_from_dict(rec)
    if prior.n_states != model.n_states:
        raise ValueError(f"the model file's context prior has {prior.n_states} states; the model has {model.n_states}")
    enc = model.learner.get(CONTEXT_ENCODER_KEY)
    return prior, (dict(enc) if enc is not None else None)
