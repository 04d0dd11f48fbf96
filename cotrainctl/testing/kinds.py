"""Test-only task kinds for testing runners, stores and the scheduler (no simulator, no torch).

Importing this module registers three kinds; a process that runs them (a worker, a Slurm job,
a coordinator started by a test) gets them from ``COTRAINCTL_PLUGINS=cotrainctl.testing.kinds``
(:data:`PLUGINS`, or :func:`plugins_env` for a child process's environment). They do tiny
real work:

* ``noop`` returns its ``index`` and writes nothing;
* ``steps`` counts to ``steps`` into its workdir (so resume can be checked), records one metric
  per step and one trial, writes ``out.json`` (its steps plus its inputs' totals), can fail on
  purpose a given number of times and reports the GPUs it was given;
* ``fsteps`` counts like ``steps`` and appends ``pid attempt step`` to ``trace`` in its
  workdir, so a test can tell whether two executions ever ran at once (their lines would
  interleave).

The conformance suites in :mod:`cotrainctl.testing.conformance` use them.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cotrainctl.fsutil import atomic_write_text
from cotrainctl.tasks.base import (
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)
from cotrainctl.tasks.registry import PLUGINS_ENV, register

#: The plugin module that registers these kinds (the value of ``$COTRAINCTL_PLUGINS``).
PLUGINS = "cotrainctl.testing.kinds"
#: The folder holding the ``cotrainctl`` package this module belongs to.
PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def plugins_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``env`` (default: this process's) for a child process that runs these kinds.

    ``$COTRAINCTL_PLUGINS`` names this module, plugin modules already named there kept (the
    child finds the caller's own kinds as well as these), and ``$PYTHONPATH`` starts with the
    folder this ``cotrainctl`` was imported from, so the child runs the same code even from a
    checkout that is not installed.
    """
    out = dict(os.environ if env is None else env)
    named = [m.strip() for m in out.get(PLUGINS_ENV, "").split(",") if m.strip()]
    if PLUGINS not in named:
        named.append(PLUGINS)
    out[PLUGINS_ENV] = ",".join(named)
    paths = [p for p in out.get("PYTHONPATH", "").split(os.pathsep) if p]
    if PACKAGE_ROOT not in paths:
        out["PYTHONPATH"] = os.pathsep.join([PACKAGE_ROOT, *paths])
    return out


def use_test_kinds() -> None:
    """Name this module in this process's ``$COTRAINCTL_PLUGINS``: child processes that inherit
    the environment (local workers, coordinators, the CLI) then find these kinds too."""
    os.environ[PLUGINS_ENV] = plugins_env()[PLUGINS_ENV]


class NoopParams(TaskParams):
    index: int = 0


class NoopTask(TaskKind):
    name = "noop"
    Params = NoopParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        return TaskResult({"index": params.index})  # type: ignore[attr-defined]


class StepsParams(TaskParams):
    """Count to ``steps``, sleeping ``step_s`` each, checkpointing the count in the workdir."""

    steps: int = 5
    step_s: float = 0.05
    fail_attempts: int = 0  # the first N attempts fail after one step
    cpus: int = 1
    gpus: int = 0
    tag: str = ""


class StepsTask(TaskKind):
    name = "steps"
    Params = StepsParams

    def resources(self, params: TaskParams) -> Resources:
        return Resources(cpus=params.cpus, gpus=params.gpus)  # type: ignore[attr-defined]

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        p: StepsParams = params  # type: ignore[assignment]
        return WorkEstimate(units=p.steps, group=(p.step_s,), prior_s=p.step_s)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        p: StepsParams = params  # type: ignore[assignment]
        counter = ctx.workdir / "count"
        done = int(counter.read_text()) if counter.exists() else 0
        executed = ctx.workdir / "executed_steps"
        # executed_steps lists the committed steps: a step is committed when its count is
        # written, so an attempt first drops lines past the count (a step whose count write
        # failed, e.g. on a full disk, is redone and listed once; two attempts running at once
        # still list their steps twice)
        if executed.exists():
            lines = executed.read_text().split()
            if len(lines) > done:
                executed.write_text("".join(f"{line}\n" for line in lines[:done]))
        with open(executed, "a") as log:
            while done < p.steps:
                time.sleep(p.step_s)
                done += 1
                log.write(f"{done}\n")
                log.flush()
                # write-then-rename: a kill -9 between the two leaves the old count, never a
                # torn (empty) file that the next attempt cannot parse
                atomic_write_text(counter, str(done))
                ctx.metric("value", done * 1.5, step=done)
                ctx.progress(done, p.steps)
                if ctx.attempt <= p.fail_attempts:
                    raise RuntimeError(f"planned failure on attempt {ctx.attempt}")
        inputs = {role: json.loads((a.path / "out.json").read_text())["total"]
                  for role, a in ctx.inputs.items() if (a.path / "out.json").exists()}
        total = p.steps + sum(inputs.values())
        out = {"total": total, "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES"),
               "tag": p.tag}
        (ctx.output_dir / "out.json").write_text(json.dumps(out))
        ctx.record("trials", key="0:0", data={"checkpoint": "0", "trial": 0, "success": True})
        return TaskResult(out)


class FencedStepsParams(TaskParams):
    steps: int = 20
    step_s: float = 0.05
    tag: str = ""


class FencedStepsTask(TaskKind):
    name = "fsteps"
    Params = FencedStepsParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        p: FencedStepsParams = params  # type: ignore[assignment]
        counter = ctx.workdir / "count"
        done = int(counter.read_text()) if counter.exists() else 0
        with open(ctx.workdir / "trace", "a") as trace:
            while done < p.steps:
                time.sleep(p.step_s)
                done += 1
                trace.write(f"{os.getpid()} {ctx.attempt} {done}\n")
                trace.flush()
                tmp = ctx.workdir / "count.tmp"
                tmp.write_text(str(done))
                os.replace(tmp, counter)
                ctx.progress(done, p.steps)
        total = p.steps + sum(json.loads((a.path / "out.json").read_text())["total"]
                              for a in ctx.inputs.values())
        (ctx.output_dir / "out.json").write_text(json.dumps({"total": total, "tag": p.tag}))
        return TaskResult({"total": total})


register(NoopTask)
register(StepsTask)
register(FencedStepsTask)
