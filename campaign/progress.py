"""Progress on rank 0: realizations done/running/failed/total, rate, ETA, grain-steps/s.

On a terminal the line is rewritten in place (``\\r``) about twice a second; in a batch log a
plain line is printed every ``interval`` seconds and at the end. Rates count only the work of
this session (a resumed campaign's earlier work would otherwise inflate them). The ETA divides
the estimated cost still to run by the cost finished per second so far (both from
``kernel.estimate_cost``), so it is not fooled by longest-first order.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class Progress:
    def __init__(self, name: str, total: int, total_cost: float, *, interval: float = 30.0,
                 stream: TextIO | None = None, tty: bool | None = None):
        self.name, self.total, self.remaining_cost = name, total, total_cost
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval = 0.5 if self.tty else interval
        self.started = time.monotonic()
        self.last = -1e9
        self.session_done = 0
        self.session_cost = 0.0
        self.session_grain_steps = 0
        self.counts = {"done": 0, "running": 0, "failed": 0, "pending": total}
        self._width = 0

    def record(self, cost: float, grain_steps: int) -> None:
        """A task finished (done or failed) in this session."""
        self.session_done += 1
        self.session_cost += cost
        self.remaining_cost = max(self.remaining_cost - cost, 0.0)
        self.session_grain_steps += grain_steps

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.started, 1e-9)
        c = self.counts
        rate = self.session_done / elapsed * 3600.0
        eta = (self.remaining_cost / (self.session_cost / elapsed)
               if self.session_cost > 0 else float("nan"))
        if c["pending"] == 0 and c["running"] == 0:
            eta = 0.0
        return (f"{self.name}: {c['done']}/{self.total} done, {c['running']} running, "
                f"{c['failed']} failed, {c['pending']} pending | {rate:.1f} realizations/h | "
                f"ETA {_duration(eta)} | {self.session_grain_steps / elapsed:.3g} grain-steps/s"
                f" | elapsed {_duration(elapsed)}")

    def tick(self, counts: dict[str, int], force: bool = False) -> None:
        self.counts = counts
        now = time.monotonic()
        if not force and now - self.last < self.interval:
            return
        self.last = now
        text = self.line()
        if self.tty:
            pad = max(self._width - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str, stream: TextIO | None = None) -> None:
        """Print a line without breaking the live line on a terminal."""
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0
            self.last = -1e9
        out = stream or self.stream
        out.write(text + "\n")
        out.flush()

    def close(self, counts: dict[str, int]) -> None:
        self.tick(counts, force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
