"""Cost forecasts: what a plan still needs, in CPU- and GPU-hours and wall time on a runner.

Each task kind says how much work a task is (:meth:`TaskKind.estimate`: units such as training
steps, trials × checkpoints or demonstrations, grouped by what changes the speed: preset,
observations, device, …). The seconds per unit are fitted from the store's finished tasks of
the same kind and group (the median of their rates); a group the store has not seen uses the
kind's prior. Tasks the store already holds as succeeded cost nothing. The wall time is a list
schedule of the remaining tasks over the runner's slots, inputs first, in plan order — what
the coordinator does — so it includes waiting on dependencies.
"""

from __future__ import annotations

import heapq
import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from cotrainctl.plan.builder import Plan
from cotrainctl.runners.profile import resources_for
from cotrainctl.tasks.base import Resources, WorkEstimate
from cotrainctl.tasks.registry import get_kind


@dataclass(frozen=True)
class Rate:
    """Seconds per unit of one (kind, group), and where the figure comes from."""

    seconds_per_unit: float
    measured: int = 0  # finished tasks it was fitted on (0: the kind's prior)


@dataclass(frozen=True)
class TaskCost:
    task_id: str
    kind: str
    seconds: float
    resources: Resources
    measured: int
    inputs: tuple[str, ...]


@dataclass
class KindCost:
    """One row of the forecast: the remaining tasks of one kind."""

    kind: str
    remaining: int = 0
    done: int = 0
    seconds: list[float] = field(default_factory=list)
    cpu_hours: float = 0.0
    gpu_hours: float = 0.0
    measured: int = 0  # remaining tasks whose rate was measured in the store

    @property
    def median_s(self) -> float:
        return statistics.median(self.seconds) if self.seconds else 0.0


@dataclass
class Forecast:
    rows: list[KindCost]
    capacity: Resources
    wall_s: float

    @property
    def cpu_hours(self) -> float:
        return sum(row.cpu_hours for row in self.rows)

    @property
    def gpu_hours(self) -> float:
        return sum(row.gpu_hours for row in self.rows)

    @property
    def remaining(self) -> int:
        return sum(row.remaining for row in self.rows)


def _estimate(kind: str, params: Mapping[str, Any], inputs: Mapping[str, Mapping[str, Any]],
              ) -> WorkEstimate:
    task_kind = get_kind(kind)
    return task_kind.estimate(task_kind.Params.model_validate(dict(params)), inputs)


def fit_rates(timings: Iterable[Any]) -> dict[tuple[str, tuple[Any, ...]], Rate]:
    """(kind, group) → the median seconds per unit of the finished tasks in ``timings``
    (objects with ``kind``, ``params``, ``inputs`` and ``seconds``, e.g.
    :class:`cotrainctl.store.timings.Timing`). Tasks of kinds no longer known are skipped."""
    samples: dict[tuple[str, tuple[Any, ...]], list[float]] = {}
    for timing in timings:
        try:
            estimate = _estimate(timing.kind, timing.params, timing.inputs)
        except Exception:  # an unknown kind or params an older version wrote: not comparable
            continue
        if estimate.units > 0 and timing.seconds > 0:
            samples.setdefault((timing.kind, estimate.group), []).append(
                timing.seconds / estimate.units)
    return {key: Rate(statistics.median(values), len(values)) for key, values in samples.items()}


def task_costs(plan: Plan, done: set[str], rates: Mapping[tuple[str, tuple[Any, ...]], Rate],
               overrides: Mapping[str, dict[str, Any]] | None = None) -> list[TaskCost]:
    """The remaining tasks of ``plan`` (not in ``done``), each with its forecast seconds and
    the resources it will ask for (with the runner profile's per-kind overrides)."""
    costs = []
    per_kind = dict(overrides or {})
    for spec in plan.tasks.values():
        if spec.id in done:
            continue
        inputs = {role: plan.tasks[input_id].params for role, input_id in spec.inputs.items()
                  if input_id in plan.tasks}
        task_kind = get_kind(spec.kind)
        params = task_kind.Params.model_validate(dict(spec.params))  # once: estimate, resources
        estimate = task_kind.estimate(params, inputs)
        rate = rates.get((spec.kind, estimate.group), Rate(estimate.prior_s))
        wanted = resources_for(spec.kind, task_kind.resources(params), per_kind)
        costs.append(TaskCost(spec.id, spec.kind, estimate.units * rate.seconds_per_unit,
                              wanted, rate.measured,
                              tuple(i for i in spec.inputs.values() if i not in done)))
    return costs


