"""Progress on rank 0: realizations done/running/failed/total, rate, ETA, grain-steps/s.

On a terminal the line is rewritten in place (``\\r``) about twice a second; in a batch log a
plain line is printed every ``interval`` seconds and at the end. Rates count only the work of
this session (a resumed campaign's earlier work would otherwise inflate them), including the
grain-steps running tasks report after each chunk, so they are live before any realization
finishes. The ETA (:func:`eta`) divides the estimated cost still to run by the estimated cost
done per second so far (both from ``kernel.estimate_cost``), so it is not fooled by
longest-first order; before anything has been measured it is the estimate alone. Speeds and
the ETA are measured from the first report of work (a chunk or a finished task), not from the
start: the minutes the ranks spend compiling kernels and settling packings before it would
otherwise read as a crawl (a first line of 10⁴ grain-steps/s and an ETA of 65 h, issue 25);
until that report the line says "no speed yet".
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


ESTIMATE, SPEED, MEASURED = "estimate", "estimate × speed", "measured"
"""What an ETA rests on: the cost estimate at the kernel's reference rate (nothing run yet);
the estimate at the grain-steps/s observed so far (no realization finished yet); the estimated
cost of finished realizations and running chunks per second."""


def eta(remaining_cost: float, ranks: int, elapsed: float, finished_cost: float = 0.0,
        running_cost: float = 0.0, finished: int = 0,
        baseline_cost: float = 0.0) -> tuple[float, str]:
    """Seconds to go and what they rest on (:data:`ESTIMATE`, :data:`SPEED`, :data:`MEASURED`).

    All costs are estimated core-seconds (``kernel.estimate_cost``). ``remaining_cost``: of the
    realizations not finished (running ones whole); ``finished_cost``: of the ``finished`` ones
    finished in this session; ``running_cost``: the part of the running (or interrupted) ones
    computed in this session, i.e. their grain-steps at the estimate's reference rate. Before
    any realization finishes this is the remaining estimate over ``ranks`` times the observed
    speed ratio (reference rate × ranks / observed grain-steps/s); before any chunk, the
    remaining estimate over ``ranks``. ``baseline_cost``: the part of the finished and running
    costs that was already done when ``elapsed`` began (the speed is that of the work since).
    """
    done = finished_cost + running_cost - baseline_cost
    left = max(remaining_cost - running_cost, 0.0)
    if done > 0 and elapsed > 0:
        return left / (done / elapsed), MEASURED if finished else SPEED
    return remaining_cost / max(ranks, 1), ESTIMATE


class Progress:
    def __init__(self, name: str, total: int, total_cost: float, *, interval: float = 30.0,
                 stream: TextIO | None = None, tty: bool | None = None, ranks: int = 1,
                 reference_rate: float | None = None):
        self.name, self.total, self.remaining_cost = name, total, total_cost
        self.ranks, self.reference_rate = ranks, reference_rate
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval = 0.5 if self.tty else interval
        self.started = time.monotonic()
        self.last = -1e9
        self.session_done = 0
        self.session_cost = 0.0
        self.session_grain_steps = 0
        self.running_steps: dict[str, tuple[int, float]] = {}
        """Task id -> (grain-steps of this attempt, their estimated core-seconds)."""
        self.running_total = 0
        self.running_cost = 0.0
        self.chunks = 0
        self.baseline: tuple[float, int, float] | None = None
        """(time, grain-steps, cost done) at the first report of work: speeds and the ETA are
        measured from there, since until then the ranks compile kernels and settle packings,
        and a rate over that time says nothing of the rate to come."""
        self.counts = {"done": 0, "running": 0, "failed": 0, "pending": total}
        self._width = 0

    def chunk(self, task_id: str, grain_steps: int, cost: float) -> None:
        """A running task of estimated ``cost`` (core-seconds) reported the grain-steps its
        attempt has computed so far (O(1)). Its part of the cost is capped at the whole: a
        realization that outruns its estimate must not make the ETA count work not done."""
        part = min(grain_steps / self.reference_rate, cost) if self.reference_rate else 0.0
        steps, old = self.running_steps.get(task_id, (0, 0.0))
        self.running_total += grain_steps - steps
        self.running_cost += part - old
        self.running_steps[task_id] = (grain_steps, part)
        self.chunks += 1
        self._start_clock()

    def _start_clock(self) -> None:
        if self.baseline is None:
            self.baseline = (time.monotonic(), self.grain_steps(),
                             self.session_cost + self.running_cost)

    def record(self, cost: float, grain_steps: int, task_id: str | None = None) -> None:
        """A task finished (done or failed) in this session; ``grain_steps``: of this attempt
        (its chunk reports, if any, are replaced by it)."""
        steps, part = self.running_steps.pop(task_id, (0, 0.0))
        self.running_total -= steps
        self.running_cost -= part
        self.session_done += 1
        self.session_cost += cost
        self.remaining_cost = max(self.remaining_cost - cost, 0.0)
        self.session_grain_steps += grain_steps
        self._start_clock()

    def grain_steps(self) -> int:
        """Grain-steps computed in this session: finished tasks and running tasks' chunks."""
        return self.session_grain_steps + self.running_total

    def line(self) -> str:
        now = time.monotonic()
        elapsed = max(now - self.started, 1e-9)
        c = self.counts
        rate = self.session_done / elapsed * 3600.0
        steps = self.grain_steps()
        if self.baseline is None or steps <= self.baseline[1]:
            # Nothing measured yet, or only the first report, which the speed is timed from.
            seconds, basis = eta(self.remaining_cost, self.ranks, elapsed)
            speed = "no speed yet (compiling, settling)"
        else:
            t0, steps0, cost0 = self.baseline
            working = max(now - t0, 1e-9)
            seconds, basis = eta(self.remaining_cost, self.ranks, working, self.session_cost,
                                 self.running_cost, self.session_done, cost0)
            speed = f"{(steps - steps0) / working:.3g} grain-steps/s"
        if c["pending"] == 0 and c["running"] == 0:
            seconds, basis = 0.0, MEASURED
        when = (f"{_duration(seconds)}" if basis == MEASURED
                else f"~{_duration(seconds)} ({basis})")
        return (f"{self.name}: {c['done']}/{self.total} done, {c['running']} running, "
                f"{c['failed']} failed, {c['pending']} pending | {rate:.1f} realizations/h | "
                f"ETA {when} | {speed} ({steps:.3g} so far)"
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
