"""``campaign show``, ``campaign movie`` and ``campaign export``: pictures of one realization.

::

    campaign show SOURCE [--point K --realization R | --task ID] [--time T]
                  [--color force|speed|contacts] [--range LOW HIGH] [-o OUT.png|.pdf]
    campaign show OUTPUT [--point K --realization R | --task ID] --jam J [-o OUT.png|.pdf]
    campaign movie SOURCE [selection] [--fps F] [--frame-interval S] [--until T]
                  [--color ...] [--range LOW HIGH] [-o OUT.mp4|.gif]
    campaign export SOURCE [selection] [--format xyz|lammps] [--frame-interval S]
                  [--until T] [-o OUT]

SOURCE is a grid file or the output directory of a campaign (its ``grid.toml``). A realization
is chosen by grid point and realization index (as ``campaign plan --tasks`` lists them) or by
task id (the name of its file in ``OUTPUT/tasks/``; a unique prefix will do); it is re-run from
its cached settled packing, so the campaign need not have run it. Exit status: 0 written, 1 the
realization failed (unstable), 2 bad arguments (the message names the option). ``--jam``
draws a jam from the snapshot its task file stored (kernel.arches), without re-running: the
J-th jam of the realization chosen, or jam J of the dataset (campaign.nc) when none is chosen.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

PROG = "campaign"


def _selection_parser(command: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"{PROG} {command}", description=description)
    p.add_argument("source", type=Path,
                   help="grid file (TOML) or a campaign output directory (uses its grid.toml)")
    p.add_argument("--point", type=int, default=None,
                   help="grid point index, as `campaign plan` lists them (default 0)")
    p.add_argument("--realization", type=int, default=None,
                   help="realization index within the point (default 0)")
    p.add_argument("--task", default=None,
                   help="task id (OUTPUT/tasks/<id>.h5, or a unique prefix of it) instead of "
                        "--point/--realization")
    p.add_argument("--packing-cache", metavar="DIR", default=None,
                   help="where settled packings are cached (default: HOPPERFLOW_CACHE or "
                        "~/.cache/hopperflow/packings)")
    p.add_argument("-o", "--output", type=Path, default=None, help="file to write")
    return p


def _add_color(p) -> None:
    from view.draw import COLORINGS

    p.add_argument("--color", default="force", choices=COLORINGS,
                   help="colour grains by the normal force they carry in units of their weight "
                        "(log scale), their speed (m/s) or their contact number "
                        "(default: force)")
    p.add_argument("--range", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                   help="limits of the colour scale, in the colouring's unit (default: from "
                        "the data)")


def _select(ns):
    """(scene, seed, description, file-name stem) of the chosen realization; raises
    ViewError naming the option."""
    grid, task, label, stem = _select_task(ns)
    from kernel import Scene

    return Scene.from_dict(task.scene_dict), task.seed, label, stem


def _select_task(ns, jam_index: bool = False):
    """(grid, task, description, file-name stem) of the chosen realization. With
    ``jam_index`` and neither --task nor --point/--realization, ``ns.jam`` is an index on the
    campaign dataset's jam dimension and picks the task that holds it."""
    from campaign.grid import GridError, load_grid
    from view.frames import ViewError

    source = ns.source
    grid_path = source / "grid.toml" if source.is_dir() else source
    if source.is_dir() and not grid_path.exists():
        raise ViewError("source", f"{source} is a directory without grid.toml: give a grid "
                        f"file or a campaign output directory")
    if not grid_path.exists():
        raise ViewError("source", f"{source} does not exist")
    try:
        if source.is_dir():  # with the [target] its run was given on the command line
            from campaign.adaptive import load_campaign_grid
            from campaign.store import Store

            grid = load_campaign_grid(Store(source))
        else:
            grid = load_grid(grid_path)
    except GridError as exc:
        raise ViewError("source", str(exc)) from None
    counts = None
    if grid.adaptive and source.is_dir():  # the realizations the allocator handed out
        from campaign.adaptive import handed_out
        from campaign.history import History

        store = Store(source)
        rows, _ = History.load_rows(store.history_path)
        with_file, with_checkpoint = store.existing()
        counts = handed_out(grid, rows, with_file | with_checkpoint)
    tasks = grid.tasks(counts)
    if jam_index and ns.task is None and ns.point is None and ns.realization is None:
        task_id, ns.jam = _jam_of_dataset(source, ns.jam)
        ns.task = task_id
    if ns.task is not None:
        if ns.point is not None or ns.realization is not None:
            raise ViewError("task", "give either --task or --point/--realization, not both")
        matches = [t for t in tasks if t.task_id.startswith(ns.task)] if ns.task else []
        if len(matches) != 1:
            what = "no task" if not matches else f"{len(matches)} tasks"
            raise ViewError("task", f"{what} of {grid_path} match {ns.task!r}; "
                            f"`campaign plan {grid_path} --tasks` lists them")
        task = matches[0]
    else:
        point = 0 if ns.point is None else ns.point
        realization = 0 if ns.realization is None else ns.realization
        if not 0 <= point < len(grid.points):
            raise ViewError("point", f"{point} is not a grid point of {grid_path}: it has "
                            f"points 0 to {len(grid.points) - 1}")
        n_real = (counts or {}).get(point, grid.points[point].realizations)
        if not 0 <= realization < n_real:
            raise ViewError("realization", f"{realization} is not a realization of point "
                            f"{point}: it has 0 to {n_real - 1}")
        task = next(t for t in tasks if t.point == point and t.realization == realization)
    point = grid.points[task.point]
    where = f" ({point.label()})" if point.axes else ""
    label = (f"{grid.settings.name} point {task.point}{where}, realization "
             f"{task.realization}, task {task.task_id}, seed {task.seed}")
    stem = f"{grid.settings.name}-p{task.point}-r{task.realization}"
    return grid, task, label, stem


