"""ROC comparison of the Pyro behavior classifier and the thesis threshold classifier (issue 9, item 4).

The estimator itself (:class:`hier_intent.learning.pyro_behavior.PyroBehaviorClassifier`, its Pyro
model) is library code; this module is the experiment around it:

* :func:`record_behavior_features` — :func:`hier_intent.inference.behavior_hmm.record_features` of
  every flight, in flight chunks (:func:`hier_intent.learning.experiments.evaluation.flight_chunks`)
  on the shared pool (:func:`hier_intent.parallel.map_tasks`);
* :func:`behavior_classifier_comparison` scores both classifiers on every report of every test
  flight, positives = reports of complying flights
  (:func:`hier_intent.learning.experiments.evaluation.flight_labels`), the threshold classifier
  exactly as :func:`hier_intent.learning.experiments.evaluation.classifier_metrics` (ROC over
  p_cl_min × τ_cl, TPR at FPR ≤ 0.05 by :func:`hier_intent.learning.experiments.evaluation.tpr_at_fpr`),
  the Pyro one by sweeping a threshold on P(complying) (:func:`roc_points`);
* :func:`trajair_behavior_comparison` does the same on a TrajAir split with the derived labels of
  :func:`hier_intent.learning.experiments.trajair_labels.track_labels`;
* :func:`plot_roc_comparison` draws the ROC curves (returns the Figure; saving is the caller's).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from hier_intent.inference.behavior_hmm import FEATURES, record_features
from hier_intent.learning.pyro_behavior import PyroBehaviorClassifier
from hier_intent.parallel import map_tasks, n_workers

from .evaluation import (EvaluationSettings, classifier_metrics, flight_chunks, flight_labels, history_rule,
                         tpr_at_fpr)

__all__ = ["record_behavior_features", "behavior_classifier_comparison", "trajair_behavior_comparison",
           "roc_points", "thin_roc", "roc_auc", "plot_roc_comparison"]


# ====================================================================== records
def _features_task(task):
    model, frame, config, window_s = task
    with threadpool_limits(limits=1):
        rec = record_features(model, frame, estimator_config=config, window_s=window_s)
    return rec, len(frame)


def record_behavior_features(model, reports: pd.DataFrame, *, config=None, n_jobs=1, window_s: float = 120.0,
                             progress: bool = False, desc: str = "features") -> pd.DataFrame:
    """:func:`hier_intent.inference.behavior_hmm.record_features` of every flight, in chunks over ``n_jobs``
    processes (the chunking of :func:`hier_intent.learning.experiments.evaluation.record_classification`).

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
    config : EstimatorConfig, optional
        Default :func:`hier_intent.inference.extraction.estimator_config_for` of the reports.
    n_jobs : int or None
        Worker processes (:func:`hier_intent.parallel.map_tasks`; None: every core).
    window_s : float, s
    progress : bool
        A progress bar (reports done).

    Returns
    -------
    DataFrame
        :data:`hier_intent.inference.behavior_hmm.RECORD_COLUMNS`; ``attrs["n_reports"]`` counts the input.
    """
    from tqdm.auto import tqdm

    from hier_intent.inference.extraction import estimator_config_for

    cfg = estimator_config_for(reports) if config is None else config
    reports = reports.assign(flight_id=reports["flight_id"].astype(str))
    by = dict(tuple(reports.groupby("flight_id", sort=False)))
    jobs = n_workers(n_jobs, max(1, len(by)))
    tasks = [(model, pd.concat([by[f] for f in ch], ignore_index=True), cfg, float(window_s))
             for ch in flight_chunks(reports, jobs)]
    with tqdm(total=int(len(reports)), desc=desc, unit="report", disable=not progress) as bar:
        res = map_tasks(_features_task, tasks, jobs, on_done=lambda i, r: bar.update(r[1]))
    out = pd.concat([r[0] for r in res], ignore_index=True)
    out.attrs["n_reports"] = int(sum(r[1] for r in res))
    return out


# ====================================================================== comparison
def roc_points(score, positive) -> list[dict]:
    """ROC of "complying where score ≥ threshold" at every distinct threshold (plus the (0, 0) end).

    Returns
    -------
    list of dict
        ``threshold``, ``tpr``, ``fpr``, decreasing threshold (non-decreasing rates).
    """
    s = np.asarray(score, float)
    pos = np.asarray(positive, bool)
    if s.shape != pos.shape or s.ndim != 1:
        raise ValueError("score and positive must be 1-D of one length")
    if np.isnan(s).any():
        raise ValueError("scores hold NaN")
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"need both classes to score a ROC (positives {n_pos}, negatives {n_neg})")
    o = np.argsort(-s, kind="stable")
    so, po = s[o], pos[o]
    last = np.r_[so[1:] != so[:-1], True]  # the last row of each distinct threshold
    tp = np.cumsum(po)[last]
    fp = np.cumsum(~po)[last]
    out = [{"threshold": float("inf"), "tpr": 0.0, "fpr": 0.0}]
    out += [{"threshold": float(t), "tpr": float(a / n_pos), "fpr": float(b / n_neg)}
            for t, a, b in zip(so[last], tp, fp)]
    return out


def thin_roc(roc: list[dict], n: int = 400) -> list[dict]:
    """At most ~n points of a ROC for storage (the ends and the FPR ≤ 0.1 region kept denser)."""
    if len(roc) <= n:
        return roc
    f = np.array([r["fpr"] for r in roc])
    keep = set(np.unique(np.searchsorted(f, np.linspace(0, 1, n // 2), side="left").clip(0, len(roc) - 1)))
    keep |= set(np.unique(np.searchsorted(f, np.linspace(0, 0.1, n // 2), side="left").clip(0, len(roc) - 1)))
    keep |= {0, len(roc) - 1}
    return [roc[i] for i in sorted(keep)]


def roc_auc(roc: list[dict]) -> float:
    """Area under a ROC (trapezoids over its distinct (FPR, TPR) points, with (0, 0) and (1, 1))."""
    pts = sorted({(r["fpr"], r["tpr"]) for r in roc} | {(0.0, 0.0), (1.0, 1.0)})
    f, t = np.array(pts).T
    return float(np.sum(np.diff(f) * (t[1:] + t[:-1]) / 2))


def _labels(truth) -> pd.DataFrame:
    """Per-flight labels from a truth table (flight_labels) or a labels frame (``positive``)."""
    if isinstance(truth, pd.DataFrame) and "positive" in truth.columns and "behavior" not in truth.columns:
        lab = truth.copy()
        lab.index = lab.index.astype(str)
        return lab
    return flight_labels(truth)


def _label_share(labelled) -> float:
    """``labelled`` → share of training flights whose label is used (True 1, False 0, or a float)."""
    if isinstance(labelled, (bool, np.bool_)):
        return 1.0 if labelled else 0.0
    v = float(labelled)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"labelled must be a bool or a share in [0, 1], got {labelled}")
    return v


def _compare(records_train, records_test, labels_train, labels_test, *, rng, labelled, features,
             classifier_kwargs, settings, no_history_resets=None, max_fpr=0.05) -> dict:
    settings = EvaluationSettings() if settings is None else settings
    clf = PyroBehaviorClassifier(seed=int(rng.integers(0, 2**31 - 1)), features=tuple(features),
                                 **(classifier_kwargs or {}))
    share = _label_share(labelled)
    y = None
    if share > 0:
        ids = np.unique(records_train["flight_id"].astype(str).to_numpy())
        known = [f for f in ids if f in labels_train.index]
        if share < 1:  # a random share of the training flights keeps its label (semi-supervised)
            known = sorted(rng.choice(np.asarray(known, dtype=object), size=max(1, int(round(share * len(known)))),
                                      replace=False).tolist())
        y = labels_train["positive"].reindex(known).astype(bool)
    clf.fit(records_train, y=y)
    p = clf.predict_proba(records_test)
    fid = records_test["flight_id"].astype(str)
    missing = sorted(set(fid) - set(labels_test.index))
    if missing:
        raise ValueError(f"test flights without labels: {', '.join(missing[:5])}")
    pos = labels_test["positive"].reindex(fid).to_numpy(bool)
    roc_p = roc_points(p, pos)
    cl = classifier_metrics(records_test, labels_test, settings, None, no_history_resets)
    by_tau = cl["tpr_at_fpr_0.05_by_tau"]
    roc_t = cl["roc"]
    return {
        "pyro": {"tpr_at_fpr_0.05": tpr_at_fpr(roc_p, max_fpr), "auc": roc_auc(roc_p), "features": list(features),
                 "labelled": _label_share(labelled), "labelled_report_share": clf.labelled_share_,
                 "n_components": int(clf.n_components),
                 "transmat": clf.transmat_.tolist(), "startprob": clf.startprob_.tolist(),
                 "swapped": bool(clf.swapped_), "train_log_likelihood": clf.log_likelihood_,
                 "n_iterations": int(len(clf.loss_history_)), "train_reports": clf.n_reports_},
        "threshold": {"tpr_at_fpr_0.05": cl["tpr_at_fpr_0.05"], "tpr_at_fpr_0.05_by_tau": by_tau,
                      "best_tpr_at_fpr_0.05": float(max(by_tau.values())),
                      "auc_by_tau": {k: roc_auc([r for r in roc_t if f"{r['tau_cl_s']:g}" == k]) for k in by_tau},
                      "chosen": cl["chosen"]},
        "roc": {"pyro": thin_roc(roc_p), "threshold": roc_t},
        "n_reports": int(len(records_test)), "n_positive": int(pos.sum()), "n_negative": int((~pos).sum()),
        "n_flights": int(fid.nunique()), "n_train_reports": int(len(records_train)),
        "scoring": "every report of every test flight; positives = reports of complying flights; "
                   f"TPR at FPR ≤ {max_fpr:g} (hier_intent.learning.experiments.evaluation.tpr_at_fpr); threshold: "
                   "hier_intent.learning.experiments.evaluation.classifier_metrics (p_cl_min sweep; headline τ_cl = 0)",
        "classifier": clf,
    }


def behavior_classifier_comparison(model, train_reports, train_truth, test_reports, test_truth, *, rng,
                                   labelled: bool = False, features=FEATURES, classifier_kwargs: dict | None = None,
                                   settings=None, config=None, n_jobs=1, progress: bool = False,
                                   return_records: bool = False) -> dict:
    """ROC comparison of the Pyro behavior classifier and the thesis threshold classifier (algs. 3–4).

    Both are fed by one pass of the classifier chain over each set
    (:func:`record_behavior_features`); the Pyro model is fitted on the training set (unlabelled,
    or with every training flight's label clamped when ``labelled``) and filters the test set;
    the threshold classifier needs no training beyond the navigation model.

    Parameters
    ----------
    model : NavigationModel
    train_reports, test_reports : DataFrame
        Canonical reports tables.
    train_truth, test_truth : DataFrame
        Truth tables (``behavior`` per flight, :func:`hier_intent.learning.experiments.evaluation.flight_labels`) or label
        frames indexed by flight_id with a ``positive`` column (e.g. TrajAir's
        :func:`hier_intent.learning.experiments.trajair_labels.track_labels`). ``train_truth`` is only read when ``labelled``
        (may be None otherwise).
    rng : numpy.random.Generator
        Seeds the classifier's initialisation.
    labelled : bool or float
        Use the training labels: True every training flight's (b clamped on all its reports), a
        float f ∈ (0, 1) a random share f of the training flights (drawn with ``rng``; the others
        unlabelled: semi-supervised), False none (unlabelled fit).
    features : tuple of str
    classifier_kwargs : dict, optional
        More :class:`PyroBehaviorClassifier` hyperparameters.
    settings : EvaluationSettings, optional
        The threshold sweep (default ``EvaluationSettings()``: p_cl_min 1e-12…1, τ_cl 0/10/20 s);
        alg. 4's no-history rule as :func:`hier_intent.learning.experiments.evaluation.evaluate_dataset` applies it (the
        settings' override, else the model's record).
    config : EstimatorConfig, optional
        Estimator configuration of both sets (default: chosen from each set).
    n_jobs : int
    progress : bool
    return_records : bool
        Also return the records (``"records"``: {"train", "test"}) and the test P(complying).

    Returns
    -------
    dict
        ``pyro`` (``tpr_at_fpr_0.05``, ``auc``, fit summary), ``threshold`` (``tpr_at_fpr_0.05`` at
        τ_cl = 0 as :func:`hier_intent.learning.experiments.evaluation.classifier_metrics`, ``..._by_tau``,
        ``best_tpr_at_fpr_0.05`` over τ_cl, ``auc_by_tau``, ``chosen``), ``roc`` {"pyro": points
        (threshold on P(complying)), "threshold": the classifier_metrics sweep}, counts, and
        ``classifier`` (the fitted :class:`PyroBehaviorClassifier`; not JSON).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if _label_share(labelled) > 0 and train_truth is None:
        raise ValueError("labelled=True needs train_truth")
    lab_test = _labels(test_truth)
    lab_train = _labels(train_truth) if _label_share(labelled) > 0 else None
    rec_tr = record_behavior_features(model, train_reports, config=config, n_jobs=n_jobs, progress=progress,
                                      desc="features (train)")
    rec_te = record_behavior_features(model, test_reports, config=config, n_jobs=n_jobs, progress=progress,
                                      desc="features (test)")
    settings = EvaluationSettings() if settings is None else settings
    out = _compare(rec_tr, rec_te, lab_train, lab_test, rng=rng, labelled=labelled, features=features,
                   classifier_kwargs=classifier_kwargs, settings=settings,
                   no_history_resets=history_rule(model, settings))
    if return_records:
        out["records"] = {"train": rec_tr, "test": rec_te}
        out["p_complying"] = out["classifier"].predict_proba(rec_te)
    return out


