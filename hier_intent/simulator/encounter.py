"""Random maneuvering flights from the MIT Lincoln Laboratory uncorrelated encounter model.

Thesis appendix A.4 (docs/thesis.md §7): randomly maneuvering (non-complying) trajectories are drawn
from the Lincoln Laboratory uncorrelated encounter model, a dynamic Bayesian network (DBN) of
VFR airspeed, acceleration, vertical rate and turn rate; the initial state is limited to
low-altitude class E/G airspace and rejection sampling keeps the table A.1 limits.

Three layers:

1. :func:`parse_encounter_model` / :func:`load_encounter_model` read the ASCII parameter files
   shipped in ``hier_intent/data/encounter_model/`` (sections ``labels_initial``, ``G_initial``,
   ``r_initial``, ``N_initial``, ``labels_transition``, ``G_transition``, ``r_transition``,
   ``N_transition``, ``boundaries``, ``resample_rates``). Each variable's counts form a table
   ``N[value, column]`` of shape (r_i, q_i), q_i = ∏ r_parents, stored column-major; the column
   of a parent configuration (x_p1, …, x_pm) (parents in increasing variable index, as listed
   in G, 0-based values) is j = Σ_k x_pk ∏_{l<k} r_pl (first parent fastest, the reference
   ``asub2ind``). The uniform Dirichlet prior α = 1 of the reference ``em_sample`` is added
   before normalising: θ_ij = (N_ij + α) / Σ_i (N_ij + α).
2. :func:`sample_dbn` draws the initial network in ancestral order under evidence (the
   E/G low-altitude conditioning of :func:`low_altitude_eg_evidence`), then steps the
   transition network once per second (the reference ``dbn_sample``). Discrete bins become
   numbers uniformly inside their ``boundaries`` bin, except the bin straddling zero of a rate,
   which gives exactly 0 (the reference ``zero_bins``: "minor heading changes treated as no
   heading change"). A rate keeps its number while its bin is unchanged, and is redrawn
   inside the same bin with probability ``resample_rates`` per second (the reference
   ``resample_events``); a new bin always gives a new number.
3. :func:`sample_random_trajectories` turns the rate sequences into Dubins-airplane flights
   near an airport (:func:`hier_intent.dynamics.step`) with rejection of samples that break
   the limits, and returns :class:`TrueTrajectory` records.

Low-altitude class E/G conditioning (reference README "Common Categorical Variables" and the
``UncorEncounterModel`` layer definitions):

* airspace class A: bin 3 (the documented value 4, "Other (class A, E, G, F)"; below
  18,000 ft MSL over the US there is no class A or F, so this is class E/G);
* altitude layer L: every layer whose top is at most 3,000 ft AGL. The 2008 RADES model
  (``uncor_1200code_v1``) has layers 500–1200, 1200–3000, 3000–5000, 5000–18000 ft AGL
  (:data:`RADES_ALTITUDE_LAYERS_FT`; its file marks L as ``*``) → bins {0, 1}; the OpenSky
  v1.2 models carry their edges 50, 500, 1200, 3000, 5000 ft AGL in the file → bins {0, 1, 2};
* geographic domain G (v1.2 models only): bin 0 (value 1, "Mainland USA and Alaska").

All conditioned variables precede every other variable in the ancestral order and have only
conditioned parents, so clamping them and renormalising p(L | G, A) over the allowed layers is
exact conditioning; :func:`sample_initial` refuses evidence for which this does not hold.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources

import numpy as np

from ..airports import Airport
from ..dynamics import DubinsState, step
from ..model import AircraftLimits, Behavior
from ..units import DEG, FPM, FT, KT
from .trajectory import TrueTrajectory

logger = logging.getLogger(__name__)

__all__ = [
    "BayesNet",
    "EncounterModel",
    "DBNSample",
    "ENCOUNTER_MODEL_NAMES",
    "RADES_ALTITUDE_LAYERS_FT",
    "AIRSPACE_CLASS_OTHER",
    "GEOGRAPHIC_DOMAIN_MAINLAND_US",
    "parse_encounter_model",
    "load_encounter_model",
    "low_altitude_eg_evidence",
    "sample_initial",
    "sample_dbn",
    "dediscretize",
    "initial_joint",
    "rate_marginals_over_time",
    "command_violations",
    "sample_random_trajectories",
]

#: Model files shipped in ``hier_intent/data/encounter_model/``.
ENCOUNTER_MODEL_NAMES = ("uncor_1200code_v1", "uncor_1200only_fwse_v1p2")

#: Altitude-layer edges (ft AGL) of the 2008 RADES-based 1200-code model, whose file gives no
#: numeric boundaries for L (reference ``UncorEncounterModel``, case ``traditional-rades``).
RADES_ALTITUDE_LAYERS_FT = np.array([500.0, 1200.0, 3000.0, 5000.0, 18000.0])

#: 0-based bin of the airspace class "Other (class A, E, G, F)" (documented value 4).
AIRSPACE_CLASS_OTHER = 3
#: 0-based bin of the geographic domain "Mainland USA and Alaska" (documented value 1).
GEOGRAPHIC_DOMAIN_MAINLAND_US = 0

SECTIONS = ("labels_initial", "G_initial", "r_initial", "N_initial", "labels_transition",
            "G_transition", "r_transition", "N_transition", "boundaries", "resample_rates")

# Canonical names of the variables the simulator uses (labels as written in the files).
_LABEL_G, _LABEL_A, _LABEL_L, _LABEL_V = "G", "A", "L", "v"
_RATE_LABELS = (r"\dot v", r"\dot h", r"\dot \psi")  # kt/s, ft/min, deg/s


# ---------------------------------------------------------------------------------------------
# Parser
# ---------------------------------------------------------------------------------------------


def _topological_order(G: np.ndarray, nodes) -> list[int]:
    """Kahn's algorithm on ``G[parent, child]`` restricted to ``nodes`` (lowest index first)."""
    nodes = list(nodes)
    sub = set(nodes)
    indeg = {i: int(sum(G[p, i] for p in sub)) for i in nodes}
    order, ready = [], sorted(i for i in nodes if indeg[i] == 0)
    while ready:
        i = ready.pop(0)
        order.append(i)
        for c in sorted(nodes):
            if G[i, c]:
                indeg[c] -= 1
                if indeg[c] == 0:
                    ready.append(c)
                    ready.sort()
    if len(order) != len(nodes):
        raise ValueError("encounter model graph has a cycle")
    return order