def _jam_of_dataset(source: Path, index: int) -> tuple[str, int]:
    """(task id, the jam's index within its task) of jam ``index`` of the dataset."""
    from view.frames import ViewError

    path = source / "campaign.nc" if source.is_dir() else None
    if path is None or not path.exists():
        raise ViewError("jam", "alone, --jam K is an index on the jam dimension of the "
                        "campaign's dataset: give an output directory with campaign.nc (run "
                        "`campaign gather` first), or pick the realization with --task or "
                        "--point/--realization")
    import xarray as xr

    with xr.open_dataset(path) as ds:
        owner = ds["jam_task"].values
        task_ids = ds["task_id"].values
    if not 0 <= index < owner.size:
        raise ViewError("jam", f"{index} is not a jam of {path}: it has jams 0 to "
                        f"{owner.size - 1}" if owner.size else f"{path} holds no jam")
    k = int(owner[index])
    return str(task_ids[k]), int(index - np.flatnonzero(owner == k)[0])


def _add_until(p) -> None:
    p.add_argument("--until", type=float, default=None,
                   help="stop at this simulated time, s (default: the end of the run)")


def _select_until(ns):
    """The realization chosen (as :func:`_select`), with ``--until`` checked against it."""
    from view.frames import check_time

    scene, seed, label, stem = _select(ns)
    if ns.until is not None:
        check_time(scene, ns.until, "until")
    return scene, seed, label, stem


def _fail(command: str, exc) -> int:
    from view.frames import ViewError

    if isinstance(exc, ViewError):
        name = {"source": "SOURCE", "output": "-o/--output"}.get(exc.option, f"--{exc.option}")
        print(f"{PROG} {command}: error: {name}: {exc.detail}", file=sys.stderr)
        return 2
    print(f"{PROG} {command}: the realization failed: {exc}", file=sys.stderr)
    return 1


def _parse(p, args):
    try:
        return p.parse_args(args), None
    except SystemExit as exc:
        return None, int(exc.code or 0)


def _check_positive(name: str, value) -> None:
    from view.frames import ViewError

    if value is not None and not (math.isfinite(value) and value > 0):
        raise ViewError(name, f"must be > 0, got {value!r}")