def trajair_behavior_comparison(data, *, rng, model=None, labelled: bool = False, features=FEATURES,
                                classifier_kwargs: dict | None = None, n_jobs=1, n_clusters="thesis",
                                progress: bool = False, return_records: bool = False) -> dict:
    """:func:`behavior_classifier_comparison` on a TrajAir split (train on ``data/train``, score on
    ``data/test``).

    Labels: :func:`hier_intent.learning.experiments.trajair_labels.track_labels` — complying (positive) = airport operations
    (``pattern``, ``arrival``, ``departure``), non-complying = ``transit``; ``ground`` flights
    (never airborne) are left out of both sets, as ``hier-intent trajair`` scores its classifier.
    The estimator configuration is the training split's (:func:`hier_intent.inference.extraction.estimator_config_for`)
    for both splits, as in :func:`hier_intent.learning.experiments.trajair.run_trajair`.

    Parameters
    ----------
    data : path
        A TrajAir split directory with ``train/`` and ``test/``.
    rng : numpy.random.Generator
        Seeds the navigation-model learner (when ``model`` is None) and the classifier.
    model : NavigationModel, optional
        Default: learned on the training split (:class:`hier_intent.learning.navigation_learner.NavigationModelLearner`).
    labelled, features, classifier_kwargs, n_jobs, progress, return_records
        As :func:`behavior_classifier_comparison`.
    n_clusters
        The learner's clusters per kind.

    Returns
    -------
    dict
        As :func:`behavior_classifier_comparison`, plus ``labels`` (operation counts per split).
    """
    from hier_intent.airports import load_airport
    from hier_intent.inference.extraction import estimator_config_for

    from .trajair_labels import read_split, track_labels

    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    airport = load_airport("KBTP")
    train, test = read_split(data, "train"), read_split(data, "test")
    lab_tr, lab_te = track_labels(train, airport), track_labels(test, airport)
    keep_tr = lab_tr.index[lab_tr["operation"] != "ground"]
    keep_te = lab_te.index[lab_te["operation"] != "ground"]
    cfg = estimator_config_for(train)
    if model is None:
        from hier_intent.learning.navigation_learner import NavigationModelLearner

        learner = NavigationModelLearner(airport, rng=int(rng.integers(0, 2**31 - 1)), preset="thesis",
                                         n_clusters=n_clusters, n_jobs=n_jobs, progress=progress)
        learner.fit(train, description=f"TrajAir {data}/train")
        model = learner.model_
    tr = train[train["flight_id"].astype(str).isin(keep_tr)]
    te = test[test["flight_id"].astype(str).isin(keep_te)]
    out = behavior_classifier_comparison(model, tr, lab_tr.loc[keep_tr], te, lab_te.loc[keep_te], rng=rng,
                                         labelled=labelled, features=features,
                                         classifier_kwargs=classifier_kwargs, config=cfg, n_jobs=n_jobs,
                                         progress=progress, return_records=return_records)
    out["labels"] = {"train": {k: int(v) for k, v in lab_tr["operation"].value_counts().items()},
                     "test": {k: int(v) for k, v in lab_te["operation"].value_counts().items()},
                     "positive": ["pattern", "arrival", "departure"], "negative": ["transit"],
                     "excluded": ["ground"]}
    out["navigation_model"] = model
    return out


