"""The known bounds of a scenario's low-dimensional fields: its table and the angle range.

Every pose an episode records lies on the scenario's table: the slider's centre (an episode
whose slider leaves the table ends as a failure, and only successful demos are kept), the goal,
and the pusher, which pushes the slider from beside it and starts and ends at home. Angles get
[−π, π]: the goal's and the initial slider's lie in it (the pusher's recorded angle is always 0);
the slider's angle is not wrapped as it turns and may pass ±π, but policies observe it as
(cos θ, sin θ) and normalize only its x, y. :func:`workspace_bounds` gives these bounds per
field, in the layout the environment records (``state`` = pusher x, y, 0; ``target`` = goal x,
y, θ; ``action`` = next pusher x, y; ``slider_state`` = slider x, y, θ), so that a normalizer
fixed by them is the same for every dataset of the scenario, whatever its size.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from cotrainctl.sim.scenario import Scenario

#: field → (per-dimension minimum, per-dimension maximum)
Bounds = dict[str, tuple[tuple[float, ...], tuple[float, ...]]]

#: the fields :func:`workspace_bounds` covers
WORKSPACE_FIELDS: tuple[str, ...] = ("state", "target", "action", "slider_state")
#: digits the bounds are rounded to (0.587 − 0.4 is 0.187, not 0.18699999999999994)
_DIGITS = 9


def workspace_bounds(scenario: Scenario) -> Bounds:
    """Per field, the minimum and maximum a scenario's episodes can record: the table's
    extent for positions and [−π, π] for angles."""
    (cx, cy), (width, depth) = scenario.task.table_center, scenario.task.table_size
    low = (round(cx - width / 2, _DIGITS), round(cy - depth / 2, _DIGITS))
    high = (round(cx + width / 2, _DIGITS), round(cy + depth / 2, _DIGITS))
    angle = round(math.pi, _DIGITS)
    pose = ((*low, -angle), (*high, angle))
    return {"state": pose, "target": pose, "action": (low, high), "slider_state": pose}


def union_bounds(parts: Iterable[Mapping[str, tuple[tuple[float, ...], tuple[float, ...]]]],
                 ) -> Bounds:
    """The smallest bounds containing every one of ``parts`` (fields they all have).

    Raises:
        ValueError: no parts, or parts whose fields have different dimensions.
    """
    parts = list(parts)
    if not parts:
        raise ValueError("union_bounds needs at least one set of bounds")
    fields = [key for key in parts[0] if all(key in part for part in parts)]
    merged: Bounds = {}
    for key in fields:
        lows = [part[key][0] for part in parts]
        highs = [part[key][1] for part in parts]
        if len({len(v) for v in (*lows, *highs)}) != 1:
            raise ValueError(f"union_bounds: field '{key}' has different dimensions")
        merged[key] = (tuple(min(v) for v in zip(*lows, strict=True)),
                       tuple(max(v) for v in zip(*highs, strict=True)))
    return merged
