"""The navigation model Λ = (S, A, T, O) (docs/thesis.md §5, thesis ch. 4) and its versioned file.

* **S** — navigation states (:class:`hier_intent.model.NavigationState`): trajectory change
  points of kind CV→CT, CH→CD, CD→CH (learned by clustering) and goal states (runway
  thresholds and pattern entry points from the airport file, :meth:`Airport.goal_states`; not
  learned, only their transitions are). Each state has a mean ENU position and a covariance,
  spherical in the horizontal plane (``var_h``, per axis) and separate vertically (``var_v``).
* **A, T** — ``transitions``, a ``scipy.sparse.csr_array`` with ``P[i, j] = p(next = j | now = i)``
  (rows sum to 1). A(s_i) = {j : P[i, j] > 0} (it may contain i itself); the branching factor
  is the mean |A(s)|.
* **O** — ``observation``, S×S sparse, ``O[j, k] = φ_j(k) = P(observed label s_k | true state s_j)``.
  Rows may sum to < 1: the missing mass is the probability that an MCP from s_j is matched to
  no state (thesis §4.1.4).
* ``initial`` — π0, the distribution of the first navigation state of a training sequence.

File format (JSON, UTF-8), format name ``hier-intent-navigation-model``, version 1::

    {"format": "hier-intent-navigation-model", "version": 1,
     "airport": "thesis", "n_states": S,
     "states": [{"index": 0, "kind": "CV->CT", "name": "CT0",
                 "mean_enu_m": [e, n, u], "var_h_m2": .., "var_v_m2": ..}, ...],
     "goal_states": [indices of the states of kind "goal"],
     "initial": [S floats],
     "transitions": {"layout": "csr", "shape": [S, S], "indptr": [...], "indices": [...], "data": [...]},
     "observation": {same layout},
     "learner": {settings of the learner: method, k per kind, thresholds, iterations, ...},
     "data_summary": {what it was learned from: flights, MCPs per kind, sequences, ...},
     "sha256": hex digest of the canonical JSON (sorted keys, no spaces) of every other field}

Floats are written with Python's shortest round-trip repr, so save → load is exact. A file of
another format or version, a truncated file, a checksum mismatch or inconsistent contents give
a ``ValueError`` naming the problem.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .airports import Airport
from .jsonio import write_text_atomic
from .model import NavigationState, TCPKind
from .units import FT

__all__ = [
    "NavigationModel",
    "goal_navigation_states",
    "NAVIGATION_MODEL_FORMAT",
    "NAVIGATION_MODEL_VERSION",
    "GOAL_STD_H_M",
    "GOAL_STD_V_M",
    "EXIT_STATES_KEY",
    "EXIT_PREFIX",
]

NAVIGATION_MODEL_FORMAT = "hier-intent-navigation-model"
NAVIGATION_MODEL_VERSION = 1

#: Horizontal s.d. of a goal state, m (a design choice): goal states are "deterministic" (thesis §4.1.1),
#: but state matching (docs/thesis.md §6) needs a spread; 30 m is the 95% position bound of NACp 9.
GOAL_STD_H_M = 30.0
#: Vertical s.d. of a goal state, m (a design choice): one 25 ft altitude-report quantum.
GOAL_STD_V_M = 25.0 * FT

#: Key of the ``learner`` record listing the learned exit states (``{"names": [...], ...}``):
#: terminal states of kind ``goal`` where complying flights leave the modelled region (learned
#: by :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` with ``exit_states``). They are
#: stored as goal states (same file version: old files load, old readers read new files); the
#: record is the explicit flag. Absent: no exit states (every goal state is an airport goal).
EXIT_STATES_KEY = "exit_states"
#: Name prefix of exit states (``exit_0``, ``exit_1``, ...).
EXIT_PREFIX = "exit_"


def goal_navigation_states(airport: Airport, start_index: int = 0, std_h_m: float = GOAL_STD_H_M,
                           std_v_m: float = GOAL_STD_V_M) -> list[NavigationState]:
    """Goal navigation states of an airport (:meth:`Airport.goal_states`), indexed from ``start_index``.

    Parameters
    ----------
    airport : Airport
    start_index : int
        Index of the first goal state in the model's state list.
    std_h_m, std_v_m : float, m
        Horizontal (per axis) and vertical standard deviations.

    Returns
    -------
    list of NavigationState
        Kind ``TCPKind.GOAL``, named as the airport's goals (e.g. ``threshold_27``).
    """
    return [NavigationState(start_index + i, TCPKind.GOAL, np.asarray(g.position, dtype=float),
                            float(std_h_m) ** 2, float(std_v_m) ** 2, g.name)
            for i, g in enumerate(airport.goal_states())]


def _csr(a, name: str, shape: tuple[int, int]) -> sp.csr_array:
    m = sp.csr_array(a, dtype=float)
    if m.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {m.shape}")
    m.eliminate_zeros()
    m.sort_indices()
    if not np.all(np.isfinite(m.data)) or np.any(m.data < 0):
        raise ValueError(f"{name} must have finite, non-negative entries")
    return m


def _jsonable(x, where: str):
    """Plain-JSON copy of a learner / data-summary value (numpy scalars and arrays converted)."""
    if isinstance(x, dict):
        return {(k.value if isinstance(k, Enum) else str(k)): _jsonable(v, f"{where}.{k}")
                for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v, where) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist(), where)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        if not np.isfinite(x):
            raise ValueError(f"{where}: non-finite number {x} cannot be stored")
        return float(x)
    if isinstance(x, Enum):
        return x.value
    if x is None or isinstance(x, str):
        return str(x) if x is not None else None
    raise ValueError(f"{where}: value of type {type(x).__name__} cannot be stored in the model file")


def _canonical(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=False).encode("utf-8")


@dataclass(frozen=True, eq=False)
class NavigationModel:
    """A learned navigation model Λ = (S, A, T, O) for one airport (docs/thesis.md §5).

    Parameters
    ----------
    states : sequence of NavigationState
        ``states[i].index == i``; TCP states and goal states.
    transitions : array_like or sparse, shape (S, S)
        ``P[i, j] = p(next = j | now = i)``, rows sum to 1. Stored as ``csr_array``.
    initial : array_like, shape (S,)
        π0, sums to 1.
    observation : array_like or sparse, shape (S, S)
        ``O[j, k] = P(observed label k | true state j)``; rows sum to ≤ 1.
    airport : str
        Name of the airport (``hier_intent.airports.load_airport``).
    goal_states : sequence of int, optional
        Indices of the goal states; default every state of kind ``GOAL``. Must list exactly
        the states of kind ``GOAL``.
    learner : dict
        The learner's settings (JSON-serialisable).
    data_summary : dict
        What the model was learned from (JSON-serialisable).

    Raises
    ------
    ValueError
        On inconsistent shapes, indices, kinds, or probabilities (rows of ``transitions`` not
        summing to 1, rows of ``observation`` above 1, ``initial`` not a distribution).
    """

    states: tuple[NavigationState, ...]
    transitions: sp.csr_array
    initial: np.ndarray
    observation: sp.csr_array
    airport: str
    goal_states: tuple[int, ...] | None = None
    learner: dict = field(default_factory=dict)
    data_summary: dict = field(default_factory=dict)

    def __post_init__(self):
        states = tuple(self.states)
        S = len(states)
        if S == 0:
            raise ValueError("a navigation model needs at least one state")
        for i, s in enumerate(states):
            if not isinstance(s, NavigationState):
                raise ValueError(f"state {i} is a {type(s).__name__}, not a NavigationState")
            if s.index != i:
                raise ValueError(f"state at position {i} has index {s.index}")
            if not isinstance(s.kind, TCPKind):
                raise ValueError(f"state {i} has kind {s.kind!r}, not a TCPKind")
            mean = np.asarray(s.mean, dtype=float)
            if mean.shape != (3,) or not np.all(np.isfinite(mean)):
                raise ValueError(f"state {i} mean must be a finite (3,) ENU position, got {mean!r}")
            if not (np.isfinite(s.var_h) and np.isfinite(s.var_v) and s.var_h > 0 and s.var_v > 0):
                raise ValueError(f"state {i} variances must be positive and finite "
                                 f"(var_h={s.var_h}, var_v={s.var_v})")
        P = _csr(self.transitions, "transitions", (S, S))
        rows = np.asarray(P.sum(axis=1)).ravel()
        if not np.allclose(rows, 1.0, atol=1e-8):
            bad = np.flatnonzero(~np.isclose(rows, 1.0, atol=1e-8))
            raise ValueError(f"transition rows must sum to 1 (P[i, j] = p(next=j | now=i)); "
                             f"rows {bad[:10].tolist()} sum to {rows[bad[:10]].tolist()}")
        O = _csr(self.observation, "observation", (S, S))
        orows = np.asarray(O.sum(axis=1)).ravel()
        if np.any(orows > 1.0 + 1e-8):
            raise ValueError(f"observation rows must sum to ≤ 1; max row sum {orows.max()}")
        pi0 = np.array(self.initial, dtype=float)
        if pi0.shape != (S,) or not np.all(np.isfinite(pi0)) or np.any(pi0 < 0) \
                or not np.isclose(pi0.sum(), 1.0, atol=1e-8):
            raise ValueError(f"initial must be a distribution over {S} states")
        kind_goals = tuple(i for i, s in enumerate(states) if s.kind == TCPKind.GOAL)
        goals = kind_goals if self.goal_states is None else tuple(int(g) for g in self.goal_states)
        if sorted(goals) != list(kind_goals):
            raise ValueError(f"goal_states {list(goals)} must be exactly the states of kind goal "
                             f"{list(kind_goals)}")
        if not isinstance(self.airport, str) or not self.airport:
            raise ValueError("airport must be a non-empty name")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "transitions", P)
        object.__setattr__(self, "observation", O)
        object.__setattr__(self, "initial", pi0)
        object.__setattr__(self, "goal_states", goals)
        object.__setattr__(self, "learner", _jsonable(dict(self.learner), "learner"))
        object.__setattr__(self, "data_summary", _jsonable(dict(self.data_summary), "data_summary"))

    # -- queries ----------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def means(self) -> np.ndarray:
        """State means, shape (S, 3), m (ENU)."""
        return np.stack([np.asarray(s.mean, dtype=float) for s in self.states])

    @property
    def var_h(self) -> np.ndarray:
        """Horizontal variances (per axis), shape (S,), m²."""
        return np.array([s.var_h for s in self.states])

    @property
    def var_v(self) -> np.ndarray:
        """Vertical variances, shape (S,), m²."""
        return np.array([s.var_v for s in self.states])

    @property
    def kinds(self) -> tuple[TCPKind, ...]:
        return tuple(s.kind for s in self.states)

    def states_of_kind(self, kind: TCPKind) -> np.ndarray:
        """Indices of the states of one kind."""
        return np.array([i for i, s in enumerate(self.states) if s.kind == kind], dtype=np.int64)

    @property
    def exit_states(self) -> np.ndarray:
        """Indices of the learned exit states (goal states named in ``learner[EXIT_STATES_KEY]``)."""
        rec = self.learner.get(EXIT_STATES_KEY) if isinstance(self.learner, dict) else None
        names = set((rec or {}).get("names", []))
        return np.array([i for i in (self.goal_states or ()) if self.states[i].name in names], dtype=np.int64)

    def successors(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """A(s_i): indices j with P[i, j] > 0 and their probabilities p(next = j | now = i)."""
        if not 0 <= i < self.n_states:
            raise ValueError(f"state index {i} outside 0..{self.n_states - 1}")
        a, b = self.transitions.indptr[i], self.transitions.indptr[i + 1]
        return self.transitions.indices[a:b].astype(np.int64), self.transitions.data[a:b].copy()

    @property
    def branching_factor(self) -> float:
        """Mean number of actions per state, mean |A(s)| = nnz(P) / S (thesis §4.1.1)."""
        return self.transitions.nnz / self.n_states

    def state_index(self, name: str) -> int:
        """Index of the state called ``name`` (e.g. ``"threshold_27"``)."""
        for s in self.states:
            if s.name == name:
                return s.index
        raise KeyError(f"no state named {name!r}")

    def __repr__(self) -> str:
        counts = {k.value: int(sum(s.kind == k for s in self.states)) for k in TCPKind}
        return (f"NavigationModel(airport={self.airport!r}, n_states={self.n_states}, "
                f"kinds={counts}, branching_factor={self.branching_factor:.2f})")

    # -- file I/O ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The file payload (without the checksum)."""
        def csr(m):
            return {"layout": "csr", "shape": list(m.shape), "indptr": m.indptr.tolist(),
                    "indices": m.indices.tolist(), "data": m.data.tolist()}
        return {
            "format": NAVIGATION_MODEL_FORMAT,
            "version": NAVIGATION_MODEL_VERSION,
            "airport": self.airport,
            "n_states": self.n_states,
            "states": [{"index": s.index, "kind": s.kind.value, "name": s.name,
                        "mean_enu_m": [float(v) for v in s.mean], "var_h_m2": float(s.var_h),
                        "var_v_m2": float(s.var_v)} for s in self.states],
            "goal_states": list(self.goal_states or ()),
            "initial": self.initial.tolist(),
            "transitions": csr(self.transitions),
            "observation": csr(self.observation),
            "learner": self.learner,
            "data_summary": self.data_summary,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "NavigationModel":
        """Build from a parsed file payload (format and version checked; checksum not)."""
        if not isinstance(d, dict):
            raise ValueError("navigation model file must hold a JSON object")
        fmt, ver = d.get("format"), d.get("version")
        if fmt != NAVIGATION_MODEL_FORMAT:
            raise ValueError(f"not a navigation model file: format {fmt!r}, expected "
                             f"{NAVIGATION_MODEL_FORMAT!r}")
        if ver != NAVIGATION_MODEL_VERSION:
            raise ValueError(f"navigation model file version {ver!r} is not supported (this "
                             f"library reads version {NAVIGATION_MODEL_VERSION})")
        try:
            S = int(d["n_states"])
            states = [NavigationState(int(s["index"]), TCPKind(s["kind"]),
                                      np.array(s["mean_enu_m"], dtype=float), float(s["var_h_m2"]),
                                      float(s["var_v_m2"]), str(s.get("name", "")))
                      for s in d["states"]]
            if len(states) != S:
                raise ValueError(f"n_states is {S} but {len(states)} states are listed")

            def csr(m, name):
                if m.get("layout") != "csr" or list(m["shape"]) != [S, S]:
                    raise ValueError(f"{name} must be a csr matrix of shape [{S}, {S}]")
                indptr = np.array(m["indptr"], dtype=np.int64)
                indices = np.array(m["indices"], dtype=np.int64)
                data = np.array(m["data"], dtype=float)
                if (indptr.shape != (S + 1,) or indptr[0] != 0 or np.any(np.diff(indptr) < 0)
                        or indptr[-1] != data.size or indices.shape != data.shape
                        or (indices.size and (indices.min() < 0 or indices.max() >= S))):
                    raise ValueError(f"{name}: inconsistent csr arrays")
                return sp.csr_array((data, indices, indptr), shape=(S, S))

            return cls(states=tuple(states), transitions=csr(d["transitions"], "transitions"),
                       initial=np.array(d["initial"], dtype=float),
                       observation=csr(d["observation"], "observation"), airport=d["airport"],
                       goal_states=d["goal_states"], learner=d.get("learner", {}),
                       data_summary=d.get("data_summary", {}))
        except (KeyError, TypeError, IndexError) as e:
            raise ValueError(f"damaged navigation model file: missing or malformed field ({e!r})") from e

    def save(self, path) -> Path:
        """Write the model file (see module docstring). Returns the path."""
        payload = self.to_dict()
        digest = hashlib.sha256(_canonical(payload)).hexdigest()
        path = Path(path)
        text = json.dumps({**payload, "sha256": digest}, indent=1, allow_nan=False,
                          ensure_ascii=False)
        return write_text_atomic(path, text + "\n")

    @classmethod
    def load(cls, path) -> "NavigationModel":
        """Read a model file written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is not valid JSON (damaged or truncated), is of another format or
            version, fails its checksum, or holds an inconsistent model.
        """
        path = Path(path)
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: damaged or truncated navigation model file ({e})") from e
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: damaged navigation model file (not a JSON object)")
        digest = raw.pop("sha256", None)
        model = cls.from_dict(raw)  # format/version errors first: they explain the most
        if digest is None:
            raise ValueError(f"{path}: damaged navigation model file (no sha256 checksum)")
        if hashlib.sha256(_canonical(raw)).hexdigest() != digest:
            raise ValueError(f"{path}: damaged navigation model file (sha256 checksum mismatch)")
        return model
