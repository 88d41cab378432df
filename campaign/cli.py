"""The ``campaign`` command.

::

    campaign GRID.toml [--fresh] [--retry-failed] [--output DIR] [--no-report] [--no-gather]
                       [--packing-cache DIR] [--keep-packings] [--deadline WHEN]
                       [--status-file FILE] [--target-statistics S,S] [--target-error E]
                       [--budget-core-hours H] [--max-realizations N] ...
    campaign plan GRID.toml [--ranks N] [--tasks] [--rate GRAIN_STEPS_PER_S]
    campaign calibrate FILE.toml [--output DIR] [--fresh] [--deadline WHEN] [--no-report]
                                          fit scene parameters to measured statistics in
                                          waves of campaigns (campaign.calibrate)
    campaign status OUTPUT
    campaign gather OUTPUT
    campaign report OUTPUT [--confidence C] [--seed S] [--field-maps N] [--resamples N] ...
    campaign bench [ARGS...]              the kernel benchmark (bench.speed), arguments as is
    campaign converge [ARGS...]           error against run time (bench.work_precision), as is
    campaign crosscheck [ARGS...]         whole discharges against LAMMPS (bench.crosscheck), as is
    campaign bench-ensemble [--realizations N] [--ranks 1 2] ...
    campaign warm                         compile (or load) the kernels into Numba's cache
    campaign show SOURCE [--point K --realization R | --task ID] [--time T] [-o OUT.png]
    campaign show OUTPUT [--point K --realization R | --task ID] --jam J [-o OUT.png]
    campaign movie SOURCE [...] [--fps F] [--frame-interval S] [-o OUT.mp4|.gif]
    campaign export SOURCE [...] [--format xyz|lammps] [--frame-interval S] [-o OUT]
                                          pictures of one realization (view.cli)
    campaign --version

Run under ``mpirun -n N`` or alone. Exit status: see :mod:`campaign.run` (0 ok, 1 some
realizations failed, 2 bad grid file or arguments, 3 interrupted, 4 dataset not written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SUBCOMMANDS = ("plan", "status", "gather", "report", "calibrate", "bench", "bench-ensemble",
               "converge", "crosscheck", "warm", "show", "movie", "export", "run")
# Subcommands that hand their arguments to a kernel module's main() untouched.
PASS_THROUGH = {"bench": "bench.speed", "converge": "bench.work_precision",
                "crosscheck": "bench.crosscheck"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASS_THROUGH:
        import importlib

        try:
            module = importlib.import_module(PASS_THROUGH[argv[0]])
        except ImportError as exc:
            print(f"campaign {argv[0]}: {PASS_THROUGH[argv[0]]} is not available ({exc})",
                  file=sys.stderr)
            return 2
        return int(module.main(argv[1:]) or 0)
    if argv and argv[0] == "--version":
        print(f"campaign (hopperflow) {_version()}")
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        # Help asked for goes to stdout; usage shown because something is missing is an error
        # and goes to stderr, so that `campaign > out` never hides it.
        stream = sys.stdout if argv else sys.stderr
        stream.write(_run_parser().format_help() if argv else _run_parser().format_usage())
        stream.write("\nother commands: " + ", ".join(f"campaign {c}" for c in SUBCOMMANDS[:-1])
                     + "\n")
        if not argv:
            print("campaign: error: a grid file or a command is required", file=sys.stderr)
        return 0 if argv else 2
    if _unknown_command(argv[0]):
        from kernel.scene import did_you_mean

        print(_run_parser().format_usage(), end="", file=sys.stderr)
        print(f"campaign: error: '{argv[0]}' is neither a command"
              f"{did_you_mean(argv[0], SUBCOMMANDS[:-1])} nor a grid "
              f"file; commands: {', '.join(SUBCOMMANDS[:-1])}", file=sys.stderr)
        return 2
    command = argv[0] if argv[0] in SUBCOMMANDS else "run"
    rest = argv[1:] if command in SUBCOMMANDS and argv[0] == command else argv
    try:
        return {"run": _run, "plan": _plan, "calibrate": _calibrate, "status": _status,
                "gather": _gather, "report": _report, "bench-ensemble": _bench_ensemble,
                "warm": _warm, "show": _view, "movie": _view,
                "export": _view}[command](rest, argv)
    except BrokenPipeError:
        return 0


def _parse(parser: argparse.ArgumentParser, args: list[str]) -> argparse.Namespace | int:
    """The parsed arguments, or the exit status argparse chose (0 after --help, 2 after a
    usage error it has printed to stderr), so that every subcommand returns rather than
    exits and main() can be called from Python."""
    try:
        return parser.parse_args(args)
    except SystemExit as exc:
        return int(exc.code or 0)


def _version() -> str:
    from campaign import __version__

    return __version__


def _unknown_command(word: str) -> bool:
    """Whether the first argument is a misspelt command rather than a grid file: it is no
    command, no option, no existing file, and has no .toml suffix (a missing grid.toml is
    left to the run, which names the file it could not read)."""
    return not (word in SUBCOMMANDS or word.startswith("-") or word.endswith(".toml")
                or Path(word).exists())


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="campaign", description="Run a campaign of hopper "
                                "realizations over MPI ranks (mpirun -n N campaign GRID.toml).")
    p.add_argument("grid", type=Path, help="grid file (TOML)")
    p.add_argument("--version", action="version", version=f"campaign (hopperflow) {_version()}")
    p.add_argument("--output", type=Path, help="output directory (overrides [campaign] output)")
    p.add_argument("--fresh", action="store_true",
                   help="start over: delete the finished realizations, checkpoints, history "
                        "and dataset in the output directory")
    p.add_argument("--retry-failed", action="store_true",
                   help="run the realizations that failed in an earlier run again")
    p.add_argument("--no-report", action="store_true", help="gather the dataset, skip the report")
    p.add_argument("--no-gather", action="store_true",
                   help="leave the dataset and the report for `campaign gather` (e.g. for "
                        "a quick benchmark)")
    p.add_argument("--packing-cache", metavar="DIR",
                   help="where settled packings are cached (default: HOPPERFLOW_CACHE or "
                        "<output>/packings)")
    p.add_argument("--keep-packings", action="store_true",
                   help="keep each settled packing after its realization has finished (by "
                        "default it is removed then: seeds are per task, so no other "
                        "realization can use it)")
    p.add_argument("--deadline", metavar="WHEN",
                   help="checkpoint and stop (exit 3, resumable) at WHEN: seconds from now "
                        "(3000), @UNIX_TIME or an ISO date-time (2026-12-15T04:35:00); the "
                        "job scripts set it from the walltime, so it works with any launcher")
    p.add_argument("--status-file", type=Path, metavar="FILE",
                   help="also write how the run ended (JSON, as <output>/status.json) to FILE")
    add_target_options(p)
    return p


def add_target_options(p: argparse.ArgumentParser) -> None:
    """The [target] keys as options (campaign.adaptive.CLI_TARGET_OPTIONS): they set or
    replace the grid file's and make the campaign adaptive; checked like the file's."""
    g = p.add_argument_group("adaptive campaign (the grid file's [target], docs/adaptive.md)")
    g.add_argument("--target-statistics", metavar="S[,S...]",
                   help="statistics to bring to the target: mean_survival, jam_probability, "
                        "mass_flux, empty_time (comma-separated)")
    g.add_argument("--target-error", metavar="E", help="relative standard error wanted, e.g. "
                                                        "0.1")
    g.add_argument("--budget-core-hours", metavar="H", help="core-hours the campaign may spend")
    g.add_argument("--max-realizations", metavar="N", help="cap on realizations per point")
    g.add_argument("--jam-probability-bound", metavar="X",
                   help="a point also stops when the 95 %% upper bound of its jam probability "
                        "per grain is below X")
    g.add_argument("--min-realizations", metavar="N",
                   help="realizations every point runs before it may stop")
    g.add_argument("--min-jams", metavar="N", help="jams needed before the jam statistics "
                                                   "count as precise")


def target_overrides(ns: argparse.Namespace):
    """The [target] keys the options set, as values of the grid file's types (a string that
    is not a number is passed on as it is, for the grid's check to name)."""
    from campaign.adaptive import CLI_TARGET_OPTIONS
    from campaign.grid import TargetOverrides

    values, origin = {}, {}
    for option, key in CLI_TARGET_OPTIONS.items():
        text = getattr(ns, option.lstrip("-").replace("-", "_"), None)
        if text is None:
            continue
        if key == "statistics":
            value = [part.strip() for part in text.split(",") if part.strip()]
        else:
            value = text
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    continue
        values[key], origin[key] = value, option
    return TargetOverrides(values, origin) if values else None


