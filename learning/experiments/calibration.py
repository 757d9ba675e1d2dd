"""Proper scores of the predictive distribution: NLL, region coverage and path reliability (issue 19).

``docs/forecast.md``. For a model and a train / test pair of report tables (TrajAir splits, or
simulated data sets with their truth):

1. **Windows** — the tracker streamed over every flight (:func:`hier_intent.inference.tracker.predict_reports`,
   predictions every ``every``-th report at :data:`LOOKAHEAD_S`); a window is a report at which
   the aircraft's position is known 10 s before (for the constant-velocity baseline) and at
   every look-ahead after (:class:`hier_intent.learning.experiments.evaluation.TruthIndex`).
2. **Three forecasts on the same windows**, each with σ learned on the **training** windows by
   :class:`hier_intent.learning.forecast_errors.ForecastErrorLearner` (its calibration scale by
   cross-fitting over training flights; nothing is chosen on the test split):
   ``learned`` — the learned navigation model's intent / mode-only paths; ``unlearned`` — the
   FAA-pattern model's (:func:`hier_intent.faa_pattern.faa_pattern_model`); ``constant_velocity``
   — one Gaussian around the straight line through the last 11 s
   (:func:`hier_intent.learning.experiments.trajair_protocol.constant_velocity`). The learned
   model's mixture also holds that straight line as one more path (kind ``cv``) whose share λ_q
   per look-ahead is learned on the training flights by cross-fitting (:func:`with_dead_reckoning`):
   the thesis predicts from the mode alone at short range (§5.4.1), and the share lets the data
   say how far. ``unlearned_dead_reckoning``, the FAA-pattern paths with the same learned
   component, is scored beside them as an ablation.
3. **Scores** on the test windows: NLL = −mean log p(y_q) (nats, density in m⁻³) by look-ahead;
   coverage of the 50 / 90 / 95 % highest-density regions by look-ahead
   (:meth:`hier_intent.inference.forecast.ForecastMixture.hpd_mass`, Monte Carlo with a seeded
   generator); the reliability of the path probabilities (predicted probability of each path vs
   how often the truth follows it — the path of least mean 3-D distance to what was flown).

:func:`calibration_metrics` returns the ``calibration`` entry (docs/interfaces.md);
:func:`calibration_figures` draws its figures.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from hier_intent.learning.forecast_errors import ForecastErrorLearner, ForecastInputs, inputs_from_predictions
from hier_intent.parallel import map_tasks

from .evaluation import TruthIndex

__all__ = ["LOOKAHEAD_S", "LEVELS", "OBS_S", "PATH_KINDS", "FORECASTS", "predict_windows", "concat_windows", "constant_velocity_inputs", "with_dead_reckoning",
           "score_forecast", "reliability", "calibration_metrics", "calibration_from_windows", "calibration_figures"]

log = logging.getLogger(__name__)

#: Look-ahead times scored, s.
LOOKAHEAD_S = (10.0, 30.0, 60.0, 120.0, 180.0, 240.0, 300.0)
#: Region probabilities whose coverage is reported.
LEVELS = (0.5, 0.9, 0.95)
#: Seconds of observed history the constant-velocity baseline uses (11 reports at 1 s).
OBS_S = 10
#: Path kinds of the tracker's rows (its ``source`` column).
PATH_KINDS = ("intent", "mode_only")
#: The forecasts scored: the learned model's paths with dead reckoning; the FAA-pattern model's
#: paths; the same with dead reckoning (an ablation); the constant-velocity Gaussian.
FORECASTS = ("learned", "unlearned", "unlearned_dead_reckoning", "constant_velocity")


def _predict_task(task) -> pd.DataFrame:
    """:func:`predict_reports` on one chunk of flights (a process-pool task)."""
    from hier_intent.inference.tracker import predict_reports

    model, reports, every, la, overrides, clock_step = task
    pr = predict_reports(model, reports, every=every, lookahead_s=list(la), **overrides)
    if clock_step:  # reports on a common clock: times that are multiples of clock_step
        pr = pr[np.isclose(np.mod(pr["t"].to_numpy(float), clock_step), 0.0)]
    return pr[["flight_id", "t", "path", "lookahead_s", "east_m", "north_m", "alt_m", "path_probability",
               "source"]]


def _stream(model, reports, every, la, overrides, n_jobs, clock_step=None, chunk_flights=40) -> pd.DataFrame:
    """Tracker rows of every flight of ``reports`` (flights in independent chunks; same result for any n_jobs)."""
    ids = reports["flight_id"].astype(str).unique()
    tasks = [(model, reports[reports["flight_id"].astype(str).isin(ids[i:i + chunk_flights])], int(every), la,
              overrides, clock_step) for i in range(0, len(ids), chunk_flights)]
    return pd.concat(map_tasks(_predict_task, tasks, n_jobs), ignore_index=True)


def _window_positions(keys: pd.DataFrame, reports: pd.DataFrame, truth: pd.DataFrame, la) -> tuple:
    """Observed positions t − 10 … t (N, 11, 3) from the reports and true positions at t + la (N, Q, 3)
    for the windows ``keys`` (``flight_id``, ``t``); and the mask of windows with all of them."""
    ids = sorted(set(keys["flight_id"].astype(str)))
    code = keys["flight_id"].astype(str).map({f: i for i, f in enumerate(ids)}).to_numpy(np.int64)
    t = keys["t"].to_numpy(float)
    def index(table):
        tab = table.assign(flight_id=table["flight_id"].astype(str))
        return TruthIndex(tab[tab["flight_id"].isin(ids)], ids)

    seen, true = index(reports), index(truth)
    obs, ok_o = seen.at(code, t[:, None] + np.arange(-OBS_S, 1.0)[None, :])
    fut, ok_f = true.at(code, t[:, None] + np.asarray(la, float)[None, :])
    return obs, fut, ok_o.all(1) & ok_f.all(1)


def predict_windows(models: dict, reports: pd.DataFrame, truth: pd.DataFrame, *, every: int = 10,
                    lookahead_s=LOOKAHEAD_S, overrides: dict | None = None, n_jobs: int = 1,
                    clock_step: float | None = None) -> dict:
    """Windows common to every model of ``models`` ({name: NavigationModel}) and their inputs.

    Windows at every ``every``-th report of each flight, or with ``clock_step`` (and ``every`` = 1)
    at the reports whose time is a multiple of ``clock_step`` s (one clock for every flight).

    Returns
    -------
    dict
        ``keys`` (DataFrame ``flight_id``, ``t``, one row per window), ``obs`` (N, 11, 3) m,
        ``fut`` (N, Q, 3) m, ``groups`` (N,) flight ids, and ``inputs`` {name: ForecastInputs}.
    """
    la = tuple(float(v) for v in lookahead_s)
    rows = {k: _stream(m, reports, every, la, overrides or {}, n_jobs, clock_step) for k, m in models.items()}
    keys = None
    for pr in rows.values():
        k_ = pr[["flight_id", "t"]].drop_duplicates()
        keys = k_ if keys is None else keys.merge(k_, on=["flight_id", "t"])
    keys = keys.sort_values(["flight_id", "t"], kind="stable").reset_index(drop=True)
    obs, fut, ok = _window_positions(keys, reports, truth, la)
    keys = keys[ok].reset_index(drop=True)
    obs, fut = obs[ok], fut[ok]
    index = pd.Series(np.arange(len(keys)), index=pd.MultiIndex.from_frame(keys))
    inputs = {}
    for name, pr in rows.items():
        w = index.reindex(pd.MultiIndex.from_frame(pr[["flight_id", "t"]])).to_numpy()
        sel = pr[np.isfinite(w)].assign(window=w[np.isfinite(w)].astype(np.int64))
        inputs[name] = inputs_from_predictions(sel, len(keys), PATH_KINDS)
    return {"keys": keys, "obs": obs, "fut": fut, "groups": keys["flight_id"].astype(str).to_numpy(),
            "inputs": inputs}


def concat_windows(parts: list) -> dict:
    """Windows of disjoint flight sets (:func:`predict_windows` results of the same models) as one."""
    def pad(X: ForecastInputs, C: int) -> ForecastInputs:
        n, c, Q, _ = X.means.shape
        return ForecastInputs(X.lookahead_s, np.concatenate([X.means, np.zeros((n, C - c, Q, 3))], 1),
                              np.concatenate([X.weights, np.zeros((n, C - c))], 1),
                              np.concatenate([X.kind, np.full((n, C - c), -1, np.int64)], 1))

    out = {"keys": pd.concat([p["keys"] for p in parts], ignore_index=True),
           "obs": np.concatenate([p["obs"] for p in parts]), "fut": np.concatenate([p["fut"] for p in parts]),
           "groups": np.concatenate([p["groups"] for p in parts]), "inputs": {}}
    for name in parts[0]["inputs"]:
        C = max(p["inputs"][name].means.shape[1] for p in parts)
        xs = [pad(p["inputs"][name], C) for p in parts]
        out["inputs"][name] = ForecastInputs(xs[0].lookahead_s, np.concatenate([x.means for x in xs]),
                                             np.concatenate([x.weights for x in xs]),
                                             np.concatenate([x.kind for x in xs]))
    return out


def constant_velocity_inputs(obs: np.ndarray, lookahead_s) -> ForecastInputs:
    """The constant-velocity forecast as one path of kind 0 (``"cv"``): (N, 1, Q, 3) means."""
    from .trajair_protocol import constant_velocity

    cv = constant_velocity(obs, lookahead_s)
    n = cv.shape[0]
    return ForecastInputs(np.asarray(lookahead_s, float), cv[:, None], np.ones((n, 1)), np.zeros((n, 1), np.int64))


def with_dead_reckoning(X: ForecastInputs, cv: ForecastInputs) -> ForecastInputs:
    """``X`` with the constant-velocity path ``cv`` appended to every window as kind
    ``len(PATH_KINDS)`` (``"cv"``); its share of the mixture is learned (``blend_kind``)."""
    kind = np.concatenate([X.kind, np.full((len(X), 1), len(PATH_KINDS), np.int64)], 1)
    return ForecastInputs(X.lookahead_s, np.concatenate([X.means, cv.means], 1),
                          np.concatenate([X.weights, np.ones((len(X), 1))], 1), kind)


def score_forecast(mixture, fut: np.ndarray, rng: np.random.Generator, levels=LEVELS,
                   n_samples: int = 400) -> dict:
    """NLL (Q,) nats and coverage {level: (Q,)} of ``mixture`` (ForecastMixture) on what was flown ``fut``."""
    ld = mixture.log_density(fut)
    m = mixture.hpd_mass(fut, rng, n_samples)
    return {"nll": (-ld.mean(0)).tolist(), "coverage": {f"{a:g}": (m <= a).mean(0).tolist() for a in levels},
            "nll_median": (-np.median(ld, 0)).tolist()}


def reliability(X: ForecastInputs, fut: np.ndarray, bins: int = 10) -> dict:
    """Reliability of the path probabilities: per probability bin, the mean predicted probability
    of the paths in it, the share of them the truth followed (the window's path of least mean 3-D
    distance to ``fut``) and their count; windows with one path only are left out.

    Returns
    -------
    dict
        ``predicted``, ``observed``, ``count`` (lists over non-empty bins), ``n_windows``,
        ``brier`` (mean squared difference of probability and follow indicator, multi-path windows).
    """
    ok = (X.weights > 0).sum(1) > 1
    W, M = X.weights[ok], X.means[ok]
    d = np.linalg.norm(M - fut[ok][:, None], axis=-1).mean(-1)  # (n, C)
    d = np.where(W > 0, d, np.inf)
    hit = np.zeros(W.shape, bool)
    hit[np.arange(W.shape[0]), np.argmin(d, 1)] = True
    p, h = W[W > 0], hit[W > 0]
    b = np.minimum((p * bins).astype(int), bins - 1)
    cnt = np.bincount(b, minlength=bins)
    nz = cnt > 0
    return {"predicted": (np.bincount(b, p, bins)[nz] / cnt[nz]).tolist(),
            "observed": (np.bincount(b, h.astype(float), bins)[nz] / cnt[nz]).tolist(),
            "count": cnt[nz].tolist(), "n_windows": int(ok.sum()),
            "brier": float(((p - h) ** 2).sum() / max(ok.sum(), 1))}


def calibration_metrics(model, unlearned, train: pd.DataFrame, test: pd.DataFrame, *, train_truth=None,
                        test_truth=None, every_train: int = 5, every_test: int = 10, overrides: dict | None = None,
                        seed: int = 0, n_samples: int = 400, n_jobs: int = 1) -> tuple[dict, dict]:
    """The ``calibration`` entry (module docstring).

    Parameters
    ----------
    model, unlearned : NavigationModel
        The learned model and the unlearned comparison (FAA pattern).
    train, test : DataFrame
        Report tables; ``train_truth`` / ``test_truth`` the true positions (default: the reports
        themselves, as for TrajAir).
    every_train, every_test : int
        Windows at every N-th report of each flight.
    overrides : dict
        Tracker settings (:func:`hier_intent.inference.tracker.predict_reports`).
    seed : int
        Seed of the Monte Carlo generator of the coverage.

    Returns
    -------
    metrics : dict
        ``lookahead_s``, ``coverage`` (the learned forecast's), ``nll`` {learned, constant_velocity,
        unlearned}, and per forecast ``by_forecast`` (coverage, NLL, learned σ, cross-fitted coverage),
        ``reliability``, ``n_windows`` / ``n_flights`` (train and test).
    raw : dict
        For :func:`calibration_figures`.
    """
    models = {"learned": model, "unlearned": unlearned}
    tr = predict_windows(models, train, train if train_truth is None else train_truth, every=every_train,
                         overrides=overrides, n_jobs=n_jobs)
    te = predict_windows(models, test, test if test_truth is None else test_truth, every=every_test,
                         overrides=overrides, n_jobs=n_jobs)
    return calibration_from_windows(tr, te, seed=seed, n_samples=n_samples)


def calibration_from_windows(tr: dict, te: dict, *, seed: int = 0, n_samples: int = 400) -> tuple[dict, dict]:
    """:func:`calibration_metrics` from the train / test windows of :func:`predict_windows` (models
    ``learned`` and ``unlearned``)."""
    if not len(tr["keys"]) or not len(te["keys"]):
        raise ValueError("no window with 10 s of history and 300 s of future in the train or test reports")
    la = np.asarray(LOOKAHEAD_S)
    paths = dict(te["inputs"])
    for d in (tr, te):
        d["inputs"] = dict(d["inputs"])
        d["inputs"]["constant_velocity"] = constant_velocity_inputs(d["obs"], la)
        # the dead-reckoning path beside the learned model's paths, its share learned; the FAA pattern
        # model as it is (its paths) and, as an ablation, with the same dead-reckoning component
        d["inputs"]["unlearned_dead_reckoning"] = with_dead_reckoning(d["inputs"]["unlearned"],
                                                                      d["inputs"]["constant_velocity"])
        d["inputs"]["learned"] = with_dead_reckoning(d["inputs"]["learned"], d["inputs"]["constant_velocity"])
    rng = np.random.default_rng(seed)
    out = {"lookahead_s": la.tolist(), "nll": {}, "by_forecast": {}, "reliability": {},
           "n_windows": {"train": int(len(tr["keys"])), "test": int(len(te["keys"]))},
           "n_flights": {"train": int(len(set(tr["groups"]))), "test": int(len(set(te["groups"])))}}
    raw = {"lookahead_s": la, "reliability": {}}
    for name in FORECASTS:
        kw = {"constant_velocity": dict(kinds=("cv",)), "unlearned": dict(kinds=PATH_KINDS)}.get(
            name, dict(kinds=PATH_KINDS + ("cv",), blend_kind="cv"))
        lr = ForecastErrorLearner(**kw, random_state=seed).fit(tr["inputs"][name], tr["fut"], tr["groups"])
        sc = score_forecast(lr.mixture(te["inputs"][name]), te["fut"], rng, n_samples=n_samples)
        if name != "unlearned_dead_reckoning":  # the ablation's NLL is in by_forecast only
            out["nll"][name] = sc["nll"]
        out["by_forecast"][name] = {**sc, "sigma_m": lr.to_record()["sigma_m"], "scale": lr.scale_.tolist(),
                                    "dead_reckoning_share": lr.blend_share_.tolist(),
                                    "coverage_crossfit_train": lr.coverage_crossfit_}
        if name in paths:
            out["reliability"][name] = reliability(paths[name], te["fut"])
        log.info("calibration %s: NLL %s", name, np.round(sc["nll"], 2).tolist())
    out["coverage"] = out["by_forecast"]["learned"]["coverage"]
    out["targets"] = _targets(out)
    raw.update(metrics=out)
    return out, raw


def _targets(c: dict) -> dict:
    """Issue 19 targets: 90 % region coverage 0.9 ± 0.03 at 60, 120, 300 s; learned NLL below both baselines."""
    la = c["lookahead_s"]
    cov = {f"{t:g}": c["coverage"]["0.9"][la.index(t)] for t in (60.0, 120.0, 300.0) if t in la}
    below = [a < min(b, u) for a, b, u in zip(c["nll"]["learned"], c["nll"]["constant_velocity"],
                                                c["nll"]["unlearned"])]
    below_dr = [a < u for a, u in zip(c["nll"]["learned"], c["by_forecast"]["unlearned_dead_reckoning"]["nll"])]
    return {"coverage_90_at": cov, "coverage_90_within_3pt": all(abs(v - 0.9) <= 0.03 for v in cov.values()),
            "nll_below_both_baselines_at_every_lookahead": bool(all(below)),
            "nll_below_unlearned_with_dead_reckoning": below_dr}


def calibration_figures(metrics: dict, title: str = "") -> dict:
    """Figures of a ``calibration`` entry: {file name: matplotlib Figure} — coverage and NLL by
    look-ahead (three forecasts) and the reliability diagram of the path probabilities."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    la = np.asarray(metrics["lookahead_s"])
    names = {"learned": "learned model", "unlearned": "FAA pattern (unlearned)",
             "unlearned_dead_reckoning": "FAA pattern + dead reckoning", "constant_velocity": "constant velocity"}
    figs = {}
    f = Figure(figsize=(11, 3.6))
    FigureCanvasAgg(f)
    for ax, lv in zip(f.subplots(1, 3), ("0.5", "0.9", "0.95")):
        for n, lab in names.items():
            ax.plot(la, metrics["by_forecast"][n]["coverage"][lv], "o-", label=lab)
        ax.axhline(float(lv), color="k", lw=0.8, ls="--")
        ax.set(xlabel="look-ahead (s)", ylabel="coverage", title=f"{float(lv):.0%} region", ylim=(0, 1))
    f.axes[0].legend(fontsize=8)
    f.suptitle(f"Coverage of the highest-density regions {title}")
    f.tight_layout()
    figs["calibration_coverage.png"] = f
    f = Figure(figsize=(5.5, 4))
    FigureCanvasAgg(f)
    ax = f.subplots()
    for n, lab in names.items():
        ax.plot(la, metrics["by_forecast"][n]["nll"], "o-", label=lab)
    ax.set(xlabel="look-ahead (s)", ylabel="NLL (nats, density per m³)", title=f"Negative log-likelihood {title}")
    ax.legend(fontsize=8)
    f.tight_layout()
    figs["calibration_nll.png"] = f
    f = Figure(figsize=(5, 4.5))
    FigureCanvasAgg(f)
    ax = f.subplots()
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    for n, r in metrics["reliability"].items():
        ax.plot(r["predicted"], r["observed"], "o-", label=f"{names[n]} ({r['n_windows']} windows)")
    ax.set(xlabel="predicted path probability", ylabel="share the truth followed", xlim=(0, 1), ylim=(0, 1),
           title=f"Reliability of path probabilities {title}")
    ax.legend(fontsize=8)
    f.tight_layout()
    figs["calibration_reliability.png"] = f
    return figs
