"""Whole-discharge cross-check of hopperflow against LAMMPS (``campaign crosscheck``).

For each seed, one packing is settled by hopperflow (:class:`kernel.Realization`, from the
packing cache when it is there) and the lid is removed. From that opened state (t = 0) the
discharge is run twice, by our kernel and by LAMMPS, and the two are compared on

- N(t), the grains left in the system, on a common time grid (``--sample-interval``);
- the steady mass flux, by one estimator (:func:`kernel.realization.steady_mass_flux`, the
  10 %-90 % exit quantiles) applied to both lists of exit times;
- the empty time (the last exit, when every grain has left);
- the first jam: our side runs with jam detection on and shaking off, and LAMMPS is watched by
  the same rule (no grain in the monitor region below the outlet for t_check = 2 √(d_l/g)), so
  that at a jamming outlet both runs stop at their first jam and the flux is that up to it.

Trajectories are chaotic, so a single seed says little: over seeds each quantity is given as
mean ± standard deviation per side, with the relative difference of the means (LAMMPS against
hopperflow) and its standard error. docs/validation.md ("LAMMPS whole-discharge cross-check")
says what is matched, what differs and how to run it.

How LAMMPS is set up (the speed benchmark's :func:`setup_lammps`): the same grains (positions,
velocities, spins, diameters, disk masses and inertia), the wall particles with the lid removed
(frozen, so a grain-wall contact has the grain's mass as reduced mass), the exit line at
-exit_depth (LAMMPS's lower box boundary, below which atoms are dropped), the same Δt, skin and
contact law (k_n, k_t, γ_n, γ_t = γ_n/2, μ and the walls' own γ_n, μ_w), with ``clip_normal``
so that LAMMPS clips F_n at zero as our model does. LAMMPS integrates with velocity Verlet;
our side uses the scene's integrator (Gear by default; ``--set integrator=verlet`` for like with
like).

How LAMMPS's exit times are recovered: LAMMPS keeps no record of when it drops an atom, so it
is run in chunks of at most ``MAX_CHUNK`` (0.01 s). After each chunk the grains still present
are listed; a grain that has gone left between the last boundary at which it was seen above the
exit line and the first at which it was seen below it (or the end of the chunk in which it
vanished). Within that bracket its crossing time is the free-fall time from the state last seen
above the line (below the outlet the grains fall nearly freely), clipped to the bracket; so an
exit time is never wrong by more than one chunk, and for a grain in free fall it is exact.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.options import scene_overrides
from bench.lammps import (PAIR_STYLES, choose_pair_style, grain_state, import_lammps,
                          lammps_parameters, setup_lammps)
from kernel import layout as L
from kernel.geometry import rim_mask
from kernel.measurements import steady_mass_flux
from kernel.packing import default_cache_dir
from kernel.realization import KernelError, Realization
from kernel.scene import GRAVITY, Scene, SceneError

MAX_CHUNK = 0.01
"""Longest LAMMPS chunk between two listings of the grains present, s: the bound on an exit
time's error."""
MONITOR_WINDOW_STEPS = 10
"""LAMMPS reports the jam-monitor counts once per this many steps (their mean over the window,
> 0 when a grain was in the region at any of its steps), so a jam's start is known to this many
steps: at the default Δt 1.6e-4 s, 0.3 % of t_check."""
FLUX_TARGET = 0.03
"""Issue 9's target on the default scene: mean steady flux within 3 % of LAMMPS's."""
EMPTY_TARGET = 0.05
"""Issue 9's target on the default scene: mean empty time within 5 % of LAMMPS's."""
NO_BLOCKS = np.zeros((0, 2))
"""No shaking: the flow is never stopped and restarted within a run."""


# --- one discharge ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Discharge:
    """One side's run from the lid's removal.

    exit_time : [n] s after opening, NaN for a grain that never left; indexed by grain id.
    grain_mass : [n] kg, by grain id. status : "empty", "jammed", "stalled" or "time_limit".
    jam_time : start of the first jam (last time the monitor region was occupied), s, NaN if
        none; detection_time : when it was declared (jam_time + t_check), s.
    end_time : simulated time at which the run stopped, s. wall_time : seconds of computation
        (the discharge only). n_steps, grain_steps : steps and grain-steps integrated.
    """

    side: str
    status: str
    exit_time: np.ndarray
    grain_mass: np.ndarray
    jam_time: float
    detection_time: float
    end_time: float
    wall_time: float
    n_steps: int
    grain_steps: int


