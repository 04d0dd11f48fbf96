"""A test-only task kind that fails the way its params say (for the retry classification).

Importing this module registers ``fails``; local workers get it from ``$COTRAINCTL_PLUGINS``
(the tests add this module there before the runner starts its workers).
"""

from __future__ import annotations

from typing import Literal

from cotrainctl.errors import DatasetError, PermanentTaskError, TaskError
from cotrainctl.tasks.base import TaskContext, TaskKind, TaskParams, TaskResult
from cotrainctl.tasks.registry import register

MODULE = "tests.runners.failing_kinds"


class FailsParams(TaskParams):
    #: how each attempt up to ``attempts`` fails; later attempts succeed
    how: Literal["permanent", "usage", "task", "missing_file", "transient", "io",
                 "io_wrapped"] = "transient"
    attempts: int = 99


class FailsTask(TaskKind):
    name = "fails"
    Params = FailsParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        p: FailsParams = params  # type: ignore[assignment]
        (ctx.workdir / f"ran.{ctx.attempt}").write_text("")
        if ctx.attempt <= p.attempts:
            if p.how == "permanent":
                raise PermanentTaskError("the recipe asks for something impossible",
                                         reason="bad configuration")
            if p.how == "usage":
                raise DatasetError("/data/demos.zarr: no such dataset")
            if p.how == "task":
                raise TaskError("input 'target' has no windows of 16 frames")
            if p.how == "missing_file":
                open("/nonexistent-cotrainctl-input/data.csv").close()
            if p.how == "io":
                raise OSError(5, "Input/output error")
            if p.how == "io_wrapped":
                try:
                    raise OSError(5, "Input/output error")
                except OSError:
                    raise TaskError("cannot read results.json") from None
            raise RuntimeError(f"planned failure on attempt {ctx.attempt}")
        (ctx.output_dir / "ok").write_text("")
        return TaskResult({"attempt": ctx.attempt})


register(FailsTask)
