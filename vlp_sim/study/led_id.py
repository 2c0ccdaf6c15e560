"""Training and scoring LED-ID classifiers on generated datasets.

:func:`train_model` extracts the features of one or more datasets
(:func:`vlp_sim.data.features.extract_features`), fits a
:class:`~vlp_sim.vlp.classifier.LedIdClassifier` and optionally scores a
held-out split by pose; :func:`evaluate_model` writes accuracy, per-ID precision
and recall, a confusion matrix (JSON and PNG), scikit-learn's classification
report and accuracy against camera height. The metrics are scikit-learn's
(``confusion_matrix``, ``precision_recall_fscore_support``,
``classification_report``).
"""
from __future__ import annotations

import csv
import math
import time
from pathlib import Path

import numpy as np

from ..data.features import FeatureTable, extract_features
from ..errors import VlpSimError
from ..io import atomic_write_bytes, json_bytes
from ..vlp.classifier import LedIdClassifier
from .plots import plot_accuracy_vs_height, plot_confusion

__all__ = ["split_by_pose", "evaluate_model", "train_model", "confusion", "per_id_scores"]


def split_by_pose(pose_index: np.ndarray, test_fraction: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of a train/test split in which no pose is on both sides.

    Frames of one pose share the LED images up to phase and noise, so a split by
    frame would test on near copies of the training rows.

    Parameters
    ----------
    pose_index : (n,) int array
        Pose of each row.
    test_fraction : float
        Fraction of the *poses* held out, in (0, 1).
    seed : int
        Seed of the shuffle.
    """
    from sklearn.model_selection import GroupShuffleSplit

    if not 0.0 < test_fraction < 1.0:
        raise VlpSimError(f"--test-fraction must be in (0, 1), got {test_fraction}")
    groups = np.asarray(pose_index)
    if len(np.unique(groups)) < 2:
        raise VlpSimError("a split by pose needs at least two poses")
    gss = GroupShuffleSplit(n_splits=1, test_size=test_fraction, random_state=seed)
    tr, te = next(gss.split(np.zeros(len(groups)), groups=groups))
    return np.sort(tr), np.sort(te)


def confusion(y: np.ndarray, p: np.ndarray, ids: list) -> np.ndarray:
    """Confusion matrix (rows: true ID, columns: predicted ID, in the order of ``ids``).

    :func:`sklearn.metrics.confusion_matrix`; all zeros when nothing was detected.
    """
    from sklearn.metrics import confusion_matrix

    if len(y) == 0:
        return np.zeros((len(ids), len(ids)), np.int64)
    return confusion_matrix(y, p, labels=ids).astype(np.int64)


def per_id_scores(y: np.ndarray, p: np.ndarray, ids: list) -> dict:
    """Per LED-ID support, number predicted, precision and recall (None where undefined).

    :func:`sklearn.metrics.precision_recall_fscore_support` with ``zero_division=nan``,
    nan reported as None (an ID never predicted has no precision, one never present no recall).
    """
    from sklearn.metrics import precision_recall_fscore_support

    cm = confusion(y, p, ids)
    if len(y):
        prec, rec, _, support = precision_recall_fscore_support(y, p, labels=ids, zero_division=np.nan)
    else:
        prec = rec = np.full(len(ids), np.nan)
        support = np.zeros(len(ids), int)
    predicted = cm.sum(axis=0)

    def num(v):
        return None if np.isnan(v) else float(v)
    return {str(i): {"support": int(support[k]), "predicted": int(predicted[k]), "precision": num(prec[k]),
                     "recall": num(rec[k])} for k, i in enumerate(ids)}


def _height_bins(z: np.ndarray, correct: np.ndarray, edges: np.ndarray) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (z >= lo) & (z < hi) if hi < edges[-1] else (z >= lo) & (z <= hi)
        out.append({"z_lo_m": float(lo), "z_hi_m": float(hi), "n": int(m.sum()),
                    "accuracy": float(correct[m].mean()) if m.any() else None})
    return out


def evaluate_model(model: LedIdClassifier, table: FeatureTable, out: str | Path | None = None, *,
                   predictions: bool = True, title: str | None = None) -> dict:
    """Score a model on a feature table; optionally write the report files.

    Parameters
    ----------
    model : LedIdClassifier
    table : FeatureTable
        From :func:`extract_features` of a dataset the model was not trained on.
    out : path, optional
        Folder for ``metrics.json``, ``confusion.png``, ``accuracy_vs_height.png``,
        ``classification_report.txt`` (scikit-learn's) and (``predictions=True``)
        ``predictions.csv``.
    title : str, optional
        Figure title (default: model and dataset names).

    Returns
    -------
    dict
        The content of ``metrics.json``. ``accuracy`` counts the detected LEDs
        whose ID is right; ``accuracy_fully_visible`` only LEDs whose disc lies
        wholly inside the frame; ``end_to_end_accuracy`` counts missed LEDs as
        errors; precision and recall are per ID over the detected LEDs.
    """
    c = table.columns
    det = table.detected
    y = c["led_id"][det]
    X = table.features(model.features)
    t0 = time.perf_counter()
    pred, conf = model.confidence(X) if len(X) else (np.zeros(0, np.int64), np.zeros(0))
    t_pred = time.perf_counter() - t0
    dist_cls = model.class_distance(X) if len(X) else np.zeros(0)
    ok = pred == y
    full = c["fully_visible"][det]
    border = c["touches_border"][det].astype(bool)
    ids = sorted(set(int(i) for i in model.classes_) | set(int(i) for i in np.unique(c["led_id"])))
    unknown = sorted(set(int(i) for i in np.unique(c["led_id"])) - set(int(i) for i in model.classes_))
    z = c["z_m"][det]
    zmin, zmax = (float(c["z_m"].min()), float(c["z_m"].max())) if len(table) else (0.0, 0.0)
    step = 0.05 if zmax - zmin <= 0.4 else 0.1
    lo = math.floor(zmin / step + 1e-9) * step
    hi = max(math.ceil(zmax / step - 1e-9) * step, lo + step)
    edges = np.round(np.arange(lo, hi + step / 2, step), 6)
    cm = confusion(y, pred, ids)

    def acc(m):
        return float(ok[m].mean()) if m.any() else None
    n_full_labels = int(c["fully_visible"].sum())
    summary = {
        "model": {"kind": model.model, "features": model.features, "C": model.C,
                  "classes": [int(i) for i in model.classes_],
                  "codebook": (model.codebook or {}).get("name"),
                  "trained_on": model.info_.get("dataset")},
        "dataset": {"name": table.meta.get("dataset"), "card_sha256": table.meta.get("card_sha256"),
                    "codebook": (table.meta.get("codebook") or {}).get("name"), "frames": table.meta.get("frames"),
                    "z_range_m": [zmin, zmax]},
        "counts": {"labelled_leds": len(table), "detected": int(det.sum()), "missed": int((~det).sum()),
                   "spurious_detections": table.meta.get("spurious"),
                   "fully_visible_labels": n_full_labels, "detected_touching_border": int(border.sum()),
                   "poses": int(len(np.unique(c["pose_index"])))},
        "accuracy": acc(np.ones(len(y), bool)),
        "accuracy_fully_visible": acc(full & ~border),
        "accuracy_touching_border": acc(border),
        "accuracy_period_measured": acc(c["stripe_period_rows"][det] > 0),
        "accuracy_period_not_measured": acc(c["stripe_period_rows"][det] <= 0),
        "period_not_measured": int(np.sum(c["stripe_period_rows"][det] <= 0)),
        "end_to_end_accuracy": float(ok.sum() / len(table)) if len(table) else None,
        "errors": int((~ok).sum()),
        "ids_not_in_model": unknown,
        "per_id": per_id_scores(y, pred, ids),
        "confusion": {"ids": ids, "rows_true_cols_predicted": cm.tolist()},
        "accuracy_by_height": _height_bins(z, ok, edges),
        "confidence": {"mean_correct": float(conf[ok].mean()) if ok.any() else None,
                       "mean_wrong": float(conf[~ok].mean()) if (~ok).any() else None},
        "class_distance": {"median": float(np.median(dist_cls)) if len(dist_cls) else None,
                           "p99": float(np.percentile(dist_cls, 99)) if len(dist_cls) else None},
        "predict_us_per_led_batch": 1e6 * t_pred / max(len(X), 1),
        "worst_errors": [],
    }
    wi = np.nonzero(~ok)[0]
    rows_det = np.nonzero(det)[0]
    for k in wi[np.argsort(-conf[wi])][:20]:
        r = rows_det[k]
        summary["worst_errors"].append({
            "frame": int(c["frame"][r]), "slot": int(c["slot"][r]), "true": int(y[k]), "predicted": int(pred[k]),
            "confidence": float(conf[k]), "z_m": float(c["z_m"][r]), "distance_m": float(c["distance_m"][r]),
            "touches_border": bool(border[k]),
            "features": dict(zip(model.feature_names_, (float(v) for v in X[k])))})
    if out is not None:
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise VlpSimError(f"--out: {out} exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        ttl = title or (f"{model.model.upper()} / {model.features} features on {table.meta.get('dataset')}: "
                        f"accuracy {100 * (summary['accuracy'] or 0):.2f} % ({summary['errors']} errors)")
        atomic_write_bytes(out / "metrics.json", json_bytes(summary))
        if len(y):
            from sklearn.metrics import classification_report

            report = classification_report(y, pred, labels=ids, zero_division=np.nan, digits=4)
            atomic_write_bytes(out / "classification_report.txt", (ttl + "\n\n" + report).encode())
        plot_confusion(cm, ids, ttl, out / "confusion.png")
        plot_accuracy_vs_height(summary["accuracy_by_height"], ttl, out / "accuracy_vs_height.png")
        if predictions:
            import io

            buf = io.StringIO()
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(["frame", "pose_index", "slot", "led_id", "predicted", "confidence", "class_distance",
                        "z_m", "distance_m", "fully_visible", *model.feature_names_])
            for k, r in enumerate(rows_det):
                w.writerow([int(c["frame"][r]), int(c["pose_index"][r]), int(c["slot"][r]), int(y[k]), int(pred[k]),
                            f"{conf[k]:.6g}", f"{dist_cls[k]:.6g}", f"{c['z_m'][r]:.6g}",
                            f"{c['distance_m'][r]:.6g}", int(full[k]), *(f"{v:.6g}" for v in X[k])])
            atomic_write_bytes(out / "predictions.csv", buf.getvalue().encode())
    return summary


def train_model(datasets: list, features: str = "extended", model: str = "lda", *, C: float = 1.0,
                shrinkage: str | float | None = "auto", test_fraction: float | None = None, seed: int = 0,
                workers: int = 1,
                min_confidence: float = 0.0) -> tuple[LedIdClassifier, dict | None]:
    """Extract features of ``datasets``, fit a classifier, optionally score a held-out split by pose.

    Parameters
    ----------
    datasets : list of path
        Dataset folders (their poses are kept apart in a split).
    min_confidence : float
        Train only on detections at least this confident (their ``confidence``, in [0, 1]).

    Returns
    -------
    (LedIdClassifier, dict or None)
        The fitted model and, with ``test_fraction``, the held-out evaluation summary.
    """
    tables = [extract_features(d, workers=workers) for d in datasets]
    names = {(t.meta.get("codebook") or {}).get("name") for t in tables}
    if len(names) > 1:
        raise VlpSimError(f"the datasets use different codebooks: {sorted(str(n) for n in names)}")
    table = FeatureTable.concatenate(tables)
    keep = table.detected & (np.nan_to_num(table.columns["confidence"]) >= min_confidence)
    if not keep.any():
        raise VlpSimError("no detected LED in the training data")
    table = table.select(keep)
    held = None
    if test_fraction:
        tr, te = split_by_pose(table.columns["pose_index"], test_fraction, seed)
        held = table.select(np.isin(np.arange(len(table)), te))
        table = table.select(np.isin(np.arange(len(table)), tr))
    info = {"dataset": table.meta.get("dataset"), "card_sha256": table.meta.get("card_sha256"),
            "config_digest": table.meta.get("config_digest"), "codebook": table.meta.get("codebook"),
            "train_poses": int(len(np.unique(table.columns["pose_index"]))),
            "z_range_m": [float(table.columns["z_m"].min()), float(table.columns["z_m"].max())],
            "min_confidence": min_confidence, "test_fraction": test_fraction, "split_seed": seed}
    clf = LedIdClassifier(model=model, features=features, C=C, shrinkage=shrinkage, random_state=seed)
    X = table.features(features)
    clf.fit(X, table.columns["led_id"], info=info)
    summary = None
    if held is not None:
        summary = evaluate_model(clf, held)
        clf.info_["held_out"] = {"poses": summary["counts"]["poses"], "accuracy": summary["accuracy"],
                                 "samples": summary["counts"]["detected"]}
    return clf, summary
