"""Typed configuration of online inference: :class:`IntentConfig` (estimator + intent settings).

One frozen object holds everything the streaming inference (:class:`hier_intent.inference.tracker.IntentTracker`,
:func:`~hier_intent.inference.tracker.predict_reports`, …) needs:

* ``estimator`` — the IMM / CUSUM configuration (:class:`hier_intent.inference.estimation.EstimatorConfig`,
  thesis ch. 3);
* ``classifier``, ``search``, ``trajectory`` — algs. 3–4, algs. 5–6 and §5.4 parameters;
* the observation rules (``warmup_s``, ``include_at_start``, ``goal_rules``, ``goal_delay_s``) and
  the look-ahead times;
* ``matching`` — the online-inference extensions of alg. 2 / eq. 5.5 / Q1 (:class:`MatchingConfig`).

:meth:`IntentConfig.from_model` is the single place that reads what the learner recorded in a
model file's ``learner`` record (the estimator it learned with, its observation rules, the
matching settings of its preset, the learned entry points): predictions then use the estimator
and rules the model was learned with, whatever batch of flights they are given. Keyword
overrides (the flat names of :data:`OVERRIDES`) change single settings.

Presets (:data:`PRESETS`): ``"recommended"`` (the project's settings, chosen on a validation set,
docs/navigation_model.md) and ``"thesis"`` (the thesis's alg. 2 without gate, no start-of-track
pseudo-observation, Q1's distance term with the states' σ_h). They differ only in ``matching``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace

import numpy as np

from .changepoints import CusumParams
from .classifier import ClassifierParams
from .estimation import AltitudeMeasurement, EstimatorConfig, HorizontalMeasurement
from .extraction import GoalEventRules
from .imm import ModeChain, MotionModel, PlaneModel
from .matching import (
    DIST_SD_MAX_KEY,
    ENTRY_POINTS_KEY,
    MATCH_GATE_KEY,
    NO_HISTORY_KEY,
    START_STATES_KEY,
    distance_var_h,
    match_gate_log_q0,
    start_state_mask,
)
from .search import SearchParams
from .trajectory import TrajectoryParams

__all__ = ["IntentConfig", "MatchingConfig", "PRESETS", "OVERRIDES", "DEFAULT_LOOKAHEAD_S", "ESTIMATOR_KEY",
           "estimator_to_record", "estimator_from_record", "recorded_estimator", "lookahead_times", "learner_record"]

#: Inference presets: the project's recommended settings and the thesis's configuration.
PRESETS = ("recommended", "thesis")
#: Default look-ahead times: 10 s steps to 300 s (thesis §6.1.3 window 40–300 s).
DEFAULT_LOOKAHEAD_S = np.arange(10.0, 301.0, 10.0)
#: Key of the model file's ``learner`` record holding the estimator configuration it was learned
#: with (:func:`estimator_to_record`).
ESTIMATOR_KEY = "estimator"


# ====================================================================== estimator record
def _plane_record(p: PlaneModel) -> dict:
    return {"models": [{"kind": m.kind, "q": float(m.q)} for m in p.models],
            "P": np.asarray(p.chain.P, float).tolist(), "period_s": float(p.chain.period_s), "names": list(p.names)}


def _plane(d: dict) -> PlaneModel:
    return PlaneModel(tuple(MotionModel(m["kind"], float(m["q"])) for m in d["models"]),
                      ModeChain(np.asarray(d["P"], float), float(d["period_s"])), tuple(d["names"]))


def _plain(v):
    """A dataclass / tuple / numpy value as JSON-able Python (lists for tuples)."""
    if is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v) if f.init}
    if isinstance(v, (tuple, list, np.ndarray)):
        return [_plain(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def _tuples(d: dict) -> dict:
    """Lists of a record back to tuples (the frozen dataclasses hold tuples)."""
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}


def estimator_to_record(config: EstimatorConfig) -> dict:
    """Every field of an :class:`EstimatorConfig` as a JSON-able dict (inverse: :func:`estimator_from_record`).

    The hybrid planes are written as their motion models (kind, q), mode chain Π and names; the
    measurement models and CUSUM parameters field by field. ``estimator_from_record(estimator_to_record(c))``
    runs the estimator exactly as ``c`` does.
    """
    out = {}
    for f in fields(config):
        v = getattr(config, f.name)
        out[f.name] = _plane_record(v) if isinstance(v, PlaneModel) else _plain(v)
    return out


def estimator_from_record(rec: dict) -> EstimatorConfig:
    """The :class:`EstimatorConfig` of a record written by :func:`estimator_to_record`.

    Raises
    ------
    ValueError
        A malformed record (missing or invalid fields).
    """
    try:
        kw = dict(rec)
        kw["horizontal"] = _plane(kw["horizontal"])
        kw["vertical"] = _plane(kw["vertical"])
        kw["h_meas"] = HorizontalMeasurement(**_tuples(kw["h_meas"]))
        kw["v_meas"] = AltitudeMeasurement(**kw["v_meas"])
        for k in ("cusum_h", "cusum_v"):
            c = _tuples(kw[k])
            kw[k] = CusumParams(**c)
        for k in ("mu0_h", "mu0_v"):
            kw[k] = None if kw.get(k) is None else tuple(kw[k])
        return EstimatorConfig(**kw)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"malformed {ESTIMATOR_KEY!r} record in the model file: {exc}") from None


# ====================================================================== matching settings
@dataclass(frozen=True)
class MatchingConfig:
    """Online-inference extensions of alg. 2, eq. 5.5 and Q1 (docs/navigation_model.md).

    ``MatchingConfig()`` (every field at its default) is the **thesis** setting (no gate, no
    no-history rule, no start states, the states' σ_h): the plain alg. 2 / eq. 5.5 / Q1. The
    project's recommended settings are ``MatchingConfig.preset("recommended")`` — which is what
    ``IntentConfig()`` uses as its ``matching`` default. So ``IntentConfig(matching=MatchingConfig())``
    is the thesis's matching, not the default configuration's.

    Attributes
    ----------
    match_gate_sigma : float or None
        An MCP matches a state only within g σ (:func:`hier_intent.inference.matching.match_gate_log_q0`);
        None: the thesis's alg. 2.
    no_history_resets : bool
        Alg. 4's k_man = 0 while there is no valid navigation history
        (:func:`hier_intent.inference.classifier.effective_k_man`); False: the thesis.
    start_state_min : float or None
        π_start of the start-of-track pseudo-observation (:func:`hier_intent.inference.matching.start_state_mask`);
        None: the thesis (off).
    q_dist_sd_max_m : float or None, m
        Ceiling of σ_h in Q1's distance term (:func:`hier_intent.inference.matching.distance_var_h`);
        None: the states' σ_h (the thesis).
    entry_points : dict or None
        The learned track-start points (:data:`hier_intent.inference.matching.ENTRY_POINTS_KEY` record,
        :func:`hier_intent.inference.matching.at_entry_point`); None: every start qualifies.
    """

    match_gate_sigma: float | None = None
    no_history_resets: bool = False
    start_state_min: float | None = None
    q_dist_sd_max_m: float | None = None
    entry_points: dict | None = None

    def __post_init__(self):
        match_gate_log_q0(self.match_gate_sigma)  # validate
        start_state_mask(np.zeros(1), self.start_state_min)
        distance_var_h(np.zeros(1), self.q_dist_sd_max_m)
        for name in ("match_gate_sigma", "start_state_min", "q_dist_sd_max_m"):
            v = getattr(self, name)
            object.__setattr__(self, name, None if v is None else float(v))
        object.__setattr__(self, "no_history_resets", bool(self.no_history_resets))

    @classmethod
    def preset(cls, name: str = "recommended") -> "MatchingConfig":
        """The matching settings of a preset (:data:`PRESETS`).

        ``recommended``: gate 2.5 σ, k_man = 0 without a history, start states π0 ≥ 0.03, σ_h ≤
        600 m in Q1's distance term — chosen on the validation set (docs/navigation_model.md:
        TPR at FPR ≤ 0.05 (τ_cl = 0) 0.611 with a 3-σ gate alone → 0.749).
        ``thesis``: none of them.
        """
        if name == "thesis":
            return cls()
        if name == "recommended":
            return cls(match_gate_sigma=2.5, no_history_resets=True, start_state_min=0.03, q_dist_sd_max_m=600.0)
        raise ValueError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")

    @classmethod
    def from_record(cls, rec: dict) -> "MatchingConfig":
        """The settings a model file's ``learner`` record holds (absent keys: the thesis)."""
        return cls(rec.get(MATCH_GATE_KEY), bool(rec.get(NO_HISTORY_KEY, False)), rec.get(START_STATES_KEY),
                   rec.get(DIST_SD_MAX_KEY), rec.get(ENTRY_POINTS_KEY) or None)

    @classmethod
    def from_model(cls, model) -> "MatchingConfig":
        """:meth:`from_record` of ``model.learner`` (a model without a record: the thesis)."""
        return cls.from_record(_record(model))

    def record(self) -> dict:
        """The ``learner``-record keys of these settings (None values left out, as the thesis)."""
        out = {}
        for key, v in ((MATCH_GATE_KEY, self.match_gate_sigma), (START_STATES_KEY, self.start_state_min),
                       (DIST_SD_MAX_KEY, self.q_dist_sd_max_m), (ENTRY_POINTS_KEY, self.entry_points)):
            if v is not None:
                out[key] = v
        out[NO_HISTORY_KEY] = self.no_history_resets
        return out


