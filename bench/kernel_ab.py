"""Interleaved A/B of two versions of the kernel on the benchmark's dense-discharge state.

    python -m bench.kernel_ab --a main --b HEAD               # 7 rounds of 5,000 steps
    python -m bench.kernel_ab --a main --b HEAD --bits-only   # bit-identity check only
    python -m bench.kernel_ab --a main --b HEAD --compile     # cold compile times, A B A B …

Each revision is exported (``git archive``) to ``<work>/<sha>/`` with its own Numba cache, kept
between calls so that a second comparison loads its kernels from the cache. One worker process
per revision imports *that export's* ``kernel`` and times ``kernel.engine.advance`` from the same
saved state, A B A B … for ``--rounds`` rounds of ``--steps`` steps. A window is timed in CPU
time (``time.process_time``) of its worker: on this shared machine other sessions' work at
higher priority stretches the wall time, not the CPU time a window needs. The speed-up of B
over A is the median of the per-round ratios of ns per grain-step (A over B), with its min–max.

The state is the one ``campaign bench`` times (``bench.speed.BENCH_SCENE``, seed 1, 0.5 s after
opening), made once by revision A's kernel and saved to ``<work>/state-<sha>.h5``; it is made
with the fields buffers allocated, so the fields variant runs on the same state.

Before timing, both workers run every variant of :data:`VARIANTS` for 1,500 steps in three
``advance`` calls from that state and hash every array of the state; the table says, variant
by variant, whether B left the state bit for bit as A did (and which arrays differ when not).

``--compile`` times instead, round by round, a cold start of each revision: a fresh process
with an empty Numba cache from import to its first step (``bench.speed``'s probe, the one
``campaign bench --compile`` runs), A then B, as wall time and as the CPU time of the process;
the ratio of B to A is the median of the rounds' ratios, with its min–max.

The workers' code (:data:`WORKER`) is passed to ``python -c`` rather than imported from the
exports, so any revision with ``kernel.state.load`` and ``kernel.engine.advance`` can be
compared, including those from before this module existed.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np

from bench.options import at_least

MIN_ROUNDS = 5
"""Fewest interleaved rounds a median is reported from (bench.speed's rule)."""
ROBUST = "a median of fewer interleaved rounds is not robust on a shared machine"

VARIANTS = {
    "baseline": {},
    "fields": {"iprm": {"I_FIELDS": 1}},
    "kinetic friction": {"iprm": {"I_HISTORY": 0}, "prm": {"P_KT": 0.0}},
    "frictionless": {"iprm": {"I_FRICTION": 0, "I_WALL_FRICTION": 0, "I_HISTORY": 0}},
    "verlet": {"iprm": {"I_INTEGRATOR": "VERLET"}},
    "rim": {"prm": {"P_RIM_LENGTH": 0.024, "P_MU_RIM": 0.2}},
    "monitor off": {"iprm": {"I_JAM": 0}},
}
"""Changes to the saved state's parameter slots (names from ``kernel.layout``; a string value
names a layout constant). The saved state is the benchmark's: rim_length = 0, fields off. The
rim variant gives the default rim length a friction (0.2) other than the walls' (0.8), so that
the rim's branch changes forces."""

WORKER = r'''
import hashlib, json, sys, time
import numpy as np
import kernel
from kernel import layout as L
from kernel import state as S
from kernel.engine import advance

def variant(base, change):
    st = S.State({k: np.array(v, copy=True) for k, v in base.items()})
    st["iprm"][L.I_FIELDS] = 0
    for group in ("iprm", "prm"):
        for key, value in change.get(group, {}).items():
            st[group][getattr(L, key)] = getattr(L, value) if isinstance(value, str) else value
    return st

def run(st, steps):
    stop = st["ist"][L.S_STEP] + steps
    status = advance(*st.tuples(), stop)
    while status == getattr(L, "JAM_SEEN", -1):  # a pause at a jam's detection: go on
        status = advance(*st.tuples(), stop)
    if status != L.CHUNK_DONE:
        raise RuntimeError(f"advance returned status {status}")

base = None
for line in sys.stdin:
    cmd = json.loads(line)
    if cmd["cmd"] == "make":
        from bench.speed import BENCH_SCENE, dense_discharge
        from kernel.scene import Scene
        r = dense_discharge(Scene(**BENCH_SCENE, fields=True), cmd["seed"], cmd["warmup"])
        S.save(r.state, cmd["path"], {})
        out = {"grains": int(r.state["ist"][L.S_N_ALIVE])}
    elif cmd["cmd"] == "load":
        base, _ = S.load(cmd["path"])
        # A state saved by a revision with fewer scalar slots: the slots added since are
        # zero (their features off), as a checkpoint's conversion would leave them.
        sizes = {}
        for key, size in (("prm", "N_PRM"), ("iprm", "N_IPRM"), ("fs", "N_FS"), ("ist", "N_IST")):
            wanted = getattr(L, size, base[key].shape[0])
            if base[key].shape[0] < wanted:
                base[key] = np.concatenate([base[key], np.zeros(wanted - base[key].shape[0],
                                                                base[key].dtype)])
            sizes[key] = int(base[key].shape[0])
        run(variant(base, {}), 20)  # compile or load from the cache, untimed
        out = {"kernel": kernel.__file__, "sizes": sizes}
    elif cmd["cmd"] == "hash":
        st = variant(base, cmd["change"])
        for _ in range(3):
            run(st, 500)
        # The scalar vectors up to the slots both revisions have (a new slot is a new count).
        prefix = cmd.get("prefix", {})
        out = {k: hashlib.sha256(np.ascontiguousarray(v[:prefix.get(k, len(v))] if v.ndim
                                                       else v).tobytes()).hexdigest()[:16]
               for k, v in sorted(st.items())}
    elif cmd["cmd"] == "time":
        st = variant(base, {})
        g0, r0 = int(st["ist"][L.S_GRAIN_STEPS]), int(st["ist"][L.S_REBUILDS])
        w0, c0 = time.perf_counter(), time.process_time()
        run(st, cmd["steps"])
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        out = {"cpu": cpu, "wall": wall, "grain_steps": int(st["ist"][L.S_GRAIN_STEPS]) - g0,
               "rebuilds": int(st["ist"][L.S_REBUILDS]) - r0}
    print(json.dumps(out), flush=True)
'''


class Worker:
    """One revision's worker process, driven by one JSON command a line."""

    def __init__(self, export: Path):
        env = {**os.environ, "PYTHONPATH": str(export),
               "NUMBA_CACHE_DIR": str(export / ".numba-cache")}
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER], cwd=export, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __call__(self, **cmd) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker died on {cmd} (exit {self.proc.wait()})")
        return json.loads(line)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()


