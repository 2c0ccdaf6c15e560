"""Choosing and starting a Mitsuba variant.

Mitsuba's LLVM variants need the system's LLVM shared library (LLVM 19 here;
14 is refused as too old, 15 and 16 abort on the first render). We point
Dr.Jit at a suitable library before the first import, and fall back to a scalar
variant, with a one-line notice on stderr, when no LLVM variant starts.
"""
from __future__ import annotations

import glob
import os
import sys

_PREFERRED = ("llvm_ad_mono", "llvm_ad_rgb", "scalar_rgb")
_active: str | None = None
_failed: set = set()


def _find_libllvm() -> str | None:
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    candidates = []
    for pattern in ("/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib/*-linux-gnu/libLLVM-*.so*",
                    "/usr/lib/*-linux-gnu/libLLVM.so.*", "/usr/local/lib/libLLVM*.so*"):
        candidates += glob.glob(pattern)

    def major(p: str) -> int:
        import re
        m = re.search(r"(?:llvm-|LLVM-|LLVM\.so\.)(\d+)", p)
        return int(m.group(1)) if m else 0

    good = [p for p in candidates if major(p) >= 17]
    return max(good, key=major) if good else None


def set_variant(preferred: str | None = None) -> str:
    """Activate a Mitsuba variant and return its name.

    Parameters
    ----------
    preferred : str, optional
        Variant to try first (e.g. ``"llvm_ad_mono"``); the others follow in the
        order ``llvm_ad_mono``, ``llvm_ad_rgb``, ``scalar_rgb``.
    """
    global _active
    if _active is not None and (preferred is None or preferred == _active or preferred in _failed):
        return _active
    lib = _find_libllvm()
    if lib and "DRJIT_LIBLLVM_PATH" not in os.environ:
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    order = ([preferred] if preferred else []) + [v for v in _PREFERRED if v != preferred]
    with _quiet_stderr():
        import mitsuba as mi
        v, errors = _first_working(mi, order)
    _failed.update(e.split(":")[0] for e in errors)
    if v is None:
        raise RuntimeError("no Mitsuba variant could be started: " + "; ".join(errors))
    _active = v
    if v.startswith("scalar") and any(o.startswith("llvm") for o in order):
        print(f"vlp_sim: no LLVM variant could start ({errors[0] if errors else 'unknown reason'}); "
              f"using {v} (about 4x slower)", file=sys.stderr)
    return v


class _quiet_stderr:
    """Silence C-level stderr while probing variants (Dr.Jit prints its own failure lines)."""

    def __enter__(self):
        try:
            sys.stderr.flush()
            self._saved = os.dup(2)
            self._null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(self._null, 2)
        except OSError:
            self._saved = None
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
            os.close(self._null)
        return False


def _first_working(mi, order) -> tuple:
    errors = []
    for v in order:
        if v not in mi.variants():
            errors.append(f"{v}: not built")
            continue
        try:
            mi.set_variant(v)
            if v.startswith("llvm"):
                import drjit as dr
                # A tiny kernel proves the JIT really starts (a missing LLVM raises here).
                x = dr.llvm.Float([1.0, 2.0])
                dr.eval(x + 1.0)
            return v, errors
        except Exception as exc:  # noqa: BLE001 - any start failure means try the next variant
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if "could not be found" in msg:
                msg = "the LLVM shared library was not found; install libllvm19 or set DRJIT_LIBLLVM_PATH"
            errors.append(f"{v}: {msg}")
    return None, errors


def active_variant() -> str | None:
    """The variant started by :func:`set_variant`, or None."""
    return _active


def versions() -> dict:
    """Versions of vlp_sim, mitsuba and drjit."""
    from .version import __version__
    out = {"vlp_sim": __version__}
    try:
        import mitsuba
        import drjit
        out["mitsuba"] = mitsuba.__version__
        out["drjit"] = drjit.__version__
    except Exception:  # noqa: BLE001
        pass
    return out
