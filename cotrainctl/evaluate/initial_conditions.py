"""Initial-condition sets for evaluation: a fixed seeded set per (env, seed), and named sets.

Every policy of a sweep that is evaluated in the same environment with the same seed faces the
same trials: trial ``i`` starts from element ``i`` of the set, in every process and on every
machine. The set's generator seed is derived from the environment name and the seed with
SHA-256 (not Python's salted ``hash``), and the set for n trials is a prefix of the set for more.

``real20`` is the named set of 20 real-world initial conditions (slider x, y, θ with the pusher
at home), the trials an operator runs for each real-world policy.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

from cotrainctl.sim.initial_conditions import (
    DEFAULT_HOME,
    InitialCondition,
    sample_initial_conditions,
)

#: slider poses (x, y, θ) of the real-world set, drawn once from the box around the goal
REAL_WORLD_SLIDER_POSES: tuple[tuple[float, float, float], ...] = (
    (0.592, 0.001, -2.566), (0.529, 0.078, -2.715), (0.518, 0.033, -0.559),
    (0.598, -0.131, -0.314), (0.613, -0.005, 1.144), (0.643, -0.175, -2.685),
    (0.572, -0.131, -2.248), (0.647, -0.022, 2.618), (0.561, -0.014, -1.620),
    (0.574, -0.066, -2.469), (0.591, 0.046, 1.852), (0.528, 0.064, -0.785),
    (0.553, -0.062, -1.954), (0.596, -0.118, 1.000), (0.590, -0.139, 2.067),
    (0.626, 0.045, 1.985), (0.631, -0.108, -1.464), (0.519, -0.123, 2.344),
    (0.658, 0.103, 0.778), (0.567, -0.136, -2.312),
)

NAMED_SETS: Mapping[str, tuple[tuple[float, float, float], ...]] = {
    "real20": REAL_WORLD_SLIDER_POSES,
}


def evaluation_seed(env: str, seed: int) -> int:
    """The generator seed of the evaluation set of ``env`` with ``seed`` (stable everywhere)."""
    digest = hashlib.sha256(f"cotrainctl-eval:{env}:{int(seed)}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def evaluation_initial_conditions(env: str, seed: int, n: int, *,
                                  shifts: Mapping[str, float | str] | None = None,
                                  ) -> list[InitialCondition]:
    """The first ``n`` initial conditions of the evaluation set of (``env``, ``seed``).

    Args:
        env: scenario preset name or path (``target``, ``sim``, …).
        seed: evaluation seed.
        n: number of trials.
        shifts: the scenario's shifts; a goal or object shift moves the box or changes the shape.

    Returns:
        ``n`` initial conditions; the same list in every process.
    """
    from cotrainctl.sim.scenario import load_scenario

    scenario = load_scenario(env, shifts=dict(shifts or {}))
    shape = scenario.task.object
    return sample_initial_conditions(evaluation_seed(scenario.name, seed), n,
                                     shape="T" if shape == "mixed" else shape,
                                     goal=scenario.goal)


def named_initial_conditions(name: str) -> list[InitialCondition]:
    """A named set of initial conditions (``real20``)."""
    if name not in NAMED_SETS:
        raise ValueError(f"unknown initial-condition set {name!r}; known sets: "
                         f"{', '.join(sorted(NAMED_SETS))}")
    return [InitialCondition(pose, DEFAULT_HOME) for pose in NAMED_SETS[name]]