def show(args: list[str]) -> int:
    """``campaign show``: a snapshot (PNG or PDF) of one realization at one time."""
    p = _selection_parser("show", "Draw one realization at one time: the hopper to scale, "
                          "each grain a disk coloured by the normal force it carries (Kondic "
                          "2014, Fig. 1), its speed or its contact number.")
    p.add_argument("--time", type=float, default=0.0,
                   help="simulated time after the outlet opens, s (default 0: the settled "
                        "packing, from the packing cache; later times re-run the realization)")
    _add_color(p)
    p.add_argument("--dpi", type=float, default=150.0, help="resolution of a PNG (default 150)")
    p.add_argument("--jam", type=int, default=None, metavar="K",
                   help="draw jam K from the snapshot its task file stored (no re-run): the "
                        "K-th jam (from 0) of the realization chosen, or, without --task and "
                        "--point/--realization, jam K of the dataset's jam dimension")
    ns, code = _parse(p, args)
    if ns is None:
        return code
    if ns.jam is not None:
        return _show_jam(ns)
    from kernel import KernelError
    from view.draw import check_limits, check_picture_path, snapshot
    from view.frames import ViewError, check_time

    try:
        scene, seed, label, stem = _select(ns)
        check_time(scene, ns.time)
        check_limits(ns.color, ns.range)
        _check_positive("dpi", ns.dpi)
        out = ns.output or Path(f"{stem}-t{ns.time:g}s.png")
        check_picture_path(out)
        print(f"{PROG} show: {label} at t = {ns.time:g} s", file=sys.stderr)
        snapshot(scene, seed, ns.time, color=ns.color, path=out, limits=ns.range, dpi=ns.dpi,
                 packing_cache=ns.packing_cache)
    except (ViewError, KernelError) as exc:
        return _fail("show", exc)
    print(f"{PROG}: snapshot written to {out}")
    return 0


def _show_jam(ns) -> int:
    """``campaign show --jam K``: one jam's outlet and arch, from its task file."""
    from campaign.store import Store
    from kernel import Scene
    from kernel.arches import find_arch, jam_snapshot
    from view.draw import check_picture_path
    from view.frames import ViewError
    from view.jam import jam_picture

    try:
        if ns.time or ns.range is not None or ns.color != "force":
            raise ViewError("jam", "draws the stored snapshot of a jam: --time, --color and "
                            "--range do not apply to it")
        if ns.jam < 0:
            raise ViewError("jam", f"must be >= 0, got {ns.jam}")
        if not ns.source.is_dir():
            raise ViewError("source", "--jam reads the task files of a campaign: give its "
                            "output directory")
        grid, task, label, stem = _select_task(ns, jam_index=True)
        tf = Store(ns.source).load_task(task.task_id)
        if tf is None or tf.meta.get("identity") != task.identity() or tf.result is None:
            raise ViewError("jam", f"task {task.task_id} has no finished task file in "
                            f"{ns.source}/tasks: it has not run, or it failed")
        n_jams = np.atleast_1d(tf.result["jam_time"]).size
        snapshots = tf.result.get("arch_snapshots")
        if not 0 <= ns.jam < n_jams:
            raise ViewError("jam", f"{ns.jam} is not a jam of task {task.task_id}: it has "
                            + (f"jams 0 to {n_jams - 1}" if n_jams else "none"))
        if not isinstance(snapshots, dict) or not (snapshots["arch_grains"][:, 0]
                                                     == ns.jam).any():
            raise ViewError("jam", f"task {task.task_id} stored no snapshot of jam {ns.jam} "
                            "(written by an earlier version, or resumed from one)")
        scene = Scene.from_dict(task.scene_dict)
        out = ns.output or Path(f"{stem}-jam{ns.jam}.png")
        check_picture_path(out)
        jam = jam_snapshot(snapshots, ns.jam)
        t = float(np.atleast_1d(tf.result["detection_time"])[ns.jam])
        jam_picture(jam, find_arch(jam), wall_diameter=scene.wall_particle_diameter,
                    grain_mass=scene.grain_mass(scene.large_diameter),
                    outlet_width=scene.outlet_width, path=out, dpi=ns.dpi,
                    title=f"{label}\njam {ns.jam}, detected at t = {t:.2f} s")
    except ViewError as exc:
        return _fail("show", exc)
    print(f"{PROG}: jam written to {out}")
    return 0