def settle_and_open(scene: Scene, seed: int, packing_cache: str | Path | bool | None = None,
                    ) -> Realization:
    """A realization of ``scene`` settled (or loaded from the packing cache) and opened at t = 0."""
    run = Realization(scene, seed, packing_cache=packing_cache)
    run.settle()
    return run


def opened_state(run: Realization) -> dict[str, np.ndarray]:
    """The grains and walls of an opened realization at t = 0, grains in grain-id order.

    Returns position [n, 2] (m), velocity [n, 2] (m/s), angular_velocity [n] (rad/s), diameter
    [n] (m), wall_position [n_wall, 2] (m, lid removed), and arch_height (m): the top of the
    column over the opening that the jam monitor searches for an arch.
    """
    if run.phase != "flowing" or run.time != 0.0:
        raise RuntimeError("opened_state needs a realization opened and not yet run "
                           f"(phase {run.phase!r}, t = {run.time} s)")
    st = run.state
    n = int(st["ist"][L.S_N])
    if n != run.scene.n_grains or not st["alive"][:n].all():
        raise RuntimeError("a grain left before the lid was removed")
    order = np.argsort(st["grain_id"][:n])
    inv_dt = 1.0 / run.scene.time_step
    diameter = 2.0 * st["radius"][:n][order]
    if not np.allclose(diameter, st["grain_diameter"], rtol=1e-12, atol=0.0):
        raise RuntimeError("grain diameters do not match the grain ids")
    return {
        "position": st["x"][:n, 0][order].copy(),
        "velocity": st["x"][:n, 1][order] * inv_dt,
        "angular_velocity": st["phi"][:n, 1][order] * inv_dt,
        "diameter": diameter,
        "wall_position": st["wall_base"].copy(),
        "arch_height": float(st["prm"][L.P_ARCH_HEIGHT]),
    }


def forget_springs(run: Realization) -> None:
    """Zero every tangential spring of ``run`` (grain-grain and grain-wall).

    LAMMPS cannot be handed the settled packing's springs, so it starts with none; with this our
    side starts from the identical state.
    """
    st = run.state
    st["pair_xi"][:] = 0.0
    st["wpair_xi"][:] = 0.0


def discharge_hopperflow(run: Realization) -> Discharge:
    """Run an opened realization (jam detection on, shaking off) to its end."""
    scene = run.scene
    if not scene.jam_detection or scene.shaking:
        raise ValueError("the cross-check runs with jam_detection = true and shaking = false")
    res = run.run(chunk=1.0)
    mass = scene.grain_mass(res.grain_diameter)
    jammed = res.n_jams > 0
    return Discharge(
        side="hopperflow", status=res.status, exit_time=res.exit_time, grain_mass=mass,
        jam_time=float(res.jam_time[0]) if jammed else math.nan,
        detection_time=float(res.detection_time[0]) if jammed else math.nan,
        end_time=float(res.end_time), wall_time=float(res.wall_time), n_steps=res.n_steps,
        grain_steps=res.grain_steps)


class ExitClock:
    """Exit times of grains from the lists of grains present at chunk boundaries.

    ``observe(t, ids, y, vy)`` is called at t = 0 and after every chunk with the 0-based ids of
    the grains present and their heights y (m) and vertical velocities vy (m/s). A grain absent
    at t left between the last boundary at which it was seen above ``exit_y`` and the first at
    which it was seen below it (or t); its exit time is the free-fall crossing of ``exit_y``
    from the state last seen above, clipped to that bracket.
    """

    def __init__(self, n_grains: int, exit_y: float, gravity: float = GRAVITY):
        self.exit_y = float(exit_y)
        self.gravity = float(gravity)
        self.exit_time = np.full(n_grains, np.nan)
        self._present = np.zeros(n_grains, bool)
        self._above_t = np.full(n_grains, np.nan)
        self._above_y = np.full(n_grains, np.nan)
        self._above_vy = np.full(n_grains, np.nan)
        self._below_t = np.full(n_grains, np.inf)
        self._started = False

    @property
    def n_present(self) -> int:
        """Grains present at the last observation."""
        return int(np.count_nonzero(self._present))

    def observe(self, t: float, ids: np.ndarray, y: np.ndarray, vy: np.ndarray) -> int:
        """Record the grains present at time ``t``; return how many left since the last call."""
        ids = np.asarray(ids, dtype=np.int64)
        y = np.asarray(y, dtype=float)
        vy = np.asarray(vy, dtype=float)
        now = np.zeros_like(self._present)
        now[ids] = True
        if not self._started:
            if np.any(y <= self.exit_y):
                raise ValueError("grains below the exit line at the start")
            self._started = True
        elif np.any(now & ~self._present):
            raise ValueError("a grain reappeared after it had left")
        gone = np.flatnonzero(self._present & ~now)
        if gone.size:
            lo = self._above_t[gone]
            hi = np.minimum(self._below_t[gone], t)
            drop = self._above_y[gone] - self.exit_y
            v = self._above_vy[gone]
            fall = (v + np.sqrt(v * v + 2.0 * self.gravity * drop)) / self.gravity
            self.exit_time[gone] = np.clip(lo + fall, lo, hi)
        self._present = now
        above = y > self.exit_y
        seen = ids[above]
        self._above_t[seen] = t
        self._above_y[seen] = y[above]
        self._above_vy[seen] = vy[above]
        late = ids[~above]  # below the line, not yet dropped by LAMMPS
        self._below_t[late] = np.minimum(self._below_t[late], t)
        return int(gone.size)