def schedule_wall_seconds(costs: list[TaskCost], capacity: Resources) -> float:
    """Wall time of a list schedule: whenever slots are free, start the first task (in the
    given order) whose inputs have finished and whose cpus/gpus fit; a task larger than the
    machine runs alone, as the coordinator does.

    Near-linear in tasks: a task joins a ready queue when its last input in ``costs``
    finishes (a count per task, not a rescan), and the ready tasks are kept per clamped
    (cpus, gpus) size, each size a heap of plan positions. The first ready task that fits is
    then the smallest head among the sizes that fit: O(sizes · log n) per start, where a
    plan has a handful of sizes. Task finishing at the same time are taken one at a time,
    each followed by the starts it allows, as before.
    """
    by_id = {cost.task_id: cost for cost in costs}
    sizes = [(min(c.resources.cpus, capacity.cpus), min(c.resources.gpus, capacity.gpus))
             for c in costs]
    users: dict[str, list[int]] = {}  # task id → positions of the tasks waiting on it
    pending = [0] * len(costs)  # inputs in ``costs`` not finished yet, per task
    ready: dict[tuple[int, int], list[int]] = {}  # (cpus, gpus) → heap of ready positions
    for index, cost in enumerate(costs):
        waits = {i for i in cost.inputs if i in by_id}
        pending[index] = len(waits)
        for input_id in waits:
            users.setdefault(input_id, []).append(index)
        if not waits:
            ready.setdefault(sizes[index], []).append(index)  # increasing: already a heap
    running: list[tuple[float, str, int]] = []  # (end time, task id, position)
    now, free_cpus, free_gpus = 0.0, capacity.cpus, capacity.gpus
    while True:
        while True:  # start the first ready task that fits, until none does
            best: tuple[int, int] | None = None
            for size, queue in ready.items():
                if queue and size[0] <= free_cpus and size[1] <= free_gpus and (
                        best is None or queue[0] < ready[best][0]):
                    best = size
            if best is None:
                break
            index = heapq.heappop(ready[best])
            free_cpus, free_gpus = free_cpus - best[0], free_gpus - best[1]
            heapq.heappush(running, (now + costs[index].seconds, costs[index].task_id, index))
        if not running:  # all done, or nothing can start: tasks whose inputs never finish
            break
        now, task_id, index = heapq.heappop(running)
        cpus, gpus = sizes[index]
        free_cpus += cpus
        free_gpus += gpus
        for user in users.pop(task_id, ()):
            pending[user] -= 1
            if pending[user] == 0:
                heapq.heappush(ready.setdefault(sizes[user], []), user)
    return now


def forecast(plan: Plan, done: set[str], rates: Mapping[tuple[str, tuple[Any, ...]], Rate],
             capacity: Resources, overrides: Mapping[str, dict[str, Any]] | None = None,
             ) -> Forecast:
    """What ``plan`` still costs on a runner with ``capacity`` (see the module docstring)."""
    costs = task_costs(plan, done, rates, overrides)
    rows: dict[str, KindCost] = {}
    for spec in plan.tasks.values():
        rows.setdefault(spec.kind, KindCost(spec.kind))
        if spec.id in done:
            rows[spec.kind].done += 1
    for cost in costs:
        row = rows[cost.kind]
        row.remaining += 1
        row.seconds.append(cost.seconds)
        row.cpu_hours += cost.seconds * cost.resources.cpus / 3600
        row.gpu_hours += cost.seconds * cost.resources.gpus / 3600
        row.measured += int(cost.measured > 0)
    return Forecast(list(rows.values()), capacity, schedule_wall_seconds(costs, capacity))
