"""Record what ``detect_leds`` returns on every frame a set of tests gives it, and compare two records.

    .venv/bin/python scripts/detection_identity.py record OUT.pkl [pytest arguments ...]
    .venv/bin/python scripts/detection_identity.py compare A.pkl B.pkl

For changes that must not change a detection (a faster kernel, a refactor): record on
the code before and after and compare. ``record`` runs pytest in this process with
``detect_leds`` wrapped: every call's frame (by SHA-1 of its shape, dtype, arguments and
bytes) keeps its observations (every field) and the ``stats`` the call fills, and the
test that made it. ``compare`` reports the frames whose records differ, field by field
(NaN equals NaN), and exits 1 when any does, 2 on bad input. Example (2-4 min):

    .venv/bin/python scripts/detection_identity.py record /tmp/before.pkl tests/test_detection.py \\
        tests/test_luminaires.py tests/test_real_photos.py tests/test_halls.py tests/test_locate.py
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import pickle
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class _Recorder:
    """pytest plugin: wraps ``detect_leds`` wherever vlp_sim has bound it."""

    def __init__(self, out: Path):
        self.out = out
        self.records: dict = {}

    def pytest_configure(self, config):
        import vlp_sim.vlp.detection as det

        original = det.detect_leds

        def detect_leds(image, *args, **kw):
            stats = kw.pop("stats", None)
            mine = {} if stats is None else stats
            obs = original(image, *args, stats=mine, **kw)
            key = _key(image, args, kw)
            if key not in self.records:
                self.records[key] = {"test": os.environ.get("PYTEST_CURRENT_TEST", "?"),
                                     "observations": [dataclasses.astuple(o) for o in obs],
                                     "stats": dict(sorted(mine.items()))}
            return obs

        detect_leds.__doc__ = original.__doc__
        for name, module in list(sys.modules.items()):
            if name.startswith("vlp_sim") and getattr(module, "detect_leds", None) is original:
                module.detect_leds = detect_leds

    def pytest_sessionfinish(self, session, exitstatus):
        self.out.write_bytes(pickle.dumps(self.records))
        print(f"\ndetection_identity: {len(self.records)} frames recorded in {self.out}")


def _key(image, args, kw) -> str:
    import numpy as np

    a = np.ascontiguousarray(image)
    h = hashlib.sha1(repr((a.shape, str(a.dtype), args, sorted(kw.items()))).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _same(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    if isinstance(x, (tuple, list)) and isinstance(y, (tuple, list)):
        return len(x) == len(y) and all(_same(p, q) for p, q in zip(x, y))
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    return type(x) is type(y) and x == y


def compare(a_path: str, b_path: str) -> int:
    try:
        a, b = (pickle.loads(Path(p).read_bytes()) for p in (a_path, b_path))
    except (OSError, pickle.UnpicklingError, EOFError) as e:
        print(f"detection_identity: cannot read a record: {e}", file=sys.stderr)
        return 2
    common = sorted(set(a) & set(b))
    print(f"{len(a)} and {len(b)} frames recorded, {len(common)} in both")
    bad = 0
    for k in common:
        if not _same(a[k], b[k]):
            bad += 1
            ra, rb = a[k], b[k]
            print(f"differs: {ra['test']} ({k[:10]}): {len(ra['observations'])} vs {len(rb['observations'])} "
                  f"observations; stats {'equal' if _same(ra['stats'], rb['stats']) else 'differ'}")
    print(f"{bad} frames differ")
    return 1 if bad else 0


def main(argv: list[str]) -> int:
    if len(argv) >= 2 and argv[0] == "record":
        import pytest

        return pytest.main(["-p", "no:cacheprovider", *argv[2:]], plugins=[_Recorder(Path(argv[1]))])
    if len(argv) == 3 and argv[0] == "compare":
        return compare(argv[1], argv[2])
    print(__doc__.strip().splitlines()[2], file=sys.stderr)
    print(__doc__.strip().splitlines()[3], file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
