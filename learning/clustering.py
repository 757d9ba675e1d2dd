"""Navigation states by k-means clustering of mode change points (thesis §4.3, §4.5.1).

MCPs are split by kind (CV→CT, CH→CD, CD→CH; docs/thesis.md §5) and each subset is clustered on its
3-D ENU position with scikit-learn's ``KMeans`` (Lloyd's algorithm, k-means++ seeding,
``n_init`` restarts, the lowest within-cluster sum of squares kept; thesis eq. 4.4). Each
cluster becomes a navigation state: mean = centroid, horizontal variance spherical (per axis)
and vertical variance separate, both from the members (thesis §4.5.1, fig. 4-3).

Number of clusters per kind:

* ``"thesis"`` — the thesis's choice k = 11 (CV→CT), 7 (CH→CD), 6 (CD→CH);
* a dict ``{TCPKind: k}``;
* ``"auto"`` — the knee of the within-cluster-distance curve (thesis fig. 4-1). The curve
  d(k) = mean Euclidean distance from each MCP to its centroid, k = 1..k_max, is normalised to
  the unit square, x = (k − 1)/(k_max − 1), y = (d(1) − d(k))/(d(1) − d(k_max)), and the knee is
  the k maximising y − x (the point of the curve farthest above the chord from its first to its
  last point; Satopää et al. 2011, "Kneedle"). Ties go to the smaller k.

Goal states are not learned here (they come from the airport file,
:func:`hier_intent.navigation.goal_navigation_states`).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator
from sklearn.cluster import KMeans

from hier_intent.model import NavigationState, TCPKind
from hier_intent.navigation import GOAL_STD_H_M, GOAL_STD_V_M

__all__ = ["NavigationStateClustering", "THESIS_N_CLUSTERS", "TCP_KINDS", "knee_point",
           "as_tcp_kinds", "exit_navigation_states", "EXIT_STD_H_MIN_M", "EXIT_STD_V_MIN_M"]

#: Smallest horizontal (per axis) s.d. of an exit state, m (a design choice): a cluster of a few
#: nearly identical exit points must not become a point target.
EXIT_STD_H_MIN_M = 200.0
#: Smallest vertical s.d. of an exit state, m (a design choice).
EXIT_STD_V_MIN_M = 30.0

#: The TCP kinds, in the order their states are listed.
TCP_KINDS = (TCPKind.TURN_START, TCPKind.CLIMB_DESCENT_START, TCPKind.CLIMB_DESCENT_END)
#: The thesis's numbers of clusters (§4.5.1).
THESIS_N_CLUSTERS = {TCPKind.TURN_START: 11, TCPKind.CLIMB_DESCENT_START: 7,
                     TCPKind.CLIMB_DESCENT_END: 6}
_PREFIX = {TCPKind.TURN_START: "CT", TCPKind.CLIMB_DESCENT_START: "CD",
           TCPKind.CLIMB_DESCENT_END: "CH"}  # state names: the maneuver the state starts


def as_tcp_kinds(kinds) -> np.ndarray:
    """Convert MCP kinds (TCPKind or their string values) to integer codes (index in TCP_KINDS).

    Raises
    ------
    ValueError
        For ``None`` (CT→CV is not a TCP), goal kinds (not learned) or unknown values.
    """
    out = np.empty(len(kinds), dtype=np.int64)
    for i, k in enumerate(kinds):
        if k is None:
            raise ValueError(f"MCP {i} has no TCP kind (CT→CV is not a navigation state)")
        try:
            kk = TCPKind(k)
        except ValueError as e:
            raise ValueError(f"MCP {i}: unknown kind {k!r}") from e
        if kk == TCPKind.GOAL:
            raise ValueError(f"MCP {i} is a goal: goal states come from the airport, not clustering")
        out[i] = TCP_KINDS.index(kk)
    return out.astype(np.int64)


def knee_point(ks, curve) -> int:
    """The knee of a decreasing curve: k maximising normalised drop − normalised k (see module).

    Parameters
    ----------
    ks : array_like of int, increasing
    curve : array_like of float, same length

    Returns
    -------
    int
        The chosen k (``ks[0]`` if the curve is flat or has one point).
    """
    ks = np.asarray(ks, dtype=float)
    d = np.asarray(curve, dtype=float)
    if ks.size < 2 or d[0] - d[-1] <= 0:
        return int(ks[0])
    x = (ks - ks[0]) / (ks[-1] - ks[0])
    y = (d[0] - d) / (d[0] - d[-1])
    return int(ks[int(np.argmax(y - x))])  # argmax takes the first (smallest k) on ties


class NavigationStateClustering(BaseEstimator):
    """k-means navigation states per MCP kind (thesis §4.3), a scikit-learn-style estimator.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the integer ``random_state`` of every ``KMeans`` fit (drawn in a fixed order:
        kinds in ``TCP_KINDS`` order, then k ascending), so a fit is reproducible from the
        generator's state.
    n_clusters : "thesis", "auto" or dict {TCPKind: int}
        See the module docstring.
    k_max : int or None
        Largest k of the within-cluster-distance curve (clipped to the number of distinct
        positions of a kind). ``None``: no curve (not allowed with ``"auto"``).
    n_init : int
        k-means restarts per fit (best kept).
    max_iter : int
        Lloyd iterations per restart.
    min_std_h_m, min_std_v_m : float, m
        Floors of the state standard deviations (a documented repair for clusters of one or
        a few coincident MCPs); default those of goal states (30 m, 25 ft).

    Attributes
    ----------
    states_ : list of NavigationState
        K states, indices 0..K−1, grouped by kind in ``TCP_KINDS`` order, named ``CT0``, ...
        (``CT`` turn starts, ``CD`` climb/descent starts, ``CH`` level-offs).
    n_clusters_ : dict {TCPKind: int}
    cluster_centers_ : ndarray, shape (K, 3), m
    var_h_, var_v_ : ndarray, shape (K,), m²
    state_kinds_ : tuple of TCPKind, length K
    counts_ : ndarray of int, shape (K,)
        MCPs per state.
    labels_ : ndarray of int, shape (n,)
        State index of every training MCP.
    curve_ : dict {TCPKind: dict(k=ndarray, mean_distance_m=ndarray, inertia_m2=ndarray)}
        The within-cluster-distance curve (thesis fig. 4-1); empty if ``k_max`` is None.
    auto_k_ : dict {TCPKind: int}
        The knee of each curve (whatever ``n_clusters`` is).
    """

    def __init__(self, rng: np.random.Generator, n_clusters="thesis", k_max: int | None = 20,
                 n_init: int = 10, max_iter: int = 300, min_std_h_m: float = GOAL_STD_H_M,
                 min_std_v_m: float = GOAL_STD_V_M):
        self.rng = rng
        self.n_clusters = n_clusters
        self.k_max = k_max
        self.n_init = n_init
        self.max_iter = max_iter
        self.min_std_h_m = min_std_h_m
        self.min_std_v_m = min_std_v_m

    def _requested_k(self) -> dict:
        if isinstance(self.n_clusters, str):
            if self.n_clusters == "thesis":
                return dict(THESIS_N_CLUSTERS)
            if self.n_clusters == "auto":
                if self.k_max is None:
                    raise ValueError('n_clusters="auto" needs k_max (the curve to find the knee of)')
                return {}
            raise ValueError(f'n_clusters must be "thesis", "auto" or a dict, got {self.n_clusters!r}')
        req = {TCPKind(k): int(v) for k, v in dict(self.n_clusters).items()}
        for k, v in req.items():
            if k == TCPKind.GOAL or v < 0:
                raise ValueError(f"invalid number of clusters {v} for kind {k.value}")
        return req

    def _kmeans(self, X, k):
        km = KMeans(n_clusters=k, n_init=int(self.n_init), max_iter=int(self.max_iter),
                    algorithm="lloyd", random_state=int(self.rng.integers(0, 2**31 - 1)))
        return km.fit(X)

    def fit(self, positions, kinds):
        """Cluster MCP positions per kind.

        Parameters
        ----------
        positions : array_like, shape (n, 3), m
            ENU positions (east, north, up) of the MCPs.
        kinds : sequence of TCPKind (or their string values), length n

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Bad shapes or kinds, non-finite positions, or a requested k larger than the
            number of distinct MCP positions of that kind.
        """
        if not isinstance(self.rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        X = np.asarray(positions, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"positions must have shape (n, 3), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("positions must be finite")
        kk = as_tcp_kinds(kinds)
        if kk.shape[0] != X.shape[0]:
            raise ValueError(f"{X.shape[0]} positions but {kk.shape[0]} kinds")
        requested = self._requested_k()

        states, centers, var_h, var_v, skinds, counts = [], [], [], [], [], []
        labels = np.full(X.shape[0], -1, dtype=np.int64)
        self.curve_, self.auto_k_, self.n_clusters_ = {}, {}, {}
        for code, kind in enumerate(TCP_KINDS):
            idx = np.flatnonzero(kk == code)
            Xk = X[idx]
            n_distinct = len(np.unique(Xk, axis=0)) if idx.size else 0
            fits = {}
            if self.k_max is not None and n_distinct > 0:
                ks = np.arange(1, min(int(self.k_max), n_distinct) + 1)
                dist, inertia = [], []
                for k in ks:
                    km = self._kmeans(Xk, int(k))
                    fits[int(k)] = km
                    d = np.linalg.norm(Xk - km.cluster_centers_[km.labels_], axis=1)
                    dist.append(d.mean())
                    inertia.append(km.inertia_)
                self.curve_[kind] = {"k": ks, "mean_distance_m": np.array(dist),
                                     "inertia_m2": np.array(inertia)}
                self.auto_k_[kind] = knee_point(ks, dist)
            k = self.auto_k_.get(kind, 0) if self.n_clusters == "auto" else requested.get(kind, 0)
            if k > n_distinct:
                raise ValueError(f"{k} clusters requested for {kind.value} but only {n_distinct} "
                                 f"distinct MCP positions of that kind")
            self.n_clusters_[kind] = int(k)
            if k == 0:
                continue
            km = fits[k] if k in fits else self._kmeans(Xk, k)
            base = len(states)
            for c in range(k):
                members = Xk[km.labels_ == c]
                # KMeans ends with an assignment step, so labels_ are nearest to these centres
                # (= the member means up to the Lloyd tolerance).
                mu = km.cluster_centers_[c].copy()
                dh2 = ((members[:, :2] - mu[:2]) ** 2).sum(axis=1)
                vh = max(dh2.mean() / 2.0, self.min_std_h_m ** 2)  # spherical: per-axis variance
                vv = max(((members[:, 2] - mu[2]) ** 2).mean(), self.min_std_v_m ** 2)
                states.append(NavigationState(base + c, kind, mu, float(vh), float(vv),
                                              f"{_PREFIX[kind]}{c}"))
                centers.append(mu)
                var_h.append(vh)
                var_v.append(vv)
                skinds.append(kind)
                counts.append(len(members))
            labels[idx] = base + km.labels_
        if not states:
            raise ValueError("no navigation states: no MCPs of any requested kind")
        self.states_ = states
        self.cluster_centers_ = np.array(centers)
        self.var_h_ = np.array(var_h)
        self.var_v_ = np.array(var_v)
        self.state_kinds_ = tuple(skinds)
        self.counts_ = np.array(counts, dtype=np.int64)
        self.labels_ = labels
        return self

    def _check_fitted(self):
        if not hasattr(self, "states_"):
            raise ValueError("NavigationStateClustering is not fitted; call fit first")

    def predict(self, positions, kinds) -> np.ndarray:
        """Label MCPs with the nearest state centroid of their kind (the k-means assignment).

        Returns
        -------
        ndarray of int, shape (n,)
            State indices.

        Raises
        ------
        ValueError
            If an MCP's kind has no states.
        """
        self._check_fitted()
        X = np.asarray(positions, dtype=float).reshape(-1, 3)
        kk = as_tcp_kinds(kinds)
        if kk.shape[0] != X.shape[0]:
            raise ValueError(f"{X.shape[0]} positions but {kk.shape[0]} kinds")
        return self._predict_codes(X, kk)

    def _predict_codes(self, X, kk):
        out = np.empty(X.shape[0], dtype=np.int64)
        sk = np.array([TCP_KINDS.index(k) for k in self.state_kinds_])
        for code, kind in enumerate(TCP_KINDS):
            idx = np.flatnonzero(kk == code)
            if idx.size == 0:
                continue
            cand = np.flatnonzero(sk == code)
            if cand.size == 0:
                raise ValueError(f"the model has no states of kind {kind.value}")
            d2 = ((X[idx, None, :] - self.cluster_centers_[None, cand, :]) ** 2).sum(axis=2)
            out[idx] = cand[np.argmin(d2, axis=1)]
        return out

    def log_density(self, positions) -> np.ndarray:
        """log N(x; s_j) of every position under every state, shape (n, K).

        N is Gaussian with mean the state centroid, covariance diag(var_h, var_h, var_v).
        """
        self._check_fitted()
        X = np.asarray(positions, dtype=float).reshape(-1, 3)
        dh2 = ((X[:, None, :2] - self.cluster_centers_[None, :, :2]) ** 2).sum(axis=2)
        dv2 = (X[:, None, 2] - self.cluster_centers_[None, :, 2]) ** 2
        return (-0.5 * dh2 / self.var_h_ - 0.5 * dv2 / self.var_v_
                - np.log(2 * np.pi * self.var_h_) - 0.5 * np.log(2 * np.pi * self.var_v_))

    def observation_init(self, positions, kinds, n_goal_states: int = 0) -> np.ndarray:
        """Initial observation model O[j, k] = P(label k | true state j) for Baum–Welch.

        For a TCP state j, O[j, k] = Σ_{x labelled k} N(x; s_j) / Σ_{x of j's kind} N(x; s_j):
        the share of state j's Gaussian mass, over the training MCPs of its kind, that k-means
        labels k. Labels of another kind get 0 (the MCP kind is observed exactly), so O is
        block-diagonal and stays so under EM. Goal states (appended after the K TCP states)
        are observed exactly: an identity block.

        Parameters
        ----------
        positions, kinds
            The training MCPs (as given to :meth:`fit`).
        n_goal_states : int
            G, the number of goal states appended to the model.

        Returns
        -------
        ndarray, shape (K + G, K + G)
            Rows sum to 1.
        """
        self._check_fitted()
        X = np.asarray(positions, dtype=float).reshape(-1, 3)
        kk = as_tcp_kinds(kinds)
        labels = self._predict_codes(X, kk)
        K = len(self.states_)
        O = np.zeros((K + n_goal_states, K + n_goal_states))
        logd = self.log_density(X)
        for j, kind in enumerate(self.state_kinds_):
            same = kk == TCP_KINDS.index(kind)
            lj = logd[same, j]
            tot = logsumexp(lj)
            lab = labels[same]
            for k in np.unique(lab):
                O[j, k] = np.exp(logsumexp(lj[lab == k]) - tot)
            O[j] /= O[j].sum()
        O[K:, K:] = np.eye(n_goal_states)
        return O


def exit_navigation_states(positions, k: int, rng: np.random.Generator, *, start_index: int = 0,
                           n_init: int = 10, prefix: str = "exit_"):
    """Exit states: k-means of the points where complying flights leave the modelled region.

    The horizontal exit positions are clustered (k-means, k-means++ seeding, ``n_init``
    restarts, thesis eq. 4.4); each cluster becomes a terminal state of kind ``goal`` (like a
    goal state: fixed position and spread, transitions into it learned). Mean = the members'
    3-D centroid; σ_h² = the members' horizontal scatter per axis, ½ mean |x_h − μ_h|²; σ_v² =
    their altitude variance; floored at :data:`EXIT_STD_H_MIN_M`, :data:`EXIT_STD_V_MIN_M`.

    Parameters
    ----------
    positions : (n, 3) m
        ENU exit points (east, north, up), n ≥ 1.
    k : int
        Number of exit states (k ≤ n; k > n is reduced to n).
    rng : numpy.random.Generator
        Source of k-means' ``random_state``.
    start_index : int
        Index of the first exit state in the model's state list.
    n_init : int
    prefix : str
        State names ``prefix + str(i)``.

    Returns
    -------
    states : list of NavigationState
        Ordered by bearing of the centroid from the airport (clockwise from north).
    labels : (n,) int64
        State index (``start_index`` + i) of every exit point.
    """
    X = np.asarray(positions, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] == 0 or not np.all(np.isfinite(X)):
        raise ValueError(f"exit positions must be a finite (n ≥ 1, 3) array, got shape {X.shape}")
    if int(k) < 1:
        raise ValueError(f"the number of exit states must be ≥ 1, got {k}")
    k = min(int(k), X.shape[0])
    km = KMeans(n_clusters=k, n_init=int(n_init), random_state=int(rng.integers(0, 2**31 - 1)))
    raw = km.fit_predict(X[:, :2])
    cent = np.array([X[raw == c].mean(axis=0) for c in range(k)])
    order = np.argsort(np.mod(np.arctan2(cent[:, 0], cent[:, 1]), 2 * np.pi), kind="stable")
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    states = []
    for i, c in enumerate(order):
        m = X[raw == c]
        mu = m.mean(axis=0)
        var_h = max(0.5 * float(np.mean(((m[:, :2] - mu[:2]) ** 2).sum(axis=1))), EXIT_STD_H_MIN_M ** 2)
        var_v = max(float(np.var(m[:, 2])), EXIT_STD_V_MIN_M ** 2)
        states.append(NavigationState(start_index + i, TCPKind.GOAL, mu, var_h, var_v, f"{prefix}{i}"))
    return states, start_index + rank[raw]
