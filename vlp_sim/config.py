"""Reading and validating TOML configuration.

Every configuration file (scenes, LED profiles, experiments) goes through the
helpers here so that any mistake is reported the same way: one line naming the
file, the dotted key and what was expected.
"""
from __future__ import annotations

import difflib
import math
import sys
from pathlib import Path
from typing import Any, Iterable, Sequence

from .errors import ConfigError, VlpSimError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised only on Python 3.10
    import tomli as tomllib


def load_toml(path: str | Path) -> dict:
    """Parse a TOML file, turning every failure into a :class:`ConfigError`.

    The file is read with :func:`vlp_sim.io.read_bytes_limited` (a regular file of
    at most :data:`vlp_sim.io.MAX_CONFIG_BYTES`), so a device, a pipe or a huge
    file is refused before it is read.
    """
    from .io import MAX_CONFIG_BYTES, read_bytes_limited

    p = Path(path)
    try:
        raw = read_bytes_limited(p, MAX_CONFIG_BYTES, "config file")
    except VlpSimError as exc:
        msg = str(exc)
        prefix = f"{p}: "
        raise ConfigError(p, "", msg[len(prefix):] if msg.startswith(prefix) else msg) from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "", f"malformed TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(p, "", f"cannot be read: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except RecursionError:
        raise ConfigError(p, "", "malformed TOML: arrays or tables nested too deeply") from None


_MISSING = object()

#: Callbacks told of every key a typed getter of :class:`Section` reads, as
#: ``fn(section, name, getter, default, doc, units, spec, caller_frame)``. Empty
#: except while :mod:`vlp_sim.doc_keys` builds ``docs/config_reference.md``: the
#: reference of every config key comes from the getters themselves, so it cannot
#: drift from them. ``doc`` and ``units`` are the getters' optional keywords.
KEY_LISTENERS: list = []