def _run(args: list[str], argv: list[str]) -> int:
    from campaign.run import RunOptions, run_campaign

    ns = _parse(_run_parser(), args)
    if isinstance(ns, int):
        return ns
    deadline, ok = _deadline(ns.deadline, "campaign")
    if not ok:
        return 2
    options = RunOptions(grid_path=ns.grid, output=ns.output, fresh=ns.fresh,
                         retry_failed=ns.retry_failed, report=not ns.no_report,
                         gather=not ns.no_gather, packing_cache=ns.packing_cache,
                         keep_packings=ns.keep_packings, deadline=deadline,
                         status_file=ns.status_file, argv=tuple(argv),
                         target_overrides=target_overrides(ns))
    return run_campaign(options)


def _load_or_exit(path: Path, overrides=None):
    from campaign.grid import GridError, load_grid

    try:
        return load_grid(path, overrides), None
    except GridError as exc:
        print(f"campaign: error: {exc}", file=sys.stderr)
        return None, 2


def _plan(args: list[str], argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="campaign plan", description="List the tasks of a grid "
                                "file and estimate their cost before running it.")
    p.add_argument("grid", type=Path)
    p.add_argument("--ranks", type=int, default=None,
                   help="also estimate the wall time on this many ranks")
    p.add_argument("--tasks", action="store_true", help="list every realization with its seed")
    p.add_argument("--rate", type=float, default=None, metavar="GRAIN_STEPS_PER_S",
                   help="kernel speed of one core to estimate with (default: the kernel's; "
                        "`campaign bench` measures it)")
    p.add_argument("--output", type=Path, help="output directory (overrides [campaign] output),"
                                               " read for an adaptive campaign's progress")
    add_target_options(p)
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    for name, value in (("--ranks", ns.ranks), ("--rate", ns.rate)):
        if value is not None and not value > 0:
            print(f"campaign plan: error: {name} must be positive, got {value}", file=sys.stderr)
            return 2
    from campaign.calibrate import is_calibration

    if is_calibration(ns.grid):
        return _plan_calibration(ns)
    grid, code = _load_or_exit(ns.grid, target_overrides(ns))
    if grid is None:
        return code
    from campaign.plan import print_plan
    from campaign.costs import CostEstimateError

    try:
        print_plan(grid, ranks=ns.ranks, tasks=ns.tasks, rate=ns.rate, output=ns.output)
    except CostEstimateError as exc:
        print(f"campaign plan: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _plan_calibration(ns) -> int:
    """``campaign plan`` of a calibration file: its parameters, observations and cost."""
    from campaign.calibrate import cost_lines, load_calibration
    from campaign.grid import GridError

    try:
        cal = load_calibration(ns.grid, ns.output)
    except GridError as exc:
        print(f"campaign plan: error: {exc}", file=sys.stderr)
        return 2
    w = cal.waves
    print(f"calibration {cal.settings.name}: output {cal.output}")
    for p in cal.parameters:
        print(f"  parameter {p.name}: {p.low:g} … {p.high:g} ({p.scale})")
    for o in cal.observations:
        print(f"  observation {o.name}: {o.value:.4g} ± {o.variance ** 0.5:.2g} {o.units}"
              + (f", discrepancy {100 * o.discrepancy:g} %" if o.discrepancy else ""))
    print(f"  waves: at most {w.max_waves}, {w.design_points} design points each, "
          f"{w.realizations} realizations per point at each of {len(cal.scene_points)} scene "
          f"points; cutoff {cal.cutoff:g}")
    try:
        print(cost_lines(cal, ns.ranks or 1, ns.rate))
    except Exception as exc:
        print(f"campaign plan: error: the cost estimate failed: {exc}", file=sys.stderr)
        return 2
    return 0


def _calibrate(args: list[str], argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="campaign calibrate", description="Fit scene parameters "
                                "to measured statistics by history matching, in waves of "
                                "campaigns (mpirun -n N campaign calibrate FILE.toml; "
                                "docs/calibration.md).")
    p.add_argument("file", type=Path, help="calibration file (TOML)")
    p.add_argument("--output", type=Path, help="output directory (overrides [campaign] output)")
    p.add_argument("--fresh", action="store_true", help="start over: delete the waves")
    p.add_argument("--deadline", metavar="WHEN", help="checkpoint and stop (exit 3, "
                   "resumable) at WHEN, as for a campaign")
    p.add_argument("--packing-cache", metavar="DIR", help="where settled packings are cached "
                   "(default <output>/packings)")
    p.add_argument("--no-report", action="store_true", help="write the summary, not the page")
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    from campaign.calibrate import calibrate

    deadline, ok = _deadline(ns.deadline, "campaign calibrate")
    if not ok:
        return 2
    return calibrate(ns.file, output=ns.output, fresh=ns.fresh, deadline=deadline,
                     packing_cache=ns.packing_cache, report=not ns.no_report, argv=tuple(argv))


def _deadline(value: str | None, prog: str) -> tuple[float | None, bool]:
    """``--deadline WHEN`` as a time (None without it), and whether it was good (the reason
    printed when not)."""
    from campaign.run import parse_deadline

    try:
        return (None if value is None else parse_deadline(value)), True
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return None, False


def _output_parser(prog: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("output", type=Path, help="campaign output directory")
    return p


def _status(args: list[str], argv: list[str]) -> int:
    p = _output_parser("campaign status", "Done/running/failed/pending per grid point.")
    p.add_argument("--failures", action="store_true",
                   help="print the traceback of every failed realization")
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    from campaign.plan import print_status

    return print_status(ns.output, failures=ns.failures)


def _gather(args: list[str], argv: list[str]) -> int:
    p = _output_parser("campaign gather", "Consolidate the task files into OUTPUT/campaign.nc.")
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    from campaign.dataset import gather
    from campaign.grid import GridError

    try:
        path = gather(ns.output)
    except (FileNotFoundError, GridError) as exc:
        print(f"campaign gather: error: {exc}", file=sys.stderr)
        return 2
    print(f"campaign: dataset written to {path}")
    return 0


def _report(args: list[str], argv: list[str]) -> int:
    try:
        from analysis.report_options import add_report_options, report_options
    except ImportError as exc:
        print(f"campaign report: error: analysis.report is not importable ({exc})",
              file=sys.stderr)
        return 2
    p = _output_parser("campaign report", "Write OUTPUT/report/ from OUTPUT/campaign.nc "
                       "(analysis.report.write_report).")
    add_report_options(p)
    p.add_argument("--traceback", action="store_true",
                   help="on a failure, print the whole traceback (for a bug report)")
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    if not (ns.output / "campaign.nc").exists():
        print(f"campaign report: error: {ns.output / 'campaign.nc'} not found; run "
              f"`campaign gather {ns.output}` first", file=sys.stderr)
        return 2
    from campaign.run import write_report

    path = write_report(ns.output, report_options(ns), traceback=ns.traceback)
    return 0 if path is not None else 1


def _bench_ensemble(args: list[str], argv: list[str]) -> int:
    from bench.ensemble import main as bench_main

    return bench_main(args)


def _view(args: list[str], argv: list[str]) -> int:
    """``campaign show``, ``movie`` and ``export``: pictures of one realization (view.cli)."""
    from view.cli import COMMANDS

    return COMMANDS[argv[0]](args)


def _warm(args: list[str], argv: list[str]) -> int:
    """Run a few steps of a tiny realization so that the kernels are compiled into (or loaded
    from) Numba's cache, e.g. once per node into a node-local NUMBA_CACHE_DIR before a campaign
    starts there (jobs/slurm.sh)."""
    import os
    import time

    p = argparse.ArgumentParser(prog="campaign warm", description=_warm.__doc__)
    ns = _parse(p, args)
    if isinstance(ns, int):
        return ns
    from kernel import Realization, Scene

    t0 = time.perf_counter()
    scene = Scene(n_grains=20, hopper_width=0.05, outlet_width=0.02, max_time=0.05)
    run = Realization(scene, seed=0, packing_cache=False)
    run.advance(0.01)
    print(f"campaign warm: kernels ready in {time.perf_counter() - t0:.1f} s "
          f"(NUMBA_CACHE_DIR={os.environ.get('NUMBA_CACHE_DIR', '(default)')})")
    return 0