class _MonitorLog:
    """Reads the jam-monitor lines LAMMPS appends to a file (step, region count, count above)."""

    def __init__(self, path: str):
        self._fh = open(path, encoding="utf-8")
        self._rest = ""

    def read(self) -> np.ndarray:
        text = self._rest + self._fh.read()
        lines = text.split("\n")
        self._rest = lines.pop()  # an unfinished last line waits for the next read
        rows = [line.split() for line in lines if line and not line.startswith("#")]
        return np.array(rows, dtype=float).reshape(-1, 3)

    def close(self) -> None:
        self._fh.close()


def discharge_lammps(state: dict[str, np.ndarray], scene: Scene, *, chunk: float = MAX_CHUNK,
                     pair_style: str = "auto") -> tuple[Discharge, dict[str, Any]]:
    """Run the opened ``state`` (from :func:`opened_state`) in LAMMPS until it empties, jams,
    stalls or reaches scene.max_time. Returns the discharge and LAMMPS's set-up info."""
    if not 0.0 < chunk <= MAX_CHUNK:
        raise ValueError(f"chunk must be in (0, {MAX_CHUNK}] s, got {chunk!r}")
    dt = scene.time_step
    window = MONITOR_WINDOW_STEPS
    steps_per_chunk = int(chunk / dt) // window * window
    if steps_per_chunk < window:
        raise ValueError(f"chunk = {chunk} s is shorter than {window} time steps of {dt:g} s")
    n = len(state["diameter"])
    exit_y = -scene.exit_depth
    d_l = scene.large_diameter
    half = 0.5 * scene.outlet_width
    arch_top = float(state["arch_height"])
    mass = scene.grain_mass(state["diameter"])
    fd, monitor_path = tempfile.mkstemp(prefix="crosscheck_monitor_", suffix=".txt")
    os.close(fd)
    t_setup = time.perf_counter()
    lmp, info = setup_lammps(
        state["position"], state["velocity"], state["diameter"], state["wall_position"],
        scene.wall_particle_diameter, grain_angular_velocity=state["angular_velocity"],
        exit_y=exit_y, clip_normal=True, pair_style=pair_style,
        rim=rim_mask(state["wall_position"], scene),
        skin=scene.neighbour_skin * scene.small_diameter, **lammps_parameters(scene))
    monitor = None
    try:
        ids0 = grain_state(lmp)["id"]
        if len(ids0) != n or not np.array_equal(ids0, np.arange(1, n + 1)):
            raise RuntimeError(f"LAMMPS holds {len(ids0)} grains, expected ids 1..{n}")
        # The kernel's monitor (kernel.monitor.count_monitor_regions): grains with |x| < D/2
        # falling faster than the scene's monitor_fall_speed through the region of depth 2 d_l
        # below the outlet, and grains in the column over the opening up to arch_height (empty
        # there at a jam means stalled, not an arch).
        region = f"{-half!r} {half!r} {-2.0 * d_l!r} 0.0 -0.5 0.5 units box"
        lmp.command(f"region monitor block {region}")
        lmp.command(f"region over block {-half!r} {half!r} 0.0 {arch_top!r} -0.5 0.5 units box")
        falling = f"rmask(monitor) * (vy < {-scene.monitor_fall_speed!r})"
        lmp.command(f'variable falling atom "{falling}"')
        lmp.command("compute falling grains reduce sum v_falling")
        lmp.command("variable region_count equal c_falling")
        lmp.command("variable above_count equal count(grains,over)")
        lmp.command(f"fix monitor grains ave/time 1 {window} {window} v_region_count "
                    f"v_above_count file {monitor_path}")
        setup_seconds = time.perf_counter() - t_setup
        monitor = _MonitorLog(monitor_path)
        clock = ExitClock(n, exit_y)
        first = grain_state(lmp)
        clock.observe(0.0, first["id"] - 1, first["position"][:, 1], first["velocity"][:, 1])
        max_steps = int(round(scene.max_time / dt))
        check_time = scene.check_time
        last_occupied = 0.0
        above_now = 1.0
        step = 0
        grain_steps = 0
        jam_time = detection_time = math.nan
        t0 = time.perf_counter()
        while True:
            steps = min(steps_per_chunk, max_steps - step)
            n_before = clock.n_present
            lmp.command(f"run {steps} pre {'yes' if step == 0 else 'no'} post no")
            step += steps
            t = step * dt
            now = grain_state(lmp)
            clock.observe(t, now["id"] - 1, now["position"][:, 1], now["velocity"][:, 1])
            grain_steps += (n_before + len(now["id"])) * steps // 2
            rows = monitor.read()
            if len(rows):
                occupied = rows[rows[:, 1] > 0]
                if len(occupied):
                    last_occupied = max(last_occupied, float(occupied[-1, 0]) * dt)
                above_now = float(rows[-1, 2])
            if len(now["id"]) == 0:
                status, end_time = "empty", float(np.nanmax(clock.exit_time))
                break
            if t - last_occupied >= check_time:
                status = "jammed" if above_now > 0 else "stalled"
                if status == "jammed":
                    jam_time, detection_time = last_occupied, last_occupied + check_time
                end_time = last_occupied + check_time
                break
            if step >= max_steps:
                status, end_time = "time_limit", t
                break
        wall_time = time.perf_counter() - t0
    finally:
        if monitor is not None:
            monitor.close()
        lmp.close()
        os.unlink(monitor_path)
    info = {"pair_style": info["pair_style"], "lammps_version": info["lammps_version"],
            "chunk": steps_per_chunk * dt, "setup_seconds": setup_seconds}
    return Discharge(side="lammps", status=status, exit_time=clock.exit_time, grain_mass=mass,
                     jam_time=jam_time, detection_time=detection_time, end_time=end_time,
                     wall_time=wall_time, n_steps=step, grain_steps=grain_steps), info


