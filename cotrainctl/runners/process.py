"""Which process a coordinator is, and whether a lease's owner still runs.

An owner (``tasks.lease_owner``) is ``host:pid:nonce:boot/pidns/start`` (:func:`coordinator_id`):
the kernel's boot id, the inode of the process's PID namespace and its start time in clock
ticks, read from ``/proc``. :func:`owner_alive` declares an owner dead only when it is surely a
process of this host, boot and PID namespace that is gone (or whose pid now belongs to a
process started at another time); the coordinator then takes its tasks' leases at once instead
of waiting for them to expire.
"""

from __future__ import annotations

import os
import socket
import uuid


def _read(path: str) -> str:
    try:
        with open(path) as fh:
            return fh.read().strip()
    except OSError:
        return ""


def _start_ticks(pid: int) -> str:
    """The process's start time in clock ticks since boot (``/proc/<pid>/stat`` field 22)."""
    stat = _read(f"/proc/{pid}/stat")
    # the command name (field 2) may hold spaces and parentheses: split after its last ')'
    fields = stat.rpartition(")")[2].split()
    return fields[19] if len(fields) > 19 else ""


def _pid_namespace() -> str:
    try:
        return os.readlink("/proc/self/ns/pid").partition("[")[2].rstrip("]")
    except OSError:
        return ""


def process_identity(pid: int | None = None) -> str:
    """``boot id/pid namespace/start ticks`` of a process (ours by default): what makes a pid
    mean the same process — the same kernel boot, the same PID namespace (two containers on one
    host, host networking, share a hostname but not their pids), and the same start (pids are
    reused)."""
    pid = os.getpid() if pid is None else pid
    boot = _read("/proc/sys/kernel/random/boot_id").replace("-", "")[:12]
    return f"{boot}/{_pid_namespace()}/{_start_ticks(pid)}"


def coordinator_id() -> str:
    """``host:pid:nonce:identity`` of this coordinator process (see :func:`process_identity`)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}:{process_identity()}"


def owner_alive(owner: str | None) -> bool:
    """False only when ``owner`` is surely a coordinator process that no longer exists.

    That is decided only for an owner of this host, this kernel boot and this PID namespace,
    whose pid is gone or now belongs to a process started at another time. Any other owner
    (another machine, another container, a store written before owners carried an identity)
    is trusted until its lease expires: the fenced lease keeps one execution at a time.
    """
    if not owner:
        return False
    host, pid_text, _nonce, identity = (owner.split(":", 3) + ["", "", ""])[:4]
    if host != socket.gethostname() or not pid_text.isdigit() or identity.count("/") != 2:
        return True
    boot, namespace, ticks = identity.split("/")
    here_boot, here_namespace, _ = process_identity().split("/")
    if not boot or boot != here_boot or not namespace or namespace != here_namespace:
        return True
    pid = int(pid_text)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return not ticks or _start_ticks(pid) == ticks  # a reused pid is another process