@dataclass(frozen=True)
class BayesNet:
    """One discrete Bayesian network of the encounter model.

    Attributes
    ----------
    labels : tuple of str, length n
        Variable names as written in the file (quotes removed).
    G : ndarray of bool, shape (n, n)
        Adjacency, ``G[parent, child]``.
    r : ndarray of int, shape (n,)
        Number of values (bins) of each variable.
    counts : tuple of (ndarray or None), length n
        Sufficient statistics N_i, shape (r_i, q_i), for each variable that has a table
        (every variable of the initial network; the t+1 variables of the transition network).
    prior : float
        Uniform Dirichlet pseudo-count α added to every count.
    parents : tuple of ndarray of int
        Parent indices of each variable, increasing (the order of the rows of G).
    strides : tuple of ndarray of int
        Column-index strides of the parents: j = Σ_k x_pk strides_k, strides_k = ∏_{l<k} r_pl.
    order : tuple of int
        Ancestral (topological) order of the variables that have tables.
    """

    labels: tuple[str, ...]
    G: np.ndarray
    r: np.ndarray
    counts: tuple
    prior: float
    parents: tuple = field(init=False)
    strides: tuple = field(init=False)
    order: tuple = field(init=False)
    probabilities: tuple = field(init=False, repr=False)

    def __post_init__(self):
        n = len(self.labels)
        parents, strides, probs = [], [], []
        for i in range(n):
            p = np.flatnonzero(self.G[:, i])
            s = np.concatenate([[1], np.cumprod(self.r[p])[:-1]]).astype(np.int64) if p.size else \
                np.zeros(0, np.int64)
            parents.append(p)
            strides.append(s)
            N = self.counts[i]
            if N is None:
                probs.append(None)
                continue
            a = N + self.prior  # θ_ij ∝ N_ij + α (Dirichlet posterior mean)
            tot = a.sum(axis=0, keepdims=True)
            if np.any(tot <= 0):
                raise ValueError(f"variable {self.labels[i]!r} has a parent configuration with no "
                                 f"counts and prior {self.prior}: its distribution is undefined")
            probs.append(a / tot)
        object.__setattr__(self, "parents", tuple(parents))
        object.__setattr__(self, "strides", tuple(strides))
        object.__setattr__(self, "probabilities", tuple(probs))
        object.__setattr__(self, "order", tuple(_topological_order(
            self.G, [i for i in range(n) if self.counts[i] is not None])))

    @property
    def n(self) -> int:
        return len(self.labels)

    def index(self, label: str) -> int:
        """Index of the variable called ``label``."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise KeyError(f"no variable {label!r}; variables: {list(self.labels)}") from None

    def cpt(self, i: int) -> np.ndarray:
        """θ_i, shape (r_i, q_i): p(x_i = value | parent configuration column); columns sum to 1."""
        P = self.probabilities[i]
        if P is None:
            raise ValueError(f"variable {self.labels[i]!r} has no table in this network")
        return P

    def column(self, i: int, x: np.ndarray) -> np.ndarray:
        """Parent-configuration columns j (shape (m,)) of variable i for 0-based values x (m, n)."""
        p = self.parents[i]
        if p.size == 0:
            return np.zeros(x.shape[0], np.int64)
        return x[:, p].astype(np.int64) @ self.strides[i]


@dataclass(frozen=True)
class EncounterModel:
    """A parsed uncorrelated encounter model (initial + transition networks).

    Attributes
    ----------
    name : str
    initial : BayesNet
        Initial network, n_0 variables.
    transition : BayesNet
        Transition network; its first n_0 variables are the initial ones at time t (static
        ones keep their initial value), followed by the rates at t+1.
    boundaries : tuple of (ndarray or None), length n_0
        Bin edges (r_i + 1 numbers) of each initial variable, ``None`` for ``*`` (discrete).
    resample_rates : ndarray, shape (n_0,)
        Per-second probability of redrawing a number inside an unchanged bin.
    temporal_map : ndarray of int, shape (k, 2)
        Pairs (index of x(t), index of x(t+1)) in the transition network.
    zero_bins : tuple of (int or None)
        Bin of each initial variable that maps to exactly 0 (edges straddling zero), else None.
    """

    name: str
    initial: BayesNet
    transition: BayesNet
    boundaries: tuple
    resample_rates: np.ndarray
    temporal_map: np.ndarray
    zero_bins: tuple

    @property
    def labels(self) -> tuple[str, ...]:
        return self.initial.labels

    def index(self, label: str) -> int:
        """Index of an initial-network variable."""
        return self.initial.index(label)

    @property
    def rate_indices(self) -> tuple[int, int, int]:
        """Initial-network indices of (v̇, ḣ, ψ̇)."""
        return tuple(self.index(lab) for lab in _RATE_LABELS)

    def layer_edges_ft(self) -> np.ndarray:
        """Altitude-layer edges (ft AGL), from the file or :data:`RADES_ALTITUDE_LAYERS_FT`."""
        b = self.boundaries[self.index(_LABEL_L)]
        if b is not None:
            return b
        if self.initial.r[self.index(_LABEL_L)] != len(RADES_ALTITUDE_LAYERS_FT) - 1:
            raise ValueError(f"model {self.name}: L has no boundaries and is not the 4-layer RADES model")
        return RADES_ALTITUDE_LAYERS_FT


def _split_sections(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    current = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            current = line[1:].strip()
            if current in out:
                raise ValueError(f"encounter model file: section {current!r} appears twice")
            out[current] = []
            continue
        if current is None:
            raise ValueError("encounter model file: data before the first '# section' header")
        out[current].append(line)
    got = list(out)
    if got != list(SECTIONS):
        missing = [s for s in SECTIONS if s not in out]
        raise ValueError(f"encounter model file: sections {got} (missing {missing}); expected the "
                         f"order {list(SECTIONS)}")
    return out


def _numbers(lines: list[str], what: str) -> np.ndarray:
    try:
        return np.array(" ".join(lines).split(), dtype=float)
    except ValueError as e:
        raise ValueError(f"encounter model file: non-numeric entry in {what}: {e}") from None


def _labels(lines: list[str], what: str) -> tuple[str, ...]:
    if len(lines) != 1:
        raise ValueError(f"encounter model file: {what} must be one line, got {len(lines)}")
    labs = tuple(s.strip().strip('"') for s in lines[0].split(","))
    labs = tuple(s for s in labs if s)
    if not labs or len(set(labs)) != len(labs):
        raise ValueError(f"encounter model file: {what} must hold distinct names, got {labs}")
    return labs


def _adjacency(lines: list[str], n: int, what: str) -> np.ndarray:
    if len(lines) != n:
        raise ValueError(f"encounter model file: {what} has {len(lines)} rows, expected {n}")
    rows = [_numbers([ln], what) for ln in lines]
    if any(len(r) != n for r in rows):
        raise ValueError(f"encounter model file: {what} rows must have {n} entries")
    G = np.array(rows)
    if not np.all((G == 0) | (G == 1)):
        raise ValueError(f"encounter model file: {what} must be 0/1")
    if np.any(np.diag(G)):
        raise ValueError(f"encounter model file: {what} has a self-loop")
    return G.astype(bool)


def _cardinalities(lines: list[str], n: int, what: str) -> np.ndarray:
    r = _numbers(lines, what)
    if len(r) != n or np.any(r < 1) or np.any(r != np.round(r)):
        raise ValueError(f"encounter model file: {what} must hold {n} positive integers, got {r.tolist()}")
    return r.astype(np.int64)


def _count_tables(lines: list[str], G, r, variables, n, what: str) -> tuple:
    x = _numbers(lines, what)
    dims = {i: (int(r[i]), int(np.prod(r[np.flatnonzero(G[:, i])]))) for i in variables}
    need = sum(a * b for a, b in dims.values())
    if x.size != need:
        raise ValueError(f"encounter model file: {what} holds {x.size} numbers, the network needs "
                         f"{need} (Σ_i r_i ∏ r_parents); file malformed or truncated")
    if not np.all(np.isfinite(x)) or np.any(x < 0):
        raise ValueError(f"encounter model file: {what} must hold finite non-negative counts")
    tables, k = [None] * n, 0
    for i in variables:
        a, b = dims[i]
        tables[i] = x[k:k + a * b].reshape((a, b), order="F")  # column-major, as MATLAB
        k += a * b
    return tuple(tables)


def parse_encounter_model(text: str, name: str = "", dirichlet_prior: float = 1.0) -> EncounterModel:
    """Parse the ASCII parameter file of an uncorrelated encounter model.

    Parameters
    ----------
    text : str
        File contents (sections in the order of :data:`SECTIONS`, each headed ``# name``).
    name : str
        Name to record.
    dirichlet_prior : float
        Uniform Dirichlet pseudo-count α added to every count before normalising (1, as the
        reference ``em_sample``; 0 gives the maximum-likelihood tables and fails on
        parent configurations never observed).

    Returns
    -------
    EncounterModel

    Raises
    ------
    ValueError
        On a missing or misordered section, a malformed matrix, a count table whose size is not
        Σ_i r_i ∏ r_parents (a truncated file), inconsistent labels, boundaries or rates.
    """
    if not np.isfinite(dirichlet_prior) or dirichlet_prior < 0:
        raise ValueError(f"dirichlet_prior must be finite and >= 0, got {dirichlet_prior}")
    sec = _split_sections(text)
    lab0 = _labels(sec["labels_initial"], "labels_initial")
    n0 = len(lab0)
    G0 = _adjacency(sec["G_initial"], n0, "G_initial")
    r0 = _cardinalities(sec["r_initial"], n0, "r_initial")
    N0 = _count_tables(sec["N_initial"], G0, r0, range(n0), n0, "N_initial")
    lab1 = _labels(sec["labels_transition"], "labels_transition")
    n1 = len(lab1)
    G1 = _adjacency(sec["G_transition"], n1, "G_transition")
    r1 = _cardinalities(sec["r_transition"], n1, "r_transition")
    # The first n0 transition variables are the initial ones at time t (reference em_read).
    if n1 <= n0 or [re.sub(r"\(t\)$", "", s).strip() for s in lab1[:n0]] != list(lab0):
        raise ValueError(f"encounter model file: labels_transition {lab1} must start with the "
                         f"initial variables {lab0} (rates marked '(t)')")
    if not np.array_equal(r1[:n0], r0):
        raise ValueError("encounter model file: r_transition must repeat r_initial for the first variables")
    tmap = []
    for i, lab in enumerate(lab1[:n0]):
        if lab.endswith("(t)"):
            nxt = lab[:-3] + "(t+1)"
            if nxt not in lab1:
                raise ValueError(f"encounter model file: {lab!r} has no {nxt!r} in labels_transition")
            j = lab1.index(nxt)
            if r1[j] != r1[i]:
                raise ValueError(f"encounter model file: {lab!r} and {nxt!r} have different bin counts")
            tmap.append((i, j))
    tmap = np.array(tmap, dtype=np.int64).reshape(-1, 2)
    if sorted(tmap[:, 1].tolist()) != list(range(n0, n1)):
        raise ValueError("encounter model file: every transition variable after the initial ones "
                         "must be a '(t+1)' copy of a '(t)' variable")
    if np.any(G1[:, :n0]):
        raise ValueError("encounter model file: G_transition must not have arcs into time-t variables")
    N1 = _count_tables(sec["N_transition"], G1, r1, range(n0, n1), n1, "N_transition")
    if len(sec["boundaries"]) != n0:
        raise ValueError(f"encounter model file: boundaries has {len(sec['boundaries'])} lines, expected {n0}")
    bounds, zeros = [], []
    for i, line in enumerate(sec["boundaries"]):
        if line == "*":
            bounds.append(None)
            zeros.append(None)
            continue
        b = _numbers([line], "boundaries")
        if len(b) != r0[i] + 1 or np.any(np.diff(b) <= 0):
            raise ValueError(f"encounter model file: boundaries of {lab0[i]!r} must be {r0[i] + 1} "
                             f"increasing edges, got {b.tolist()}")
        bounds.append(b)
        # Reference em_read extract_zero_bins: the bin with edges b_k < 0 < b_{k+1}.
        z = [k for k in range(len(b) - 1) if b[k] < 0 < b[k + 1]] if len(b) > 2 else []
        zeros.append(z[-1] if z else None)
    rates = _numbers(sec["resample_rates"], "resample_rates")
    if len(rates) != n0 or np.any(rates < 0) or np.any(rates > 1):
        raise ValueError(f"encounter model file: resample_rates must hold {n0} probabilities, got {rates.tolist()}")
    model = EncounterModel(
        name=name,
        initial=BayesNet(lab0, G0, r0, N0, float(dirichlet_prior)),
        transition=BayesNet(lab1, G1, r1, N1, float(dirichlet_prior)),
        boundaries=tuple(bounds),
        resample_rates=rates,
        temporal_map=tmap,
        zero_bins=tuple(zeros),
    )
    for lab in (_LABEL_A, _LABEL_L, _LABEL_V) + _RATE_LABELS:
        if lab not in lab0:
            raise ValueError(f"encounter model file: no variable {lab!r} in labels_initial {lab0}")
    for lab in (_LABEL_V,) + _RATE_LABELS:
        if model.boundaries[model.index(lab)] is None:
            raise ValueError(f"encounter model file: {lab!r} needs numeric boundaries")
    return model


@lru_cache(maxsize=None)
def load_encounter_model(name: str = "uncor_1200only_fwse_v1p2", dirichlet_prior: float = 1.0) -> EncounterModel:
    """Load a model shipped in ``hier_intent/data/encounter_model/`` (see :data:`ENCOUNTER_MODEL_NAMES`).

    Raises
    ------
    KeyError
        If ``name`` is not a shipped model.
    """
    if name not in ENCOUNTER_MODEL_NAMES:
        raise KeyError(f"unknown encounter model {name!r}; shipped models: {list(ENCOUNTER_MODEL_NAMES)}")
    text = resources.files("hier_intent").joinpath(f"data/encounter_model/{name}.txt").read_text()
    return parse_encounter_model(text, name=name, dirichlet_prior=dirichlet_prior)


# ---------------------------------------------------------------------------------------------
# DBN sampling
# ---------------------------------------------------------------------------------------------


def low_altitude_eg_evidence(model: EncounterModel, max_layer_top_ft: float = 3000.0) -> dict[str, tuple[int, ...]]:
    """Evidence restricting the initial state to low-altitude class E/G airspace (thesis A.4).

    Parameters
    ----------
    model : EncounterModel
    max_layer_top_ft : float, ft AGL
        Keep the altitude layers whose top is at most this (default 3,000 ft AGL: 2008 model
        bins {0, 1} = 500–3000 ft; v1.2 models bins {0, 1, 2} = 50–3000 ft).

    Returns
    -------
    dict label → allowed 0-based bins
        ``{"A": (3,), "L": (...), "G": (0,)}`` (G only when the model has it).
    """
    edges = model.layer_edges_ft()
    layers = tuple(int(k) for k in np.flatnonzero(edges[1:] <= max_layer_top_ft + 1e-9))
    if not layers:
        raise ValueError(f"model {model.name}: no altitude layer tops at or below {max_layer_top_ft} ft")
    ev = {_LABEL_A: (AIRSPACE_CLASS_OTHER,), _LABEL_L: layers}
    if _LABEL_G in model.labels:
        ev = {_LABEL_G: (GEOGRAPHIC_DOMAIN_MAINLAND_US,), **ev}
    return ev


def _categorical(P: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per row of the row-stochastic P (m, r) by inverse CDF; returns (m,) int."""
    c = np.cumsum(P, axis=1)
    u = rng.random(P.shape[0])[:, None] * c[:, -1:]
    return np.minimum((c <= u).sum(axis=1), P.shape[1] - 1)


def _check_evidence(net: BayesNet, evidence: dict) -> dict[int, np.ndarray]:
    ev = {}
    for lab, allowed in (evidence or {}).items():
        i = net.index(lab)
        a = np.unique(np.asarray(allowed, dtype=np.int64).ravel())
        if a.size == 0 or a.min() < 0 or a.max() >= net.r[i]:
            raise ValueError(f"evidence on {lab!r}: bins must be in 0..{net.r[i] - 1}, got {allowed}")
        ev[i] = a
    for i in ev:
        if any(p not in ev for p in net.parents[i]):
            raise ValueError(f"evidence on {net.labels[i]!r} needs evidence on all its parents "
                             f"{[net.labels[p] for p in net.parents[i]]} (ancestral conditioning)")
    return ev


def sample_initial(model: EncounterModel, n: int, rng: np.random.Generator, evidence: dict | None = None) -> np.ndarray:
    """Draw n initial states (0-based bins) from the initial network, in ancestral order.

    Parameters
    ----------
    model : EncounterModel
    n : int
    rng : numpy.random.Generator
    evidence : dict label → allowed bins, optional
        Restrict variables to sets of bins; every conditioned variable's parents must be
        conditioned too, which makes renormalising its CPT over the allowed bins exact.

    Returns
    -------
    ndarray of int, shape (n, n_0)
    """
    net = model.initial
    ev = _check_evidence(net, evidence)
    x = np.zeros((n, net.n), dtype=np.int64)
    for i in net.order:
        P = net.cpt(i)[:, net.column(i, x)].T  # (n, r_i)
        if i in ev:
            mask = np.zeros(net.r[i], bool)
            mask[ev[i]] = True
            P = P * mask
            if np.any(P.sum(axis=1) <= 0):
                raise ValueError(f"evidence on {net.labels[i]!r} has zero probability")
        x[:, i] = _categorical(P, rng)
    return x


def dediscretize(bins: np.ndarray, edges: np.ndarray | None, zero_bin: int | None,
                 rng: np.random.Generator) -> np.ndarray:
    """Numbers uniformly inside each bin ``[edges[b], edges[b+1])``; the zero bin gives 0.

    Reference ``dediscretize``. ``edges is None`` returns the bin indices as floats.
    """
    bins = np.asarray(bins, dtype=np.int64)
    if edges is None:
        return bins.astype(float)
    lo, hi = edges[bins], edges[bins + 1]
    x = lo + (hi - lo) * rng.random(bins.shape)
    if zero_bin is not None:
        x = np.where(bins == zero_bin, 0.0, x)
    return x


@dataclass
class DBNSample:
    """Samples of the encounter-model DBN, in the model's units.

    Attributes
    ----------
    initial_bins : ndarray of int, shape (n, n_0)
        0-based bins of every initial variable.
    initial_values : ndarray, shape (n, n_0)
        Numbers of the initial variables (bins as floats where the file gives ``*``).
    rate_bins : ndarray of int, shape (n, T, 3)
        Bins of (v̇, ḣ, ψ̇) at t = 0..T−1 s (t = 0 from the initial network).
    rates : ndarray, shape (n, T, 3)
        Their numbers: v̇ in kt/s, ḣ in ft/min, ψ̇ in deg/s.
    labels : tuple of str
        Initial-network labels.
    """

    initial_bins: np.ndarray
    initial_values: np.ndarray
    rate_bins: np.ndarray
    rates: np.ndarray
    labels: tuple[str, ...]


def sample_dbn(model: EncounterModel, n: int, n_steps: int, rng: np.random.Generator,
               evidence: dict | None = None, zero_bins: bool = True) -> DBNSample:
    """Sample n rate sequences of n_steps seconds from the DBN (reference ``dbn_sample``).

    Initial network in ancestral order (under ``evidence``), then one transition-network
    step per second: x_{t+1} ~ p(· | static variables, rates at t), the static variables (G,
    A, L, v) staying at their initial bins. Bins → numbers by :func:`dediscretize`; a rate
    keeps its number while its bin is unchanged unless redrawn inside the bin with
    probability ``model.resample_rates`` per second (reference ``resample_events``). The
    resample rates of L and v (non-zero in the v1.2 files) are not used: here L and v are
    initial conditions only, as in the reference trajectory generation (``events2controls``
    passes only the rates on).

    Parameters
    ----------
    model : EncounterModel
    n : int
        Number of sequences (vectorised).
    n_steps : int
        T, samples per sequence at 1 s (T ≥ 1).
    rng : numpy.random.Generator
    evidence : dict, optional
        Initial-state evidence (:func:`sample_initial`).
    zero_bins : bool
        Map the bin straddling zero of each rate to exactly 0 (reference); False draws
        uniformly in that bin too.

    Returns
    -------
    DBNSample
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    x0 = sample_initial(model, n, rng, evidence)
    n0 = model.initial.n
    zb = model.zero_bins if zero_bins else (None,) * n0
    values0 = np.stack([dediscretize(x0[:, i], model.boundaries[i], zb[i], rng) for i in range(n0)], axis=1) \
        if n else np.zeros((0, n0))
    ridx = model.rate_indices
    trans = model.transition
    tmap = {int(a): int(b) for a, b in model.temporal_map}  # t index → t+1 index
    if any(i not in tmap for i in ridx):
        raise ValueError(f"model {model.name}: a rate variable has no (t+1) copy")
    nxt_of = {tmap[i]: k for k, i in enumerate(ridx)}  # t+1 index → rate slot
    order = [i for i in trans.order if i in nxt_of]
    rbins = np.zeros((n, n_steps, 3), dtype=np.int64)
    rvals = np.zeros((n, n_steps, 3))
    rbins[:, 0] = x0[:, list(ridx)]
    rvals[:, 0] = values0[:, list(ridx)]
    x = np.zeros((n, trans.n), dtype=np.int64)
    x[:, :n0] = x0
    rates = model.resample_rates[list(ridx)]
    edges = [model.boundaries[i] for i in ridx]
    zbs = [zb[i] for i in ridx]
    for t in range(1, n_steps):
        for i in order:
            P = trans.cpt(i)[:, trans.column(i, x)].T
            x[:, i] = _categorical(P, rng)
        new = x[:, [tmap[i] for i in ridx]]
        for k in range(3):
            redraw = (new[:, k] != rbins[:, t - 1, k]) | (rng.random(n) < rates[k])
            fresh = dediscretize(new[:, k], edges[k], zbs[k], rng)
            rvals[:, t, k] = np.where(redraw, fresh, rvals[:, t - 1, k])
        rbins[:, t] = new
        x[:, list(ridx)] = new  # map back: x(t) ← x(t+1)
    return DBNSample(x0, values0, rbins, rvals, model.labels)


# ---------------------------------------------------------------------------------------------
# Exact distributions (for checking the sampler)
# ---------------------------------------------------------------------------------------------


def initial_joint(model: EncounterModel, evidence: dict | None = None) -> np.ndarray:
    """Exact joint distribution of the initial network under evidence, shape tuple(r).

    p(x) = ∏_i θ_i(x_i | x_parents), restricted to the evidence and renormalised. The joint is
    small (31,360 cells for the 2008 model, 156,800 for the v1.2 models).
    """
    net = model.initial
    ev = _check_evidence(net, evidence)
    shape = tuple(int(r) for r in net.r)
    J = np.ones(shape)
    grids = np.indices(shape).reshape(net.n, -1).T  # every configuration, (∏r, n)
    for i in range(net.n):
        P = net.cpt(i)
        J *= P[grids[:, i], net.column(i, grids)].reshape(shape)
    for i, a in ev.items():
        mask = np.zeros(net.r[i], bool)
        mask[a] = True
        J *= mask.reshape([-1 if k == i else 1 for k in range(net.n)])
    return J / J.sum()


def rate_marginals_over_time(model: EncounterModel, n_steps: int, evidence: dict | None = None) -> np.ndarray:
    """Exact marginal bin probabilities of (v̇, ḣ, ψ̇) at t = 0..n_steps−1 (forward recursion).

    For each configuration s of the static variables (G, A, L, v) with positive probability,
    the rates y = (v̇, ḣ, ψ̇) form a Markov chain with transition matrix
    M_s[y, y'] = ∏_k θ_k(y'_k | s, y, y') (rows sum to 1); π_{t+1}(s, ·) = π_t(s, ·) M_s.

    Returns
    -------
    ndarray, shape (n_steps, 3, max r)
        Row [t, k, :r_k] is p(rate_k(t) = bin); zero-padded.
    """
    net0, net1 = model.initial, model.transition
    n0 = net0.n
    ridx = list(model.rate_indices)
    static = [i for i in range(n0) if i not in ridx]
    tmap = {int(a): int(b) for a, b in model.temporal_map}
    J = np.moveaxis(initial_joint(model, evidence), static + ridx, list(range(n0)))
    rs = [int(net0.r[i]) for i in ridx]
    ny = int(np.prod(rs))
    Js = J.reshape(-1, ny)  # (static configurations, rate configurations)
    s_grid = np.indices([int(net0.r[i]) for i in static]).reshape(len(static), -1).T
    y_grid = np.indices(rs).reshape(3, -1).T
    # Every (y, y') pair: rows of the transition matrix.
    yy = np.concatenate([np.repeat(y_grid, ny, axis=0), np.tile(y_grid, (ny, 1))], axis=1)
    out = np.zeros((n_steps, 3, max(rs)))
    for si in np.flatnonzero(Js.sum(axis=1) > 0):
        xs = np.zeros((yy.shape[0], net1.n), dtype=np.int64)
        xs[:, static] = s_grid[si]
        for k, i in enumerate(ridx):
            xs[:, i] = yy[:, k]
            xs[:, tmap[i]] = yy[:, 3 + k]
        M = np.ones(yy.shape[0])
        for i in ridx:
            j = tmap[i]
            M *= net1.cpt(j)[xs[:, j], net1.column(j, xs)]
        M = M.reshape(ny, ny)
        pi = Js[si]
        for t in range(n_steps):
            m = pi.reshape(rs)
            out[t, 0, :rs[0]] += m.sum(axis=(1, 2))
            out[t, 1, :rs[1]] += m.sum(axis=(0, 2))
            out[t, 2, :rs[2]] += m.sum(axis=(0, 1))
            pi = pi @ M
    return out


# ---------------------------------------------------------------------------------------------
# Random maneuvering flights (thesis appendix A.4)
# ---------------------------------------------------------------------------------------------


def command_violations(v0, accel, vertical_speed, turn_rate, limits: AircraftLimits = AircraftLimits(),
                       lengths=None, dt: float = 1.0) -> np.ndarray:
    """Which commanded sequences break the table A.1 limits (the rejection test of thesis A.4).

    The commanded airspeed is V(t) = V(0) + Σ_{s<t} v̇(s) Δt; a sequence is rejected when, at
    any of its first ``lengths`` samples, V ∉ [v_min, v_max], |v̇| > accel_air,
    ż ∉ [−descent_max, climb_max] or |ψ̇| > turn_rate_max. The rate-of-rate limits (|ψ̈|, |z̈|)
    are not tested: the model's rates are piecewise constant, so every change of bin is a
    step that no sequence could pass; :func:`hier_intent.dynamics.step` enforces them by rate
    limiting while following the commands.

    Parameters
    ----------
    v0 : array_like, shape (m,), m/s
    accel, vertical_speed, turn_rate : array_like, shape (m, T), m/s², m/s, rad/s
    limits : AircraftLimits
    lengths : array_like of int, shape (m,), optional
        Number of samples of each sequence to test (default all T).
    dt : float, s
        Sample period.

    Returns
    -------
    ndarray of bool, shape (m,)
        True where the sequence breaks a limit.
    """
    L = limits
    a = np.asarray(accel, float)
    m, T = a.shape
    v = np.asarray(v0, float)[:, None] + np.concatenate([np.zeros((m, 1)), np.cumsum(a, axis=1)[:, :-1]], axis=1) * dt
    eps = 1e-9
    bad = ((v < L.v_min - eps) | (v > L.v_max + eps) | (np.abs(a) > L.accel_air + eps)
           | (np.asarray(vertical_speed, float) > L.climb_max + eps)
           | (np.asarray(vertical_speed, float) < -L.descent_max - eps)
           | (np.abs(np.asarray(turn_rate, float)) > L.turn_rate_max + eps))
    if lengths is not None:
        bad &= np.arange(T)[None, :] < np.asarray(lengths)[:, None]
    return bad.any(axis=1)


def _simulate(x0: DubinsState, accel, vs_cmd, tr_cmd, wind_e, wind_n, limits, substeps: int):
    """Integrate (m, T) per-second commands with ``substeps`` sub-steps; 1 s records (m, T)."""
    m, T = accel.shape
    dt = 1.0 / substeps
    rec = {f: np.zeros((m, T)) for f in ("east", "north", "alt", "airspeed", "heading", "turn_rate",
                                         "vertical_speed", "v_east", "v_north")}
    s = x0
    for k in range(T):
        ve, vn = s.ground_velocity(wind_e, wind_n)
        for f in ("east", "north", "alt", "airspeed", "heading", "turn_rate", "vertical_speed"):
            rec[f][:, k] = getattr(s, f)
        rec["v_east"][:, k], rec["v_north"][:, k] = ve, vn
        if k + 1 < T:
            # Acceleration v̇(k) acts over [k, k+1); ψ̇, ż are steered toward their values at k+1.
            for _ in range(substeps):
                s = step(s, accel[:, k], tr_cmd[:, k + 1], vs_cmd[:, k + 1], dt, limits, wind_e, wind_n)
    return rec


@dataclass(frozen=True)
class _RandomFlightSetup:
    """What every candidate batch of :func:`sample_random_trajectories` shares."""

    airport: Airport
    limits: AircraftLimits
    model: EncounterModel
    model_name: str
    evidence: dict
    layer_edges: np.ndarray  # m
    floor_m: float           # floor of the allowed altitude layers (m)
    lo: float                # candidate durations (s)
    hi: float
    min_duration_s: float
    wind_speed_max_mps: float
    substeps: int

    @property
    def iv(self) -> int:
        return self.model.index(_LABEL_V)

    @property
    def iL(self) -> int:
        return self.model.index(_LABEL_L)


@dataclass
class _CandidateBatch:
    """m candidate rate sequences: durations D (m,), the DBN sample and the commands in SI."""

    D: np.ndarray
    sample: DBNSample
    v0: np.ndarray    # (m,) m/s
    acc: np.ndarray   # (m, T) m/s²
    vs: np.ndarray    # (m, T) m/s
    tr: np.ndarray    # (m, T) rad/s


def _random_setup(airport: Airport, limits: AircraftLimits, duration_s, model_name: str, min_duration_s: float,
                  wind_speed_max_mps: float, max_layer_top_ft: float, substeps: int, n: int) -> _RandomFlightSetup:
    """Check the arguments; load the encounter model and its low-altitude class E/G conditioning."""
    lo, hi = float(duration_s[0]), float(duration_s[1])
    if not (1.0 <= lo <= hi):
        raise ValueError(f"duration_s must satisfy 1 <= low <= high, got {duration_s}")
    if not (0.0 < min_duration_s <= hi):
        raise ValueError(f"min_duration_s must be in (0, {hi}], got {min_duration_s}")
    if n < 0 or substeps < 1:
        raise ValueError(f"need n >= 0 and substeps >= 1, got n={n}, substeps={substeps}")
    model = load_encounter_model(model_name)
    evidence = low_altitude_eg_evidence(model, max_layer_top_ft)
    layer_edges = model.layer_edges_ft() * FT
    floor_m = float(layer_edges[min(evidence[_LABEL_L])])
    return _RandomFlightSetup(airport=airport, limits=limits, model=model, model_name=model_name, evidence=evidence,
                              layer_edges=layer_edges, floor_m=floor_m, lo=lo, hi=hi, min_duration_s=min_duration_s,
                              wind_speed_max_mps=wind_speed_max_mps, substeps=substeps)


def _candidate_batch(su: _RandomFlightSetup, m: int, rng: np.random.Generator) -> _CandidateBatch:
    """Steps 1: m durations D ~ U[duration_s] and rate sequences from the encounter model."""
    D = rng.integers(int(np.ceil(su.lo)), int(np.floor(su.hi)) + 1, size=m)
    S = sample_dbn(su.model, m, int(D.max()), rng, su.evidence)
    return _CandidateBatch(D=D, sample=S, v0=S.initial_values[:, su.iv] * KT,
                           acc=S.rates[..., 0] * KT,   # kt/s → m/s²
                           vs=S.rates[..., 1] * FPM,   # ft/min → m/s
                           tr=S.rates[..., 2] * DEG)   # deg/s → rad/s


def _fly_candidates(su: _RandomFlightSetup, cb: _CandidateBatch, idx: np.ndarray, rng: np.random.Generator):
    """Steps 3–4 for the candidates ``idx``: start states, winds, Dubins integration.

    Returns the 1-s records (:func:`_simulate`, (k, T_k) each) and the winds (k,) east, north (m/s).
    """
    k = idx.size
    Tk = int(cb.D[idx].max())
    R = su.airport.airspace_radius_m
    rad = R * np.sqrt(rng.random(k))     # uniform over the disc
    bearing = rng.uniform(0.0, 2.0 * np.pi, k)
    alt0 = dediscretize(cb.sample.initial_bins[idx, su.iL], su.layer_edges, None, rng)
    hdg = rng.uniform(0.0, 2.0 * np.pi, k)
    wspd = su.wind_speed_max_mps * rng.random(k)
    wdir = rng.uniform(0.0, 2.0 * np.pi, k)
    we, wn = wspd * np.sin(wdir), wspd * np.cos(wdir)
    x0 = DubinsState.create(rad * np.sin(bearing), rad * np.cos(bearing), alt0, cb.v0[idx], hdg,
                            cb.tr[idx, 0], cb.vs[idx, 0])
    rec = _simulate(x0, cb.acc[idx, :Tk], cb.vs[idx, :Tk], cb.tr[idx, :Tk], we, wn, su.limits, su.substeps)
    return rec, we, wn


def _accepted_flight(su: _RandomFlightSetup, rec: dict, j: int, Dj: int, wind: tuple[float, float], layer_bin: int,
                     flight_id: str, st: dict) -> TrueTrajectory | None:
    """Step 5 for record j: None if it goes below the floor or stays too short in the airspace (counted in ``st``)."""
    alt = rec["alt"][j, :Dj]
    if np.any(alt < su.floor_m - 1e-6):
        st["rejected_ground"] += 1
        return None
    inside = su.airport.inside_airspace(rec["east"][j, :Dj], rec["north"][j, :Dj], alt)
    K = Dj if inside.all() else int(np.argmin(inside))
    if K < su.min_duration_s:
        st["rejected_short"] += 1
        return None
    st["truncated"] += int(K < Dj)
    return TrueTrajectory(
        flight_id=flight_id,
        t=np.arange(K, dtype=float),
        east=rec["east"][j, :K].copy(), north=rec["north"][j, :K].copy(),
        alt=rec["alt"][j, :K].copy(),
        v_east=rec["v_east"][j, :K].copy(), v_north=rec["v_north"][j, :K].copy(),
        v_up=rec["vertical_speed"][j, :K].copy(), airspeed=rec["airspeed"][j, :K].copy(),
        heading=rec["heading"][j, :K].copy(), turn_rate=rec["turn_rate"][j, :K].copy(),
        on_ground=np.zeros(K, dtype=bool),
        behavior=Behavior.NON_COMPLYING, goal=None, operation="random", runway=None,
        wind=wind,
        extra={"encounter_model": su.model_name,
               "altitude_layer_bin": layer_bin,
               "truncated_at_airspace_exit": bool(K < Dj)},
    )


def _batch_size(need: int, acc_rate: float, left: int) -> int:
    """Candidates for the next batch: 1.5 × need / acceptance rate, in [32, 4000], at most ``left``."""
    m = int(np.clip(np.ceil(1.5 * need / max(acc_rate, 1e-3)), 32, 4000))
    return min(m, left)


def _run_batch(su: _RandomFlightSetup, m: int, need: int, first_id: int, rng: np.random.Generator,
               st: dict) -> list[TrueTrajectory]:
    """One batch of m candidates (steps 1–5): at most ``need`` accepted flights, ids from ``rnd-{first_id}``."""
    cb = _candidate_batch(su, m, rng)
    ok = ~command_violations(cb.v0, cb.acc, cb.vs, cb.tr, su.limits, lengths=cb.D)  # step 2
    st["rejected_commands"] += int((~ok).sum())
    idx = np.flatnonzero(ok)
    accepted: list[TrueTrajectory] = []
    if not idx.size:
        return accepted
    rec, we, wn = _fly_candidates(su, cb, idx, rng)
    for j in range(idx.size):
        if len(accepted) >= need:
            break
        tr = _accepted_flight(su, rec, j, int(cb.D[idx[j]]), (float(we[j]), float(wn[j])),
                              int(cb.sample.initial_bins[idx[j], su.iL]), f"rnd-{first_id + len(accepted):04d}", st)
        if tr is not None:
            accepted.append(tr)
    return accepted


def sample_random_trajectories(airport: Airport, n: int, rng: np.random.Generator,
                               limits: AircraftLimits = AircraftLimits(),
                               duration_s: tuple[float, float] = (300.0, 900.0),
                               progress: bool = False,
                               model_name: str = "uncor_1200only_fwse_v1p2",
                               min_duration_s: float = 180.0,
                               wind_speed_max_mps: float = 15.0 * KT,
                               max_layer_top_ft: float = 3000.0,
                               substeps: int = 10,
                               max_candidates: int | None = None,
                               stats: dict | None = None) -> list[TrueTrajectory]:
    """Randomly maneuvering (non-complying) flights near an airport (thesis appendix A.4).

    Each candidate flight:

    1. a duration D ~ U[duration_s] (integer seconds; default 300–900 s, the length of an
       airport-operations flight of a few minutes) and a rate sequence of D seconds from the
       encounter model (:func:`sample_dbn`), initial state conditioned on low-altitude class
       E/G airspace (:func:`low_altitude_eg_evidence`);
    2. **rejection on the commanded sequence** (:func:`command_violations`): V(0) from the
       model, V(t) integrated from v̇, ż and ψ̇ must keep the table A.1 limits for all D
       seconds, else the candidate is discarded (no clipping);
    3. start state: position uniform over the airspace disc, heading uniform, altitude uniform
       inside the sampled altitude layer (ft AGL, taken as above the field), rates from the
       model; a constant wind per flight, direction uniform, speed U[0, wind_speed_max_mps];
    4. Dubins integration (:func:`hier_intent.dynamics.step`, batched over flights,
       ``substeps`` sub-steps per second, records every 1 s), v̇(k) held over [k, k+1), ψ̇ and
       ż steered toward their values at k+1 under the |ψ̈|, |z̈| limits;
    5. **ground**: a flight that descends below the floor of the allowed layers (50 ft AGL for
       the v1.2 model, 500 ft for the 2008 model, the reference ``track`` altitude rejection)
       is rejected; **airspace**: a flight is truncated before its first record outside the
       airspace cylinder (radius or ceiling) and rejected if fewer than ``min_duration_s``
       seconds remain.

    Accepted flights therefore follow the encounter model conditioned on the limits and on
    staying in the airspace for ``min_duration_s`` (rejection favours calm, shorter flights).

    Parameters
    ----------
    airport : Airport
    n : int
        Number of flights.
    rng : numpy.random.Generator
    limits : AircraftLimits
    duration_s : (float, float), s
        Range of the candidate durations.
    progress : bool
        Show a tqdm progress bar.
    model_name : str
        One of :data:`ENCOUNTER_MODEL_NAMES`.
    min_duration_s : float, s
        Shortest flight kept after truncation at the airspace boundary.
    wind_speed_max_mps : float, m/s
    max_layer_top_ft : float, ft AGL
        Low-altitude conditioning (:func:`low_altitude_eg_evidence`).
    substeps : int
        Integration sub-steps per 1 s record.
    max_candidates : int, optional
        Give up (RuntimeError) after this many candidates (default 2000 n + 20000).
    stats : dict, optional
        Filled with counts of candidates and of each rejection reason.

    Returns
    -------
    list of TrueTrajectory
        Behavior NON_COMPLYING, goal None, operation ``"random"``, flight ids ``rnd-0000``…
    """
    su = _random_setup(airport, limits, duration_s, model_name, min_duration_s, wind_speed_max_mps,
                       max_layer_top_ft, substeps, n)
    max_candidates = 2000 * n + 20000 if max_candidates is None else int(max_candidates)
    st = {"candidates": 0, "rejected_commands": 0, "rejected_ground": 0, "rejected_short": 0,
          "truncated": 0, "accepted": 0, "seconds": 0.0}
    t_start = time.perf_counter()
    out: list[TrueTrajectory] = []
    acc_rate = 0.05  # prior guess of the acceptance rate, updated from the batches
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n, desc="random flights", unit="flight")
    try:
        while len(out) < n:
            if st["candidates"] >= max_candidates:
                raise RuntimeError(f"random flights: only {len(out)} of {n} accepted after "
                                   f"{st['candidates']} candidates ({st})")
            m = _batch_size(n - len(out), acc_rate, max_candidates - st["candidates"])
            st["candidates"] += m
            for tr in _run_batch(su, m, n - len(out), len(out), rng, st):
                out.append(tr)
                if bar is not None:
                    bar.update(1)
            st["accepted"] = len(out)
            acc_rate = max(st["accepted"], 1) / st["candidates"]
    finally:
        if bar is not None:
            bar.close()
    st["seconds"] = time.perf_counter() - t_start
    logger.debug("random flights: %s", st)
    if stats is not None:
        stats.update(st)
    return out
