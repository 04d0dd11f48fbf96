"""A coordinator process over ``fsteps`` tasks, for the fault tests.

    python -m tests.reliability.coordinator_proc STORE_DIR N_TASKS STEPS STEP_S LEASE_S [CPUS]

Plans N independent ``fsteps`` leaves feeding one final task, records them (idempotently) and
runs them on the local runner. Prints its counts; exit code as ``cotrainctl run``.
"""

from __future__ import annotations

import os
import signal
import sys

from cotrainctl.testing.kinds import PLUGINS

os.environ["COTRAINCTL_PLUGINS"] = PLUGINS

from cotrainctl.plan.builder import Cell, Plan  # noqa: E402
from cotrainctl.plan.spec import TaskSpec  # noqa: E402
from cotrainctl.runners.coordinator import Coordinator  # noqa: E402
from cotrainctl.runners.local import LocalProfile, LocalRunner  # noqa: E402
from cotrainctl.store.db import Store  # noqa: E402
from cotrainctl.store.queries import sweep_task_ids  # noqa: E402
from cotrainctl.store.writes import record_plan  # noqa: E402


def make_plan(n_tasks: int, steps: int, step_s: float) -> Plan:
    leaves = [TaskSpec("fsteps", 1, {"steps": steps, "step_s": step_s, "tag": f"leaf{i}"}, {},
                       f"leaf {i}") for i in range(n_tasks)]
    final = TaskSpec("fsteps", 1, {"steps": 1, "step_s": 0.0, "tag": "final"},
                     {f"in{i}": leaf.id for i, leaf in enumerate(leaves)}, "final")
    return Plan("faults", [Cell(0, None, {"final": final.id})], {t.id: t for t in [*leaves, final]})


def main() -> int:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print(f"coordinator pid {os.getpid()}", flush=True)
    store_dir, n_tasks, steps, step_s, lease_s = (sys.argv[1], int(sys.argv[2]),
                                                  int(sys.argv[3]), float(sys.argv[4]),
                                                  float(sys.argv[5]))
    cpus = int(sys.argv[6]) if len(sys.argv) > 6 else 2
    store = Store.open(store_dir)
    sweep_id, _ = record_plan(store, make_plan(n_tasks, steps, step_s))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = LocalRunner(LocalProfile(cpus=cpus, gpus=0))
    try:
        coordinator = Coordinator(store, runner, ids, retries=2, backoff_s=0.1, lease_s=lease_s)
        outcome = coordinator.run()
    finally:
        runner.close()
    for line in coordinator.events:
        print(line, flush=True)
    print(outcome.counts, flush=True)
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main())