def resolve(repo: Path, rev: str) -> str:
    """The full commit hash of ``rev`` in ``repo``; a clear error when git does not know it."""
    out = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", "--quiet",
                          f"{rev}^{{commit}}"], capture_output=True, text=True)
    if out.returncode != 0:
        raise ValueError(f"--a/--b: {rev!r} is not a commit of {repo}")
    return out.stdout.strip()


def export(repo: Path, sha: str, work: Path) -> Path:
    """``work/<sha>``: the tree of commit ``sha`` (made once; its Numba cache is kept)."""
    target = work / sha
    if not (target / "kernel" / "engine.py").exists():
        archive = subprocess.run(["git", "-C", str(repo), "archive", sha], check=True,
                                 capture_output=True).stdout
        target.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(target, filter="data")
    return target


def speedup(windows_a: list[dict], windows_b: list[dict]) -> dict:
    """Speed-up of B over A from interleaved windows: ns per grain-step of A over B, round by
    round; the median and its min–max."""
    if len(windows_a) != len(windows_b) or not windows_a:
        raise ValueError("need the same, non-zero number of windows on both sides")
    ns_a = [1e9 * w["cpu"] / w["grain_steps"] for w in windows_a]
    ns_b = [1e9 * w["cpu"] / w["grain_steps"] for w in windows_b]
    ratios = [a / b for a, b in zip(ns_a, ns_b)]
    return {"speedup": float(np.median(ratios)), "speedup_min": min(ratios),
            "speedup_max": max(ratios), "ratios": ratios,
            "ns_a": float(np.median(ns_a)), "ns_b": float(np.median(ns_b))}


def cold_compile(export_dir: Path) -> dict:
    """Wall and CPU seconds of a fresh process of the revision in ``export_dir`` from import to
    its first step, with an empty Numba cache (everything compiled)."""
    import tempfile

    from bench.speed import time_probe

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "PYTHONPATH": str(export_dir), "NUMBA_CACHE_DIR": cache}
        wall, cpu = time_probe(env, cwd=export_dir)
    return {"wall": wall, "cpu": cpu}


