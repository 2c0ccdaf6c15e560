"""Progress of long runs on stderr: a tqdm bar on a terminal, a plain log line at a steady interval elsewhere.

Off a terminal (a batch job, CI, ``nohup``, a pipe) a bar is useless and tqdm
disables itself, so a 10-minute run would print nothing until it ends. There
:class:`Progress` writes a line every ``VLP_SIM_PROGRESS_S`` seconds (default
10; a timer, so also while one long unit is running) with the count, the rate
and the time left, and one when work ends::

    dataset smoke: 96/384 frames (25 %), 3.1 frame/s, ETA 1m33s
    dataset smoke: 384/384 frames, 2m04s (3.1 frame/s)

Nothing is written before the first interval, so a run that fails at once
still reports its error as the only line.
"""
from __future__ import annotations

import os
import sys
import threading
import time

#: Seconds between two log lines off a terminal (environment ``VLP_SIM_PROGRESS_S`` overrides).
DEFAULT_INTERVAL_S = 10.0


def _interval() -> float:
    try:
        v = float(os.environ.get("VLP_SIM_PROGRESS_S", DEFAULT_INTERVAL_S))
    except ValueError:
        return DEFAULT_INTERVAL_S
    return v if v >= 0 else DEFAULT_INTERVAL_S


def _duration(s: float) -> str:
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{sec:02d}s" if m else f"{sec}s")


class Progress:
    """Counts work done; shows it as a tqdm bar on a terminal, as periodic log lines elsewhere.

    Parameters
    ----------
    total : int
        Units of work in all.
    desc : str
        What is being done (``"dataset smoke"``).
    unit : str
        Name of one unit (``"frame"``).
    initial : int
        Units already done (a resumed run).
    enabled : bool
        False: show nothing.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    """

    def __init__(self, total: int, desc: str, unit: str = "frame", initial: int = 0, enabled: bool = True,
                 stream=None):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.n = self.initial = int(initial)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.bar = None
        self.t0 = time.monotonic()
        self.interval = _interval()
        self.lines = 0
        self._stop = threading.Event()
        self._timer = None
        if not enabled:
            return
        isatty = getattr(self.stream, "isatty", None)
        if isatty is not None and isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.initial, unit=unit, desc=desc, file=self.stream,
                            dynamic_ncols=True)
        elif self.interval > 0:
            self._timer = threading.Thread(target=self._tick, name="vlp_sim-progress", daemon=True)
            self._timer.start()

    def _tick(self) -> None:
        while not self._stop.wait(self.interval):
            self._line(self.status())

    def _line(self, text: str) -> None:
        self.lines += 1
        print(text, file=self.stream, flush=True)

    def status(self) -> str:
        """The log line for the current count: done/total, percentage, rate and ETA."""
        elapsed = time.monotonic() - self.t0
        done_here = self.n - self.initial
        pct = 100.0 * self.n / self.total if self.total else 100.0
        text = f"{self.desc}: {self.n}/{self.total} {self.unit}s ({pct:.0f} %)"
        if done_here > 0 and elapsed > 0:
            rate = done_here / elapsed
            text += f", {rate:.3g} {self.unit}/s, ETA {_duration((self.total - self.n) / rate)}"
        return text

    def update(self, n: int = 1) -> None:
        """Count ``n`` more units done."""
        self.n += int(n)
        if self.enabled and self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        """Finish: close the bar, or stop the timer and write the last line (count and wall time).

        The last line is left out when nothing was done and nothing written (a run
        that failed at once, or had nothing left to do).
        """
        if not self.enabled:
            return
        self.enabled = False
        if self.bar is not None:
            self.bar.close()
            self.bar = None
            return
        if self._timer is not None:
            self._stop.set()
            self._timer.join()
        if self.n == self.initial and not self.lines:
            return
        elapsed = time.monotonic() - self.t0
        self._line(f"{self.desc}: {self.n}/{self.total} {self.unit}s, {_duration(elapsed)}"
                   + (f" ({(self.n - self.initial) / elapsed:.3g} {self.unit}/s)" if elapsed > 0 and
                      self.n > self.initial else ""))

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


__all__ = ["Progress", "DEFAULT_INTERVAL_S"]