# --- comparison -------------------------------------------------------------------------------

def empty_time(d: Discharge) -> float:
    """The last exit, s, when every grain left (NaN otherwise)."""
    return float(np.max(d.exit_time)) if d.status == "empty" else math.nan


def flow_end(d: Discharge) -> float:
    """Until when the run was flowing, s: its empty time, the start of its jam, or its end."""
    if d.status == "empty":
        return empty_time(d)
    if math.isfinite(d.jam_time):
        return d.jam_time
    return d.end_time


def grains_left(d: Discharge, times: np.ndarray) -> np.ndarray:
    """N(t) at ``times`` (s): grains not yet left; NaN after a run that stopped with grains
    left (what it would do next was not simulated), 0 after one that emptied."""
    exits = np.sort(d.exit_time[np.isfinite(d.exit_time)])
    left = len(d.exit_time) - np.searchsorted(exits, times, side="right")
    out = left.astype(float)
    if d.status != "empty":
        out[times > d.end_time] = np.nan
    return out


def side_measures(d: Discharge, common_end: float) -> dict[str, Any]:
    """What one side measured: flux (to its own end of flow and over the window both flowed),
    empty time, jam, status, wall time."""
    upto = np.where(d.exit_time <= common_end, d.exit_time, np.nan)
    return {
        "status": d.status,
        "mass_flux": steady_mass_flux(d.exit_time, d.grain_mass, NO_BLOCKS),
        "mass_flux_common_window": steady_mass_flux(upto, d.grain_mass, NO_BLOCKS),
        "empty_time": empty_time(d),
        "first_jam_time": d.jam_time,
        "first_jam_detection_time": d.detection_time,
        "flow_end_time": flow_end(d),
        "end_time": d.end_time,
        "grains_left_at_end": int(np.count_nonzero(~np.isfinite(d.exit_time))),
        "wall_time": d.wall_time,
        "n_steps": d.n_steps,
        "grain_steps_per_second": d.grain_steps / d.wall_time if d.wall_time > 0 else math.nan,
    }


