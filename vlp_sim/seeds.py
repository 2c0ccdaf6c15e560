"""Every random stream of vlp_sim, derived from a run's root seed and integer keys only.

A frame's PWM phases and noise depend on (root seed, frame index); a pose's
Mitsuba sample seed on (root seed, pose index); a dataset plan's draws on (root
seed, purpose, index). Nothing depends on the order of work, the number of
workers or the backend, which is what keeps a dataset's bytes the same however
it is run.
"""
from __future__ import annotations

import numpy as np


def frame_rng(seed: int, frame_index: int, stream: int = 0) -> np.random.Generator:
    """The random generator of one frame (PWM phases, sensor noise)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame_index), int(stream)]))


def mitsuba_seed(seed: int, pose_index: int) -> int:
    """Mitsuba's sample seed for one pose (a 31-bit integer)."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(pose_index), 0x6D69])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def plan_rng(seed: int, *keys: int) -> np.random.Generator:
    """The generator of one planning draw: ``keys`` say which (purpose, index)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(seed) >> 32, *map(int, keys)]))


__all__ = ["frame_rng", "mitsuba_seed", "plan_rng"]
