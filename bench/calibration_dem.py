"""End-to-end recovery: `campaign calibrate` on a small DEM scene whose observations come from
runs at known parameters.

    python -m bench.calibration_dem --work DIR [--ranks 2] [--json]

1. The truth: an ordinary campaign (``mpiexec -n RANKS campaign truth.toml``) at the known
   parameters (``--truth``), ``--observed-realizations`` realizations at each observation's
   scene point; its dataset gives the "observed" statistics and their standard errors with the
   estimators `campaign calibrate` uses on its own runs (campaign.calibrate.Records).
2. A calibration file over the box (``--box``) with those observations, written to
   ``DIR/calibrate.toml``, and ``mpiexec -n RANKS campaign calibrate`` on it.
3. The verdict, read back from the calibration's waves: whether the truth survives (its
   implausibility in every wave), the space left, the surviving range of each parameter against
   the truth, the best point, and the core-hours of the truth runs and of the calibration.

Rerunning with the same ``--work`` resumes both campaigns (nothing finished is redone).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from campaign.calibrate import toml_value

SCENE = {"n_grains": 300, "hopper_width": 0.1, "max_time": 4.0}
"""A few hundred grains: a realization is seconds, and at D = 2 cm it still jams."""
POINTS = [({"outlet_width": 0.03}, "mass_flux"), ({"outlet_width": 0.025}, "mass_flux"),
          ({"outlet_width": 0.02}, "jams_per_realization")]
TRUTH = {"friction": 0.5, "wall_friction": 0.6}
BOX = {"friction": (0.2, 1.0), "wall_friction": (0.2, 1.0)}


def _mpiexec(ranks: int) -> list[str]:
    beside = Path(sys.executable).parent / "mpiexec"  # the mpich wheel's, in the venv
    exe = str(beside) if beside.exists() else shutil.which("mpiexec")
    if exe is None:
        raise SystemExit("bench.calibration_dem: no mpiexec on PATH (pip install mpich)")
    return [exe, "-n", str(ranks), sys.executable, "-m", "campaign"]


def truth_grid(truth: dict, realizations: int, seed: int) -> str:
    lines = ["[campaign]", 'name = "truth"', f"realizations = {realizations}", f"seed = {seed}",
             "", "[scene]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in {**SCENE, **truth}.items()]
    for point, _ in POINTS:
        lines += ["", "[[grid]]"] + [f"{k} = [{toml_value(v)}]" for k, v in point.items()]
    return "\n".join(lines) + "\n"


def observations_of(truth_dir: Path) -> list[dict]:
    """The truth campaign's statistics, estimated as calibrate estimates its own runs."""
    from analysis.data import open_campaign
    from campaign.calibrate import Records

    ds = open_campaign(truth_dir)
    out = []
    for index, (point, statistic) in enumerate(POINTS):
        rec = Records()
        rec.add_point(ds, index)
        r = rec.realizations
        if statistic == "jams_per_realization":
            out.append({**point, "statistic": statistic, "uncertainty": "poisson",
                        "count": int(round(sum(rec.n_jams))), "realizations": r})
        else:
            values = np.asarray(rec.mass_flux, float)
            out.append({**point, "statistic": statistic, "value": float(values.mean()),
                        "standard_error": float(values.std(ddof=1) / math.sqrt(r))})
    return out


