"""Talking to Slurm's command-line clients: squeue, sacct, sinfo, scancel.

Every call goes through :func:`run_command`, which turns a failing client into a
:class:`RunnerUnavailable` (the controller or the accounting daemon cannot be reached: retry
later) or a :class:`RunnerError` (anything else), each naming the command and Slurm's message.
The parsers are pure functions of the clients' ``--parsable2`` output.
"""

from __future__ import annotations

import getpass
import re
import subprocess
from dataclasses import dataclass, replace

from cotrainctl.errors import RunnerError, RunnerUnavailable

COMMAND_TIMEOUT_S = 60.0

#: fragments of client messages that mean "the scheduler is down or busy", not "your request is bad"
UNREACHABLE_MARKERS = (
    "unable to contact slurm controller",
    "socket timed out",
    "connection refused",
    "connection timed out",
    "zero bytes were transmitted",
    "slurm_persist_conn_open",
    "unable to connect to database",
    "slurmdbd: unable to",
    "problem talking to the database",
    "munge",
    "slurm temporarily unable to accept job",
    "slurmctld not responding",
    "send/recv operation timed out",
)

#: fragments of sbatch messages that mean the request can never run as asked
UNSATISFIABLE_MARKERS = (
    "requested node configuration is not available",
    "requested partition configuration not available",
    "memory required by task is not available",
    "memory specification can not be satisfied",
    "invalid generic resource",
    "more processors requested than permitted",
    "requested time limit is invalid",
    "invalid account",
    "invalid qos",
    "job violates accounting/qos policy",
    "node count specification invalid",
)

QUEUED_STATES = frozenset(
    {
        "PENDING",
        "REQUEUED",
        "REQUEUE_HOLD",
        "REQUEUE_FED",
        "CONFIGURING",
        "RESIZING",
        "SUSPENDED",
        "PREEMPTED",
        "STOPPED",
    }
)
RUNNING_STATES = frozenset({"RUNNING", "COMPLETING", "STAGE_OUT", "SIGNALING", "RESV_DEL_HOLD"})
FAILED_STATES = frozenset(
    {
        "FAILED",
        "NODE_FAIL",
        "OUT_OF_MEMORY",
        "BOOT_FAIL",
        "DEADLINE",
        "TIMEOUT",
        "REVOKED",
        "SPECIAL_EXIT",
    }
)


def is_unreachable_message(text: str) -> bool:
    """Whether a client's message says the scheduler could not be reached."""
    lowered = text.lower()
    return any(marker in lowered for marker in UNREACHABLE_MARKERS)


def is_unsatisfiable_message(text: str) -> bool:
    """Whether an sbatch message says the request cannot be satisfied on this cluster."""
    lowered = text.lower()
    return any(marker in lowered for marker in UNSATISFIABLE_MARKERS)


def run_command(args: list[str], *, timeout_s: float = COMMAND_TIMEOUT_S) -> str:
    """Run a Slurm client and return its stdout.

    Raises:
        RunnerError: the client is not installed, or it failed for a reason other than reachability.
        RunnerUnavailable: the controller or accounting daemon is unreachable or timed out.
    """
    try:
        proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s, check=False)
    except FileNotFoundError:
        raise RunnerError(
            f"Slurm client '{args[0]}' not found on PATH; the Slurm runner needs "
            "sbatch, srun, squeue, sacct, sinfo and scancel (is this a Slurm "
            "login node?)"
        ) from None
    except subprocess.TimeoutExpired:
        raise RunnerUnavailable(
            f"'{' '.join(args[:2])} …' did not answer within {timeout_s:.0f} s; "
            "the Slurm controller seems overloaded or down"
        ) from None
    if proc.returncode != 0:
        message = (proc.stderr or proc.stdout).strip() or f"exit code {proc.returncode}"
        if is_unreachable_message(message):
            raise RunnerUnavailable(f"Slurm is not reachable ({args[0]}): {message}")
        raise RunnerError(f"{args[0]} failed: {message}")
    return proc.stdout


@dataclass(frozen=True)
class JobRecord:
    """What the scheduler says about one job (or one array element)."""

    job_id: str
    state: str
    exit_code: int | None = None
    signal: int | None = None
    reason: str = ""
    source: str = ""  # "squeue" or "sacct"

    @property
    def base_state(self) -> str:
        """The state without qualifiers: ``CANCELLED by 0`` → ``CANCELLED``."""
        return self.state.split()[0].rstrip("+") if self.state else "UNKNOWN"


_ARRAY_PATTERN = re.compile(r"^(?P<main>\d+)_\[(?P<ranges>[0-9,\-]+)(%\d+)?\]$")


def expand_job_id(text: str) -> list[str]:
    """``123_[0-2,5%2]`` → ``['123_0', '123_1', '123_2', '123_5']``; other ids unchanged."""
    match = _ARRAY_PATTERN.match(text.strip())
    if match is None:
        return [text.strip()]
    ids = []
    for part in match.group("ranges").split(","):
        low, _, high = part.partition("-")
        for index in range(int(low), int(high or low) + 1):
            ids.append(f"{match.group('main')}_{index}")
    return ids


def parse_exit_code(text: str) -> tuple[int | None, int | None]:
    """sacct's ``ExitCode`` (``code:signal``) → ``(code, signal)``."""
    code, _, sig = text.strip().partition(":")
    try:
        return int(code), (int(sig) if sig else None)
    except ValueError:
        return None, None


