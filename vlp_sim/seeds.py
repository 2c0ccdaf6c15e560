"""Every random stream of vlp_sim, derived from a run's root seed and integer keys only.

A frame's PWM phases and noise depend on (root seed, frame index); a pose's
Mitsuba sample seed on (root seed, pose index); a dataset plan's draws on (root
seed, purpose, index). Nothing depends on the order of work, the number of
workers or the backend, which is what keeps a dataset's bytes the same however
it is run.

A root seed is any integer in [0, 2**64). All 64 bits enter every stream: the
seed is split into two 32-bit words, both of which go into NumPy's
``SeedSequence`` (so ``1`` and ``2**32 + 1`` give unrelated streams).
"""
from __future__ import annotations

import numpy as np

from .errors import VlpSimError

#: Largest root seed plus one.
SEED_LIMIT = 1 << 64


def seed_words(seed: int) -> list[int]:
    """The root seed as two 32-bit words ``[low, high]``; refuses seeds outside [0, 2**64)."""
    s = int(seed)
    if not 0 <= s < SEED_LIMIT:
        raise VlpSimError(f"seed must be an integer in [0, 2**64), got {seed}")
    return [s & 0xFFFFFFFF, s >> 32]


def frame_rng(seed: int, frame_index: int, stream: int = 0) -> np.random.Generator:
    """The random generator of one frame (PWM phases, sensor noise)."""
    return np.random.default_rng(np.random.SeedSequence([*seed_words(seed), int(frame_index), int(stream)]))


def mitsuba_seed(seed: int, pose_index: int) -> int:
    """Mitsuba's sample seed for one pose (a 31-bit integer)."""
    ss = np.random.SeedSequence([*seed_words(seed), int(pose_index), 0x6D69])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def plan_rng(seed: int, *keys: int) -> np.random.Generator:
    """The generator of one planning draw: ``keys`` say which (purpose, index)."""
    return np.random.default_rng(np.random.SeedSequence([*seed_words(seed), *map(int, keys)]))


def fixed_pattern_rng(seed: int, stream: int) -> np.random.Generator:
    """The generator of a sensor's fixed-pattern noise maps (PRNU, DSNU).

    Fixed-pattern noise belongs to the camera, not to a frame: it depends on the
    sensor's own ``fixed_pattern_seed`` and the map (``stream``) only.
    """
    return np.random.default_rng(np.random.SeedSequence([*seed_words(seed), int(stream), 0x46504E]))


__all__ = ["SEED_LIMIT", "seed_words", "frame_rng", "mitsuba_seed", "plan_rng", "fixed_pattern_rng"]