def compare_seed(scene: Scene, seed: int, *, chunk: float = MAX_CHUNK, keep_springs: bool = False,
                 packing_cache: str | Path | bool | None = None, pair_style: str = "auto",
                 progress=None) -> dict[str, Any]:
    """Settle and open one packing, discharge it in both codes, return both discharges and
    their measures (``measures``: side → :func:`side_measures`)."""
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    run = settle_and_open(scene, seed, packing_cache)
    state = opened_state(run)
    say(f"seed {seed}: packing {'from the cache' if run.packing_from_cache else 'settled'} "
        f"in {time.perf_counter() - t0:.1f} s")
    if not keep_springs:
        forget_springs(run)
    ours = discharge_hopperflow(run)
    say(f"seed {seed}: hopperflow {ours.status} at t = {ours.end_time:.3f} s "
        f"({ours.wall_time:.1f} s)")
    theirs, info = discharge_lammps(state, scene, chunk=chunk, pair_style=pair_style)
    say(f"seed {seed}: LAMMPS {theirs.status} at t = {theirs.end_time:.3f} s "
        f"({theirs.wall_time:.1f} s)")
    common = min(flow_end(ours), flow_end(theirs))
    packing = run.result()
    return {
        "seed": int(seed),
        "discharges": {"hopperflow": ours, "lammps": theirs},
        "measures": {"hopperflow": side_measures(ours, common),
                     "lammps": side_measures(theirs, common)},
        "common_flow_window": common,
        "packing_fraction": packing.packing_fraction,
        "packing_from_cache": run.packing_from_cache,
        "lammps": info,
    }