def parse_squeue(output: str) -> dict[str, JobRecord]:
    """Parse ``squeue -h -r -o '%i|%T|%r'`` output."""
    records = {}
    for line in output.splitlines():
        fields = line.strip().split("|")
        if len(fields) < 2 or not fields[0]:
            continue
        reason = fields[2] if len(fields) > 2 else ""
        for job_id in expand_job_id(fields[0]):
            records[job_id] = JobRecord(job_id, fields[1].strip(), reason=reason, source="squeue")
    return records


def parse_sacct(output: str) -> dict[str, JobRecord]:
    """Parse ``sacct -n -X -P -o JobID,State,ExitCode,Reason`` output (steps are skipped)."""
    records = {}
    for line in output.splitlines():
        fields = line.strip().split("|")
        if len(fields) < 2 or not fields[0] or "." in fields[0]:
            continue
        code, sig = parse_exit_code(fields[2]) if len(fields) > 2 else (None, None)
        reason = fields[3] if len(fields) > 3 else ""
        for job_id in expand_job_id(fields[0]):
            records[job_id] = JobRecord(job_id, fields[1].strip(), code, sig, reason, "sacct")
    return records


def query_jobs(job_ids: list[str]) -> dict[str, JobRecord]:
    """The scheduler's view of these jobs: squeue for live ones, sacct for finished ones.

    squeue wins where both know a job (sacct lags behind the controller). Ids neither knows
    are absent from the result.
    """
    if not job_ids:
        return {}
    user = getpass.getuser()
    live = parse_squeue(run_command(["squeue", "-h", "-r", "-u", user, "-o", "%i|%T|%r"]))
    wanted = set(job_ids)
    missing = sorted({job_id.split("_")[0] for job_id in wanted if job_id not in live})
    history: dict[str, JobRecord] = {}
    if missing:
        history = parse_sacct(
            run_command(
                [
                    "sacct",
                    "-n",
                    "-X",
                    "-P",
                    "-j",
                    ",".join(missing),
                    "-o",
                    "JobID,State,ExitCode,Reason",
                ]
            )
        )
    merged = {**history, **live}
    found = {}
    for job_id in wanted:
        record = merged.get(job_id)
        if record is None and "_" in job_id:
            # an array cancelled before any element started is one record under its bare id
            whole = history.get(job_id.split("_")[0])
            record = None if whole is None else replace(whole, job_id=job_id)
        if record is not None:
            found[job_id] = record
    return found


@dataclass(frozen=True)
class PartitionInfo:
    """One partition as sinfo describes it (the largest node of each resource)."""

    name: str
    is_default: bool
    max_cpus: int
    max_memory_mb: int
    max_gpus: int
    max_time_min: int | None
    nodes: int


def parse_time_limit(text: str) -> int | None:
    """sinfo's ``%l`` (``days-hh:mm:ss``, ``hh:mm:ss``, ``mm:ss``, ``infinite``) in minutes."""
    text = text.strip()
    if not text or text in {"infinite", "UNLIMITED", "n/a"}:
        return None
    days, _, clock = text.rpartition("-")
    parts = [int(p) for p in clock.split(":")]
    while len(parts) < 3:
        parts.insert(0, 0)
    hours, minutes, seconds = parts
    return (int(days or 0) * 24 + hours) * 60 + minutes + (1 if seconds else 0)


def parse_gpu_count(gres: str) -> int:
    """``gpu:2``, ``gpu:a100:4(S:0-1)``, ``gpu:a100:4,gpu:v100:2`` → the largest GPU count."""
    best = 0
    for entry in gres.split(","):
        fields = entry.split("(")[0].split(":")
        if fields[0] == "gpu" and len(fields) >= 2 and fields[-1].isdigit():
            best = max(best, int(fields[-1]))
    return best


def parse_sinfo(output: str) -> dict[str, PartitionInfo]:
    """Parse ``sinfo -h -N -o '%P|%c|%m|%G|%l'`` (one line per node and partition)."""
    partitions: dict[str, PartitionInfo] = {}
    for line in output.splitlines():
        fields = line.strip().split("|")
        if len(fields) < 5:
            continue
        raw_name, cpus, memory, gres, limit = fields[:5]
        name = raw_name.rstrip("*")
        old = partitions.get(name)
        info = PartitionInfo(
            name=name,
            is_default=raw_name.endswith("*"),
            max_cpus=max(int(cpus.rstrip("+")), old.max_cpus if old else 0),
            max_memory_mb=max(int(memory.rstrip("+")), old.max_memory_mb if old else 0),
            max_gpus=max(parse_gpu_count(gres), old.max_gpus if old else 0),
            max_time_min=parse_time_limit(limit),
            nodes=(old.nodes if old else 0) + 1,
        )
        partitions[name] = info
    return partitions


def query_partitions() -> dict[str, PartitionInfo]:
    """Every partition this user can see, from sinfo."""
    return parse_sinfo(run_command(["sinfo", "-h", "-N", "-o", "%P|%c|%m|%G|%l"]))


def cancel_job(job_id: str) -> None:
    """scancel one job or array element; already-finished jobs are not an error."""
    run_command(["scancel", job_id])