def compile_ratio(rounds_a: list[dict], rounds_b: list[dict]) -> dict:
    """B's cold compile over A's, round by round (CPU time): the median and its min–max, and
    each side's median wall and CPU seconds."""
    if len(rounds_a) != len(rounds_b) or not rounds_a:
        raise ValueError("need the same, non-zero number of rounds on both sides")
    ratios = [b["cpu"] / a["cpu"] for a, b in zip(rounds_a, rounds_b)]
    med = lambda side, key: float(np.median([r[key] for r in side]))  # noqa: E731
    return {"compile_ratio": float(np.median(ratios)), "compile_ratio_min": min(ratios),
            "compile_ratio_max": max(ratios), "ratios": ratios,
            "cpu_a": med(rounds_a, "cpu"), "cpu_b": med(rounds_b, "cpu"),
            "wall_a": med(rounds_a, "wall"), "wall_b": med(rounds_b, "wall")}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.kernel_ab",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--a", required=True, help="baseline revision (any git commit-ish)")
    parser.add_argument("--b", required=True, help="revision compared with it")
    parser.add_argument("--rounds", type=at_least(MIN_ROUNDS, "--rounds", ROBUST), default=7,
                        help=f"interleaved rounds A B A B ... (default 7, minimum {MIN_ROUNDS})")
    parser.add_argument("--steps", type=at_least(1, "--steps"), default=5000,
                        help="steps per timed window (default 5000: 1,000 proved too short)")
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1],
                        help="git repository the revisions are taken from (default: this one)")
    parser.add_argument("--work", type=Path, default=None,
                        help="where exports, their Numba caches and the state are kept "
                             "(default <repo>/runs/kernel_ab)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--bits-only", action="store_true",
                        help="only check bit-identity of the variants, no timing")
    parser.add_argument("--compile", action="store_true",
                        help="time cold compiles (empty Numba cache, import to first step) "
                             "instead of steps, A B A B ... for --rounds rounds")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    try:
        args.sha_a = resolve(args.repo, args.a)
        args.sha_b = resolve(args.repo, args.b)
    except ValueError as err:
        parser.error(str(err))
    if args.work is None:
        args.work = args.repo / "runs" / "kernel_ab"
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    dir_a = export(args.repo, args.sha_a, args.work)
    dir_b = export(args.repo, args.sha_b, args.work)
    if args.compile:
        return _compare_compiles(args, dir_a, dir_b)
    state = args.work / f"state-{args.sha_a[:12]}-seed{args.seed}.h5"
    a, b = Worker(dir_a), Worker(dir_b)
    out = {"a": args.sha_a, "b": args.sha_b, "state": str(state)}
    try:
        if not state.exists():
            made = a(cmd="make", path=str(state), seed=args.seed, warmup=0.5)
            print(f"state made by {args.sha_a[:12]}: {made['grains']} grains in the system")
        sizes = {}
        for name, w in (("A", a), ("B", b)):
            loaded = w(cmd='load', path=str(state))
            sizes[name] = loaded.get("sizes", {})
            print(f"{name} kernel: {loaded['kernel']}")
        prefix = {k: min(sizes["A"].get(k, n), n) for k, n in sizes["B"].items()}
        out["bits"] = {}
        for name, change in VARIANTS.items():
            ha = a(cmd="hash", change=change, prefix=prefix)
            hb = b(cmd="hash", change=change, prefix=prefix)
            differ = sorted(k for k in ha if ha[k] != hb.get(k))
            out["bits"][name] = differ
            verdict = "DIFFERS: " + ", ".join(differ) if differ else "bit-identical"
            print(f"{name:<18} {verdict}")
        if not args.bits_only:
            windows_a, windows_b = [], []
            for r in range(args.rounds):
                windows_a.append(a(cmd="time", steps=args.steps))
                windows_b.append(b(cmd="time", steps=args.steps))
                s = speedup(windows_a[-1:], windows_b[-1:])
                print(f"round {r + 1}: A {s['ns_a']:.1f}, B {s['ns_b']:.1f} ns per grain-step "
                      f"(CPU), B/A speed-up {s['speedup']:.3f}; wall {windows_a[-1]['wall']:.1f}"
                      f" s, {windows_b[-1]['wall']:.1f} s", flush=True)
            s = speedup(windows_a, windows_b)
            out.update(s, windows_a=windows_a, windows_b=windows_b, steps=args.steps)
            print(f"speed-up of B over A: {s['speedup']:.3f} (min–max {s['speedup_min']:.3f}–"
                  f"{s['speedup_max']:.3f}) in {args.rounds} rounds of {args.steps} steps; "
                  f"{s['ns_a']:.1f} -> {s['ns_b']:.1f} ns per grain-step")
    finally:
        a.close()
        b.close()
    if args.json:
        print(json.dumps(out))
    return 0


def _compare_compiles(args, dir_a: Path, dir_b: Path) -> int:
    rounds_a, rounds_b = [], []
    for r in range(args.rounds):
        rounds_a.append(cold_compile(dir_a))
        rounds_b.append(cold_compile(dir_b))
        a, b = rounds_a[-1], rounds_b[-1]
        print(f"round {r + 1}: A {a['cpu']:.1f} s CPU ({a['wall']:.1f} s wall), B {b['cpu']:.1f}"
              f" s CPU ({b['wall']:.1f} s wall), B/A {b['cpu'] / a['cpu']:.3f}", flush=True)
    s = compile_ratio(rounds_a, rounds_b)
    print(f"cold compile, B over A: {s['compile_ratio']:.3f} (min–max "
          f"{s['compile_ratio_min']:.3f}–{s['compile_ratio_max']:.3f}) in {args.rounds} rounds; "
          f"A {s['cpu_a']:.1f} s CPU ({s['wall_a']:.1f} s wall), B {s['cpu_b']:.1f} s CPU "
          f"({s['wall_b']:.1f} s wall), medians")
    if args.json:
        print(json.dumps({"a": args.sha_a, "b": args.sha_b, **s, "rounds_a": rounds_a,
                          "rounds_b": rounds_b}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
