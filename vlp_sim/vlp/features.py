"""LED-ID feature vectors of detected LEDs (paper Section 2.1; DESIGN notes: docs/design.md, section 6).

The detector (:meth:`vlp_sim.vlp.detection.LedObservation.features`) defines the
``"paper"`` and ``"extended"`` columns; this module adds the ``"invariant"``
subset and turns lists of observations into feature matrices, so that the
classifier and the dataset feature tables share one definition of a feature.
"""
from __future__ import annotations

import numpy as np

from ..errors import VlpSimError
from .detection import FEATURES_EXTENDED, FEATURES_PAPER

__all__ = ["FEATURE_KINDS", "FEATURES_INVARIANT", "FEATURES_PAPER", "FEATURES_EXTENDED", "feature_names",
           "observation_features"]

#: Feature kinds: the two of :meth:`vlp_sim.detection.LedObservation.features`, and
#: ``"invariant"``, the extended columns that do not change with distance.
FEATURE_KINDS = ("paper", "extended", "invariant")
#: Columns of ``"invariant"``: a linear model given only these cannot extrapolate badly in
#: distance, where one given area or radius may (results/led_id/README.md).
FEATURES_INVARIANT = ("duty_ratio", "stripe_period_rows", "stripe_frequency_per_row", "period_measured")


def feature_names(kind: str) -> tuple:
    """Column names of the feature vectors of ``kind`` ("paper", "extended" or "invariant")."""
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
        idx = [FEATURES_EXTENDED.index(n) for n in names]
        return np.stack([o.features("extended")[idx] for o in obs]).astype(float, copy=False)
    return np.stack([o.features(kind) for o in obs]).astype(float, copy=False)