class Section:
    """A typed, path-aware view of one table of a TOML document.

    Each getter records the key it read; :meth:`finish` then rejects unknown keys
    with a did-you-mean suggestion.

    Parameters
    ----------
    data : dict
        The parsed table.
    path : Path
        File the table came from (for messages).
    prefix : str
        Dotted key of this table inside the file ("" for the root).
    """

    #: Default meaning "this key must be present".
    REQUIRED = _MISSING

    def __init__(self, data: Any, path: str | Path, prefix: str = ""):
        self.path = Path(path)
        self.prefix = prefix
        if not isinstance(data, dict):
            raise ConfigError(self.path, prefix or "<root>", f"expected a table, got {_tname(data)}")
        self.data = data
        self._seen: set[str] = set()

    # -- plumbing ---------------------------------------------------------------
    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, message: str) -> ConfigError:
        return ConfigError(self.path, self.key(name), message)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None, *, doc: str | None = None, units: str | None = None) -> Any:
        """The value of ``name`` as parsed, unchecked (the caller validates it), or ``default``."""
        self._declare(name, "raw", default, doc, units)
        self._seen.add(name)
        return self.data.get(name, default)

    def mark_read(self, *names: str) -> None:
        """Declare keys that another parser validates, so :meth:`finish` does not reject them."""
        self._seen.update(names)

    def _declare(self, name: str, getter: str, default: Any, doc: str | None, units: str | None, **spec) -> None:
        """Tell :data:`KEY_LISTENERS` of a key read (not when one getter is built on another)."""
        if KEY_LISTENERS:
            caller = sys._getframe(2)
            if caller.f_code.co_filename != __file__:
                for fn in KEY_LISTENERS:
                    fn(self, name, getter, default, doc, units, spec, caller)

    def _raw(self, name: str, default: Any) -> Any:
        self._seen.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            close = difflib.get_close_matches(name, [k for k in self.data if isinstance(k, str)], n=1)
            hint = f" (found '{close[0]}': a typo?)" if close else ""
            raise self.error(name, "missing required key" + hint)
        return default

    def allow(self, keys) -> None:
        """Reject, before anything is read, keys outside ``keys`` (so a typo is
        reported as such rather than as the missing key it was meant to be)."""
        keys = list(keys)
        for k in self.data:
            if k not in keys:
                close = difflib.get_close_matches(k, keys, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise self.error(k, f"unknown key{hint}; known keys here: {', '.join(sorted(keys))}")

    def finish(self) -> None:
        """Reject keys that no getter asked for."""
        unknown = [k for k in self.data if k not in self._seen]
        if unknown:
            k = unknown[0]
            close = difflib.get_close_matches(k, list(self._seen), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            known = ", ".join(sorted(self._seen))
            raise self.error(k, f"unknown key{hint}; known keys here: {known}")

    # -- typed getters ----------------------------------------------------------
    def section(self, name: str, optional: bool = False, *, doc: str | None = None) -> "Section":
        self._declare(name, "section", {} if optional else _MISSING, doc, None)
        raw = self._raw(name, {} if optional else _MISSING)
        return Section(raw, self.path, self.key(name))

    def sections(self, name: str, optional: bool = False, *, doc: str | None = None) -> list["Section"]:
        self._declare(name, "sections", [] if optional else _MISSING, doc, None)
        raw = self._raw(name, [] if optional else _MISSING)
        if not isinstance(raw, list):
            raise self.error(name, f"expected an array of tables ([[{name}]]), got {_tname(raw)}")
        return [Section(item, self.path, f"{self.key(name)}[{i}]") for i, item in enumerate(raw)]

    def number(self, name: str, default: Any = _MISSING, *, min: float | None = None,
               max: float | None = None, min_exclusive: bool = False,
               max_exclusive: bool = False, doc: str | None = None, units: str | None = None) -> float:
        self._declare(name, "number", default, doc, units, min=min, max=max, min_exclusive=min_exclusive,
                      max_exclusive=max_exclusive)
        v = self._raw(name, default)
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(name, f"expected a number, got {_tname(v)} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(name, f"expected a finite number, got {v}")
        _check_range(self, name, v, min, max, min_exclusive, max_exclusive)
        return v

    def integer(self, name: str, default: Any = _MISSING, *, min: int | None = None,
                max: int | None = None, doc: str | None = None, units: str | None = None) -> int:
        self._declare(name, "integer", default, doc, units, min=min, max=max)
        v = self._raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {_tname(v)} {v!r}")
        _check_range(self, name, v, min, max, False, False)
        return int(v)

    def boolean(self, name: str, default: Any = _MISSING, *, doc: str | None = None) -> bool:
        self._declare(name, "boolean", default, doc, None)
        v = self._raw(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"expected true or false, got {_tname(v)} {v!r}")
        return v

    def string(self, name: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None,
               doc: str | None = None, units: str | None = None) -> str:
        choices = None if choices is None else list(choices)
        self._declare(name, "string", default, doc, units, choices=choices)
        v = self._raw(name, default)
        if v is None:
            return v
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {_tname(v)} {v!r}")
        if choices is not None:
            if v not in choices:
                close = difflib.get_close_matches(v, choices, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise self.error(name, f"expected one of {', '.join(choices)}, got {v!r}{hint}")
        return v

    def vector(self, name: str, length: int | None = None, default: Any = _MISSING, *,
               min: float | None = None, max: float | None = None, doc: str | None = None,
               units: str | None = None) -> list[float]:
        self._declare(name, "vector", default, doc, units, length=length, min=min, max=max)
        v = self._raw(name, default)
        if v is None:
            return v
        if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise self.error(name, f"expected an array of numbers, got {v!r}")
        if length is not None and len(v) != length:
            raise self.error(name, f"expected {length} numbers, got {len(v)}")
        out = [float(x) for x in v]
        for x in out:
            if not math.isfinite(x):
                raise self.error(name, f"expected finite numbers, got {x}")
            _check_range(self, name, x, min, max, False, False)
        return out

    def range(self, name: str, default: Any = _MISSING, *, min: float | None = None,
              max: float | None = None, doc: str | None = None, units: str | None = None) -> tuple[float, float]:
        """A closed interval ``[lo, hi]`` given as a 2-array (or one number for lo = hi); None when unset and ``default`` is None."""
        self._declare(name, "range", default, doc, units, min=min, max=max)
        v = self._raw(name, default)
        if v is None and default is None:
            self._seen.add(name)
            return None  # an optional range left unset
        if isinstance(v, tuple):
            v = list(v)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v, v]
        self._seen.add(name)
        tmp = Section({name: v}, self.path, self.prefix)
        lo, hi = tmp.vector(name, 2, min=min, max=max)
        if lo > hi:
            raise self.error(name, f"expected [low, high] with low <= high, got [{lo}, {hi}]")
        return lo, hi

    def resource(self, name: str, kind: str, default: Any = _MISSING, *, doc: str | None = None) -> Path | None:
        """A shipped file given by name, or a user file given by path (relative to this file's folder).

        ``kind`` is one of :data:`vlp_sim.resources.KINDS`; see :func:`vlp_sim.resources.resolve`.
        """
        from .resources import resolve

        self._declare(name, "resource", default, doc, None, kind=kind)
        text = self.string(name, default)
        if text is None:
            return None
        try:
            return resolve(kind, text, self.path.parent)
        except VlpSimError as exc:
            raise self.error(name, str(exc)) from None



def file_kind(path: str | Path):
    """The ``kind`` a TOML config file states (``None`` when it states none)."""
    data = load_toml(path)
    return data.get("kind") if isinstance(data, dict) else None

def _check_range(sec: Section, name: str, v: float, lo, hi, lo_ex: bool, hi_ex: bool) -> None:
    if lo is not None and (v < lo or (lo_ex and v == lo)):
        op = ">" if lo_ex else ">="
        raise sec.error(name, f"expected a value {op} {lo}, got {v}")
    if hi is not None and (v > hi or (hi_ex and v == hi)):
        op = "<" if hi_ex else "<="
        raise sec.error(name, f"expected a value {op} {hi}, got {v}")


def _tname(v: Any) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean",
            int: "an integer", float: "a number"}.get(type(v), type(v).__name__)


def parse_floats(text: str, n: Sequence[int], what: str) -> list[float]:
    """Parse a comma-separated list of numbers typed on a command line.

    Parameters
    ----------
    text : str
        E.g. ``"-0.3,0.1,0,90"``.
    n : sequence of int
        Allowed counts of numbers.
    what : str
        Name of the option, for the error message.
    """
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise VlpSimError(f"{what}: expected {' or '.join(map(str, n))} comma-separated numbers, got {text!r}") from None
    if len(vals) not in n or not all(math.isfinite(v) for v in vals):
        raise VlpSimError(f"{what}: expected {' or '.join(map(str, n))} comma-separated finite numbers, got {text!r}")
    return vals