def calibration_file(observations: list[dict], box: dict, args) -> str:
    lines = ["[campaign]", 'name = "recovery"', f"realizations = {args.realizations}",
             f"seed = {args.seed + 1}", "", "[scene]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in SCENE.items()]
    for name, (low, high) in box.items():
        lines += ["", f"[parameters.{name}]", f"low = {low}", f"high = {high}"]
    for o in observations:
        lines += ["", "[[observation]]"] + [f"{k} = {toml_value(v)}" for k, v in o.items()]
    lines += ["", "[calibration]", f"design_points = {args.design_points}",
              f"max_waves = {args.max_waves}"]
    return "\n".join(lines) + "\n"


def _run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    done = subprocess.run(cmd)
    if done.returncode != 0:
        raise SystemExit(f"bench.calibration_dem: {' '.join(cmd)} exited {done.returncode}")


def verdict(cal_path: Path, output: Path, truth: dict) -> dict:
    """The calibration read back from its waves, judged against the truth."""
    from analysis.data import open_campaign
    from campaign.calibrate import load_calibration, next_action

    cal = load_calibration(cal_path, output)
    action, reason, state = next_action(cal)
    if action != "stop":
        raise SystemExit("bench.calibration_dem: the calibration has not finished")
    hm = state.hm
    x_truth = np.array([[truth[p.name] for p in cal.parameters]])
    u_truth = hm.to_unit(x_truth)
    summary = json.loads((output / "calibration" / "summary.json").read_text())
    per_wave = [float(w.measure(u_truth)[0]) for w in hm.waves]
    ranges = summary.get("nroy_ranges", {})
    best = summary["best"]["parameters"]
    truth_ds = open_campaign(output.parent / "truth")
    truth_hours = float(np.nansum(truth_ds["wall_time"].values
                                  + truth_ds["settle_wall_time"].values)) / 3600
    return {"truth": truth, "survives": bool(hm.plausible(u_truth)[0]),
            "implausibility_per_wave": per_wave,
            "implausibility": float(hm.measure(u_truth)[0]),
            "stop_reason": reason, "waves": len(hm.waves),
            "nroy_fractions": summary["nroy_fractions"], "nroy_ranges": ranges,
            "in_range": {k: bool(lo <= truth[k] <= hi) for k, (lo, hi) in ranges.items()},
            "best": best, "best_predicted": summary["best"]["predicted"],
            "realizations": int(sum(r["realizations"] for r in state.wave_rows)),
            "core_hours": summary["core_hours"], "truth_core_hours": truth_hours}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.calibration_dem",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True)
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--observed-realizations", type=int, default=40)
    p.add_argument("--realizations", type=int, default=6,
                   help="replicates of each new design point")
    p.add_argument("--design-points", type=int, default=12)
    p.add_argument("--max-waves", type=int, default=3)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    (work / "truth.toml").write_text(truth_grid(TRUTH, args.observed_realizations, args.seed))
    _run(_mpiexec(args.ranks) + [str(work / "truth.toml"), "--output", str(work / "truth"),
                                 "--no-report", "--packing-cache", str(work / "packings")])
    observations = observations_of(work / "truth")
    cal_path = work / "calibrate.toml"
    cal_path.write_text(calibration_file(observations, BOX, args))
    _run(_mpiexec(args.ranks) + ["calibrate", str(cal_path), "--output", str(work / "recovery"),
                                 "--packing-cache", str(work / "packings")])
    out = verdict(cal_path, work / "recovery", TRUTH)
    out["wall_seconds"] = time.perf_counter() - t0
    print(f"truth {TRUTH}: {'survives' if out['survives'] else 'RULED OUT'} "
          f"(implausibility {out['implausibility']:.2f}, per wave "
          f"{', '.join(f'{v:.2f}' for v in out['implausibility_per_wave'])}; cutoff 3)")
    for name, (lo, hi) in out["nroy_ranges"].items():
        print(f"  {name}: surviving range {lo:.3g} … {hi:.3g} (box {BOX[name][0]} … "
              f"{BOX[name][1]}), truth {TRUTH[name]}, best {out['best'][name]:.3g}")
    print(f"  space left {100 * out['nroy_fractions'][-1]:.1f} % after {out['waves']} waves "
          f"({out['stop_reason']}); {out['realizations']} realizations, "
          f"{out['core_hours']:.3f} core-hours (+ {out['truth_core_hours']:.3f} for the "
          f"truth's {args.observed_realizations} × {len(POINTS)})")
    for row in out["best_predicted"]:
        print(f"  {row['name']}: observed {row['observed']:.4g}, best point predicts "
              f"{row['value']:.4g} [{row['low']:.4g}, {row['high']:.4g}] (95 %)")
    if args.json:
        print(json.dumps(out, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
