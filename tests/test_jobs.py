"""The job scripts under a stand-in scheduler: jobs/slurm.sh and jobs/pbs.sh run as the real
schedulers run them, on tiny scenes under ``mpiexec -n 2``.

The fixture writes stand-ins for ``sbatch``, ``srun``, ``scontrol``, ``qsub`` and ``qstat`` into
a directory put first on PATH. They record every call (``calls.jsonl``) and keep the jobs in
a state directory; :class:`Scheduler` then plays the scheduler's part: it runs a job's script
with the environment the real one sets (SLURM_JOB_ID, SLURM_RESTART_COUNT, PBS_NODEFILE, ...),
delivers ``--signal=[B:]SIG@T`` to every task of the job steps (or, with ``B:``, to the batch
shell only) as slurmstepd does, sends SIGTERM to the whole job at the walltime and SIGKILL a
few seconds later, and runs requeued and newly submitted jobs in turn. ``srun`` launches its
tasks with the mpich wheel's ``mpiexec`` (so the ranks form one MPI world) and records their
pids; ``HF_SRUN_NO_PMI=1`` makes it start them as independent processes, as srun does when
the MPI library lacks Slurm's PMI.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from campaign import chain
from campaign.store import OutputInUse, OutputLock

pytestmark = pytest.mark.mpi

ROOT = Path(__file__).resolve().parent.parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
DEADLINE_GRACE = 120.0
"""Seconds a job that stopped at its deadline gets past its walltime to exit (Scheduler
._walltime)."""
KILL_WAIT = 10.0
"""Seconds between SIGTERM and SIGKILL at the walltime: PBS's default kill_delay (Slurm's
KillWait defaults to 30). A job that exits sooner ends sooner; 3 s let a loaded machine's
SIGKILL land while the script was still reporting how the campaign ended."""

# Short: 60 grains jamming ~20 times in a narrow outlet until max_time: ~1.5 s per
# realization at max_time = 6 s. Long (LONG): 250 grains that jam and are shaken loose until
# max_time = 8 s, never emptying: 7-8 s per realization on a quiet core, longer than any job's
# window here, so a job with such a task is always interrupted, whatever the machine's load.
# Both keep walls without a rim of their own (rim_length = 0): the default frictionless rim
# lets these hoppers empty instead of jamming.
GRID = """\
[campaign]
name = "chain"
realizations = {realizations}
seed = 7
progress_interval = 1.0
checkpoint_interval = 600.0
[scene]
n_grains = {n_grains}
hopper_width = 0.05
max_time = {max_time}
rim_length = 0.0
{scene}
[grid]
outlet_width = {outlets}
{extra}
"""
SHORT = {"n_grains": 60, "outlets": "[0.009, 0.010]", "scene": ""}
LONG = {"n_grains": 250, "outlets": "[0.008, 0.0085]", "scene": "max_shakes = 100000"}

COMMON = r'''
import json, os, signal, subprocess, sys, time
from pathlib import Path
STATE = Path(os.environ["HF_SCHED"])
def log(name, argv, **extra):
    with open(STATE / "calls.jsonl", "a") as fh:
        job = os.environ.get("SLURM_JOB_ID") or os.environ.get("PBS_JOBID", "")
        fh.write(json.dumps({"cmd": name, "argv": argv, "time": time.time(), "job": job,
                             **extra}) + "\n")
def next_id():
    path = STATE / "next_id"
    n = int(path.read_text()) if path.exists() else 1000
    path.write_text(str(n + 1))
    return n
def load(job):
    return json.loads((STATE / "jobs" / f"{job}.json").read_text())
def save(job, record):  # atomically: the scheduler polls the record while a job runs
    path = STATE / "jobs" / f"{job}.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)
'''

SBATCH = COMMON + r'''
argv = sys.argv[1:]
log("sbatch", argv)
refused = STATE / "refuse-sbatch"  # written by a test: refuse every submission from then on
if os.environ.get("HF_FAIL_SBATCH") or refused.exists():
    sys.exit("sbatch: error: Batch job submission failed: Invalid account or account/partition "
             "combination specified")
i = 0
while i < len(argv) and argv[i].startswith("-"):
    i += 1
env, cwd = dict(os.environ), os.getcwd()
for option in argv[:i]:
    name, _, value = option.partition("=")
    if name == "--export":  # ALL,NAME=VALUE,...: the submitting environment and these
        assert value.startswith("ALL"), "the stand-in exports ALL"
        env.update(item.split("=", 1) for item in value.split(",")[1:])
    elif name == "--chdir":
        cwd = value
job = next_id()
save(job, {"id": str(job), "kind": "slurm", "script": Path(argv[i]).read_text(),
           "command": str(Path(argv[i]).resolve()), "args": argv[i + 1:],
           "options": argv[:i], "cwd": cwd, "env": env, "restarts": 0})
print(f"Submitted batch job {job}")
'''

SRUN = COMMON + r'''
argv = sys.argv[1:]
log("srun", argv)
ntasks = int(os.environ.get("SLURM_NTASKS", "1"))
i = 0
while i < len(argv) and argv[i].startswith("-"):
    a = argv[i]
    if a.startswith("--ntasks="):
        ntasks = int(a.split("=", 1)[1])
    elif a in ("-n", "--ntasks"):
        ntasks = int(argv[i + 1]); i += 1
    i += 1
command = argv[i:]
job = os.environ["SLURM_JOB_ID"]
steps = STATE / "jobs" / job / "steps"
steps.mkdir(parents=True, exist_ok=True)
step = steps / str(len(list(steps.iterdir())))
step.mkdir()
env = dict(os.environ, SLURM_STEP_NUM_TASKS=str(ntasks), HF_STEP=str(step),
           SLURM_STEP_ID=step.name)
if os.environ.get("HF_SRUN_NO_PMI"):
    procs = [subprocess.Popen(command, env=dict(env, SLURM_PROCID=str(r))) for r in range(ntasks)]
    for r, p in enumerate(procs):
        (step / f"{r}.pid").write_text(str(p.pid))
    codes = [p.wait() for p in procs]
    sys.exit(max(codes, key=abs))
wrapper = 'echo $$ > "$HF_STEP/$PMI_RANK.pid"; SLURM_PROCID=$PMI_RANK exec "$@"'
proc = subprocess.Popen([os.environ["HF_MPIEXEC"], "-n", str(ntasks), "sh", "-c", wrapper, "sh",
                         *command], env=env)
for s in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1):
    signal.signal(s, lambda signum, frame: proc.send_signal(signum))
while True:
    try:
        code = proc.wait()
        break
    except InterruptedError:
        continue
sys.exit(code if code >= 0 else 128 - code)
'''

SCONTROL = COMMON + r'''
argv = sys.argv[1:]
log("scontrol", argv)
if argv[:2] == ["show", "job"]:
    job = load([a for a in argv[2:] if not a.startswith("-")][0])
    end = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(job["end"]))
    limit = int(job["limit"])
    # The fields of a real `scontrol show job -o` that slurm-resubmit reads, in its order and
    # formats (TimeLimit as [D-]HH:MM:SS, the script's arguments after Command).
    print(f"JobId={job['id']} JobName={job['name']} UserId=u(1000) Account={job['account']} "
          f"QOS=normal JobState=RUNNING Requeue=1 Restarts={job['restarts']} "
          f"TimeLimit={limit // 3600:02d}:{limit % 3600 // 60:02d}:{limit % 60:02d} "
          f"EndTime={end} Partition={job['partition']} NodeList=localhost "
          f"NumNodes={job['nodes']} NumCPUs={job['ntasks']} NumTasks={job['ntasks']} "
          f"CPUs/Task={job['cpus_per_task']} ReqB:S:C:T=0:0:*:* "
          f"NtasksPerN:B:S:C={job['ntasks_per_node']}:0:*:* MinCPUsNode=1 "
          f"MinMemoryCPU={job['mem_per_cpu']} Features=(null) Reservation=(null) "
          f"Command={' '.join([job['command'], *job['args']])} WorkDir={job['cwd']} "
          f"StdErr={job['log']} StdIn=/dev/null StdOut={job['log']}")
elif argv[:1] == ["requeue"]:
    if os.environ.get("HF_FAIL_REQUEUE"):
        sys.exit(f"scontrol: error: Requested operation is presently disabled for job {argv[1]}")
    job = load(argv[1])
    job["requeue"] = True
    save(argv[1], job)
else:
    sys.exit(f"scontrol stand-in: unsupported {argv}")
'''

SCANCEL = COMMON + r'''
argv = sys.argv[1:]
log("scancel", argv)
job = load(argv[-1])
job["cancel"] = True  # the stand-in slurmctld ends the job: SIGTERM, then SIGKILL
save(argv[-1], job)
'''

QSUB = COMMON + r'''
argv = sys.argv[1:]
log("qsub", argv)
if os.environ.get("HF_FAIL_QSUB"):
    sys.exit("qsub: Job exceeds queue resource limits")
options, variables, i = [], {}, 0
while i < len(argv) - 1:
    flag, value = argv[i], argv[i + 1]
    options.append([flag, value])
    if flag == "-v":
        import re
        for item in re.split(r",(?=[A-Za-z_][A-Za-z0-9_]*=)", value):
            name, val = item.split("=", 1)
            variables[name] = val.strip("'\"")
    i += 2
job = next_id()
save(f"{job}.pbs", {"id": f"{job}.pbs", "kind": "pbs", "script": Path(argv[-1]).read_text(),
                    "options": options, "variables": variables, "cwd": os.getcwd(),
                    "env": {k: v for k, v in os.environ.items() if k in ("PATH", "HOME",
                            "HF_SCHED", "HF_MPIEXEC", "NUMBA_CACHE_DIR", "HF_FAIL_QSTAT",
                            "HF_FAIL_QSUB", "HF_SRUN_NO_PMI", "TMPDIR")}})
print(f"{job}.pbs")
'''

QSTAT = COMMON + r'''
argv = sys.argv[1:]
log("qstat", argv)
if os.environ.get("HF_FAIL_QSTAT"):
    sys.exit("Connection refused\nqstat: cannot connect to server pbs (errno=111)")
job = load([a for a in argv if not a.startswith("-")][0])
lines = [f"Job Id: {job['id']}", f"    Job_Name = {job['name']}", "    job_state = R",
         f"    queue = {job['queue']}", f"    Account_Name = {job['account']}",
         f"    Join_Path = {job['join']}", f"    Resource_List.ncpus = {job['ranks']}",
         f"    Resource_List.nodect = {job['nodes']}",
         f"    Resource_List.select = {job['select']}",
         f"    Resource_List.walltime = {job['walltime']}",
         "    Resource_List.place = scatter"]
variables = ",".join(f"{k}={v}".replace(",", "\\,") for k, v in
                     [("PBS_O_HOME", os.environ.get("HOME", "/")),
                      ("PBS_O_WORKDIR", job["cwd"])] + list(job["variables"].items()))
text = f"    Variable_List = {variables}"
lines.append(text[:78])  # qstat -f folds long values onto tab-indented lines
lines += ["\t" + text[k:k + 70] for k in range(78, len(text), 70)]
print("\n".join(lines))
'''


def duration(text: str) -> float:
    return chain.parse_duration(text)


class Scheduler:
    """The stand-in scheduler: PATH, state and the part of slurmctld/slurmd or the PBS server
    and mom that runs jobs."""

    def __init__(self, root: Path, numba_cache: str):
        self.root = root
        self.bin = root / "bin"
        self.state = root / "sched"
        for d in (self.bin, self.state / "jobs", self.state / "tmp"):
            d.mkdir(parents=True, exist_ok=True)
        for name, source in (("sbatch", SBATCH), ("srun", SRUN), ("scontrol", SCONTROL),
                             ("scancel", SCANCEL), ("qsub", QSUB), ("qstat", QSTAT)):
            path = self.bin / name
            path.write_text(f"#!{sys.executable}\n{source}")
            path.chmod(0o755)
        self.env = dict(os.environ)
        self.env.update({
            "PATH": f"{self.bin}:{Path(sys.executable).parent}:{os.environ.get('PATH', '')}",
            "HF_SCHED": str(self.state), "HF_MPIEXEC": str(MPIEXEC),
            "HOPPERFLOW_VENV": sys.prefix,
            # One compiled cache for every job of the tests (a real job fills a fresh one).
            "HOPPERFLOW_NUMBA_CACHE": numba_cache,
            "TMPDIR": str(self.state / "tmp"),
        })
        for name in ("HOPPERFLOW_CACHE", "HOPPERFLOW_MPI", "PMI_SIZE", "PMI_RANK",
                     "OMPI_COMM_WORLD_SIZE", "SLURM_JOB_ID", "PBS_JOBID"):
            self.env.pop(name, None)
        self.signalled: list[tuple[str, int, str]] = []  # (job, pid, signal name)
        self.warn_after: float | None = None
        self.deadlines: list[str] = []  # jobs whose deadline came before their walltime

    # --- what the tests look at -----------------------------------------------------------
    def calls(self, command: str | None = None) -> list[dict]:
        path = self.state / "calls.jsonl"
        rows = [json.loads(line) for line in path.read_text().splitlines()] \
            if path.exists() else []
        return [r for r in rows if command is None or r["cmd"] == command]

    def job(self, job: str) -> dict:
        return json.loads((self.state / "jobs" / f"{job}.json").read_text())

    def _save(self, job: str, record: dict) -> None:
        path = self.state / "jobs" / f"{job}.json"
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        tmp.write_text(json.dumps(record))
        os.replace(tmp, path)

    # --- submitting, as the user does -----------------------------------------------------
    def submit(self, command: list[str], cwd: Path, **env: str) -> str:
        done = subprocess.run(command, cwd=cwd, env={**self.env, **env}, capture_output=True,
                              text=True, timeout=30)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()[-1]

    # --- running jobs -----------------------------------------------------------------------
    def run_all(self, first: str, limit: int = 8, warn_after: float | None = None
                ) -> list[dict]:
        """Run ``first`` and every job it requeues or submits, in order; one dict per run.

        ``warn_after`` (simulated seconds) drives a Slurm job's ``--signal`` warning by an
        event instead of the clock: it is sent once the job has advanced its campaign's
        realizations by that much simulated time between them (progress.json) or finished one
        (a new task file), whatever the machine's load, so that every job of a chain does
        work before it is told to stop. The walltime stays the clock's, as a backstop."""
        self.warn_after = warn_after
        runs, queue = [], [first]
        while queue and len(runs) < limit:
            job = queue.pop(0)
            known = set(p.stem for p in (self.state / "jobs").glob("*.json"))
            record = self.job(job)
            run = self._run_slurm(job, record) if record["kind"] == "slurm" else \
                self._run_pbs(job, record)
            runs.append(run)
            record = self.job(job)
            if record.get("requeue"):
                record["requeue"] = False
                record["restarts"] += 1
                self._save(job, record)
                queue.append(job)
            new = sorted(set(p.stem for p in (self.state / "jobs").glob("*.json")) - known)
            queue += new
        return runs

    @staticmethod
    def _directives(script: str, prefix: str) -> list[str]:
        out = []
        for line in script.splitlines():
            if line.startswith(prefix):
                out += line[len(prefix):].split()
        return out

    def _run_slurm(self, job: str, record: dict) -> dict:
        options = {}
        for item in self._directives(record["script"], "#SBATCH") + record["options"]:
            key, _, value = item.lstrip("-").partition("=")
            options[key] = value
        nodes = int(options.get("nodes", 1))
        ntasks = int(options.get("ntasks", nodes * int(options.get("ntasks-per-node", 1))))
        limit = duration(options.get("time", "10"))
        name = options.get("job-name", "job")
        sig_spec = options.get("signal", "")
        log = Path(record["cwd"]) / options.get("output", "slurm-%j.out") \
            .replace("%x", name).replace("%j", job)
        start = time.time()
        record.update(end=start + limit, name=name, limit=limit, nodes=nodes, ntasks=ntasks,
                      account=options.get("account", "(null)"),
                      partition=options.get("partition", "debug"),
                      cpus_per_task=int(options.get("cpus-per-task", 1)),
                      ntasks_per_node=int(options.get("ntasks-per-node", 0)),
                      mem_per_cpu=options.get("mem-per-cpu", "1000M"), log=str(log))
        self._save(job, record)
        env = {**record["env"], "SLURM_JOB_ID": job, "SLURM_SUBMIT_DIR": record["cwd"],
               "SLURM_NNODES": str(nodes), "SLURM_JOB_NUM_NODES": str(nodes),
               "SLURM_NTASKS": str(ntasks), "SLURM_JOB_NAME": name}
        env.pop("SLURM_RESTART_COUNT", None)
        if record["restarts"]:
            env["SLURM_RESTART_COUNT"] = str(record["restarts"])
        script = self.state / "jobs" / f"{job}.sh"
        script.write_text(record["script"])
        mode = "a" if options.get("open-mode") == "append" else "w"
        with open(log, mode) as out:
            proc = subprocess.Popen(["bash", str(script), *record["args"]], cwd=record["cwd"],
                                    env=env, stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            timers = []
            if sig_spec:
                batch_only = sig_spec.startswith("B:")
                signame, _, before = sig_spec.removeprefix("B:").partition("@")
                signum = getattr(signal, f"SIG{signame}")

                def warn():
                    if batch_only:
                        self._kill(job, proc.pid, signum)
                    else:  # every task of every step, not the batch shell
                        for pid_file in (self.state / "jobs" / job / "steps").glob("*/*.pid"):
                            self._kill(job, int(pid_file.read_text()), signum)
                if self.warn_after is None:
                    timers.append(threading.Timer(limit - float(before or 60), warn))
                else:
                    output = Path(record["env"]["HOPPERFLOW_OUTPUT"])
                    threading.Thread(target=self._warn_on_progress,
                                     args=(output, proc, warn), daemon=True).start()
            timers.append(threading.Timer(limit, lambda: self._walltime(job, proc, log)))
            for t in timers:
                t.daemon = True
                t.start()
            while proc.poll() is None:  # scancel: the job ends as at the walltime
                if self.job(job).get("cancel"):
                    self._end(job, proc)
                    break
                time.sleep(0.1)
            code = proc.wait(timeout=limit + 60)
            for t in timers:
                t.cancel()
        self._reap(proc)
        shutil.rmtree(self.state / "jobs" / job / "steps", ignore_errors=True)
        return {"job": job, "code": code, "seconds": time.time() - start, "log": log}

    def _warn_on_progress(self, output: Path, proc: subprocess.Popen, warn) -> None:
        """Call ``warn`` once the job running as ``proc`` has advanced the campaign in
        ``output`` by ``self.warn_after`` simulated seconds or finished a realization."""
        def state():
            try:
                tasks = json.loads((output / "progress.json").read_text())["tasks"]
            except (OSError, ValueError, KeyError):
                tasks = {}
            done = len(list((output / "tasks").glob("*.h5"))) if (output / "tasks").is_dir() \
                else 0
            return {k: float(v.get("time") or 0.0) for k, v in tasks.items()}, done
        start, done_at_start = state()
        while proc.poll() is None:
            times, done = state()
            advanced = sum(max(t - start.get(k, 0.0), 0.0) for k, t in times.items())
            if done > done_at_start or advanced >= self.warn_after:
                warn()
                return
            time.sleep(0.1)

    def _run_pbs(self, job: str, record: dict) -> dict:
        directives = self._directives(record["script"], "#PBS")
        pairs = [directives[i:i + 2] for i in range(0, len(directives) - 1, 2)] \
            + record["options"]
        resources, flags = {}, {}
        for flag, value in pairs:
            if flag == "-l":
                key, _, val = value.partition("=")
                resources[key] = val
            else:
                flags[flag] = value
        chunks, _, rest = resources["select"].partition(":")
        mpiprocs = int(re.search(r"mpiprocs=(\d+)", rest).group(1))
        nodes = int(chunks)
        limit = duration(resources["walltime"])
        nodefile = self.state / "jobs" / f"{job}.nodes"
        # One node, this host: Hydra reads PBS_NODEFILE and must not ssh anywhere.
        assert nodes == 1, "the stand-in runs single-node PBS jobs"
        nodefile.write_text(f"{socket.gethostname()}\n" * mpiprocs)
        record.update(name=flags.get("-N", "job"), queue=flags.get("-q", "workq"),
                      account=flags.get("-A", ""), join=flags.get("-j", "n"),
                      select=resources["select"], walltime=resources["walltime"],
                      nodes=nodes, ranks=nodes * mpiprocs)
        self._save(job, record)
        env = {**record["env"], **record["variables"], "PBS_JOBID": job,
               "PBS_O_WORKDIR": record["cwd"], "PBS_NODEFILE": str(nodefile)}
        log = Path(record["cwd"]) / f"{record['name']}.o{job.split('.')[0]}"
        script = self.state / "jobs" / f"{job}.sh"
        script.write_text(record["script"])
        start = time.time()
        with open(log, "w") as out:
            proc = subprocess.Popen(["bash", str(script)], cwd=Path.home(), env=env, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
            timer = threading.Timer(limit, lambda: self._walltime(job, proc, log))
            timer.daemon = True
            timer.start()
            code = proc.wait(timeout=limit + 60)
            timer.cancel()
        self._reap(proc)
        return {"job": job, "code": code, "seconds": time.time() - start, "log": log}

    def _kill(self, job: str, pid: int, signum: int) -> None:
        try:
            os.kill(pid, signum)
            self.signalled.append((job, pid, signal.Signals(signum).name))
        except ProcessLookupError:
            pass

    def _walltime(self, job: str, proc: subprocess.Popen, log: Path) -> None:
        """The walltime. A job whose campaign has already stopped at its own deadline (the
        log says so) is given DEADLINE_GRACE seconds to finish its checkpoint and exit first:
        the tests' margins (HOPPERFLOW_WARN_SECONDS, a few seconds) stand for a real job's
        minutes, and how long the shutdown takes is the machine's load, not the logic under
        test. Whether the deadline came first is an event the tests read (``deadlines``)."""
        try:
            text = log.read_text(errors="replace")
        except OSError:
            text = ""
        if "the deadline (" in text and "has come" in text:
            self.deadlines.append(job)
            stop = time.monotonic() + DEADLINE_GRACE
            while proc.poll() is None and time.monotonic() < stop:
                time.sleep(0.05)
            if proc.poll() is not None:
                return
        self._end(job, proc)

    def _end(self, job: str, proc: subprocess.Popen) -> None:
        """The walltime: SIGTERM to every process of the job, SIGKILL after KILL_WAIT."""
        self.signalled.append((job, proc.pid, "walltime"))
        for signum, pause in ((signal.SIGTERM, KILL_WAIT), (signal.SIGKILL, 0)):
            try:
                os.killpg(proc.pid, signum)
            except ProcessLookupError:
                return
            deadline = time.monotonic() + pause
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)

    @staticmethod
    def _reap(proc: subprocess.Popen) -> None:
        with_suppress = (ProcessLookupError, PermissionError)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # nothing of a job outlives it
        except with_suppress:
            pass


@pytest.fixture(scope="session")
def numba_cache(tmp_path_factory) -> str:
    """One compiled Numba cache for every job of the tests, filled before the first job: a
    job's walltime here is seconds, so compiling the kernels in it (as a real job's first step
    does, in a fresh node-local cache) would use it all up. Under NUMBA_CACHE_DIR (a developer's
    warm cache) that directory; otherwise a new one, warmed once by `campaign warm`."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    cache = tmp_path_factory.mktemp("numba-cache")
    subprocess.run([sys.executable, "-m", "campaign", "warm"], check=True, cwd=ROOT,
                   env={**os.environ, "NUMBA_CACHE_DIR": str(cache)}, capture_output=True)
    return str(cache)


@pytest.fixture
def scheduler(tmp_path, numba_cache):
    if not MPIEXEC.exists():
        pytest.skip("the mpich wheel's mpiexec is not installed")
    return Scheduler(tmp_path, numba_cache)


def setup_campaign(tmp_path: Path, realizations: int = 6, max_time: float = 3.0,
                   extra: str = "", long: bool = False) -> tuple[Path, Path]:
    """A submit directory holding jobs/ and a grid file; returns (submit dir, output)."""
    if long:
        max_time = 20.0
    submit = tmp_path / "submit"
    (submit / "jobs").mkdir(parents=True)
    for name in ("slurm.sh", "pbs.sh", "common.sh"):
        shutil.copy(ROOT / "jobs" / name, submit / "jobs" / name)
    (submit / "grid.toml").write_text(GRID.format(realizations=realizations,
                                                  max_time=max_time, extra=extra,
                                                  **(LONG if long else SHORT)))
    return submit, tmp_path / "scratch" / "out"


MAX_CHAIN = 10
"""Submissions the chain test allows: its two realizations hold 40 simulated seconds and each
job is warned only after 6 of them (an event, not the clock), so 7 jobs do it; the cap of the
job scripts (HOPPERFLOW_MAX_SUBMITS) is set to this too."""


def read_log(run: dict) -> str:
    return Path(run["log"]).read_text()


# --- SLURM ------------------------------------------------------------------------------------

def test_slurm_warning_reaches_every_rank_and_the_chain_requeues_until_complete(
        scheduler, tmp_path):
    """--signal=USR1@T reaches both ranks of the srun step, they checkpoint, the status says
    interrupted, the job requeues itself (same job, same options) without repeating --fresh,
    and the requeued jobs finish the campaign and stop the chain.

    One long realization per rank (20 s of simulated time each). The warning comes by an
    event, not the clock (Scheduler.run_all's ``warn_after``): once a job has advanced the two
    realizations by 6 simulated seconds between them, so every job does work however loaded
    the machine is (on the clock, a job that spent its window starting up under load did none,
    and the chain ran out of submissions), and the realizations continue from their
    checkpoints over two or more jobs. The walltime (10 min) is only a backstop."""
    submit, output = setup_campaign(tmp_path, realizations=1, long=True)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=10:00",
                            "--signal=USR1@6", "--account=ab123", "jobs/slurm.sh", "grid.toml",
                            "--fresh", "--no-report"], submit,
                           HOPPERFLOW_OUTPUT=str(output), HOPPERFLOW_WARN_SECONDS="1",
                           HOPPERFLOW_MAX_SUBMITS=str(MAX_CHAIN))
    runs = scheduler.run_all(job, limit=MAX_CHAIN, warn_after=6.0)
    log = read_log(runs[-1])
    assert not [s for s in scheduler.signalled if s[2] == "walltime"], \
        "a job ran into its walltime"
    usr1 = [pid for j, pid, name in scheduler.signalled if name == "SIGUSR1"]
    assert len(usr1) >= 2, "SIGUSR1 did not reach both ranks"
    assert "SIGUSR1 received" in log and "checkpointing" in log
    assert "resubmit: interrupted" in log and f"requeued job {job}" in log
    requeues = scheduler.calls("scontrol")
    assert [c["argv"] for c in requeues if c["argv"][0] == "requeue"] == \
        [["requeue", job]] * (len(runs) - 1)
    assert "--fresh applied to the first job of the chain; not repeated" in log
    assert "stop: complete" in log, log
    # 40 simulated seconds, at least 6 a job (and what it did while checkpointing).
    assert runs[-1]["code"] == 0 and 2 <= len(runs) <= 8
    # Every job ran with the size of the first: requeue keeps the job's own options.
    sruns = [c["argv"] for c in scheduler.calls("srun") if "campaign" in c["argv"]
             and "warm" not in c["argv"]]
    assert all("--kill-on-bad-exit=1" in a for a in sruns) and len(sruns) == len(runs)
    status = json.loads((output / "status.json").read_text())
    assert status["state"] == "complete" and status["counts"]["done"] == 2
    assert not list(submit.glob(".hopperflow-*.status.json"))
    # Each settled packing went once its task was done (they straddled jobs via checkpoints).
    assert (output / "packings").is_dir() and not list((output / "packings").iterdir())


def test_slurm_mpirun_launcher_stops_by_the_deadline_and_a_refused_requeue_falls_back_to_sbatch(
        scheduler, tmp_path):
    """Under mpirun no Slurm signal reaches the ranks (Hydra's proxies are the step); the
    deadline the script derives from the job's EndTime (scontrol) checkpoints in time. A
    refused `scontrol requeue` is reported and the chain goes on as a new job, submitted with
    sbatch and the options read back from `scontrol show job`: same size, time, account,
    partition, log, script and arguments, and its place in the chain (the cap still holds)."""
    submit, output = setup_campaign(tmp_path, realizations=2, long=True)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=0:14",
                            "--account=ab123", "--partition=short", "jobs/slurm.sh",
                            "grid.toml", "--fresh", "--no-report"],
                           submit, HOPPERFLOW_OUTPUT=str(output), HOPPERFLOW_LAUNCHER="mpirun",
                           HOPPERFLOW_WARN_SECONDS="4", HF_FAIL_REQUEUE="1",
                           HOPPERFLOW_MAX_SUBMITS="2")
    runs = scheduler.run_all(job)
    assert len(runs) == 2, [read_log(r) for r in runs]
    log = read_log(runs[-1])  # one log: the new job appends to the first one's
    assert "the deadline" in log and "checkpointing" in log
    assert not [s for s in scheduler.signalled if s[2] == "walltime"], log
    assert ["show", "job", "-o", job] in [c["argv"] for c in scheduler.calls("scontrol")]
    assert f"scontrol requeue {job} was refused" in log and "presently disabled" in log
    assert "resubmitted: Submitted batch job" in log
    again = scheduler.calls("sbatch")[1]["argv"]
    for option in ("--nodes=1", "--ntasks=2", "--ntasks-per-node=2", "--time=00:00:14",
                   "--account=ab123", "--partition=short", "--job-name=hopperflow",
                   f"--output={runs[0]['log']}", f"--chdir={submit}",
                   "--export=ALL,HOPPERFLOW_SUBMIT=2"):
        assert option in again, (option, again)
    assert again[-4:] == [str(submit / "jobs" / "slurm.sh"), "grid.toml", "--fresh",
                          "--no-report"]
    new_job = scheduler.job(runs[1]["job"])
    assert not any(k.startswith("SLURM_") for k in new_job["env"]), "this job's SLURM_* leaked"
    assert f"job {runs[1]['job']} (submission 2/2)" in log
    assert "--fresh applied to the first job of the chain; not repeated" in log
    assert "2 submissions reached" in log and runs[1]["code"] == 3
    assert list((output / "checkpoints").glob("*.h5"))
    assert json.loads((output / "status.json").read_text())["state"] == "interrupted"


def test_slurm_requeue_and_sbatch_both_refused_end_the_chain_naming_both(scheduler, tmp_path):
    submit, output = setup_campaign(tmp_path, realizations=1, long=True)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=0:12",
                            "jobs/slurm.sh", "grid.toml", "--no-report"],
                           submit, HOPPERFLOW_OUTPUT=str(output), HOPPERFLOW_WARN_SECONDS="4",
                           HF_FAIL_REQUEUE="1")
    (scheduler.state / "refuse-sbatch").write_text("")  # from now on: the chain's own sbatch
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1 and runs[0]["code"] == 6, log
    assert "presently disabled" in log and "Invalid account" in log
    assert "the resubmission was refused twice" in log and "submit the same sbatch" in log
    assert json.loads((output / "status.json").read_text())["state"] == "interrupted"


def test_slurm_launcher_mismatch_fails_loudly_without_resubmitting(scheduler, tmp_path):
    """srun without the MPI's PMI: every task is its own one-rank world. Each stops with
    exit 2 naming the mismatch instead of one computing while the other waits on the lock."""
    submit, output = setup_campaign(tmp_path, realizations=2, max_time=1.0)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=1",
                            "jobs/slurm.sh", "grid.toml"], submit,
                           HOPPERFLOW_OUTPUT=str(output), HF_SRUN_NO_PMI="1")
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1 and runs[0]["code"] == 2, log
    assert log.count("the launcher started 2 processes (SLURM_STEP_NUM_TASKS=2) but MPI "
                     "gives this process a world of 1") >= 2  # each process, and the verdict
    assert "stop: error" in log and "srun --mpi=pmix" in log
    assert not (output / "tasks").exists() or not list((output / "tasks").iterdir())


def test_slurm_crashed_rank_ends_the_job_at_once(scheduler, tmp_path):
    """A rank killed (as by the out-of-memory killer) ends the step at once instead of rank 0
    waiting for it until the walltime; no status was written, so the chain stops."""
    submit, output = setup_campaign(tmp_path, realizations=5, max_time=6.0)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=1",
                            "jobs/slurm.sh", "grid.toml", "--no-report"], submit,
                           HOPPERFLOW_OUTPUT=str(output))

    def kill_rank_1():
        campaign_step = scheduler.state / "jobs" / job / "steps" / "1"  # step 0 is the warm-up
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            if (campaign_step / "1.pid").exists() and list((output / "tasks").glob("*.h5")):
                os.kill(int((campaign_step / "1.pid").read_text()), signal.SIGKILL)
                return
            time.sleep(0.1)

    killer = threading.Thread(target=kill_rank_1, daemon=True)
    killer.start()
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1 and runs[0]["seconds"] < 45, log
    assert "stop: the campaign wrote no status" in log
    assert not [c for c in scheduler.calls("scontrol") if c["argv"][0] == "requeue"]


def test_slurm_only_permanent_failures_left_ends_the_chain(scheduler, tmp_path):
    submit, output = setup_campaign(tmp_path, realizations=1, max_time=1.0,
                                    extra="overlap_limit = [0.001]")
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=1",
                            "jobs/slurm.sh", "grid.toml", "--no-gather"], submit,
                           HOPPERFLOW_OUTPUT=str(output))
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1 and runs[0]["code"] == 1, log
    assert "stop: failures: 2 of 2 realizations failed" in log
    assert not [c for c in scheduler.calls("scontrol") if c["argv"][0] == "requeue"]


# --- PBS --------------------------------------------------------------------------------------

def test_pbs_chain_resubmits_with_the_jobs_own_options_up_to_the_cap(scheduler, tmp_path):
    """No pre-walltime signal under PBS: the deadline (walltime from qstat, counted from the
    script's start) checkpoints in time; the next job gets the same select, walltime,
    account, queue, name and -v variables (read back from a folded `qstat -f`); the chain
    stops at HOPPERFLOW_MAX_SUBMITS."""
    submit, output = setup_campaign(tmp_path, realizations=3, long=True)
    numba_cache = scheduler.env["HOPPERFLOW_NUMBA_CACHE"]
    job = scheduler.submit(["qsub", "-l", "select=1:ncpus=2:mpiprocs=2", "-l",
                            "walltime=00:00:11", "-A", "ab123", "-q", "short",
                            "-v", f"GRID=grid.toml,HOPPERFLOW_OUTPUT={output},"
                                  "HOPPERFLOW_MAX_SUBMITS=2,HOPPERFLOW_WARN_SECONDS=4,"
                                  "HOPPERFLOW_ARGS=--fresh --no-report,"
                                  f"HOPPERFLOW_VENV={sys.prefix},"
                                  f"HOPPERFLOW_NUMBA_CACHE={numba_cache}",
                            "jobs/pbs.sh"], submit)
    runs = scheduler.run_all(job)
    assert len(runs) == 2, [read_log(r) for r in runs]
    first, second = read_log(runs[0]), read_log(runs[1])
    assert "the deadline" in first and "resubmitted as job" in first
    assert runs[0]["job"] not in [j for j, _, s in scheduler.signalled if s == "walltime"]
    assert "--fresh applied to the first job of the chain; not repeated" in second
    assert "2 submissions reached" in second
    qsubs = [c["argv"] for c in scheduler.calls("qsub")]
    assert len(qsubs) == 2
    again = " ".join(qsubs[1])
    for option in ("-l select=1:ncpus=2:mpiprocs=2", "-l walltime=00:00:11", "-A ab123",
                   "-q short", "HOPPERFLOW_SUBMIT=2", "HOPPERFLOW_MAX_SUBMITS=2",
                   "HOPPERFLOW_ARGS=--fresh --no-report"):
        assert option in again, (option, again)
    assert "PBS_O_" not in again and "-l ncpus" not in again


def test_pbs_qstat_failure_no_guessed_walltime_and_sigterm_checkpoints(scheduler, tmp_path):
    """qstat down: no walltime, hence no deadline (said in the log, not guessed as 24 h).
    SIGTERM at the walltime is passed on to mpirun and the ranks checkpoint; the launcher's
    status survives the trapped `wait`; a job that got SIGTERM does not resubmit itself."""
    submit, output = setup_campaign(tmp_path, realizations=2, long=True)
    job = scheduler.submit(["qsub", "-l", "select=1:ncpus=2:mpiprocs=2", "-l",
                            "walltime=00:00:10", "-v",
                            f"GRID=grid.toml,HOPPERFLOW_OUTPUT={output},"
                            f"HOPPERFLOW_VENV={sys.prefix},HOPPERFLOW_ARGS=--no-report,"
                            f"HOPPERFLOW_NUMBA_CACHE={scheduler.env['HOPPERFLOW_NUMBA_CACHE']},"
                            "HF_FAIL_QSTAT=1", "jobs/pbs.sh"], submit)
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1, log
    assert "the walltime is unknown" in log
    assert "SIGTERM received" in log and "campaign exit status 3; resubmit: interrupted" in log
    assert "this job got SIGTERM" in log and "not resubmitting" in log
    assert runs[0]["code"] == 3 and len(scheduler.calls("qsub")) == 1
    assert list((output / "checkpoints").glob("*.h5"))
    # Reading the job back fails the same way, and says why.
    env = {**scheduler.env, "HF_FAIL_QSTAT": "1"}
    done = subprocess.run([sys.executable, "-m", "campaign.chain", "pbs-resubmit", job, "2"],
                          env=env, capture_output=True, text=True, timeout=30)
    assert done.returncode == 1 and "cannot connect to server" in done.stderr


def test_slurm_scancel_stops_the_chain_after_a_checkpoint(scheduler, tmp_path):
    """`scancel JOB` (how docs/clusters.md stops a chain): the ranks checkpoint on SIGTERM, the
    campaign is interrupted, and the job does not requeue itself."""
    submit, output = setup_campaign(tmp_path, realizations=5, max_time=6.0)
    job = scheduler.submit(["sbatch", "--nodes=1", "--ntasks-per-node=2", "--time=1",
                            "jobs/slurm.sh", "grid.toml", "--no-report", "--keep-packings"],
                           submit, HOPPERFLOW_OUTPUT=str(output))

    def cancel():
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not list((output / "tasks").glob("*.h5")):
            time.sleep(0.1)
        subprocess.run(["scancel", job], env=scheduler.env, timeout=30)

    threading.Thread(target=cancel, daemon=True).start()
    runs = scheduler.run_all(job)
    log = read_log(runs[0])
    assert len(runs) == 1 and runs[0]["seconds"] < 45, log
    assert "SIGTERM received" in log and "this job got SIGTERM" in log, log
    assert not [c for c in scheduler.calls("scontrol") if c["argv"][0] == "requeue"]
    assert list((output / "checkpoints").glob("*.h5"))
    assert json.loads((output / "status.json").read_text())["state"] == "interrupted"
    # --keep-packings: the finished realizations' packings are still beside the output (the
    # chain test shows them removed by default).
    done = len(list((output / "tasks").glob("*.h5")))
    assert len(list((output / "packings").glob("packing-*.h5"))) >= done > 0


# --- the pieces, in-process -------------------------------------------------------------------

def test_decide_reads_the_status_not_the_exit_code(tmp_path):
    from campaign.store import write_status

    path = tmp_path / "s.json"
    assert chain.decide(str(path), 3)[0] is False  # nothing written: a crash
    assert chain.decide(str(path), 0)[2] == 1
    for state, resubmit in (("interrupted", True), ("complete", False), ("failures", False),
                            ("error", False), ("stopped", False), ("gather-failed", False)):
        write_status(path, state, 4, "why")
        assert chain.decide(str(path), 0) == (resubmit, f"{state}: why", 4)


def test_deadline_margin_and_durations():
    assert chain.deadline(0, 86400, 600) == 86400 - 600
    assert chain.deadline(0, 120, 600) == 90  # short walltime: a quarter of it
    assert chain.parse_duration("1-02:03:04") == 93784
    assert chain.parse_duration("0:40") == 40 and chain.parse_duration("5") == 300
    with pytest.raises(ValueError):
        chain.parse_duration("1:2:3:4")
    from campaign.run import parse_deadline

    assert parse_deadline("+30", now=100.0) == 130.0 and parse_deadline("30", now=0) == 30
    assert parse_deadline("@1765771200") == 1765771200
    with pytest.raises(ValueError, match="ISO date-time"):
        parse_deadline("soon")


def test_launcher_size_variables(monkeypatch):
    from campaign import comm

    for name in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MV2_COMM_WORLD_SIZE",
                 "SLURM_STEP_NUM_TASKS", "SLURM_PROCID", "PMI_RANK"):
        monkeypatch.delenv(name, raising=False)
    assert comm.expected_size() == (1, "") and not comm.launched_by_mpi()
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "64")
    assert comm.expected_size() == (1, "")  # the batch shell, not a task
    monkeypatch.setenv("SLURM_PROCID", "3")
    assert comm.expected_size() == (64, "SLURM_STEP_NUM_TASKS") and comm.launched_by_mpi()
    monkeypatch.setenv("PMI_SIZE", "128")  # mpirun inside the allocation: its count wins
    assert comm.expected_size() == (128, "PMI_SIZE")
    comm.check_world_size(128)
    with pytest.raises(comm.MPIUnavailable, match="mpi4py is probably built against"):
        comm.check_world_size(1)


def test_output_lock_owner_record_across_nodes(tmp_path, monkeypatch):
    """flock that locks within one node only: the owner record refuses a live holder on
    another host, takes over a silent one, a dead one on this host, and its own requeued
    job's."""
    root = tmp_path / "out"
    root.mkdir()
    owner = root / ".owner"

    def record(host, pid, age, job=""):
        owner.write_text(json.dumps({"host": host, "pid": pid, "job": job,
                                     "heartbeat": time.time() - age, "since": "then"}))

    monkeypatch.delenv("SLURM_JOB_ID", raising=False)
    monkeypatch.delenv("PBS_JOBID", raising=False)
    record("other-node", 123, 10)
    with pytest.raises(OutputInUse, match="locks within one node only"):
        OutputLock(root).acquire()
    record("other-node", 123, 1000)
    lock = OutputLock(root).acquire()
    assert "silent for" in lock.note
    assert json.loads(owner.read_text())["pid"] == os.getpid()
    lock.close()
    assert not owner.exists()
    record("other-node", 123, 5, job="77")
    monkeypatch.setenv("SLURM_JOB_ID", "77")
    lock = OutputLock(root).acquire()
    assert "requeued" in lock.note
    lock.close()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    record(socket.gethostname(), dead.pid, 1)
    lock = OutputLock(root).acquire()
    assert "which is gone" in lock.note
    lock.close()
    # A live process of this host in the record, but flock succeeded: it no longer holds it.
    record(socket.gethostname(), os.getppid(), 1)
    lock = OutputLock(root).acquire()
    assert lock.flocked and "which is gone" in lock.note
    # Another campaign on this host while this one holds the lock is refused.
    with pytest.raises(OutputInUse, match="in use by pid"):
        OutputLock(root).acquire()
    lock.close()
    # A killed rank whose parent died stays a zombie where no init reaps it: not alive.
    from campaign.store import _alive

    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    for _ in range(100):
        if not _alive(zombie.pid):
            break
        time.sleep(0.05)
    assert not _alive(zombie.pid) and _alive(os.getpid())
    zombie.wait()


def test_history_log_appends_changed_rows_and_reads_back(tmp_path):
    from types import SimpleNamespace

    from campaign.grid import load_grid
    from campaign.history import History, log_path

    grid_file = tmp_path / "g.toml"
    grid_file.write_text(GRID.format(realizations=3, max_time=1.0, extra="", **SHORT))
    tasks = load_grid(grid_file).tasks()
    history = History.from_tasks(tasks)
    path = tmp_path / "history.json"
    history.save(path)
    first, second = tasks[0].task_id, tasks[1].task_id
    history.start(first, 1)
    history.append(path)
    report = SimpleNamespace(outcome="done", rank=1, started=1.0, finished=2.0,
                             checkpointed=False, result_status="empty", error="",
                             compute_time=1.0, io_time=0.1, service_time=0.0, grain_steps=5)
    history.finish(first, report)
    history.start(second, 0)
    history.append(path)
    assert history.counts() == {"pending": 4, "running": 1, "done": 1, "failed": 0}
    lines = log_path(path).read_text().splitlines()
    assert len(lines) == 3 and all("params" not in line for line in lines)
    with open(log_path(path), "a") as fh:
        fh.write('{"task_id": "torn')  # a kill while appending
    rows, _ = History.load_rows(path)
    assert rows[first]["status"] == "done" and rows[first]["grain_steps"] == 5
    assert rows[second]["status"] == "running" and rows[second]["params"]
    history.save(path)
    assert not log_path(path).exists()


def test_pbs_resubmit_options_from_a_real_looking_qstat_record(monkeypatch):
    """Folded lines, escaped commas, derived resources and this job's own log path."""
    record = textwrap.dedent("""\
        Job Id: 4242.pbs01
            Job_Name = table3
            Resource_List.mem = 64gb
            Resource_List.ncpus = 64
            Resource_List.nodect = 2
            Resource_List.place = scatter:excl
            Resource_List.select = 2:ncpus=32:mpiprocs=32:mem=32gb
            Resource_List.walltime = 12:00:00
            Account_Name = ab123
            queue = workq
            project = _pbs_project_default
            Join_Path = oe
            Output_Path = login1:/home/u/hopperflow/table3.o4242
            Variable_List = PBS_O_HOME=/home/u,PBS_O_WORKDIR=/home/u/hopperflow,GRID=g
        \t.toml,HOPPERFLOW_MODULES=gcc/12 openmpi/4.1,HOPPERFLOW_SUBMIT=3,TAGS=a\\,b
        """)
    monkeypatch.setattr(chain, "_run", lambda command: record)
    options = chain.pbs_resubmit("4242.pbs01", 4)
    assert options[:6] == ["-l", "select=2:ncpus=32:mpiprocs=32:mem=32gb",
                           "-l", "place=scatter:excl", "-l", "walltime=12:00:00"]
    text = " ".join(options)
    assert "-A ab123 -q workq -N table3 -j oe" in text
    assert "ncpus=64" not in text and "mem=64gb" not in text and "-P" not in options
    assert "-o" not in options and "PBS_O_" not in text
    assert options[-1] == ("GRID=g.toml,HOPPERFLOW_MODULES=gcc/12 openmpi/4.1,TAGS='a,b',"
                           "HOPPERFLOW_SUBMIT=4")
    monkeypatch.delenv("PBS_WALLTIME", raising=False)
    assert chain.pbs_walltime("4242.pbs01") == 12 * 3600


def test_a_full_disk_stops_the_campaign_instead_of_failing_the_task(tmp_path, monkeypatch):
    """ENOSPC/EDQUOT while writing a result is the machine's problem, not the realization's:
    the task stays to run, and the manager stops the campaign with the reason."""
    import errno
    import io

    from campaign.comm import SerialComm
    from campaign.grid import load_grid
    from campaign.history import History
    from campaign.manager import Manager
    from campaign.progress import Progress
    from campaign.store import Store
    from campaign.worker import INTERRUPTED, StopFlag, run_task

    grid_file = tmp_path / "g.toml"
    grid_file.write_text(GRID.format(realizations=2, max_time=0.2, extra="", **SHORT))
    grid = load_grid(grid_file)
    store = Store(tmp_path / "out")
    store.create()

    def full(*args, **kwargs):
        raise OSError(errno.EDQUOT, "Disk quota exceeded", str(store.tasks_dir))

    monkeypatch.setattr(Store, "write_task", full)
    tasks = grid.tasks()
    report = run_task(tasks[0], store, 0, service_interval=0.05, checkpoint_interval=600,
                      between_chunks=lambda: False, packing_cache=False)
    assert report.outcome == INTERRUPTED and "quota" in report.error.lower()
    history = History.from_tasks(tasks)
    progress = Progress("full", len(tasks), 1.0, stream=io.StringIO(), tty=False)
    manager = Manager(SerialComm(), history, tasks, store, grid.settings, progress, StopFlag(),
                      packing_cache=False)
    manager.run()
    assert "Disk quota exceeded" in manager.fatal and not manager.complete()
    counts = history.counts()
    assert counts["failed"] == 0 and counts["pending"] == len(tasks)


def test_slurm_resubmit_options_from_a_real_looking_scontrol_record(monkeypatch):
    """`scontrol show job -o` of a running job: values with spaces (Command with the script's
    arguments), (null) fields, a time limit in days, memory per node; a record without a batch
    script is refused naming the field."""
    record = ("JobId=8812 JobName=table 3 UserId=u(1000) GroupId=g(1000) MCS_label=N/A "
              "Priority=1 Nice=0 Account=ab123 QOS=long JobState=RUNNING Reason=None "
              "Requeue=0 Restarts=0 BatchFlag=1 RunTime=00:10:00 TimeLimit=1-12:00:00 "
              "Partition=compute AllocNode:Sid=login1:77 ReqNodeList=(null) NodeList=n[01-04] "
              "NumNodes=4 NumCPUs=128 NumTasks=128 CPUs/Task=1 ReqB:S:C:T=0:0:*:* "
              "TRES=cpu=128,mem=500G,node=4 Socks/Node=* NtasksPerN:B:S:C=32:0:*:* "
              "CoreSpec=* MinCPUsNode=32 MinMemoryNode=125G MinTmpDiskNode=0 "
              "Features=ib&haswell DelayBoot=00:00:00 Reservation=(null) OverSubscribe=OK "
              "Command=/home/u/hopperflow/jobs/slurm.sh grid.toml --retry-failed "
              "WorkDir=/home/u/hopperflow StdErr=/home/u/hopperflow/hopperflow-table.log "
              "StdIn=/dev/null StdOut=/home/u/hopperflow/hopperflow-table.log Power=")
    monkeypatch.setattr(chain, "_run", lambda command: record)
    options = chain.slurm_resubmit("8812", 5)
    assert options == [
        "--job-name=table 3", "--partition=compute", "--account=ab123", "--qos=long",
        "--constraint=ib&haswell", "--chdir=/home/u/hopperflow",
        "--output=/home/u/hopperflow/hopperflow-table.log", "--nodes=4", "--ntasks=128",
        "--cpus-per-task=1", "--ntasks-per-node=32", "--time=1-12:00:00", "--mem=125G",
        "--export=ALL,HOPPERFLOW_SUBMIT=5", "/home/u/hopperflow/jobs/slurm.sh"]
    monkeypatch.setattr(chain, "_run", lambda command: record.replace(
        "Command=/home/u/hopperflow/jobs/slurm.sh grid.toml --retry-failed", "Command=(null)"))
    with pytest.raises(RuntimeError, match="no Command"):
        chain.slurm_resubmit("8812", 5)