def mean_std(values) -> dict[str, float]:
    """Mean, sample standard deviation and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return {"mean": float(v.mean()) if len(v) else math.nan,
            "std": float(v.std(ddof=1)) if len(v) > 1 else math.nan, "n": int(len(v))}


def relative_difference(lammps: dict[str, float], ours: dict[str, float]) -> dict[str, float]:
    """(mean_LAMMPS - mean_ours)/mean_ours and its standard error, from the two means'
    standard errors s/√n by first-order propagation (the seeds are independent samples)."""
    a, b = lammps["mean"], ours["mean"]
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return {"value": math.nan, "standard_error": math.nan}
    ratio = a / b
    se_a = lammps["std"] / math.sqrt(lammps["n"]) if lammps["n"] > 1 else math.nan
    se_b = ours["std"] / math.sqrt(ours["n"]) if ours["n"] > 1 else math.nan
    se = abs(ratio) * math.sqrt((se_a / a) ** 2 + (se_b / b) ** 2)
    return {"value": ratio - 1.0, "standard_error": se}


QUANTITIES = {  # measure → (target on |relative difference| or None, unit, scale for the table)
    "mass_flux": (FLUX_TARGET, "kg/s", 1.0),
    "mass_flux_common_window": (FLUX_TARGET, "kg/s", 1.0),
    "empty_time": (EMPTY_TARGET, "s", 1.0),
    "first_jam_time": (None, "s", 1.0),
}


def summarise(seeds: list[dict[str, Any]], times: np.ndarray) -> dict[str, Any]:
    """Mean ± std over seeds of each measure and of N(t) per side, with relative differences."""
    out: dict[str, Any] = {}
    for name, (target, unit, _) in QUANTITIES.items():
        ours = mean_std([s["measures"]["hopperflow"][name] for s in seeds])
        theirs = mean_std([s["measures"]["lammps"][name] for s in seeds])
        rel = relative_difference(theirs, ours)
        paired = [s["measures"]["lammps"][name] / s["measures"]["hopperflow"][name] - 1.0
                  for s in seeds if s["measures"]["hopperflow"][name]]
        out[name] = {"unit": unit, "hopperflow": ours, "lammps": theirs,
                     "relative_difference": rel, "paired_relative_difference": mean_std(paired),
                     "target": target,
                     "within_target": (None if target is None or not math.isfinite(rel["value"])
                                       else bool(abs(rel["value"]) <= target))}
    curves = {side: np.array([grains_left(s["discharges"][side], times) for s in seeds])
              for side in ("hopperflow", "lammps")}
    grains: dict[str, Any] = {"time": times}
    for side, c in curves.items():
        defined = np.isfinite(c)
        count = defined.sum(axis=0)
        total = np.where(defined, c, 0.0).sum(axis=0)
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        square = np.where(defined, (c - mean) ** 2, 0.0).sum(axis=0)
        std = np.where(count > 1, np.sqrt(square / np.maximum(count - 1, 1)), np.nan)
        grains[side] = {"mean": mean, "std": std, "n": count}
    diff = grains["lammps"]["mean"] - grains["hopperflow"]["mean"]
    grains["mean_difference"] = diff
    both = np.isfinite(diff)
    grains["max_abs_mean_difference"] = float(np.max(np.abs(diff[both]))) if both.any() else math.nan
    out["grains_left"] = grains
    out["n_seeds"] = len(seeds)
    out["statuses"] = {side: sorted({s["measures"][side]["status"] for s in seeds})
                       for side in ("hopperflow", "lammps")}
    return out


def crosscheck(scene: Scene, seeds, *, chunk: float = MAX_CHUNK, sample_interval: float = 0.05,
               keep_springs: bool = False, packing_cache=None, pair_style: str = "auto",
               progress=None) -> dict[str, Any]:
    """The cross-check of one scene over ``seeds``: per-seed results and their summary."""
    check_scene(scene)
    per_seed = [compare_seed(scene, seed, chunk=chunk, keep_springs=keep_springs,
                             packing_cache=packing_cache, pair_style=pair_style,
                             progress=progress) for seed in seeds]
    end = max(max(s["measures"][side]["end_time"] for side in ("hopperflow", "lammps"))
              for s in per_seed)
    # The grid reaches past the last run's end (rounded so that the times print exactly).
    times = np.round(sample_interval * np.arange(math.ceil(end / sample_interval) + 1), 12)
    return {"scene": scene.to_dict(), "seeds": per_seed, "summary": summarise(per_seed, times),
            "sample_interval": sample_interval, "keep_springs": keep_springs}


def check_scene(scene: Scene) -> None:
    """Refuse a scene the cross-check cannot compare, naming the key."""
    if scene.shaking:
        raise SceneError("shaking", "must be false: LAMMPS has no shaking, so the cross-check "
                         "compares both codes up to the first jam")
    if not scene.jam_detection:
        raise SceneError("jam_detection", "must be true: without it a jammed run would wait for "
                         "max_time on our side while LAMMPS stops at the jam")
    if scene.fields:
        raise SceneError("fields", "must be false (the cross-check compares discharges only)")


# --- command line -----------------------------------------------------------------------------

def _floats(values: list[str] | None, option: str) -> list[float] | None:
    if not values:
        return None
    out = []
    for item in values:
        for part in item.split(","):
            try:
                out.append(float(part))
            except ValueError:
                raise SystemExit(f"campaign crosscheck: error: {option} takes numbers, got "
                                 f"{part!r}") from None
    return out


def build_scenes(args) -> list[Scene]:
    """The scenes to check (outlet widths × wall angles), validated before any work."""
    base = scene_overrides(args.set or [], "campaign crosscheck")
    for key, option in (("outlet_width", "--outlet-width"), ("wall_angle", "--wall-angle"),
                        ("n_grains", "--n-grains"), ("max_time", "--max-time")):
        if key in base and getattr(args, key) is not None:
            raise SceneError(key, f"given both by --set and by {option}")
    base.setdefault("jam_detection", True)
    base.setdefault("shaking", False)
    if args.n_grains is not None:
        base["n_grains"] = args.n_grains
    if args.max_time is not None:
        base["max_time"] = args.max_time
    widths = _floats(args.outlet_width, "--outlet-width") or [base.get("outlet_width")]
    angles = _floats(args.wall_angle, "--wall-angle") or [base.get("wall_angle")]
    scenes = []
    for angle in angles:
        for width in widths:
            values = dict(base)
            if width is not None:
                values["outlet_width"] = width
            if angle is not None:
                values["wall_angle"] = angle
            scene = Scene.from_dict(values)
            check_scene(scene)
            scenes.append(scene)
    return scenes


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="campaign crosscheck",
        description="Whole-discharge cross-check against LAMMPS: for each seed, one settled "
                    "packing is discharged from the lid's removal by hopperflow and by LAMMPS, "
                    "and N(t), the steady mass flux, the empty time and the first jam are "
                    "compared over seeds (docs/validation.md).")
    p.add_argument("--outlet-width", action="append", metavar="D",
                   help="outlet clear width, m (repeatable or a comma list; default: the scene's)")
    p.add_argument("--wall-angle", action="append", metavar="THETA",
                   help="wall angle, degrees (repeatable or a comma list; default: the scene's)")
    p.add_argument("--seeds", type=int, default=4, metavar="N", help="seeds per scene (default 4)")
    p.add_argument("--first-seed", type=int, default=1, help="seeds are first-seed … +N-1")
    p.add_argument("--n-grains", type=int, help="number of grains (default: the scene's)")
    p.add_argument("--max-time", type=float, help="longest discharge, s (default: the scene's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="any scene parameter (repeatable), VALUE as in a grid file")
    p.add_argument("--chunk", type=float, default=MAX_CHUNK,
                   help=f"LAMMPS chunk between exit listings, s (at most {MAX_CHUNK})")
    p.add_argument("--sample-interval", type=float, default=0.05,
                   help="time grid of N(t), s (default 0.05)")
    p.add_argument("--keep-springs", action="store_true",
                   help="keep the settled packing's tangential springs on our side (LAMMPS "
                        "starts without them either way); default: both start without")
    p.add_argument("--pair-style", default="auto", choices=PAIR_STYLES,
                   help="LAMMPS pair style (default auto: gran/hooke/history when the walls "
                        "have the grains' damping and friction, granular otherwise)")
    p.add_argument("--packing-cache", metavar="DIR",
                   help="settled-packing cache (default: HOPPERFLOW_CACHE or "
                        "~/.cache/hopperflow/packings; 'none' to settle afresh)")
    p.add_argument("--json", action="store_true",
                   help="print every number as one JSON object on the last line")
    p.add_argument("--exit-times", action="store_true",
                   help="with --json, include every grain's exit time on both sides")
    return p


def _check_options(a) -> None:
    if a.seeds < 1:
        raise SystemExit(f"campaign crosscheck: error: --seeds must be at least 1, got {a.seeds}")
    if a.first_seed < 0:
        raise SystemExit("campaign crosscheck: error: --first-seed must be >= 0, got "
                         f"{a.first_seed}")
    if not 0.0 < a.chunk <= MAX_CHUNK:
        raise SystemExit(f"campaign crosscheck: error: --chunk must be in (0, {MAX_CHUNK}] s, "
                         f"got {a.chunk}")
    if not a.sample_interval > 0:
        raise SystemExit("campaign crosscheck: error: --sample-interval must be positive, got "
                         f"{a.sample_interval}")
    if a.exit_times and not a.json:
        raise SystemExit("campaign crosscheck: error: --exit-times needs --json")


def _fmt(value: float, digits: int = 4) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _pm(stat: dict[str, float]) -> str:
    return f"{_fmt(stat['mean'])} ± {_fmt(stat['std'], 2)} ({stat['n']})"


def print_table(result: dict[str, Any], out=sys.stdout) -> None:
    s = result["scene"]
    summary = result["summary"]
    first = result["seeds"][0]
    print(f"\nD = {s['outlet_width'] * 100:g} cm, θ = {s['wall_angle']:g}°, N = {s['n_grains']}, "
          f"Δt = {Scene.from_dict(s).time_step:.3g} s, integrator {s['integrator']} "
          f"(LAMMPS: velocity Verlet, {first['lammps']['pair_style']}), "
          f"LAMMPS chunk {first['lammps']['chunk']:.4g} s", file=out)
    head = ("seed", "status H / L", "1st jam H / L (s)", "flux H / L (kg/s)", "empty H / L (s)",
            "wall H / L (s)")
    rows = []
    for r in result["seeds"]:
        h, m = r["measures"]["hopperflow"], r["measures"]["lammps"]
        rows.append((str(r["seed"]), f"{h['status']} / {m['status']}",
                     f"{_fmt(h['first_jam_time'])} / {_fmt(m['first_jam_time'])}",
                     f"{_fmt(h['mass_flux'])} / {_fmt(m['mass_flux'])}",
                     f"{_fmt(h['empty_time'])} / {_fmt(m['empty_time'])}",
                     f"{h['wall_time']:.0f} / {m['wall_time']:.0f}"))
    _table(head, rows, out)
    head = ("over seeds", "hopperflow mean ± sd (n)", "LAMMPS mean ± sd (n)",
            "LAMMPS/ours − 1 ± s.e.", "target")
    rows = []
    for name, (target, unit, _) in QUANTITIES.items():
        q = summary[name]
        rel = q["relative_difference"]
        verdict = "" if target is None else (
            f"±{target:.0%}" + ("" if q["within_target"] is None else
                                (" met" if q["within_target"] else " missed")))
        value = ("–" if not math.isfinite(rel["value"]) else
                 f"{rel['value']:+.1%} ± {_fmt(100 * rel['standard_error'], 2)} %")
        rows.append((f"{name} ({unit})", _pm(q["hopperflow"]), _pm(q["lammps"]), value, verdict))
    _table(head, rows, out)
    g = summary["grains_left"]
    times = g["time"]
    picks = np.unique(np.linspace(0, len(times) - 1, min(len(times), 7)).round().astype(int))
    head = ("t (s)", "N hopperflow mean ± sd", "N LAMMPS mean ± sd", "difference")
    rows = [(f"{times[k]:.2f}",
             f"{_fmt(g['hopperflow']['mean'][k], 5)} ± {_fmt(g['hopperflow']['std'][k], 2)}",
             f"{_fmt(g['lammps']['mean'][k], 5)} ± {_fmt(g['lammps']['std'][k], 2)}",
             _fmt(g["mean_difference"][k], 3)) for k in picks]
    _table(head, rows, out)
    print(f"largest |difference of mean N(t)|: {_fmt(g['max_abs_mean_difference'], 3)} grains "
          f"(N(t) is blank after a run stopped with grains left)", file=out)


def _table(head, rows, out) -> None:
    widths = [max(len(str(c)) for c in col) for col in zip(head, *rows)]
    for line in (head, tuple("-" * w for w in widths), *rows):
        print("  ".join(str(c).ljust(w) for c, w in zip(line, widths)).rstrip(), file=out)


def _jsonable(value, exit_times: bool):
    if isinstance(value, Discharge):
        d = {"status": value.status, "end_time": value.end_time}
        if exit_times:
            d["exit_time"] = value.exit_time
            d["grain_mass"] = value.grain_mass
        return _jsonable(d, exit_times)
    if isinstance(value, dict):
        return {k: _jsonable(v, exit_times) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, exit_times) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), exit_times)
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None  # strict JSON: NaN → null
    return value


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    try:
        _check_options(a)
        scenes = build_scenes(a)
        for scene in scenes:
            choose_pair_style(a.pair_style, normal_damping=scene.normal_damping,
                              wall_normal_damping=scene.wall_normal_damping,
                              friction=scene.friction, wall_friction=scene.wall_friction,
                              rim_friction=scene.rim_friction if scene.rim_length > 0 else None)
    except (SceneError, ValueError) as exc:
        print(f"campaign crosscheck: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        import_lammps()
    except ImportError as exc:
        print(f"campaign crosscheck: error: {exc}", file=sys.stderr)
        return 2
    cache: str | bool | None = a.packing_cache
    if cache is not None and cache.lower() == "none":
        cache = False
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))

    def progress(message: str) -> None:
        print(f"crosscheck: {message}", file=sys.stderr, flush=True)

    progress(f"packing cache: {default_cache_dir() if cache is None else cache}")
    results = []
    t0 = time.perf_counter()
    for scene in scenes:
        progress(f"D = {scene.outlet_width:g} m, θ = {scene.wall_angle:g}°, "
                 f"N = {scene.n_grains}, seeds {seeds[0]}–{seeds[-1]}")
        try:
            result = crosscheck(scene, seeds, chunk=a.chunk, sample_interval=a.sample_interval,
                                keep_springs=a.keep_springs, packing_cache=cache,
                                pair_style=a.pair_style, progress=progress)
        except KernelError as exc:
            print(f"campaign crosscheck: error: {exc}", file=sys.stderr)
            return 1
        print_table(result)
        results.append(result)
    wall = time.perf_counter() - t0
    print(f"\nwall time {wall:.0f} s", flush=True)
    if a.json:
        print(json.dumps(_jsonable({"argv": list(sys.argv[1:] if argv is None else argv),
                                    "wall_time": wall, "results": results}, a.exit_times)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
