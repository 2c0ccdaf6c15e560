"""LED-ID classification from stripe features (DESIGN.md section 6, step 4; paper Section 2.1).

Each LED of a rolling-shutter VLP system is driven with its own PWM frequency
and duty ratio, so its image is cut into bright and dark stripes whose period
(lines) and bright fraction identify it. This module turns a generated dataset
into a feature table, trains the paper's two classifiers on it and stores them
in a form that loads without running code from the file:

1. :func:`extract_features` runs :func:`vlp_sim.detection.detect_leds` on every
   frame of a dataset, pairs each detection with the labelled LED whose projected
   centre is nearest (within the label's radius), and keeps the true LED-ID, the
   pose index (for splits by pose), the camera height and the distance. The table
   is cached next to the dataset, keyed by the SHA-256 of its card and of the
   detector's source, so training and evaluation do not redo detection.
2. :class:`LedIdClassifier` (scikit-learn estimator style) fits a
   ``StandardScaler`` + ``LinearDiscriminantAnalysis`` (the Fisher classifier) or
   ``StandardScaler`` + linear ``SVC`` (one-vs-one, which separates the inner
   cells of a frequency x duty grid that a one-vs-rest linear SVM cannot) and
   keeps only the fitted numbers: scaler mean and scale, the linear decision
   functions and the classes. Prediction is a numpy dot product on those numbers,
   for a freshly fitted model and a loaded one alike.
3. :meth:`LedIdClassifier.save` writes JSON with a SHA-256 of its payload;
   :meth:`LedIdClassifier.load` checks format, checksum, types and shapes and
   refuses pickles, archives and edited files with a one-line
   :class:`~vlp_sim.config.VlpSimError`.
4. :func:`evaluate_model` writes accuracy, per-ID precision and recall, a
   confusion matrix (JSON and PNG) and accuracy against camera height.

Command line: ``vlp-sim train`` and ``vlp-sim evaluate-id`` (registered here).

The paper's features are the LED image's area (px^2), its number of bright
stripes and the duty ratio of the bright stripes. Area and stripe count both
grow as the camera nears the LED; only the stripe period and the duty ratio are
distance-invariant, which is why the ``"extended"`` features add the period.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cli import command
from .config import VlpSimError
from .io import atomic_write_bytes, json_bytes

__all__ = ["FeatureTable", "extract_features", "feature_names", "observation_features", "LedIdClassifier",
           "split_by_pose", "evaluate_model", "train_model", "FEATURE_KINDS", "FEATURES_INVARIANT", "MODEL_FORMAT",
           "MODEL_SCHEMA"]

#: ``format`` field of a saved model file.
MODEL_FORMAT = "vlp_sim.led_id_model"
#: Version of the model file layout.
MODEL_SCHEMA = 1
#: Feature kinds: the two of :meth:`vlp_sim.detection.LedObservation.features`, and
#: ``"invariant"``, the extended columns that do not change with distance.
FEATURE_KINDS = ("paper", "extended", "invariant")
#: Columns of ``"invariant"``: a linear model given only these cannot extrapolate badly in
#: distance, where one given area or radius may (results/led_id/README.md).
FEATURES_INVARIANT = ("duty_ratio", "stripe_period_rows", "stripe_frequency_per_row", "period_measured")
MODELS = ("lda", "svm")

_CACHE_NAME = "led_id_features.npz"
_CACHE_SCHEMA = 2
_MAX_MODEL_BYTES = 32 * 1024 * 1024
# Observation fields kept in the feature table, in LedObservation order; the
# feature vectors are rebuilt from them through LedObservation.features so that
# the detector stays the one place that defines a feature.
_OBS_FIELDS = ("u_px", "v_px", "area_px", "bright_stripes", "duty_ratio", "stripe_period_rows", "confidence",
               "touches_border", "radius_px")


def feature_names(kind: str) -> tuple:
    """Column names of the feature vectors of ``kind`` ("paper", "extended" or "invariant")."""
    from .detection import FEATURES_EXTENDED, FEATURES_PAPER

    if kind == "paper":
        return tuple(FEATURES_PAPER)
    if kind == "extended":
        return tuple(FEATURES_EXTENDED)
    if kind == "invariant":
        missing = [n for n in FEATURES_INVARIANT if n not in FEATURES_EXTENDED]
        if missing:
            raise VlpSimError(f"the detector's extended features lack {missing}: 'invariant' is unavailable")
        return FEATURES_INVARIANT
    raise VlpSimError(f"features must be one of {', '.join(FEATURE_KINDS)}, got {kind!r}")


def observation_features(obs, kind: str) -> np.ndarray:
    """(n, F) float64 feature matrix of a list of LedObservation, for any of :data:`FEATURE_KINDS`."""
    names = feature_names(kind)
    if len(obs) == 0:
        return np.zeros((0, len(names)))
    if kind == "invariant":
        from .detection import FEATURES_EXTENDED

        idx = [FEATURES_EXTENDED.index(n) for n in names]
        return np.stack([o.features("extended")[idx] for o in obs]).astype(float, copy=False)
    return np.stack([o.features(kind) for o in obs]).astype(float, copy=False)


# =============================================================================== feature table


@dataclass
class FeatureTable:
    """Detections paired with their labels: one row per labelled visible LED.

    Attributes
    ----------
    columns : dict of str -> ndarray
        Per-row arrays of equal length:

        - ``frame``, ``pose_index``, ``slot``, ``led_id`` (int): where the LED was and its true ID;
        - ``detected`` (bool): a detection was paired with the label;
        - ``fully_visible`` (bool): the label says the whole disc lies inside the frame;
        - ``z_m`` (m): camera height; ``distance_m`` (m): camera-to-LED distance; ``depth_m``
          (m): the LED's depth along the optical axis (the image radius is ``f D / (2 depth)``);
        - ``label_u_px``, ``label_v_px`` (px): projected centre from the labels;
        - ``match_px`` (px): distance between label and detection centres (nan if missed);
        - the detection's fields (nan where missed): ``u_px``, ``v_px`` (px), ``area_px``
          (px^2), ``bright_stripes`` (count), ``duty_ratio`` (1), ``stripe_period_rows``
          (lines, 0 when not measured), ``confidence`` (1), ``touches_border`` (0/1),
          ``radius_px`` (px).
    meta : dict
        ``dataset`` (name), ``card_sha256``, ``config_digest``, ``codebook`` (name and
        IDs), ``rolling_axis``, ``frames``, ``spurious`` (detections paired with no label)
        and ``spurious_per_frame`` statistics.
    """

    columns: dict
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.columns["led_id"]))

    @property
    def detected(self) -> np.ndarray:
        return self.columns["detected"].astype(bool)

    def observations(self, mask: np.ndarray | None = None) -> list:
        """The detections (``detected`` rows, optionally also ``mask``) as LedObservation."""
        from .detection import LedObservation

        c = self.columns
        m = self.detected if mask is None else (self.detected & mask)
        out = []
        for i in np.nonzero(m)[0]:
            out.append(LedObservation(
                center_px=(float(c["u_px"][i]), float(c["v_px"][i])), bbox=(0, 0, 0, 0),
                area_px=float(c["area_px"][i]), bright_stripes=int(c["bright_stripes"][i]),
                duty_ratio=float(c["duty_ratio"][i]), stripe_period_rows=float(c["stripe_period_rows"][i]),
                confidence=float(c["confidence"][i]), touches_border=bool(c["touches_border"][i]),
                radius_px=float(c["radius_px"][i])))
        return out

    def features(self, kind: str, mask: np.ndarray | None = None) -> np.ndarray:
        """(n, F) feature matrix of the detected rows (and ``mask``), in row order."""
        return observation_features(self.observations(mask), kind)

    def select(self, mask: np.ndarray) -> "FeatureTable":
        """A table of the rows where ``mask`` is true (same meta)."""
        mask = np.asarray(mask, bool)
        return FeatureTable({k: v[mask] for k, v in self.columns.items()}, dict(self.meta))

    @staticmethod
    def concatenate(tables: list) -> "FeatureTable":
        """Rows of several tables; ``pose_index`` is offset so that poses of different datasets stay apart."""
        if len(tables) == 1:
            return tables[0]
        cols, off = {}, 0
        for t in tables:
            c = dict(t.columns)
            c["pose_index"] = c["pose_index"] + off
            off = int(c["pose_index"].max()) + 1 if len(t) else off
            for k, v in c.items():
                cols.setdefault(k, []).append(v)
        meta = {"dataset": "+".join(t.meta.get("dataset", "?") for t in tables),
                "card_sha256": hashlib.sha256("".join(t.meta.get("card_sha256", "") for t in tables)
                                              .encode()).hexdigest(),
                "parts": [t.meta for t in tables], "codebook": tables[0].meta.get("codebook"),
                "spurious": sum(t.meta.get("spurious", 0) for t in tables),
                "frames": sum(t.meta.get("frames", 0) for t in tables)}
        return FeatureTable({k: np.concatenate(v) for k, v in cols.items()}, meta)

    def save(self, path: str | Path) -> None:
        """Write the table as an NPZ that loads with ``allow_pickle=False``."""
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, _meta=np.array(json.dumps(self.meta, sort_keys=True)),
                            **{f"c_{k}": np.asarray(v) for k, v in self.columns.items()})
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> "FeatureTable":
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["_meta"]))
                cols = {k[2:]: z[k] for k in z.files if k.startswith("c_")}
        except (OSError, ValueError, KeyError) as exc:
            raise VlpSimError(f"{path}: not a vlp_sim feature table ({exc})") from None
        return cls(cols, meta)


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _detector_digest() -> str:
    # A change to the detector changes the features: the cache must not outlive it.
    from . import detection

    return _file_sha(Path(detection.__file__))


def _read_csv(path: Path) -> list[dict]:
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except OSError as exc:
        raise VlpSimError(f"{path}: cannot be read ({exc})") from None


def _load_card(ds: Path) -> tuple[dict, str]:
    if not ds.is_dir():
        raise VlpSimError(f"DATASET: {ds} is not a folder")
    p = ds / "card.json"
    try:
        raw = p.read_bytes()
        card = json.loads(raw)
    except FileNotFoundError:
        raise VlpSimError(f"{p}: missing (not a finished vlp_sim dataset; run `vlp-sim dataset` to resume)") from None
    except (OSError, ValueError) as exc:
        raise VlpSimError(f"{p}: not a readable dataset card ({exc})") from None
    if not isinstance(card, dict) or card.get("kind") != "vlp_sim dataset":
        raise VlpSimError(f"{p}: not a vlp_sim dataset card")
    return card, hashlib.sha256(raw).hexdigest()


def _card_codebook(card: dict) -> dict:
    cfg = card.get("config", {})
    cb = cfg.get("codebook")
    if cb:
        return {"name": cb["name"], "ids": sorted(int(p["id"]) for p in cb["profiles"]),
                "profiles": sorted(cb["profiles"], key=lambda p: p["id"])}
    leds = cfg.get("scene", {}).get("leds", [])
    profiles = sorted(({"id": int(led["id"]), **{k: v for k, v in led["profile"].items() if k != "id"}}
                       for led in leds), key=lambda p: p["id"])
    name = cfg.get("scene", {}).get("name", "scene")
    return {"name": name, "ids": [p["id"] for p in profiles], "profiles": profiles}


def _detect_frame(task):
    """Worker: detections of one frame as plain tuples (picklable)."""
    import cv2

    from .detection import detect_leds

    path, axis = task
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise VlpSimError(f"{path}: cannot be read as an image")
    return [(o.center_px[0], o.center_px[1], o.area_px, o.bright_stripes, o.duty_ratio, o.stripe_period_rows,
             o.confidence, float(o.touches_border), o.radius_px) for o in detect_leds(img, rolling_axis=axis)]


def _match(labels: list, dets: list) -> tuple[list, int]:
    """Pair labels with detections, nearest first, one-to-one, within each label's radius.

    Returns ``(pairs, n_spurious)`` with ``pairs[k]`` the detection index of label k or None.
    """
    cand = []
    for li, lab in enumerate(labels):
        for di, d in enumerate(dets):
            dist = math.hypot(d[0] - lab["u"], d[1] - lab["v"])
            if dist <= lab["r"]:
                cand.append((dist, li, di))
    cand.sort()
    pairs, used = [None] * len(labels), set()
    for dist, li, di in cand:
        if pairs[li] is None and di not in used:
            pairs[li] = di
            used.add(di)
    return pairs, len(dets) - len(used)


def extract_features(dataset: str | Path, *, workers: int = 1, cache: bool = True,
                     progress: bool = True) -> FeatureTable:
    """Detect the LEDs of every frame of a dataset and pair them with their labels.

    Parameters
    ----------
    dataset : path
        A dataset folder written by ``vlp-sim dataset`` (``card.json``, ``frames/``, ``labels/``).
    workers : int
        Processes running the detector (1: in this process). Detection is about
        5 ms per 2048 x 1536 frame here; PNG decoding costs as much again.
    cache : bool
        Read and write ``DATASET/led_id_features.npz``, valid while the SHA-256 of
        ``card.json`` and of the detector's source are unchanged. An unwritable
        dataset folder only costs the cache.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    FeatureTable
        One row per labelled visible LED (missed ones included, ``detected`` false).
    """
    ds = Path(dataset)
    card, card_sha = _load_card(ds)
    key = {"schema": _CACHE_SCHEMA, "card_sha256": card_sha, "detector_sha256": _detector_digest()}
    cpath = ds / _CACHE_NAME
    if cache and cpath.exists():
        try:
            t = FeatureTable.load(cpath)
            if t.meta.get("cache_key") == key:
                return t
        except VlpSimError:
            pass  # a damaged cache is rebuilt
    frames = _read_csv(ds / "labels" / "frames.csv")
    leds = _read_csv(ds / "labels" / "leds.csv")
    axis = card.get("config", {}).get("scene", {}).get("camera", {}).get("rolling_axis", "rows")
    by_frame: dict[int, list] = {}
    for r in leds:
        u0, u1, v0, v1 = (float(r[k]) for k in ("bbox_u0", "bbox_u1", "bbox_v0", "bbox_v1"))
        by_frame.setdefault(int(r["frame"]), []).append({
            "u": float(r["u_px"]), "v": float(r["v_px"]), "r": max(0.5 * max(u1 - u0, v1 - v0), 3.0), "row": r})
    tasks = [(ds / f["file"], axis) for f in frames]
    for p, _ in tasks:
        if not p.is_file():
            raise VlpSimError(f"{p}: missing frame (dataset incomplete? `vlp-sim validate {ds}`)")
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), unit="frame", desc=f"features {card.get('name', ds.name)}", file=sys.stderr,
               disable=None if progress else True, dynamic_ncols=True)
    try:
        if workers <= 1:
            results = []
            for t in tasks:
                results.append(_detect_frame(t))
                bar.update()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            # spawn: the parent may hold Dr.Jit threads that a fork would copy half-alive.
            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
                results = []
                for r in ex.map(_detect_frame, tasks, chunksize=16):
                    results.append(r)
                    bar.update()
    finally:
        bar.close()

    rows = {k: [] for k in ("frame", "pose_index", "slot", "led_id", "detected", "fully_visible", "z_m",
                            "distance_m", "depth_m", "label_u_px", "label_v_px", "match_px", *_OBS_FIELDS)}
    spurious = []
    for f, dets in zip(frames, results):
        fi = int(f["frame"])
        labs = by_frame.get(fi, [])
        pairs, n_sp = _match(labs, dets)
        spurious.append(n_sp)
        for lab, di in zip(labs, pairs):
            r = lab["row"]
            rows["frame"].append(fi)
            rows["pose_index"].append(int(f["pose_index"]))
            rows["slot"].append(int(r["slot"]))
            rows["led_id"].append(int(r["led_id"]))
            rows["fully_visible"].append(bool(int(r["fully_visible"])))
            rows["z_m"].append(float(f["z_m"]))
            rows["distance_m"].append(float(r["distance_m"]))
            rows["depth_m"].append(float(r["depth_m"]))
            rows["label_u_px"].append(lab["u"])
            rows["label_v_px"].append(lab["v"])
            rows["detected"].append(di is not None)
            d = dets[di] if di is not None else (math.nan,) * len(_OBS_FIELDS)
            rows["match_px"].append(math.hypot(d[0] - lab["u"], d[1] - lab["v"]) if di is not None else math.nan)
            for k, val in zip(_OBS_FIELDS, d):
                rows[k].append(val)
    ints = {"frame", "pose_index", "slot", "led_id"}
    cols = {k: np.asarray(v, dtype=np.int64 if k in ints else bool if k in ("detected", "fully_visible") else float)
            for k, v in rows.items()}
    sp = np.asarray(spurious, int)
    meta = {"dataset": card.get("name", ds.name), "path": str(ds), "card_sha256": card_sha,
            "config_digest": card.get("config_digest"), "codebook": _card_codebook(card), "rolling_axis": axis,
            "frames": len(frames), "spurious": int(sp.sum()),
            "frames_with_spurious": int(np.count_nonzero(sp)), "cache_key": key}
    table = FeatureTable(cols, meta)
    if cache:
        try:
            table.save(cpath)
        except OSError as exc:
            print(f"note: feature cache not written ({exc})", file=sys.stderr)
    return table


# ===================================================================================== splits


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


# ================================================================================== classifier


def _softmax(s: np.ndarray) -> np.ndarray:
    e = np.exp(s - s.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def _ovo_pairs(k: int) -> np.ndarray:
    # libsvm's order of the one-vs-one classifiers: (0,1), (0,2), ..., (1,2), ...
    return np.array([(i, j) for i in range(k) for j in range(i + 1, k)], dtype=np.int64).reshape(-1, 2)


class LedIdClassifier:
    """LED-ID classifier on stripe features: Fisher LDA or a linear SVM, scaled inputs.

    Follows scikit-learn's estimator style (parameters in the constructor, ``fit``
    returns ``self``, fitted attributes end in ``_``). Scaling and the decision
    functions are kept as plain arrays, so predictions need no scikit-learn and a
    saved model is data, not code.

    Parameters
    ----------
    model : {"lda", "svm"}
        ``"lda"``: :class:`sklearn.discriminant_analysis.LinearDiscriminantAnalysis`
        (Fisher); ``"svm"``: :class:`sklearn.svm.SVC` with a linear kernel, one-vs-one
        voting as libsvm does it.
    features : {"paper", "extended", "invariant"}
        Which :meth:`~vlp_sim.detection.LedObservation.features` to use: the paper's
        ``[area_px, bright_stripes, duty_ratio]``; ``"extended"``, those plus stripe
        period (lines), radius (px), stripe frequency (1/line) and a period-measured
        flag; or ``"invariant"``, only the distance-invariant duty ratio, period,
        frequency and flag (:data:`FEATURES_INVARIANT`).
    C : float
        SVM regularisation (ignored by LDA).
    shrinkage : "auto", float in [0, 1] or None
        LDA covariance shrinkage (ignored by the SVM). ``"auto"`` (Ledoit-Wolf, the
        ``lsqr`` solver) is the default because the stripe period is constant within
        a class to 0.15 %: the plain within-class covariance is nearly singular and
        the unshrunk (``None``, SVD solver) discriminant puts weights of ~1e6 on
        cancelling features, which breaks when the camera leaves the training
        heights (results/led_id/README.md).
    random_state : int
        Seed for the SVM's solver (ignored by LDA).

    Attributes
    ----------
    classes_ : (K,) int array
        LED-IDs, sorted.
    feature_names_ : tuple of str
    mean_, scale_ : (F,) arrays
        StandardScaler's mean and scale (feature units).
    coef_, intercept_ : arrays
        Decision functions on scaled features: (K, F) and (K,) for LDA (a binary LDA
        is stored as two rows, the first all zero), (K(K-1)/2, F) and (K(K-1)/2,) for
        the one-vs-one SVM, positive for the first class of each pair.
    class_mean_, class_std_ : (K, F), (F,) arrays
        Training means per class and pooled within-class spread (scaled units), for
        :meth:`class_distance`.
    info_ : dict
        Provenance: codebook, training data, versions, training scores.
    """

    def __init__(self, model: str = "lda", features: str = "extended", C: float = 1.0,
                 shrinkage: str | float | None = "auto", random_state: int = 0):
        self.model = model
        self.features = features
        self.C = C
        self.shrinkage = shrinkage
        self.random_state = random_state

    # --------------------------------------------------------------- sklearn protocol

    def get_params(self, deep: bool = True) -> dict:
        return {"model": self.model, "features": self.features, "C": self.C, "shrinkage": self.shrinkage,
                "random_state": self.random_state}

    def set_params(self, **params) -> "LedIdClassifier":
        for k, v in params.items():
            if k not in self.get_params():
                raise ValueError(f"invalid parameter {k!r} for LedIdClassifier")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        return (f"LedIdClassifier(model={self.model!r}, features={self.features!r}, C={self.C!r}, "
                f"shrinkage={self.shrinkage!r})")

    def _check_params(self) -> None:
        if self.model not in MODELS:
            raise VlpSimError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        feature_names(self.features)
        if not (isinstance(self.C, (int, float)) and math.isfinite(self.C) and self.C > 0):
            raise VlpSimError(f"C must be a positive number, got {self.C!r}")
        sh = self.shrinkage
        if not (sh is None or sh == "auto" or (isinstance(sh, (int, float)) and not isinstance(sh, bool)
                                                 and 0.0 <= sh <= 1.0)):
            raise VlpSimError(f"shrinkage must be 'auto', a number in [0, 1] or None, got {sh!r}")

    def _as_matrix(self, X) -> np.ndarray:
        """Feature matrix from an array or a list of LedObservation."""
        if isinstance(X, (list, tuple)) and X and hasattr(X[0], "features"):
            X = observation_features(X, self.features)
        elif isinstance(X, (list, tuple)) and not X:
            X = np.zeros((0, len(feature_names(self.features))))
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        nf = len(feature_names(self.features))
        if X.ndim != 2 or X.shape[1] != nf:
            raise VlpSimError(f"expected {nf} '{self.features}' features per row, got shape {X.shape}")
        if not np.isfinite(X).all():
            raise VlpSimError("features contain NaN or infinite values")
        return X

    def fit(self, X, y, *, info: dict | None = None) -> "LedIdClassifier":
        """Fit the scaler and the classifier.

        Parameters
        ----------
        X : (n, F) array or list of LedObservation
            Features of kind ``self.features``.
        y : (n,) int array
            True LED-IDs.
        info : dict, optional
            Provenance stored with the model (codebook, training dataset digest).
        """
        self._check_params()
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
        from sklearn.pipeline import Pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        X = self._as_matrix(X)
        y = np.asarray(y).astype(np.int64)
        if y.shape != (X.shape[0],):
            raise VlpSimError(f"y must hold one LED-ID per row of X ({X.shape[0]}), got shape {y.shape}")
        classes = np.unique(y)
        if classes.size < 2:
            raise VlpSimError(f"training needs at least two LED-IDs, got {classes.tolist()}")
        if self.model == "lda":
            clf = (LinearDiscriminantAnalysis() if self.shrinkage is None else
                   LinearDiscriminantAnalysis(solver="lsqr", shrinkage=self.shrinkage))
        else:
            clf = SVC(kernel="linear", C=float(self.C), decision_function_shape="ovo", random_state=self.random_state)
        pipe = Pipeline([("scale", StandardScaler()), ("clf", clf)])
        with warnings.catch_warnings():
            # Constant columns (period_measured all 1) and collinear ones (period and
            # 1/period) are expected: the SVD solver and the scaler handle them.
            warnings.filterwarnings("ignore", message=".*collinear.*")
            warnings.filterwarnings("ignore", category=RuntimeWarning)
            pipe.fit(X, y)
        sc = pipe.named_steps["scale"]
        self.pipeline_ = pipe
        self.classes_ = clf.classes_.astype(np.int64)
        self.mean_ = np.asarray(sc.mean_, float)
        self.scale_ = np.asarray(sc.scale_, float)
        K = len(self.classes_)
        if self.model == "lda":
            coef, icpt = np.asarray(clf.coef_, float), np.asarray(clf.intercept_, float)
            if K == 2:
                # sklearn's binary LDA keeps one function (positive: classes_[1]); two rows
                # [0, f] give the same argmax and the same posteriors through a softmax.
                coef = np.vstack([np.zeros_like(coef[0]), coef[0]])
                icpt = np.array([0.0, icpt[0]])
        else:
            coef, icpt = np.asarray(clf.coef_, float), np.asarray(clf.intercept_, float)
            if K == 2:
                # sklearn flips the sign of a binary SVC (positive: classes_[1]); store
                # libsvm's convention (positive: the pair's first class) for every K.
                coef, icpt = -coef, -icpt
        self.coef_, self.intercept_ = coef, icpt
        Z = (X - self.mean_) / self.scale_
        idx = np.searchsorted(self.classes_, y)
        self.class_mean_ = np.stack([Z[idx == k].mean(axis=0) for k in range(K)])
        resid = Z - self.class_mean_[idx]
        self.class_std_ = np.maximum(np.sqrt((resid ** 2).sum(axis=0) / max(len(y) - K, 1)), 1e-3)
        self.feature_names_ = feature_names(self.features)
        self.n_features_in_ = X.shape[1]
        from sklearn import __version__ as skv

        from . import __version__ as vv
        pred = self.predict(X)
        unmeasured = float(np.mean(X[:, self.feature_names_.index("period_measured")] < 0.5)) \
            if "period_measured" in self.feature_names_ else None
        self.info_ = {"train_samples": int(len(y)), "train_accuracy": float(np.mean(pred == y)),
                      "train_period_unmeasured_fraction": unmeasured,
                      "versions": {"vlp_sim": vv, "sklearn": skv, "numpy": np.__version__},
                      **(info or {})}
        # Agreement with sklearn's own predictions guards the numpy path (1.0 expected).
        self.info_["sklearn_agreement"] = float(np.mean(pipe.predict(X) == pred))
        return self

    # --------------------------------------------------------------------- prediction

    def _check_fitted(self) -> None:
        if not hasattr(self, "coef_"):
            raise VlpSimError("this LedIdClassifier is not fitted: call fit() or LedIdClassifier.load()")

    def decision_function(self, X) -> np.ndarray:
        """Raw decision values on scaled features.

        Returns
        -------
        ndarray
            (n, K) class scores for LDA; (n, K(K-1)/2) pairwise values for the SVM
            (positive: the pair's first class).
        """
        self._check_fitted()
        Z = (self._as_matrix(X) - self.mean_) / self.scale_
        return Z @ self.coef_.T + self.intercept_

    def _votes(self, d: np.ndarray) -> np.ndarray:
        """(n, K) one-vs-one votes from (n, P) pairwise decision values."""
        pairs = self._pairs_
        K = len(self.classes_)
        win = np.where(d > 0, pairs[:, 0], pairs[:, 1])
        flat = (np.arange(d.shape[0])[:, None] * K + win).ravel()
        return np.bincount(flat, minlength=d.shape[0] * K).reshape(d.shape[0], K).astype(float)

    def predict(self, X) -> np.ndarray:
        """LED-IDs, (n,) int array, for an (n, F) array or a list of LedObservation."""
        d = self.decision_function(X)
        if self.model == "lda":
            return self.classes_[np.argmax(d, axis=1)]
        # libsvm: most votes; ties go to the lowest class index (argmax takes the first).
        return self.classes_[np.argmax(self._votes(d), axis=1)]

    def predict_proba(self, X) -> np.ndarray:
        """Posterior class probabilities, (n, K) (LDA only: the SVM is not calibrated).

        For the SVM use :meth:`confidence`.
        """
        self._check_fitted()
        if self.model != "lda":
            raise VlpSimError("predict_proba needs an LDA model; a linear SVM gives confidence() margins")
        return _softmax(self.decision_function(X))

    def confidence(self, X) -> tuple[np.ndarray, np.ndarray]:
        """LED-IDs and a confidence in [0, 1] for each row.

        LDA: the posterior probability of the predicted class. SVM: the smallest
        pairwise decision value of the winning class, clipped to [0, 1]: 1 means the
        sample lies outside the margin of every pairwise classifier it won, 0 that it
        lost one (a tie or a cyclic vote).

        An LED whose stripe period was not measured (``period_measured`` = 0: cut by
        the image border, or too small for two stripe edges) gets confidence 0 from
        an ``"extended"`` model trained (almost) only on measured periods: its ID is
        then a guess far outside the training data. Neither number says whether the
        LED belongs to the codebook at all: see :meth:`class_distance`.

        Returns
        -------
        ids : (n,) int array
        conf : (n,) float array
        """
        X = self._as_matrix(X)
        d = self.decision_function(X)
        support = np.ones(len(X))
        frac = getattr(self, "info_", {}).get("train_period_unmeasured_fraction")
        if "period_measured" in self.feature_names_ and frac is not None and frac < 0.01:
            support = (X[:, self.feature_names_.index("period_measured")] > 0.5).astype(float)
        if self.model == "lda":
            p = _softmax(d)
            k = np.argmax(p, axis=1)
            return self.classes_[k], p[np.arange(len(k)), k] * support
        votes = self._votes(d)
        k = np.argmax(votes, axis=1)
        pairs = self._pairs_
        # Margin of the winner against each rival, signed so that positive favours the winner.
        signed = np.where(pairs[None, :, 0] == k[:, None], d, np.where(pairs[None, :, 1] == k[:, None], -d, np.inf))
        m = signed.min(axis=1) if signed.size else np.ones(len(k))
        return self.classes_[k], np.clip(m, 0.0, 1.0) * support

    def class_distance(self, X) -> np.ndarray:
        """RMS distance (in within-class standard deviations) to the predicted class's training mean.

        About 1 for a typical training sample; a value of several tens flags features
        unlike any trained LED (another codebook, a reflection, an LED cut by the border).
        """
        Z = (self._as_matrix(X) - self.mean_) / self.scale_
        k = np.searchsorted(self.classes_, self.predict(X))
        return np.sqrt(np.mean(((Z - self.class_mean_[k]) / self.class_std_) ** 2, axis=1))

    def predict_observations(self, observations, return_confidence: bool = False):
        """LED-IDs of detected LEDs, as :func:`vlp_sim.locate` needs them.

        Parameters
        ----------
        observations : list of LedObservation
            From :func:`vlp_sim.detection.detect_leds`.
        return_confidence : bool
            Also return the confidences of :meth:`confidence`.

        Returns
        -------
        list of int, or (list of int, list of float)
        """
        obs = list(observations)
        if not obs:
            return ([], []) if return_confidence else []
        X = observation_features(obs, self.features)
        if return_confidence:
            ids, conf = self.confidence(X)
            return [int(i) for i in ids], [float(c) for c in conf]
        return [int(i) for i in self.predict(X)]

    def predict_one(self, x: np.ndarray) -> int:
        """LED-ID of one feature vector (F,): the fast path (a few microseconds).

        No validation beyond numpy's own; use :meth:`predict` for untrusted input.
        """
        s = self.coef_ @ ((x - self.mean_) / self.scale_) + self.intercept_
        if self.model == "lda":
            return int(self.classes_[int(np.argmax(s))])
        pairs = self._pairs_
        votes = np.bincount(np.where(s > 0, pairs[:, 0], pairs[:, 1]), minlength=len(self.classes_))
        return int(self.classes_[int(np.argmax(votes))])

    @property
    def _pairs_(self) -> np.ndarray:
        p = getattr(self, "_pairs_cache", None)
        if p is None or len(p) != len(self.intercept_):
            p = self._pairs_cache = _ovo_pairs(len(self.classes_))
        return p

    def score(self, X, y) -> float:
        """Accuracy on (X, y)."""
        return float(np.mean(self.predict(X) == np.asarray(y)))

    # ---------------------------------------------------------------------- file I/O

    def to_dict(self) -> dict:
        """The fitted parameters as plain JSON data (the model file's payload)."""
        self._check_fitted()
        return {
            "model": self.model, "features": self.features, "feature_names": list(self.feature_names_),
            "params": {"C": float(self.C), "shrinkage": self.shrinkage if self.shrinkage in (None, "auto")
                       else float(self.shrinkage), "random_state": int(self.random_state)},
            "classes": [int(c) for c in self.classes_],
            "scaler": {"mean": self.mean_.tolist(), "scale": self.scale_.tolist()},
            "decision": {"kind": "softmax" if self.model == "lda" else "ovo_votes",
                         "coef": self.coef_.tolist(), "intercept": self.intercept_.tolist()},
            "class_mean": self.class_mean_.tolist(), "class_std": self.class_std_.tolist(),
            "info": self.info_,
        }

    def save(self, path: str | Path) -> Path:
        """Write the model as JSON: ``{"format", "schema", "payload", "payload_sha256"}``.

        The checksum is a plain SHA-256 (no key) of the payload's canonical JSON
        (sorted keys, as :func:`vlp_sim.io.json_bytes` writes it): it catches damaged
        and hand-edited files, not an attacker who recomputes it; loading is safe
        either way because the file is only ever parsed as numbers.
        """
        payload = self.to_dict()
        body = json_bytes(payload)
        doc = {"format": MODEL_FORMAT, "schema": MODEL_SCHEMA, "payload_sha256": hashlib.sha256(body).hexdigest(),
               "payload": payload}
        path = Path(path)
        atomic_write_bytes(path, json_bytes(doc))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "LedIdClassifier":
        """Read a model written by :meth:`save`, without executing anything from it.

        Raises
        ------
        VlpSimError
            Missing file, a pickle / joblib / zip file, not JSON, another format or
            schema, a payload whose SHA-256 differs (edited or damaged), or fields of
            the wrong type, shape or value.
        """
        p = Path(path)
        where = f"model {p}"
        try:
            size = p.stat().st_size
            if size > _MAX_MODEL_BYTES:
                raise VlpSimError(f"{where}: {size} bytes is too large for an LED-ID model")
            raw = p.read_bytes()
        except FileNotFoundError:
            raise VlpSimError(f"{where}: file not found") from None
        except IsADirectoryError:
            raise VlpSimError(f"{where}: is a folder, not a model file") from None
        except OSError as exc:
            raise VlpSimError(f"{where}: cannot be read ({exc})") from None
        head = raw.lstrip()[:1]
        if raw[:1] == b"\x80" or (head != b"{" and raw.rstrip()[-1:] == b"."):
            # Protocol 2+ pickles start with PROTO (0x80); older ones end with STOP ('.').
            raise VlpSimError(f"{where}: looks like a Python pickle; refusing to load it "
                              "(pickles run code; vlp_sim models are JSON written by `vlp-sim train`)")
        if raw[:4] in (b"PK\x03\x04", b"\x93NUM") or raw[:2] == b"\x1f\x8b":
            raise VlpSimError(f"{where}: a binary archive (zip/npy/gzip, e.g. joblib), not a vlp_sim JSON model")
        if head != b"{":
            raise VlpSimError(f"{where}: not a vlp_sim JSON model (it does not start with '{{')")

        def _no_const(c):
            raise ValueError(f"non-finite number {c}")
        try:
            doc = json.loads(raw.decode("utf-8"), parse_constant=_no_const)
        except (UnicodeDecodeError, ValueError) as exc:
            raise VlpSimError(f"{where}: not a vlp_sim JSON model ({str(exc).splitlines()[0][:120]})") from None
        if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
            raise VlpSimError(f"{where}: not a vlp_sim LED-ID model (format is not {MODEL_FORMAT!r})")
        if doc.get("schema") != MODEL_SCHEMA:
            raise VlpSimError(f"{where}: model schema {doc.get('schema')!r} is not supported (expected {MODEL_SCHEMA})")
        payload = doc.get("payload")
        if not isinstance(payload, dict) or not isinstance(doc.get("payload_sha256"), str):
            raise VlpSimError(f"{where}: payload or payload_sha256 missing")
        if hashlib.sha256(json_bytes(payload)).hexdigest() != doc["payload_sha256"]:
            raise VlpSimError(f"{where}: payload SHA-256 does not match: the file was edited or damaged "
                              "(retrain with `vlp-sim train`)")
        try:
            return cls._from_payload(payload)
        except (KeyError, TypeError, ValueError) as exc:
            raise VlpSimError(f"{where}: malformed payload ({exc})") from None
        except VlpSimError as exc:
            raise VlpSimError(f"{where}: {exc}") from None

    @classmethod
    def _from_payload(cls, pl: dict) -> "LedIdClassifier":
        def arr(v, shape, name):
            if not isinstance(v, list):
                raise ValueError(f"{name} must be a list")
            a = np.array(v, dtype=float)
            if a.shape != shape:
                raise ValueError(f"{name} has shape {a.shape}, expected {shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds non-finite values")
            return a
        model, kind = pl["model"], pl["features"]
        if model not in MODELS:
            raise ValueError(f"unknown model {model!r}")
        names = feature_names(kind)
        if list(pl["feature_names"]) != list(names):
            raise ValueError(f"feature names {pl['feature_names']} differ from this detector's {list(names)}")
        classes = pl["classes"]
        if not (isinstance(classes, list) and len(classes) >= 2
                and all(isinstance(c, int) and not isinstance(c, bool) for c in classes)
                and classes == sorted(set(classes))):
            raise ValueError("classes must be a sorted list of distinct integers (at least two)")
        params = pl["params"]
        self = cls(model=model, features=kind, C=float(params["C"]), shrinkage=params["shrinkage"],
                   random_state=int(params["random_state"]))
        self._check_params()
        K, F = len(classes), len(names)
        R = K if model == "lda" else K * (K - 1) // 2
        dec = pl["decision"]
        if dec["kind"] != ("softmax" if model == "lda" else "ovo_votes"):
            raise ValueError(f"decision kind {dec['kind']!r} does not fit model {model!r}")
        self.classes_ = np.array(classes, dtype=np.int64)
        self.mean_ = arr(pl["scaler"]["mean"], (F,), "scaler.mean")
        self.scale_ = arr(pl["scaler"]["scale"], (F,), "scaler.scale")
        if (self.scale_ <= 0).any():
            raise ValueError("scaler.scale must be positive")
        self.coef_ = arr(dec["coef"], (R, F), "decision.coef")
        self.intercept_ = arr(dec["intercept"], (R,), "decision.intercept")
        self.class_mean_ = arr(pl["class_mean"], (K, F), "class_mean")
        self.class_std_ = arr(pl["class_std"], (F,), "class_std")
        if (self.class_std_ <= 0).any():
            raise ValueError("class_std must be positive")
        if not isinstance(pl["info"], dict):
            raise ValueError("info must be a table")
        self.info_ = pl["info"]
        self.feature_names_ = names
        self.n_features_in_ = F
        return self

    @property
    def codebook(self) -> dict | None:
        """The codebook the model was trained on (``name``, ``ids``, ``profiles``), if recorded."""
        return getattr(self, "info_", {}).get("codebook")


# ================================================================================== evaluation


def _per_id(y: np.ndarray, p: np.ndarray, ids: list) -> dict:
    out = {}
    for i in ids:
        tp = int(np.sum((y == i) & (p == i)))
        n_true, n_pred = int(np.sum(y == i)), int(np.sum(p == i))
        out[str(i)] = {"support": n_true, "predicted": n_pred,
                       "precision": tp / n_pred if n_pred else None, "recall": tp / n_true if n_true else None}
    return out


def _confusion(y: np.ndarray, p: np.ndarray, ids: list) -> np.ndarray:
    pos = {v: k for k, v in enumerate(ids)}
    cm = np.zeros((len(ids), len(ids)), np.int64)
    for a, b in zip(y, p):
        if a in pos and b in pos:
            cm[pos[a], pos[b]] += 1
    return cm


def _plot_confusion(cm: np.ndarray, ids: list, title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(ids)
    rows = cm.sum(axis=1, keepdims=True)
    frac = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
    size = 3.2 + 0.17 * n
    fig, ax = plt.subplots(figsize=(size + 1.0, size), dpi=110)
    im = ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(n), [str(i) for i in ids], fontsize=7 if n > 16 else 9, rotation=90 if n > 16 else 0)
    ax.set_yticks(range(n), [str(i) for i in ids], fontsize=7 if n > 16 else 9)
    ax.set_xlabel("predicted LED-ID")
    ax.set_ylabel("true LED-ID")
    ax.set_title(_wrap(title, 70), fontsize=9)
    if n <= 16:
        for i in range(n):
            for j in range(n):
                if cm[i, j]:
                    ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=7,
                            color="white" if frac[i, j] > 0.5 else "black")
    else:
        # Too small for numbers: circle the off-diagonal cells that hold errors.
        ii, jj = np.nonzero((cm > 0) & ~np.eye(n, dtype=bool))
        ax.scatter(jj, ii, s=30, facecolors="none", edgecolors="red", linewidths=0.8)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="fraction of true ID's detections")
    fig.tight_layout()
    buf = _fig_png(fig)
    plt.close(fig)
    atomic_write_bytes(path, buf)


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def _fig_png(fig) -> bytes:
    import io

    b = io.BytesIO()
    # No timestamp metadata: the same results give the same bytes.
    fig.savefig(b, format="png", metadata={"Software": None})
    return b.getvalue()


