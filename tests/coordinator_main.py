"""A coordinator process over a plan of test-only tasks, for the interruption tests.

    python -m tests.coordinator_main STORE_DIR N_TASKS STEPS STEP_S [LEASE_S]

Plans N independent ``steps`` tasks feeding one final task, records them (idempotently) and
runs them with the local runner. Exit code as ``cotrainctl run``.
"""

from __future__ import annotations

import os
import signal
import sys

os.environ.setdefault("COTRAINCTL_PLUGINS", "cotrainctl.testing.kinds")

from cotrainctl.plan.builder import Cell, Plan  # noqa: E402
from cotrainctl.plan.spec import TaskSpec  # noqa: E402
from cotrainctl.runners.coordinator import Coordinator  # noqa: E402
from cotrainctl.runners.local import LocalProfile, LocalRunner  # noqa: E402
from cotrainctl.store.db import Store  # noqa: E402
from cotrainctl.store.queries import sweep_task_ids  # noqa: E402
from cotrainctl.store.writes import record_plan  # noqa: E402


def make_plan(n_tasks: int, steps: int, step_s: float) -> Plan:
    leaves = [TaskSpec("steps", 1, {"steps": steps, "step_s": step_s, "tag": f"leaf{i}"}, {},
                       f"leaf {i}") for i in range(n_tasks)]
    final = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "final"},
                     {f"in{i}": leaf.id for i, leaf in enumerate(leaves)}, "final")
    tasks = {t.id: t for t in [*leaves, final]}
    return Plan("interrupt", [Cell(0, None, {"final": final.id})], tasks)


def main() -> int:
    # a process started from a background job inherits SIGINT ignored; the tests send it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    store_dir, n_tasks, steps, step_s = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(
        sys.argv[4])
    lease_s = float(sys.argv[5]) if len(sys.argv) > 5 else 60.0
    store = Store.open(store_dir)
    sweep_id, _ = record_plan(store, make_plan(n_tasks, steps, step_s))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        outcome = Coordinator(store, runner, ids, retries=2, backoff_s=0.1,
                              lease_s=lease_s).run()
    finally:
        runner.close()
    print(outcome.counts, flush=True)
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main())
