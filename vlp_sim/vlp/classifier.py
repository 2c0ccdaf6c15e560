"""The LED-ID classifier: Fisher LDA or a linear SVM on stripe features, stored as plain JSON.

Each LED of a rolling-shutter VLP system is driven with its own PWM frequency
and duty ratio, so its image is cut into bright and dark stripes whose period
(lines) and bright fraction identify it. :class:`LedIdClassifier`, a
scikit-learn classifier (``clone``, ``cross_val_score``, ``GridSearchCV`` and
``sklearn.metrics`` take it like any other), fits a ``StandardScaler`` +
``LinearDiscriminantAnalysis`` (the Fisher classifier) or ``StandardScaler`` +
linear ``SVC`` (one-vs-one, which separates the inner cells of a frequency x
duty grid that a one-vs-rest linear SVM cannot) and keeps only the fitted
numbers: scaler mean and scale, the linear decision functions and the classes.
Prediction is a numpy dot product on those numbers, for a freshly fitted model
and a loaded one alike.

:meth:`LedIdClassifier.save` writes JSON with a SHA-256 of its payload;
:meth:`LedIdClassifier.load` checks format, checksum, types and shapes and
refuses pickles, archives and edited files with a one-line
:class:`~vlp_sim.errors.VlpSimError`.

The paper's features are the LED image's area (px^2), its number of bright
stripes and the duty ratio of the bright stripes. Area and stripe count both
grow as the camera nears the LED; only the stripe period and the duty ratio are
distance-invariant, which is why the ``"extended"`` features add the period.
Training on datasets and evaluation reports live in :mod:`vlp_sim.study.led_id`.
"""
from __future__ import annotations

import hashlib
import math
import warnings
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from ..errors import VlpSimError
from ..io import MAX_MODEL_BYTES, atomic_write_bytes, json_bytes, parse_json, read_bytes_limited
from .features import feature_names, observation_features

__all__ = ["LedIdClassifier", "MODEL_FORMAT", "MODEL_SCHEMA", "MODELS"]

#: ``format`` field of a saved model file.
MODEL_FORMAT = "vlp_sim.led_id_model"
#: Version of the model file layout.
MODEL_SCHEMA = 1
MODELS = ("lda", "svm")


def _softmax(s: np.ndarray) -> np.ndarray:
    e = np.exp(s - s.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def _ovo_pairs(k: int) -> np.ndarray:
    # libsvm's order of the one-vs-one classifiers: (0,1), (0,2), ..., (1,2), ...
    return np.array([(i, j) for i in range(k) for j in range(i + 1, k)], dtype=np.int64).reshape(-1, 2)


class LedIdClassifier(ClassifierMixin, BaseEstimator):
    """LED-ID classifier on stripe features: Fisher LDA or a linear SVM, scaled inputs.

    A scikit-learn estimator (``BaseEstimator``, ``ClassifierMixin``): parameters in
    the constructor, ``fit(X, y)`` on a feature matrix returns ``self``, fitted
    attributes end in ``_``, ``score`` is the accuracy, so ``sklearn.base.clone``,
    ``cross_val_score`` and ``GridSearchCV`` work on it. Scaling and the decision
    functions are kept as plain arrays: predictions are a numpy dot product and a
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
    # get_params, set_params, __repr__ and score (accuracy) come from BaseEstimator
    # and ClassifierMixin; their tags (sklearn >= 1.6: __sklearn_tags__) say "classifier".

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "coef_")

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
        X : (n, F) array
            Feature matrix of kind ``self.features`` (:func:`~vlp_sim.vlp.features.observation_features`
            turns detections into one; a list of LedObservation is accepted too).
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

        from ..version import __version__ as vv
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
        pairs = self._pairs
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
        pairs = self._pairs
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
        pairs = self._pairs
        votes = np.bincount(np.where(s > 0, pairs[:, 0], pairs[:, 1]), minlength=len(self.classes_))
        return int(self.classes_[int(np.argmax(votes))])

    @property
    def _pairs(self) -> np.ndarray:
        p = getattr(self, "_pairs_cache", None)
        if p is None or len(p) != len(self.intercept_):
            p = self._pairs_cache = _ovo_pairs(len(self.classes_))
        return p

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
        if not isinstance(path, (str, Path)):
            raise TypeError(f"LedIdClassifier.load: path must be a str or Path, got {type(path).__name__}")
        p = Path(path)
        where = f"model {p}"
        try:
            # A regular file of at most MAX_MODEL_BYTES, read without blocking: a
            # device (/dev/zero), a FIFO or a symlink to them is refused unread.
            raw = read_bytes_limited(p, MAX_MODEL_BYTES, "model file")
        except VlpSimError as exc:
            raise VlpSimError(f"model {exc}") from None
        if not raw.strip():
            raise VlpSimError(f"{where}: empty file, not a vlp_sim JSON model")
        head = raw.lstrip()[:1]
        if raw[:1] == b"\x80" or (head != b"{" and raw.rstrip()[-1:] == b"."):
            # Protocol 2+ pickles start with PROTO (0x80); older ones end with STOP ('.').
            raise VlpSimError(f"{where}: looks like a Python pickle; refusing to load it "
                              "(pickles run code; vlp_sim models are JSON written by `vlp-sim train`)")
        if raw[:4] in (b"PK\x03\x04", b"\x93NUM") or raw[:2] == b"\x1f\x8b":
            raise VlpSimError(f"{where}: a binary archive (zip/npy/gzip, e.g. joblib), not a vlp_sim JSON model")
        if head != b"{":
            raise VlpSimError(f"{where}: not a vlp_sim JSON model (it does not start with '{{')")
        try:
            # Refuses NaN, Infinity, 1e999 and nesting deeper than MAX_JSON_DEPTH.
            doc = parse_json(raw, where)
        except VlpSimError as exc:
            raise VlpSimError(f"{str(exc).replace(where + ': not valid JSON', where + ': not a vlp_sim JSON model')}"
                              ) from None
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