class _Progress:
    """A line on stderr every ``interval`` s of wall time: simulated time, grains left."""

    def __init__(self, command: str, interval: float = 10.0):
        self.command, self.interval = command, interval
        self.start = self.last = time.perf_counter()
        self.frames = 0

    def __call__(self, frame) -> None:
        self.frames += 1
        now = time.perf_counter()
        if now - self.last >= self.interval:
            self.last = now
            print(f"{PROG} {self.command}: t = {frame.time:.2f} s, {frame.n_grains_left:,} "
                  f"grains left, {self.frames} frames, {now - self.start:.0f} s",
                  file=sys.stderr, flush=True)


def movie(args: list[str]) -> int:
    """``campaign movie``: a discharge as an MP4 (ffmpeg) or animated GIF (Pillow)."""
    p = _selection_parser("movie", "A movie of one realization from opening to empty (or "
                          "--until), frames drawn from one run and streamed to the file.")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second of the movie "
                   "(default 25)")
    p.add_argument("--frame-interval", type=float, default=0.04,
                   help="simulated time between frames, s (default 0.04: with 25 fps, real "
                        "time)")
    _add_until(p)
    _add_color(p)
    p.add_argument("--dpi", type=float, default=150.0,
                   help="resolution, dots per inch of a 7.2 inch tall frame (default 150: "
                        "1080 pixels tall)")
    ns, code = _parse(p, args)
    if ns is None:
        return code
    from kernel import KernelError
    from view.animate import check_movie_options, ffmpeg_path
    from view.animate import movie as write_movie
    from view.draw import check_limits
    from view.frames import ViewError

    try:
        scene, seed, label, stem = _select_until(ns)
        check_limits(ns.color, ns.range)
        _check_positive("dpi", ns.dpi)
        out = ns.output or Path(f"{stem}.{'mp4' if ffmpeg_path() else 'gif'}")
        check_movie_options(out, ns.fps, ns.frame_interval)
        print(f"{PROG} movie: {label}", file=sys.stderr)
        stats = write_movie(scene, seed, out, fps=ns.fps, frame_interval=ns.frame_interval,
                            until=ns.until, color=ns.color, limits=ns.range, dpi=ns.dpi,
                            packing_cache=ns.packing_cache, progress=_Progress("movie"))
    except (ViewError, KernelError) as exc:
        return _fail("movie", exc)
    print(f"{PROG}: movie written to {out} ({stats.n_frames} frames, t = 0 to "
          f"{stats.simulated_time:.3f} s, {stats.status}; {stats.wall_time:.1f} s of wall time, "
          f"{stats.kernel_wall_time:.1f} s of it in the kernel's discharge)")
    return 0


def export(args: list[str]) -> int:
    """``campaign export``: a trajectory in extended XYZ or as a LAMMPS dump."""
    from view.trajectory import EXPORT_FORMATS

    p = _selection_parser("export", "Write the trajectory of one realization (grains and wall "
                          "particles) for OVITO or ParaView (docs/visualization.md).")
    p.add_argument("--format", default="xyz", choices=EXPORT_FORMATS,
                   help="xyz: extended XYZ; lammps: LAMMPS dump text (default xyz)")
    p.add_argument("--frame-interval", type=float, default=0.1,
                   help="simulated time between frames, s (default 0.1)")
    _add_until(p)
    ns, code = _parse(p, args)
    if ns is None:
        return code
    from kernel import KernelError
    from view.frames import ViewError
    from view.trajectory import check_export_options
    from view.trajectory import export as write_export

    try:
        scene, seed, label, stem = _select_until(ns)
        _check_positive("frame-interval", ns.frame_interval)
        suffix = "xyz" if ns.format == "xyz" else "lammpstrj"
        out = ns.output or Path(f"{stem}.{suffix}")
        check_export_options(out, ns.format)
        print(f"{PROG} export: {label}", file=sys.stderr)
        n = write_export(scene, seed, out, ns.format, frame_interval=ns.frame_interval,
                         until=ns.until, packing_cache=ns.packing_cache,
                         progress=_Progress("export"))
    except (ViewError, KernelError) as exc:
        return _fail("export", exc)
    print(f"{PROG}: {n} frames written to {out}")
    return 0


COMMANDS = {"show": show, "movie": movie, "export": export}