def _record(model) -> dict:
    rec = getattr(model, "learner", None)
    return rec if isinstance(rec, dict) else {}


def recorded_estimator(model) -> EstimatorConfig | None:
    """The estimator configuration a model was learned with (its ``learner`` record's
    :data:`ESTIMATOR_KEY`), or None where the model records none: the FAA-pattern model
    (:func:`hier_intent.faa_pattern.faa_pattern_model`), model files written before the record
    existed, a learner fitted on an MCP table without ``estimator_config``.

    Raises
    ------
    ValueError
        A malformed record (:func:`estimator_from_record`).
    """
    rec = _record(model).get(ESTIMATOR_KEY)
    return None if rec is None else estimator_from_record(rec)


def lookahead_times(spec) -> np.ndarray:
    """Look-ahead times (s) from a sequence, or a ``"start:stop:step"`` / ``"a,b,c"`` string (None: default)."""
    if spec is None:
        return DEFAULT_LOOKAHEAD_S.copy()
    if isinstance(spec, str):
        try:
            if ":" in spec:
                a, b, c = (float(v) for v in spec.split(":"))
                if c <= 0:
                    raise ValueError
                return np.arange(a, b + 0.5 * c, c)
            return np.array([float(v) for v in spec.split(",") if v.strip()])
        except ValueError:
            raise ValueError(f"bad look-ahead specification {spec!r}: use start:stop:step or a,b,c") from None
    return np.asarray(spec, float)


