"""Environment factories: picklable recipes for building an environment in a worker process."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class SimEnvFactory:
    """Builds a :class:`cotrainctl.sim.env.PushTEnv` for a scenario preset with shifts.

    ``time_limit_s`` replaces the scenario's time limit, so that the environment's own success
    checker judges timeouts and near misses at the evaluation's limit.
    """

    env: str = "target"
    shifts: Mapping[str, float | str] = field(default_factory=dict)
    image_size: int = 96
    time_limit_s: float | None = None
    render: bool = True

    def scenario(self) -> Any:
        """The scenario this factory builds, with shifts and time limit applied."""
        from cotrainctl.sim.scenario import load_scenario

        scenario = load_scenario(self.env, shifts=dict(self.shifts))
        if self.time_limit_s is not None:
            if self.time_limit_s <= 0:
                raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s}")
            task = scenario.task.model_copy(update={"time_limit_s": float(self.time_limit_s)})
            scenario = scenario.model_copy(update={"task": task})
        return scenario

    def __call__(self) -> Any:
        from cotrainctl.sim.env import PushTEnv

        return PushTEnv(self.scenario(), image_size=self.image_size, render=self.render)
