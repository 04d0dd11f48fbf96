"""Seeded initial conditions: slider pose uniform in a box around the goal, pusher at home.

The slider's x, y are uniform in a 0.35 m (x) × 0.5 m (y) box centred on the goal and θ uniform
in (−π, π); samples where the slider leaves the box or overlaps the pusher are rejected. The
same seed gives the same list in every process (numpy's PCG64 through ``default_rng``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cotrainctl.sim.geometry import get_shape

DEFAULT_GOAL: tuple[float, float, float] = (0.587, -0.0355, 0.0)
DEFAULT_HOME: tuple[float, float] = (0.587, 0.15)
DEFAULT_BOX: tuple[float, float] = (0.35, 0.5)
PUSHER_RADIUS_M = 0.015
#: clearance kept between the pusher and the slider at the start
START_CLEARANCE_M = 0.01


@dataclass(frozen=True)
class InitialCondition:
    """Where a trial starts.

    Attributes:
        slider_pose: (3,) slider x, y, θ.
        pusher_xy: (2,) pusher centre.
        shape: slider shape name, or None for the scenario's own slider.
    """

    slider_pose: tuple[float, float, float]
    pusher_xy: tuple[float, float]
    shape: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "slider_pose", tuple(float(v) for v in self.slider_pose))
        object.__setattr__(self, "pusher_xy", tuple(float(v) for v in self.pusher_xy))
        if len(self.slider_pose) != 3 or len(self.pusher_xy) != 2:
            raise ValueError(f"InitialCondition needs slider_pose (3,) and pusher_xy (2,), got "
                             f"{self.slider_pose} and {self.pusher_xy}")


def sample_initial_condition(rng: np.random.Generator, *, shape: str = "T",
                             goal: tuple[float, float, float] = DEFAULT_GOAL,
                             home: tuple[float, float] = DEFAULT_HOME,
                             box: tuple[float, float] = DEFAULT_BOX) -> InitialCondition:
    """One initial condition drawn from ``rng`` (rejection sampling)."""
    footprint = get_shape(shape)
    corners = footprint.corners()
    half = np.asarray(box) / 2
    center = np.asarray(goal[:2])
    for _ in range(10_000):
        x, y = center + rng.uniform(-half, half)
        theta = rng.uniform(-np.pi, np.pi)
        cos, sin = np.cos(theta), np.sin(theta)
        world = corners @ np.array([[cos, sin], [-sin, cos]]) + [x, y]
        if np.any(np.abs(world - center) > half):
            continue
        rel = np.asarray(home) - [x, y]
        local = np.array([cos * rel[0] + sin * rel[1], -sin * rel[0] + cos * rel[1]])
        if footprint.signed_distance(local)[0] < PUSHER_RADIUS_M + START_CLEARANCE_M:
            continue
        return InitialCondition((x, y, theta), home, None if shape == "T" else shape)
    raise ValueError(f"could not sample an initial condition for shape {shape!r} in box {box}")


def sample_initial_conditions(seed: int, n: int, *, shape: str = "T",
                              goal: tuple[float, float, float] = DEFAULT_GOAL,
                              ) -> list[InitialCondition]:
    """``n`` initial conditions from the seeded generator ``default_rng(seed)``.

    The list for (seed, n) is a prefix of the list for (seed, m > n).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    rng = np.random.default_rng(seed)
    return [sample_initial_condition(rng, shape=shape, goal=goal) for _ in range(n)]