def plot_roc_comparison(results: dict, title: str = ""):
    """ROC figure: the Pyro classifier(s) and the threshold classifier per τ_cl, FPR 0.05 marked.

    Parameters
    ----------
    results : dict
        {legend label: :func:`behavior_classifier_comparison` result}; the threshold curves are
        drawn from the first.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        Two panels (full ROC, zoom FPR ≤ 0.2); save it with ``fig.savefig(path)``.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.4))
    axes = fig.subplots(1, 2)
    first = next(iter(results.values()))
    for ax, lim in zip(axes, (1.0, 0.2)):
        for tau in sorted({r["tau_cl_s"] for r in first["roc"]["threshold"]}):
            pts = sorted((r["fpr"], r["tpr"]) for r in first["roc"]["threshold"] if r["tau_cl_s"] == tau)
            f, t = np.array([(0.0, 0.0)] + pts).T
            ax.plot(f, t, "--", lw=1.2,
                    label=f"threshold, τ_cl {tau:g} s (TPR@0.05 "
                          f"{first['threshold']['tpr_at_fpr_0.05_by_tau'][f'{tau:g}']:.2f})")
        for name, res in results.items():
            f = np.array([r["fpr"] for r in res["roc"]["pyro"]])
            t = np.array([r["tpr"] for r in res["roc"]["pyro"]])
            ax.plot(f, t, lw=1.8, label=f"{name} (TPR@0.05 {res['pyro']['tpr_at_fpr_0.05']:.2f})")
        ax.axvline(0.05, color="k", lw=0.8, alpha=0.5)
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.6)
        ax.set_xlim(0, lim)
        ax.set_ylim(0, 1.0)
        ax.set_xlabel("false positive rate (reports of non-complying flights)")
        ax.set_ylabel("true positive rate (reports of complying flights)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[1].set_title("zoom: FPR ≤ 0.2", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