# ====================================================================== the configuration
#: Flat override names of :meth:`IntentConfig.replace_settings` → (component, field).
OVERRIDES = {
    "p_cl_min": ("classifier", "p_cl_min"), "tau_cl": ("classifier", "tau_cl"),
    "p_min": ("search", "p_min"), "horizon_s": ("search", "t_max"),
    "p_min_informed": ("search", "p_min_informed"), "horizon_informed_s": ("search", "t_max_informed"),
    "match_gate_sigma": ("matching", "match_gate_sigma"), "no_history_resets": ("matching", "no_history_resets"),
    "start_state_min": ("matching", "start_state_min"), "q_dist_sd_max_m": ("matching", "q_dist_sd_max_m"),
    "entry_points": ("matching", "entry_points"),
}


@dataclass(frozen=True)
class IntentConfig:
    """Every setting of online inference (module docstring).

    Attributes
    ----------
    estimator : EstimatorConfig
        IMM and CUSUM (thesis ch. 3; default :meth:`EstimatorConfig.thesis`).
    classifier : ClassifierParams
        p_cl_min (1e-4), τ_cl (10 reports) of algs. 3–4.
    search : SearchParams
        p_min (0.05), t_max (300 s), informed-search settings of algs. 5–6.
    trajectory : TrajectoryParams
        Closed-form trajectories (§5.4.2).
    lookahead_s : tuple of float, s
        Times at which positions are predicted (10, 20, …, 300 s).
    history_s : float, s
        Length of the per-aircraft position history used to place MCPs in 3-D (64 s).
    search_paths : bool
        Run the path search and trajectory generation (False: classification only).
    warmup_s : float, s
        MCPs whose change time lies within this of the aircraft's (re)initialisation are not
        observations (10 s; the learner's ``at_start`` rule, :mod:`hier_intent.inference.extraction`).
    include_at_start : bool
        Use those MCPs anyway (as a learner trained with ``include_at_start``).
    goal_rules : GoalEventRules
        When the track "reaches" a goal state.
    goal_delay_s : float, s
        A goal event waits this long before it is filtered (10 s) (a design choice), so that MCPs with an
        earlier change time, which the CUSUM declares a few reports late, go first — the order
        of the learner's offline sequences.
    matching : MatchingConfig
        Gate, no-history rule, start states, distance-term ceiling, entry points. Default: the
        **recommended** preset (``MatchingConfig.preset("recommended")``) — unlike
        ``MatchingConfig()``, whose field defaults are the thesis setting.
        :meth:`from_model` instead reads the model's record (absent keys: the thesis).
    """

    estimator: EstimatorConfig = field(default_factory=EstimatorConfig.thesis)
    classifier: ClassifierParams = field(default_factory=ClassifierParams)
    search: SearchParams = field(default_factory=SearchParams)
    trajectory: TrajectoryParams = field(default_factory=TrajectoryParams)
    lookahead_s: tuple = tuple(DEFAULT_LOOKAHEAD_S.tolist())
    history_s: float = 64.0
    search_paths: bool = True
    warmup_s: float = 10.0
    include_at_start: bool = False
    goal_rules: GoalEventRules = field(default_factory=GoalEventRules)
    goal_delay_s: float = 10.0
    matching: MatchingConfig = field(default_factory=MatchingConfig.preset)

    def __post_init__(self):
        la = lookahead_times(self.lookahead_s)
        if la.ndim != 1 or la.size == 0 or not np.all(np.isfinite(la)) or np.any(la < 0):
            raise ValueError("lookahead_s must be a non-empty list of finite times ≥ 0")
        if not self.history_s >= 1:
            raise ValueError("history_s must be ≥ 1 s")
        if not (self.warmup_s >= 0 and self.goal_delay_s >= 0):
            raise ValueError("warmup_s and goal_delay_s must be ≥ 0")
        if not isinstance(self.estimator, EstimatorConfig):
            raise ValueError(f"estimator must be an EstimatorConfig, got {type(self.estimator).__name__}")
        object.__setattr__(self, "lookahead_s", tuple(float(v) for v in la))
        object.__setattr__(self, "search_paths", bool(self.search_paths))

    @classmethod
    def preset(cls, name: str = "recommended", **overrides) -> "IntentConfig":
        """The configuration of a preset (:data:`PRESETS`; they differ in ``matching``), with overrides."""
        return cls(matching=MatchingConfig.preset(name)).replace_settings(**overrides)

    @classmethod
    def from_model(cls, model, **overrides) -> "IntentConfig":
        """The configuration a model was learned with, with overrides (the one reader of ``model.learner``).

        From the model file's ``learner`` record: the estimator (:func:`recorded_estimator`; absent:
        :meth:`EstimatorConfig.thesis` — but :func:`hier_intent.inference.tracker.resolve_config`,
        given the reports of a call, uses the estimator chosen from those reports instead,
        :func:`hier_intent.inference.tracker.estimator_for_data`), ``warmup_s``, ``include_at_start``,
        ``goal_rules`` and the matching settings (:meth:`MatchingConfig.from_record`; absent keys:
        the thesis, so a model file without a record — the FAA pattern model, older files — is
        inferred with the thesis's matching). Everything else: the defaults of :class:`IntentConfig`.

        Parameters
        ----------
        model : NavigationModel
        **overrides
            Field names of :class:`IntentConfig` or the flat names of :data:`OVERRIDES`
            (:meth:`replace_settings`).
        """
        rec = _record(model)
        est = recorded_estimator(model)
        gr = rec.get("goal_rules")
        rules = (GoalEventRules(**{k: v for k, v in gr.items() if k in GoalEventRules.__dataclass_fields__})
                 if isinstance(gr, dict) else GoalEventRules())
        base = cls(estimator=EstimatorConfig.thesis() if est is None else est,
                   warmup_s=float(rec.get("warmup_s", 10.0)), include_at_start=bool(rec.get("include_at_start", False)),
                   goal_rules=rules, matching=MatchingConfig.from_record(rec))
        return base.replace_settings(**overrides)

    def replace_settings(self, **overrides) -> "IntentConfig":
        """A copy with settings replaced: field names of :class:`IntentConfig` (``estimator``,
        ``lookahead_s`` — a sequence or a ``"start:stop:step"`` string —, ``history_s``, …) or the
        flat names of :data:`OVERRIDES` (``p_min``, ``horizon_s``, ``p_cl_min``, ``tau_cl``,
        ``match_gate_sigma``, …). A value of None for a flat name keeps the current setting
        only where None is not a setting (``p_min``, ``horizon_s``, ``p_cl_min``, ``tau_cl``).

        Raises
        ------
        ValueError
            An unknown name or an invalid value.
        """
        own = {f.name for f in fields(self)}
        direct = {k: v for k, v in overrides.items() if k in own}
        parts: dict[str, dict] = {}
        for k, v in overrides.items():
            if k in own:
                continue
            if k not in OVERRIDES:
                raise ValueError(f"unknown inference setting {k!r}; settings: {sorted(own | set(OVERRIDES))}")
            comp, name = OVERRIDES[k]
            if v is None and k in ("p_min", "horizon_s", "p_cl_min", "tau_cl"):
                continue
            parts.setdefault(comp, {})[name] = v
        for comp, kw in parts.items():
            direct[comp] = replace(direct.get(comp, getattr(self, comp)), **kw)
        if "lookahead_s" in direct:
            direct["lookahead_s"] = tuple(lookahead_times(direct["lookahead_s"]).tolist())
        return replace(self, **direct) if direct else self

    @property
    def lookahead(self) -> np.ndarray:
        """(Q,) s: :attr:`lookahead_s` as an array."""
        return np.asarray(self.lookahead_s, float)


def learner_record(estimator: EstimatorConfig | None, preset: str, warmup_s: float, include_at_start: bool,
                   goal_rules: GoalEventRules, matching: MatchingConfig) -> dict:
    """The inference part of a model file's ``learner`` record, as :meth:`IntentConfig.from_model` reads it.

    ``preset`` names the preset the matching settings come from; ``estimator`` None (the learner
    got an MCP table) records none (:meth:`IntentConfig.from_model` then uses the thesis's, and
    :func:`hier_intent.inference.tracker.resolve_config` the one chosen from a call's reports).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    out = {"preset": preset, "include_at_start": bool(include_at_start), "warmup_s": float(warmup_s),
           "goal_rules": {k: (None if v is None else float(v)) for k, v in vars(goal_rules).items()}}
    out.update(matching.record())
    if estimator is not None:
        out[ESTIMATOR_KEY] = estimator_to_record(estimator)
    return out
