"""One realization: settle with the outlet closed, open it, discharge in chunks, report.

Plain Python around the compiled :func:`kernel.engine.advance`: it decides when to stop, turns
status codes into results or :class:`KernelError`, grows logs on request, and writes
checkpoints. What a run measured is computed in :mod:`kernel.measurements`, the packing cache
is :mod:`kernel.packing`, the cost model :mod:`kernel.cost`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import arches
from . import layout as L
from . import state as S
from .geometry import WALL_MARGIN
from .jitcache import load_kernels
from .measurements import blocked_intervals, field_maps, packing_fraction, steady_mass_flux
from .monitor import censor_final_flow
from .packing import default_cache_dir, load_packing, packing_path, save_packing
from .scene import GRAVITY, Scene

SETTLE_CHECK_INTERVAL = 0.02
"""Settling is checked for rest every this many simulated seconds."""

SETTLE_STALL_CHECKS = 50
"""A settle whose fastest grain has made no progress for this many checks (1 s) is stopped.
(25 stopped a tall θ = 60° fill whose surface crept for 29 checks before it came to rest;
docs/numerics.md.)"""
SETTLE_STALL_PROGRESS = 0.9
"""Progress: the fastest-grain speed falls below this fraction of its lowest earlier value."""


def settling_stalled(speeds, window: int = SETTLE_STALL_CHECKS,
                     progress: float = SETTLE_STALL_PROGRESS) -> bool:
    """Whether a settle has stopped coming to rest: the fastest-grain speeds ``speeds`` (m/s,
    one per check since the minimum settling time) have not, over the last ``window`` checks,
    gone below ``progress`` times the lowest of the checks before.

    A packing that comes to rest loses kinetic energy by damping, so its fastest grain keeps
    setting new lows (bursts of rearrangement interrupt this for a few checks); one that
    jitters at a floor set by the time step or round-off stays there. docs/numerics.md has
    the measurements the window and the factor rest on."""
    if len(speeds) <= window:
        return False
    before = min(speeds[:-window])
    return min(speeds[-window:]) > progress * before



class KernelError(RuntimeError):
    """The kernel stopped a realization because it became unstable or impossible.

    ``cause`` is one of "non-finite", "overlap", "escape", "buffer-overflow", "settling".
    """

    def __init__(self, cause: str, message: str):
        self.cause = cause
        super().__init__(message)

    def __reduce__(self):
        # Rebuilt from both arguments when it crosses a process boundary (a worker pool would
        # otherwise fail to unpickle it and break, taking every other run down with it).
        return type(self), (self.cause, str(self))


_FIXES = {
    "non-finite": "raise steps_per_collision (smaller Δt) or check the material parameters",
    "overlap": "if the grains are meant to be this soft, raise overlap_limit; otherwise make "
               "them stiffer (smaller collision_time or, with collision_time = 0, larger "
               "youngs_modulus) or resolve the contacts better (larger steps_per_collision)",
    "escape": "check that the outlet and walls hold the grains (wall_particle_spacing ≤ 1 "
              "keeps the walls closed) and raise steps_per_collision",
    "settling": "if grains still jitter that fast the time step is too coarse for the packing: "
                "raise steps_per_collision; if they are slowly creeping, raise max_settle_time "
                "or settle_speed",
    "buffer-overflow": "the neighbour lists overflowed (more than 8 partners per grain): grains "
                       "have collapsed into each other, raise steps_per_collision, or lower "
                       "neighbour_skin",
}


def _empty_snapshots(st, stored: int) -> None:
    """Give a flowing run's state the jam snapshot arrays (kernel.arches), counting ``stored``
    jams as already past (they keep no snapshot)."""
    st.update(arches.empty_snapshots())
    st["arch_jams"] = np.array([stored], np.int64)


@dataclass(frozen=True)
class RunResult:
    """What one realization measured (docs/ARCHITECTURE.md lists every field with units)."""

    status: str
    jam_time: np.ndarray
    detection_time: np.ndarray
    survival_time: np.ndarray
    shakes: np.ndarray
    jam_grains_remaining: np.ndarray
    jam_grains_discharged: np.ndarray
    final_flow_time: float
    ended_in_jam: bool
    shake_start: np.ndarray
    exit_time: np.ndarray
    grain_diameter: np.ndarray
    sample_time: np.ndarray
    grains_remaining: np.ndarray
    grains_discharged_series: np.ndarray
    grains_discharged: int
    recirculating: bool
    empty_time: float
    end_time: float
    shaking_time: float
    mass_flux: float
    packing_fraction: float
    bulk_density: float
    n_steps: int
    grain_steps: int
    wall_time: float
    settle_wall_time: float
    settle_time: float
    settle_grain_steps: int
    packing_settle_wall_time: float
    packing_from_cache: bool
    grain_steps_per_second: float
    max_overlap_fraction: float
    neighbour_rebuilds: int
    settle_residual_speed: float
    time_step: float
    hertz_collision_time: float
    fields: dict | None
    arch_snapshots: dict
    arch_size: np.ndarray
    arch_span_x: np.ndarray
    arch_span_y: np.ndarray
    arch_rim_feet: np.ndarray

    @property
    def n_jams(self) -> int:
        return len(self.jam_time)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


class Realization:
    """One hopper realization of ``scene`` with random ``seed``.

    Construction is cheap; :meth:`advance` settles the packing (or loads it from the cache)
    and then discharges, a chunk of simulated time per call. See docs/ARCHITECTURE.md.
    """

    def __init__(self, scene: Scene, seed: int, *, packing_cache: str | Path | bool | None = None):
        if not isinstance(scene, Scene):
            raise TypeError("scene must be a kernel.Scene")
        self.scene = scene
        self.seed = int(seed)
        if packing_cache is None or packing_cache is True:
            self._cache_dir = default_cache_dir()
        elif packing_cache is False:
            self._cache_dir = None
        else:
            self._cache_dir = Path(packing_cache)
        self.state: S.State | None = None
        """The arrays of the run (:class:`kernel.state.State`), None until it starts."""
        self.phase = "settling"
        self.settle_time = 0.0
        self.settle_wall_time = 0.0
        self.wall_time = 0.0
        self.status = "running"
        self.packing_from_cache = False
        self.settle_residual_speed = math.nan
        self.settle_grain_steps = 0
        """Grain-steps of settling this run's packing, counted where it was settled (so also
        when it came from the cache)."""
        self.packing_settle_wall_time = math.nan
        """Wall-clock seconds the packing's settling took where it was settled (this run, or
        the run that cached it)."""
        self.settle_speeds: list[float] = []
        """Fastest-grain speed (m/s) at each settling check since the minimum settling time."""
        self._packing_fraction = math.nan

    # --- progress ---------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return self.phase == "finished"

    @property
    def time(self) -> float:
        """Simulated time since the outlet opened (during settling: settling time), s."""
        if self.state is None:
            return 0.0
        return float(self.state["ist"][L.S_STEP] * self.scene.time_step)

    @property
    def n_grains_left(self) -> int:
        if self.state is None:
            return self.scene.n_grains
        return int(self.state["ist"][L.S_N_ALIVE])

    @property
    def grain_steps(self) -> int:
        return 0 if self.state is None else int(self.state["ist"][L.S_GRAIN_STEPS])

    # --- running ------------------------------------------------------------------------------
    def advance(self, duration: float) -> bool:
        """Simulate at most ``duration`` more seconds; return whether the run has finished."""
        if self.finished:
            return True
        if self.state is None:
            self._start()
        if self.phase == "settling":
            self._settle(duration)
        else:
            steps = max(1, int(round(duration / self.scene.time_step)))
            self._flow(steps)
        return self.finished

    def settle(self) -> None:
        """Settle the packing (or load it from the cache) and open the outlet, without
        discharging."""
        if self.state is None:
            self._start()
        while self.phase == "settling":
            self._settle(1.0)

    def frame(self):
        """The current state (grains, walls, normal forces, monitor) as a
        :class:`kernel.frame.Frame` of copies, for pictures and exports; the run is unchanged."""
        from .frame import capture

        return capture(self)

    def run(self, chunk: float = 1.0, callback=None) -> RunResult:
        """Advance to the end (calling ``callback(self)`` after each chunk) and return the
        result."""
        while not self.advance(chunk):
            if callback is not None:
                callback(self)
        return self.result()

    def _start(self) -> None:
        cached = self.packing_file()
        packing = load_packing(cached) if cached is not None else None
        if packing is not None:
            self.state, self.settle_time, self.settle_residual_speed = packing.state, \
                packing.settle_time, packing.residual_speed
            self.settle_grain_steps = packing.settle_grain_steps
            self.packing_settle_wall_time = packing.settle_wall_time
            self.packing_from_cache = True
            self._open()
            return
        self.state = S.new_state(self.scene, self.seed)
        _, bin_walls = load_kernels()
        st = self.state
        bin_walls(st["wall_base"], st["prm"], st["iprm"], st["wall_cell_start"], st["wall_order"])

    def packing_file(self) -> Path | None:
        """The settled packing's file in the packing cache (None without a cache)."""
        if self._cache_dir is None:
            return None
        return packing_path(self._cache_dir, self.scene, self.seed)

    def _settle(self, duration: float) -> None:
        st = self.state
        dt = self.scene.time_step
        fill_top = float(st["x"][:, 0, 1].max())
        min_settle = math.sqrt(2.0 * max(fill_top, 0.0) / GRAVITY) + 0.1
        check_steps = max(1, int(round(SETTLE_CHECK_INTERVAL / dt)))
        end = self.settle_time + duration
        start_wall = time.perf_counter()
        while self.settle_time < end - 0.5 * dt:
            target = st["ist"][L.S_STEP] + check_steps
            self._call_kernel(target)
            self.settle_time = float(st["ist"][L.S_STEP] * dt)
            n = st["ist"][L.S_N]
            speed = np.sqrt((st["x"][:n, 1] ** 2).sum(axis=1)).max() / dt if n else 0.0
            if self.settle_time >= min_settle and speed < self.scene.settle_speed:
                self.settle_wall_time += time.perf_counter() - start_wall
                self.settle_residual_speed = float(speed)
                self._finish_settling()
                return
            if self.settle_time >= min_settle:
                self.settle_speeds.append(float(speed))
            stalled = settling_stalled(self.settle_speeds)
            if stalled or self.settle_time > self.scene.max_settle_time:
                self.settle_wall_time += time.perf_counter() - start_wall
                self.settle_grain_steps = int(st["ist"][L.S_GRAIN_STEPS])
                self.settle_residual_speed = float(speed)
                raise KernelError("settling", self._settling_message(speed, stalled))
        self.settle_wall_time += time.perf_counter() - start_wall

    def _settling_message(self, speed: float, stalled: bool) -> str:
        s = self.scene
        if stalled:
            window = SETTLE_STALL_CHECKS * SETTLE_CHECK_INTERVAL
            best = min(self.settle_speeds[:-SETTLE_STALL_CHECKS])
            what = (f"settling stopped at t = {self.settle_time:.3g} s: the packing jitters "
                    f"instead of coming to rest (the fastest grain, {speed:.3g} m/s now, has "
                    f"not fallen below {SETTLE_STALL_PROGRESS:g} × its earlier low of "
                    f"{best:.3g} m/s over the last {window:g} s; settle_speed = "
                    f"{s.settle_speed} m/s)")
        else:
            what = (f"the packing did not come to rest within max_settle_time = "
                    f"{s.max_settle_time} s (fastest grain {speed:.3g} m/s, settle_speed = "
                    f"{s.settle_speed} m/s)")
        return f"{self._name()}: {what}; fix: {_FIXES['settling']}"

    def _finish_settling(self) -> None:
        # Settling's grain-steps are reset when the outlet opens: keep them, as its cost.
        self.settle_grain_steps = int(self.state["ist"][L.S_GRAIN_STEPS])
        self.packing_settle_wall_time = self.settle_wall_time
        cached = self.packing_file()
        if cached is not None:
            save_packing(cached, self.state, self.scene, self.seed, self.settle_time,
                         self.settle_residual_speed, self.settle_wall_time,
                         self.settle_grain_steps)
        self._open()

    def _open(self) -> None:
        st = self.state
        self._packing_fraction = packing_fraction(st, self.scene)
        S.open_outlet(st, self.scene, self.seed)
        _empty_snapshots(st, 0)
        _, bin_walls = load_kernels()
        bin_walls(st["wall_base"], st["prm"], st["iprm"], st["wall_cell_start"], st["wall_order"])
        self.phase = "flowing"

    def _flow(self, steps: int) -> None:
        st = self.state
        max_steps = int(round(self.scene.max_time / self.scene.time_step))
        target = min(st["ist"][L.S_STEP] + steps, max_steps)
        start_wall = time.perf_counter()
        status = self._call_kernel(target)
        self.wall_time += time.perf_counter() - start_wall
        if status in L.FINISHED:
            self._finish(L.FINISHED[status])
        elif st["ist"][L.S_STEP] >= max_steps:
            fs = st["fs"]
            if st["ist"][L.S_PHASE] == L.FLOWING:
                censor_final_flow(fs, st["iprm"][L.I_JAM] == 1, self.time)
            else:
                fs[L.F_FINAL_FLOW] = 0.0
            fs[L.F_END_TIME] = self.time
            self._finish("time_limit")

    def _call_kernel(self, target_step: int) -> int:
        advance, _ = load_kernels()
        st = self.state
        while True:
            status = advance(*st.tuples(), target_step)
            if status == L.ERR_LOG_OVERFLOW:
                ist = st["ist"]
                if ist[L.S_N_JAMS] >= st["jam_f"].shape[0]:
                    S.grow(st, "jam_f")
                    S.grow(st, "jam_i")
                if ist[L.S_N_SHAKES] >= st["shake_log"].shape[0]:
                    S.grow(st, "shake_log")
                if ist[L.S_N_SAMPLES] >= st["samples"].shape[0]:
                    S.grow(st, "samples")
                continue
            if status in L.ERRORS:
                cause = L.ERRORS[status]
                fix = self._shaken_out() if cause == "escape" else ""
                raise KernelError(cause, f"{self._name()}: unstable ({cause}) at t = "
                                  f"{self.time:.4g} s ({self.phase}); fix: "
                                  f"{fix or _FIXES[cause]}")
            self._store_jam()
            if status == L.JAM_SEEN:
                continue
            return status

    def _store_jam(self) -> None:
        """Keep the outlet of a jam detected by the last kernel call (which paused right after
        its detection, kernel.arches)."""
        st = self.state
        if "arch_jams" not in st:
            return  # settling: no monitor (the snapshot arrays come with the opening)
        n_jams = int(st["ist"][L.S_N_JAMS])
        if st["arch_jams"][0] < n_jams:
            arches.append_snapshot(st, arches.outlet_snapshot(st, self.scene, n_jams - 1))
            st["arch_jams"][0] = n_jams

    def _finish(self, status: str) -> None:
        self.status = status
        self.phase = "finished"

    def _shaken_out(self) -> str:
        """What to change when a shake has thrown a grain out over the side walls (they stand
        only WALL_MARGIN large diameters above the fill), or "" if the escape was another."""
        st, s = self.state, self.scene
        prm, fs, ist = st["prm"], st["fs"], st["ist"]
        if ist[L.S_N_SHAKES] == 0:  # nothing else throws grains upwards
            return ""
        alive = st["alive"] != 0
        height = st["x"][alive, 0, 1] - fs[L.F_DISP_Y]
        if not np.any(height > prm[L.P_TOP_Y]):
            return ""
        w = 2.0 * np.pi / s.shake_period
        peak = s.shake_amplitude * w * w * (0.5 if s.shake_profile == "smooth" else 1.0)
        return (f"a shake threw a grain out over the side walls (they stand {WALL_MARGIN:g} "
                f"large diameters above the fill, and a grain 2 more above them is lost): the "
                f"shake's peak acceleration is "
                f"{peak / GRAVITY:.3g} g (shake_amplitude = {s.shake_amplitude:g} m, "
                f"shake_period = {s.shake_period:g} s, shake_profile = {s.shake_profile!r}); "
                f"lower shake_amplitude or lengthen shake_period")

    def _name(self) -> str:
        s = self.scene
        return (f"scene (outlet_width={s.outlet_width:g} m, wall_angle={s.wall_angle:g}°, "
                f"n_grains={s.n_grains}, seed={self.seed})")

    # --- results ------------------------------------------------------------------------------
    def result(self) -> RunResult:
        if not self.finished:
            raise RuntimeError("result() is available once the realization has finished")
        st = self.state
        scene = self.scene
        ist, fs = st["ist"], st["fs"]
        n_jams = int(ist[L.S_N_JAMS])
        jam_f = st["jam_f"][:n_jams]
        jam_i = st["jam_i"][:n_jams]
        snapshots = {k: st[k].copy() if k in st else v
                     for k, v in arches.empty_snapshots().items()}
        shake_start = st["shake_log"][: ist[L.S_N_SHAKES]].copy()
        n_samples = int(ist[L.S_N_SAMPLES])
        sample_time = np.arange(n_samples) * scene.sample_interval
        end_time = float(fs[L.F_END_TIME])
        shaking_time = float(fs[L.F_SHAKING_TIME])
        if self.status == "unjammable" or (self.status == "time_limit"
                                           and ist[L.S_PHASE] == L.SHAKING):
            # The shake under way when the run ended counts as shaking time.
            shaking_time += min(end_time - fs[L.F_SHAKE_START], scene.shake_period)
        exit_time = st["exit_time"].copy()
        empty_time = end_time - shaking_time if self.status == "empty" else math.nan
        mass = scene.grain_mass(st["grain_diameter"])
        # The flow had not started again after the last jam: it was still being shaken or
        # checked, had no shaking, or could not be unjammed.
        ended_in_jam = bool(n_jams > 0 and (ist[L.S_PHASE] != L.FLOWING
                                            or self.status in ("jammed", "unjammable",
                                                               "jam_target")))
        blocked = blocked_intervals(jam_f[:, 0], jam_i[:, 0], shake_start, scene.shake_period,
                                     end_time, ended_in_jam)
        samples = st["samples"][:n_samples].copy()
        n_total = scene.n_grains
        if scene.recirculate:
            # The kernel logs grains discharged where a discharge logs grains left; N stays.
            discharged, remaining = samples, np.full(n_samples, n_total, np.int64)
            jam_discharged = jam_i[:, 1].copy()
            jam_remaining = np.full(n_jams, n_total, np.int64)
            flowing = float(jam_f[:, 2].sum() + fs[L.F_FINAL_FLOW])
            # Exits do not end: the mean flux over the flowing time (the stationary state).
            mass_flux = float(fs[L.F_EXIT_MASS]) / flowing if flowing > 0 else math.nan
        else:
            discharged, remaining = n_total - samples, samples
            jam_discharged = n_total - jam_i[:, 1]
            jam_remaining = jam_i[:, 1].copy()
            mass_flux = steady_mass_flux(exit_time, mass, blocked)
        n_steps = int(ist[L.S_STEP])
        grain_steps = int(ist[L.S_GRAIN_STEPS])
        return RunResult(
            status=self.status,
            jam_time=jam_f[:, 0].copy(), detection_time=jam_f[:, 1].copy(),
            survival_time=jam_f[:, 2].copy(), shakes=jam_i[:, 0].copy(),
            jam_grains_remaining=jam_remaining, jam_grains_discharged=jam_discharged,
            final_flow_time=float(fs[L.F_FINAL_FLOW]), ended_in_jam=ended_in_jam,
            shake_start=shake_start,
            exit_time=exit_time, grain_diameter=st["grain_diameter"].copy(),
            sample_time=sample_time, grains_remaining=remaining,
            grains_discharged_series=discharged, grains_discharged=int(ist[L.S_N_EXITS]),
            recirculating=bool(scene.recirculate),
            empty_time=empty_time, end_time=end_time, shaking_time=shaking_time,
            mass_flux=mass_flux,
            packing_fraction=self._packing_fraction,
            bulk_density=scene.density * scene.thickness * self._packing_fraction,
            n_steps=n_steps, grain_steps=grain_steps, wall_time=self.wall_time,
            settle_wall_time=self.settle_wall_time, settle_time=self.settle_time,
            settle_grain_steps=self.settle_grain_steps,
            packing_settle_wall_time=self.packing_settle_wall_time,
            packing_from_cache=self.packing_from_cache,
            grain_steps_per_second=grain_steps / self.wall_time if self.wall_time > 0 else math.nan,
            max_overlap_fraction=float(fs[L.F_MAX_OVERLAP]),
            neighbour_rebuilds=int(ist[L.S_REBUILDS]),
            settle_residual_speed=self.settle_residual_speed, time_step=scene.time_step,
            hertz_collision_time=scene.hertz_collision_time,
            fields=field_maps(st) if scene.fields else None,
            arch_snapshots=snapshots, **arches.arch_statistics(snapshots, n_jams),
        )

    # --- checkpoints ----------------------------------------------------------------------------
    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Write the complete state (atomically) so that :meth:`load_checkpoint` continues
        bit-identically."""
        if self.state is None:
            self._start()
        S.save(self.state, path, {
            "scene": json.dumps(self.scene.to_dict()), "seed": self.seed, "phase": self.phase,
            "status": self.status, "settle_time": self.settle_time,
            "settle_wall_time": self.settle_wall_time, "wall_time": self.wall_time,
            "packing_fraction": self._packing_fraction,
            "settle_residual_speed": self.settle_residual_speed,
            "packing_from_cache": self.packing_from_cache,
            "settle_grain_steps": self.settle_grain_steps,
            "packing_settle_wall_time": self.packing_settle_wall_time,
            "settle_speeds": np.asarray(self.settle_speeds, dtype=float),
            "cache_dir": "" if self._cache_dir is None else str(self._cache_dir),
        })

    @classmethod
    def load_checkpoint(cls, path: str | os.PathLike) -> "Realization":
        st, attrs = S.load(path)
        saved = json.loads(attrs["scene"])
        if "rim_length" not in saved:
            # Written before the outlet had a rim of its own: its walls have none, and the run
            # continues as it began.
            saved["rim_length"] = 0.0
        if "rim_angle" not in saved:
            # Written before the rim could bend: its rim runs straight along the wall.
            saved["rim_angle"] = 90.0
        scene = Scene.from_dict(saved)
        cache = attrs["cache_dir"] or False
        run = cls(scene, int(attrs["seed"]), packing_cache=cache)
        if st["prm"].shape[0] in (L.P_FALL_SPEED, L.P_MU_RIM):
            # Written before the monitor counted only falling grains (without the rim's slots,
            # or with them, after its own): continue under today's rule rather than read the
            # vector off by one.
            st["prm"] = np.insert(st["prm"], L.P_FALL_SPEED, scene.monitor_fall_speed)
        if st["prm"].shape[0] == L.P_RIM_X:
            # Written before the rim's slots (the last three): a rim of length 0.
            r_w = 0.5 * scene.wall_particle_diameter
            st["prm"] = np.append(st["prm"], [0.5 * scene.outlet_width + r_w, 0.0,
                                              scene.rim_friction])
        if st["prm"].shape[0] == L.P_INSERT_HALF_WIDTH:
            # Written before runs could recirculate: the slot of where grains are put back.
            st["prm"] = np.append(st["prm"], 0.5 * scene.hopper_width)
        if st["prm"].shape[0] != L.N_PRM:
            raise ValueError(f"{path}: checkpoint holds {st['prm'].shape[0]} float parameters, "
                             f"this version has {L.N_PRM}: it was written by another version")
        if st["iprm"].shape[0] == L.I_SHAKE_STALLS:
            # Written before stalls could be shaken: a stall ends the run, as it did then.
            st["iprm"] = np.append(st["iprm"], np.int64(0))
        if st["iprm"].shape[0] == L.I_RECIRCULATE:
            # Written before runs could recirculate or stop at a target: a discharge to its end.
            st["iprm"] = np.append(st["iprm"], np.zeros(L.N_IPRM - L.I_RECIRCULATE, np.int64))
        for key, size in (("fs", L.N_FS), ("ist", L.N_IST)):
            if st[key].shape[0] < size:
                # Written before the exit counters: a discharge's exits are the grains gone.
                old = st[key].shape[0]
                st[key] = np.concatenate([st[key], np.zeros(size - old, st[key].dtype)])
                if key == "ist" and old <= L.S_N_EXITS:
                    st[key][L.S_N_EXITS] = scene.n_grains - st[key][L.S_N_ALIVE]
        if st["iprm"].shape[0] != L.N_IPRM:
            raise ValueError(f"{path}: checkpoint holds {st['iprm'].shape[0]} integer "
                             f"parameters, this version has {L.N_IPRM}: it was written by "
                             "another version")
        ist, n_jams = st["ist"], int(st["ist"][L.S_N_JAMS])
        if n_jams and ist[L.S_PHASE] != L.FLOWING:
            # Checkpoints from before the count was written as each shake starts hold 0 for a
            # jam still being shaken.
            st["jam_i"][n_jams - 1, 0] = max(st["jam_i"][n_jams - 1, 0], ist[L.S_SHAKES_THIS])
        if str(attrs["phase"]) != "settling" and "arch_jams" not in st:
            # Written before the jams' outlets were stored: the jams logged so far have none.
            _empty_snapshots(st, n_jams)
        run.state = st
        run.phase = str(attrs["phase"])
        run.status = str(attrs["status"])
        run.settle_time = float(attrs["settle_time"])
        run.settle_wall_time = float(attrs["settle_wall_time"])
        run.wall_time = float(attrs["wall_time"])
        run._packing_fraction = float(attrs["packing_fraction"])
        run.settle_residual_speed = float(attrs["settle_residual_speed"])
        run.packing_from_cache = bool(attrs["packing_from_cache"])
        run.settle_grain_steps = int(attrs.get("settle_grain_steps", 0))
        run.packing_settle_wall_time = float(attrs.get("packing_settle_wall_time", math.nan))
        run.settle_speeds = [float(v) for v in np.atleast_1d(attrs.get("settle_speeds", []))]
        return run
