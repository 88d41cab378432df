"""Helpers of the job scripts (``jobs/slurm.sh``, ``jobs/pbs.sh``): ``python -m campaign.chain``.

The shell scripts keep to what a shell does well (load modules, launch, requeue); what needs
parsing is here, where it is tested::

    python -m campaign.chain decide STATUS_FILE EXIT_STATUS   resubmit or not, and why
    python -m campaign.chain deadline START END [MARGIN]      when rank 0 should checkpoint
    python -m campaign.chain slurm-end JOB_ID                 the job's end (Unix time)
    python -m campaign.chain pbs-walltime JOB_ID              the job's walltime (seconds)
    python -m campaign.chain pbs-resubmit JOB_ID SUBMIT       qsub options rebuilt from the job
    python -m campaign.chain slurm-resubmit JOB_ID SUBMIT     sbatch options and script, likewise

``decide`` reads the status file the campaign wrote (:func:`campaign.store.write_status`),
prints ``resubmit`` or ``stop`` followed by the reason, and exits with the campaign's own exit
status (the launcher's when there is no status file); exit codes alone cannot tell a clean
interruption from a crash, and a launcher may report any rank's (a worker interrupted while
rank 0 finished the last task). No status file means that
rank 0 never got to write one: a rank crashed (segfault, out-of-memory kill) or the job was
killed; resubmitting would likely crash again, so the chain stops and says what to look at.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

MARGIN = 600.0
"""Default seconds before the walltime at which rank 0 starts checkpointing."""


def decide(status_file: str, exit_status: int) -> tuple[bool, str, int]:
    """(resubmit?, why, exit status) from the campaign's status file and the launcher's exit
    status."""
    from campaign.store import read_status

    status = read_status(Path(status_file))
    if status is None:
        why = (f"the campaign wrote no status (launcher exit status {exit_status}): a rank "
               "crashed or was killed (out of memory, segfault, node failure) before rank 0 "
               "could checkpoint; see the log above. Finished realizations and checkpoints "
               "are on disk: submit again to resume")
        return False, why, exit_status or 1
    state, message = status.get("state", "?"), status.get("message", "")
    code = int(status.get("exit_status", exit_status))
    return bool(status.get("resumable")), f"{state}: {message}", code


def deadline(start: float, end: float, margin: float = MARGIN) -> float:
    """When rank 0 should start checkpointing: ``margin`` seconds before ``end``, but at most a
    quarter of the walltime, so that a short test job still gets its warning in time."""
    walltime = max(end - start, 0.0)
    return end - min(margin, 0.25 * walltime)


def parse_duration(text: str) -> float:
    """Seconds of a scheduler duration: ``[DD-]HH:MM:SS``, ``MM:SS``, ``MM`` (Slurm) or
    ``HH:MM:SS`` (PBS). Raises ValueError."""
    text = text.strip()
    days = 0
    if "-" in text:
        d, text = text.split("-", 1)
        days = int(d)
    parts = [float(p) for p in text.split(":")]
    if len(parts) == 1:
        seconds = parts[0] * 60  # Slurm: a bare number is minutes
    elif len(parts) == 2:
        seconds = parts[0] * 60 + parts[1]
    elif len(parts) == 3:
        seconds = parts[0] * 3600 + parts[1] * 60 + parts[2]
    else:
        raise ValueError(f"not a duration: {text!r}")
    return days * 86400 + seconds


def _run(command: list[str]) -> str:
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RuntimeError(f"`{shlex.join(command)}` could not run: {exc}") from None
    if done.returncode != 0:
        raise RuntimeError(f"`{shlex.join(command)}` failed with status {done.returncode}: "
                           f"{done.stderr.strip() or done.stdout.strip()}")
    return done.stdout


def slurm_end(job: str) -> float:
    """Unix time at which the job's time limit ends: SLURM_JOB_END_TIME when Slurm sets it,
    else ``EndTime`` of ``scontrol show job``."""
    env = os.environ.get("SLURM_JOB_END_TIME", "")
    if env.isdigit() and int(env) > 0:
        return float(env)
    text = _run(["scontrol", "show", "job", "-o", job])
    match = re.search(r"\bEndTime=(\S+)", text)
    if not match or match.group(1) in ("Unknown", "None"):
        raise RuntimeError(f"`scontrol show job {job}` gives no EndTime")
    import datetime

    return datetime.datetime.fromisoformat(match.group(1)).timestamp()  # local time


def qstat_record(job: str) -> dict[str, str]:
    """``qstat -f JOB`` as a dict (PBS Pro, OpenPBS, Torque): ``key = value`` lines, long
    values continued on lines that start with a tab."""
    record: dict[str, str] = {}
    key = None
    for line in _run(["qstat", "-f", job]).splitlines():
        if line.startswith("\t") and key is not None:
            record[key] += line.strip()
        elif " = " in line:
            key, value = line.strip().split(" = ", 1)
            record[key] = value
        else:
            key = None
    return record


def pbs_walltime(job: str) -> float:
    env = os.environ.get("PBS_WALLTIME", "")  # Torque sets it, in seconds
    if env.isdigit() and int(env) > 0:
        return float(env)
    record = qstat_record(job)
    if "Resource_List.walltime" not in record:
        raise RuntimeError(f"`qstat -f {job}` gives no Resource_List.walltime")
    return parse_duration(record["Resource_List.walltime"])


def _split_variables(text: str) -> list[tuple[str, str]]:
    out = []
    for item in re.split(r"(?<!\\),", text):
        if "=" not in item:
            continue
        name, value = item.split("=", 1)
        out.append((name, value.replace("\\,", ",")))
    return out


RESOURCES = ("select", "place", "walltime", "nodes")
"""Resource_List entries a user asks for; the others (ncpus, nodect, mem of a select) PBS
derives from these, and asking for them next to ``select`` is refused."""


def pbs_resubmit(job: str, submit: int) -> list[str]:
    """qsub options that give the next job of the chain what this one had: its resources,
    account, queue, project, name, joined output and the variables it was submitted with
    (minus PBS's own), with HOPPERFLOW_SUBMIT set to ``submit``."""
    record = qstat_record(job)
    options = []
    for name in RESOURCES:
        if f"Resource_List.{name}" in record:
            options += ["-l", f"{name}={record[f'Resource_List.{name}']}"]
    # Not Output_Path/Error_Path: qstat shows the resolved name of this job's log
    # (<name>.o<this job's id>), and handing it on would make every job overwrite one file.
    for key, flag in (("Account_Name", "-A"), ("queue", "-q"), ("project", "-P"),
                      ("Job_Name", "-N"), ("Join_Path", "-j")):
        value = record.get(key, "")
        if value and not (key == "project" and value == "_pbs_project_default") \
                and not (key == "Join_Path" and value == "n"):
            options += [flag, value]
    variables = [(n, v) for n, v in _split_variables(record.get("Variable_List", ""))
                 if not n.startswith("PBS_") and n != "HOPPERFLOW_SUBMIT"
                 and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", n) and "\n" not in v]
    variables.append(("HOPPERFLOW_SUBMIT", str(submit)))
    options += ["-v", ",".join(f"{n}='{v}'" if "," in v else f"{n}={v}"
                               for n, v in variables)]
    return options


def scontrol_record(job: str) -> dict[str, str]:
    """``scontrol show job -o JOB`` as a dict: one line of ``Key=Value`` fields separated by
    spaces (a value such as Command's may hold spaces: a field starts only where a space is
    followed by ``Key=``)."""
    text = _run(["scontrol", "show", "job", "-o", job]).strip()
    record = {}
    for field in re.split(r" +(?=[A-Za-z][A-Za-z0-9_/:]*=)", text):
        key, sep, value = field.partition("=")
        if sep:
            record[key] = value.strip()
    if "JobId" not in record:
        raise RuntimeError(f"`scontrol show job -o {job}` gives no job record: {text[:200]!r}")
    return record


def _given(value: str | None) -> bool:
    return bool(value) and value not in ("(null)", "N/A", "None", "Unknown")


# scontrol field -> sbatch option, for the fields a user sets and sbatch takes back as they are.
SLURM_OPTIONS = (("JobName", "--job-name"), ("Partition", "--partition"),
                 ("Account", "--account"), ("QOS", "--qos"), ("Reservation", "--reservation"),
                 ("Features", "--constraint"), ("WorkDir", "--chdir"), ("StdOut", "--output"))


def slurm_resubmit(job: str, submit: int) -> list[str]:
    """sbatch options and the batch script that give a new job what this one had (for when
    ``scontrol requeue`` is refused): name, partition, account, QOS, reservation, constraint,
    nodes, tasks, CPUs per task, tasks per node, time limit, memory, working directory and
    log; the environment of this job with HOPPERFLOW_SUBMIT set to ``submit``. The script
    (Command) comes last, as sbatch takes it."""
    record = scontrol_record(job)
    options = [f"{flag}={record[key]}" for key, flag in SLURM_OPTIONS if _given(record.get(key))]
    if _given(record.get("StdErr")) and record.get("StdErr") != record.get("StdOut"):
        options.append(f"--error={record['StdErr']}")
    for key, flag in (("NumNodes", "--nodes"), ("NumTasks", "--ntasks"),
                      ("CPUs/Task", "--cpus-per-task")):
        if re.fullmatch(r"\d+(-\d+)?", record.get(key, "")):
            options.append(f"{flag}={record[key]}")
    per_node = record.get("NtasksPerN:B:S:C", "").split(":")[0]
    if per_node.isdigit() and int(per_node) > 0:
        options.append(f"--ntasks-per-node={per_node}")
    if re.fullmatch(r"(\d+-)?\d+(:\d+){0,2}", record.get("TimeLimit", "")):
        options.append(f"--time={record['TimeLimit']}")
    for key, flag in (("MinMemoryCPU", "--mem-per-cpu"), ("MinMemoryNode", "--mem")):
        if re.fullmatch(r"[1-9]\d*[KMGT]?", record.get(key, "")):
            options.append(f"{flag}={record[key]}")
    options.append(f"--export=ALL,HOPPERFLOW_SUBMIT={submit}")
    script = record.get("Command", "").split(" ")[0]
    if not _given(script):
        raise RuntimeError(f"`scontrol show job -o {job}` gives no Command (the batch script "
                           "file; a script piped to sbatch has none)")
    return options + [script]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = __doc__.split("::", 1)[1].split("``decide``")[0]
    if not argv or argv[0] in ("-h", "--help"):
        print("usage:" + usage.rstrip())
        return 0 if argv else 2
    command, args = argv[0], argv[1:]
    try:
        if command == "decide" and len(args) == 2:
            resubmit, why, code = decide(args[0], int(args[1]))
            print(("resubmit: " if resubmit else "stop: ") + why)
            return code
        if command == "deadline" and len(args) in (2, 3):
            margin = float(args[2]) if len(args) == 3 else MARGIN
            print(f"@{deadline(float(args[0]), float(args[1]), margin):.0f}")
            return 0
        if command == "slurm-end" and len(args) == 1:
            print(f"{slurm_end(args[0]):.0f}")
            return 0
        if command == "pbs-walltime" and len(args) == 1:
            print(f"{pbs_walltime(args[0]):.0f}")
            return 0
        if command == "slurm-resubmit" and len(args) == 2:
            print("\n".join(slurm_resubmit(args[0], int(args[1]))))
            return 0
        if command == "pbs-resubmit" and len(args) == 2:
            print("\n".join(pbs_resubmit(args[0], int(args[1]))))
            return 0
    except (RuntimeError, ValueError) as exc:
        print(f"campaign.chain {command}: error: {exc}", file=sys.stderr)
        return 1
    print(f"campaign.chain: error: unknown command or wrong arguments: {shlex.join(argv)}\n"
          "usage:" + usage.rstrip(), file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