def _height_bins(z: np.ndarray, correct: np.ndarray, edges: np.ndarray) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (z >= lo) & (z < hi) if hi < edges[-1] else (z >= lo) & (z <= hi)
        out.append({"z_lo_m": float(lo), "z_hi_m": float(hi), "n": int(m.sum()),
                    "accuracy": float(correct[m].mean()) if m.any() else None})
    return out


def _plot_heights(bins: list, title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=110)
    xs = [0.5 * (b["z_lo_m"] + b["z_hi_m"]) for b in bins if b["n"]]
    ys = [100 * b["accuracy"] for b in bins if b["n"]]
    w = bins[0]["z_hi_m"] - bins[0]["z_lo_m"] if bins else 0.1
    bars = ax.bar(xs, ys, width=0.85 * w, color="#4a7fb5")
    for b, n in zip(bars, [b["n"] for b in bins if b["n"]]):
        ax.text(b.get_x() + b.get_width() / 2, 2, f"n={n}", ha="center", fontsize=7, color="white", rotation=90)
    ax.set_xlabel("camera height z (m)")
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 102)
    ax.set_title(_wrap(title, 60), fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    buf = _fig_png(fig)
    plt.close(fig)
    atomic_write_bytes(path, buf)


def evaluate_model(model: LedIdClassifier, table: FeatureTable, out: str | Path | None = None, *,
                   predictions: bool = True, title: str | None = None) -> dict:
    """Score a model on a feature table; optionally write the report files.

    Parameters
    ----------
    model : LedIdClassifier
    table : FeatureTable
        From :func:`extract_features` of a dataset the model was not trained on.
    out : path, optional
        Folder for ``metrics.json``, ``confusion.png``, ``accuracy_vs_height.png``
        and (``predictions=True``) ``predictions.csv``.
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
    cm = _confusion(y, pred, ids)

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
        "per_id": _per_id(y, pred, ids),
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
        _plot_confusion(cm, ids, ttl, out / "confusion.png")
        _plot_heights(summary["accuracy_by_height"], ttl, out / "accuracy_vs_height.png")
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


# ======================================================================================== CLI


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


def _parse_shrinkage(text: str):
    t = str(text).strip().lower()
    if t == "auto":
        return "auto"
    if t in ("none", "0", "off"):
        return None
    try:
        v = float(t)
    except ValueError:
        raise VlpSimError(f"--shrinkage must be auto, none or a number in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise VlpSimError(f"--shrinkage must be in [0, 1], got {v}")
    return v


def _cmd_train(args) -> int:
    args.shrinkage_text = args.shrinkage
    args.shrinkage = _parse_shrinkage(args.shrinkage)
    if args.workers < 1:
        raise VlpSimError("--workers must be at least 1")
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise VlpSimError(f"--out: {out} is a folder; give the model file's path (e.g. models/my_model.json)")
    t0 = time.perf_counter()
    clf, held = train_model(args.dataset, args.features, args.model, C=args.C, shrinkage=args.shrinkage,
                            test_fraction=args.test_fraction,
                            seed=args.seed, workers=args.workers, min_confidence=args.min_confidence)
    clf.info_["command"] = "vlp-sim train " + " ".join(
        [*(Path(d).name for d in args.dataset), f"--features {args.features}", f"--model {args.model}"]
        + ([f"--C {args.C}"] if args.model == "svm" else [f"--shrinkage {args.shrinkage_text}"])
        + ([f"--test-fraction {args.test_fraction}"] if args.test_fraction else []))
    clf.save(out)
    msg = (f"trained {args.model}/{args.features} on {clf.info_['train_samples']} LEDs "
           f"({clf.info_['train_poses']} poses, IDs {clf.classes_.tolist()}): "
           f"train accuracy {100 * clf.info_['train_accuracy']:.2f} %")
    if held is not None:
        msg += f", held-out poses {100 * held['accuracy']:.2f} % ({held['counts']['detected']} LEDs)"
    print(f"{msg}; {time.perf_counter() - t0:.1f} s -> {out}", file=sys.stderr)
    return 0


def _cmd_evaluate(args) -> int:
    if args.workers < 1:
        raise VlpSimError("--workers must be at least 1")
    from .cli import _existing_file, _out_dir

    clf = LedIdClassifier.load(_existing_file(args.model, "MODEL"))
    out = _out_dir(args.out)
    table = extract_features(args.dataset, workers=args.workers)
    s = evaluate_model(clf, table, out, predictions=args.predictions)
    c = s["counts"]
    if s["ids_not_in_model"]:
        print(f"note: IDs {s['ids_not_in_model']} of the dataset are not in the model", file=sys.stderr)
    acc = s["accuracy"]
    print(f"{table.meta.get('dataset')}: accuracy {100 * acc:.2f} % on {c['detected']} detected LEDs "
          f"({s['errors']} errors; {c['missed']} of {c['labelled_leds']} labelled LEDs not detected, "
          f"{c['spurious_detections']} spurious detections) -> {out}" if acc is not None else
          f"{table.meta.get('dataset')}: no LED detected -> {out}", file=sys.stderr)
    return 0


@command
def _register(sub) -> None:
    p = sub.add_parser("train", help="train an LED-ID classifier on one or more datasets")
    p.add_argument("dataset", nargs="+", metavar="DATASET", help="dataset folder(s) from `vlp-sim dataset`")
    p.add_argument("--features", choices=FEATURE_KINDS, default="extended",
                   help="paper: area, bright stripes, duty; extended: + stripe period, radius etc.; "
                        "invariant: duty and period only (default extended)")
    p.add_argument("--model", choices=MODELS, default="lda", help="lda (Fisher) or svm (linear) (default lda)")
    p.add_argument("--C", type=float, default=1.0, help="SVM regularisation (default 1.0)")
    p.add_argument("--shrinkage", default="auto", metavar="auto|none|S",
                   help="LDA covariance shrinkage: auto (Ledoit-Wolf, default), none, or a number in [0, 1]")
    p.add_argument("--test-fraction", type=float, help="hold out this fraction of the poses and report on it")
    p.add_argument("--min-confidence", type=float, default=0.0,
                   help="train only on detections at least this confident (default 0: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split by pose and the SVM (default 0)")
    p.add_argument("--workers", type=int, default=1, help="processes running the detector (default 1)")
    p.add_argument("--out", required=True, help="model file to write (JSON), e.g. models/paper_rig.json")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate-id", help="score an LED-ID model on a dataset")
    p.add_argument("model", metavar="MODEL", help="model file from `vlp-sim train`")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder from `vlp-sim dataset`")
    p.add_argument("--out", required=True, help="folder for metrics.json, confusion.png, ...")
    p.add_argument("--workers", type=int, default=1, help="processes running the detector (default 1)")
    p.add_argument("--predictions", action=argparse_bool(), default=True,
                   help="write predictions.csv (one row per detected LED; default on)")
    p.set_defaults(func=_cmd_evaluate)


def argparse_bool():
    import argparse

    return argparse.BooleanOptionalAction
