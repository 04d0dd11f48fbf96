"""The ``planner`` expert: sampling-based push planning on the vectorized quasi-static model.

The paper's planner (GCS over contact modes with an SDP relaxation) needs MOSEK; this one needs
no commercial solver. It plans one push at a time, closed loop:

1. candidate pushes: every contact point on the slider's boundary (1 cm apart) × push
   directions around the inward normal, each a straight pusher path up to 12 cm long;
2. all candidates are rolled out at once on the quasi-static model (the very model of the
   ``sim`` scenario, so the prediction is exact there) and scored at every step by the
   normalised pose error to the goal plus the distance the pusher must travel to the push's
   approach point;
3. the best (candidate, length) whose approach is reachable is executed — the pusher travels
   on a shortest collision-free path of a visibility roadmap around the slider — and then the
   planner replans from the observed state.

When the slider is within tolerance of its goal (the goal plus the demos' final-pose noise) the
pusher returns home along a collision-free path. In the ``sim`` scenario this is a direct
shooting optimisation over contact location, direction and duration of each push; under other
physics (the "no physics gap" scenario) replanning absorbs the model mismatch.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cotrainctl.sim.quasi_static import QuasiStaticModel, to_body, wrap_angle

#: pose-error normalisation: 1 cm of position weighs as much as 3° of rotation
POSITION_SCALE_M = 0.01
ANGLE_SCALE_RAD = math.radians(3.0)


@dataclass(frozen=True)
class PlannerSettings:
    """Knobs of the push planner (the teleop operator model uses other values)."""

    push_step_m: float = 0.006
    fine_push_step_m: float = 0.003
    travel_step_m: float = 0.015
    max_push_m: float = 0.12
    contact_spacing_m: float = 0.01
    push_angles_rad: tuple[float, ...] = (-0.4, -0.2, 0.0, 0.2, 0.4)
    goal_position_tol_m: float = 0.0045
    goal_angle_tol_rad: float = math.radians(1.5)
    final_noise_m: float = 0.007
    final_noise_rad: float = math.radians(1.0)
    clearance_m: float = 0.004
    approach_m: float = 0.02
    retreat_m: float = 0.015
    #: cost units per metre of travel to the contact (1 unit = 1 cm of pose error)
    travel_weight: float = 5.0
    max_pushes: int = 80
    ring_nodes: int = 16


@dataclass(frozen=True)
class Push:
    """One planned push: travel waypoints, then the pushing path."""

    travel: np.ndarray  # (K, 2) polyline to the approach point
    push: np.ndarray  # (T, 2) pusher positions at the control rate while pushing
    step_m: float  # pusher displacement per control step while pushing
    predicted_cost: float


def pose_cost(poses: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Normalised pose error √((Δp/1 cm)² + (Δθ/3°)²) of (..., 3) poses."""
    dp = np.linalg.norm(poses[..., :2] - goal[:2], axis=-1) / POSITION_SCALE_M
    da = np.abs(wrap_angle(poses[..., 2] - goal[2])) / ANGLE_SCALE_RAD
    return np.sqrt(dp ** 2 + da ** 2)


def at_goal(pose: np.ndarray, goal: np.ndarray, settings: PlannerSettings) -> bool:
    """Whether ``pose`` is within the planner's own tolerance of ``goal``."""
    position = float(np.hypot(*(pose[:2] - goal[:2])))
    angle = float(abs(wrap_angle(pose[2] - goal[2])))
    return position <= settings.goal_position_tol_m and angle <= settings.goal_angle_tol_rad


def to_world(slider: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Body-frame points (..., 2) of one slider pose (3,) in the world frame."""
    cos, sin = math.cos(slider[2]), math.sin(slider[2])
    return points @ np.array([[cos, sin], [-sin, cos]]) + slider[:2]


def rotate(slider: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Body-frame vectors (..., 2) of one slider pose (3,) in the world frame (no offset)."""
    cos, sin = math.cos(slider[2]), math.sin(slider[2])
    return vectors @ np.array([[cos, sin], [-sin, cos]])


class Roadmap:
    """Collision-free pusher paths around one slider pose (a visibility graph on a ring)."""

    def __init__(self, model: QuasiStaticModel, slider: np.ndarray, clearance: float,
                 ring_nodes: int) -> None:
        self.model, self.slider, self.clearance = model, np.asarray(slider, float), clearance
        radius = model.shape.bounding_radius + model.pusher_radius + clearance + 0.01
        angles = np.linspace(0, 2 * np.pi, ring_nodes, endpoint=False)
        self.ring = self.slider[:2] + radius * np.stack([np.cos(angles), np.sin(angles)], 1)

    def gap(self, points: np.ndarray) -> np.ndarray:
        """Distance between the pusher surface and the slider for pusher centres (..., 2)."""
        body = to_body(np.broadcast_to(self.slider, (*points.shape[:-1], 3)), points)
        return self.model.shape.signed_distance(body)[0] - self.model.pusher_radius

    def visible(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Whether straight moves starts[i] → ends[i] keep clear of the slider."""
        t = np.linspace(0.0, 1.0, 24)[None, :, None]
        samples = starts[:, None] + t * (ends - starts)[:, None]
        gaps = self.gap(samples)
        allowed = np.minimum(np.minimum(gaps[:, :1], gaps[:, -1:]), self.clearance) - 1e-4
        return np.all(gaps >= allowed, axis=1)

    def path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Shortest polyline from ``start`` to ``goal`` (excluding start), or None."""
        nodes = np.concatenate([start[None], goal[None], self.ring])
        n = len(nodes)
        i, j = np.triu_indices(n, 1)
        ok = self.visible(nodes[i], nodes[j])
        adjacency: dict[int, list[tuple[int, float]]] = {k: [] for k in range(n)}
        for a, b in zip(i[ok], j[ok], strict=True):
            d = float(np.linalg.norm(nodes[a] - nodes[b]))
            adjacency[int(a)].append((int(b), d))
            adjacency[int(b)].append((int(a), d))
        best = {0: 0.0}
        parent: dict[int, int] = {}
        heap = [(0.0, 0)]
        while heap:
            dist, node = heapq.heappop(heap)
            if node == 1:
                break
            if dist > best.get(node, math.inf):
                continue
            for other, length in adjacency[node]:
                if dist + length < best.get(other, math.inf):
                    best[other] = dist + length
                    parent[other] = node
                    heapq.heappush(heap, (dist + length, other))
        if 1 not in best:
            return None
        chain = [1]
        while chain[-1] != 0:
            chain.append(parent[chain[-1]])
        return nodes[chain[::-1][1:]]


def resample(start: np.ndarray, waypoints: np.ndarray, step: float) -> np.ndarray:
    """Positions every ``step`` metres along a polyline (the last one exactly at its end)."""
    points = np.concatenate([start[None], waypoints])
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = float(seg.sum())
    if total < 1e-9:
        return waypoints[-1:].copy()
    n = max(1, int(math.ceil(total / step)))
    s = np.linspace(total / n, total, n)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    out = np.empty((n, 2))
    for k in range(2):
        out[:, k] = np.interp(s, cum, points[:, k])
    return out


def noisy_goal(goal: np.ndarray, rng: np.random.Generator, noise_m: float, noise_rad: float,
               ) -> np.ndarray:
    """An expert's own idea of the goal: the goal pose plus uniform noise of ±``noise_m`` in
    x, y and ±``noise_rad`` in θ (demos then end near, not exactly at, the goal)."""
    noise = np.concatenate([rng.uniform(-noise_m, noise_m, 2),
                            rng.uniform(-noise_rad, noise_rad, 1)])
    return np.asarray(goal, float) + noise


def stroke_waypoints(pusher: np.ndarray, travel: np.ndarray, push: np.ndarray, push_step: float,
                     travel_step: float, retreat_m: float) -> list[np.ndarray]:
    """The pusher's commanded points of one stroke: travel to the contact (``travel_step``
    apart), the push (``push_step`` apart), then a retreat of ``retreat_m`` back along it."""
    points = [*resample(pusher, travel, travel_step), *resample(travel[-1], push, push_step)]
    direction = push[-1] - push[0]
    direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
    retreat = push[-1] - direction * retreat_m
    return points + list(resample(push[-1], retreat[None], travel_step))


def home_waypoints(model: QuasiStaticModel, slider: np.ndarray, pusher: np.ndarray,
                   home: np.ndarray, clearance_m: float, ring_nodes: int, travel_step: float,
                   ) -> list[np.ndarray] | None:
    """The pusher's commanded points back home around the slider, or None without a path."""
    path = Roadmap(model, slider, clearance_m, ring_nodes).path(pusher, home)
    return None if path is None else list(resample(pusher, path, travel_step))


def candidate_pushes(model: QuasiStaticModel, slider: np.ndarray, settings: PlannerSettings,
                     step: float) -> tuple[np.ndarray, np.ndarray]:
    """Pusher paths (B, T, 2) of every candidate push, and their approach points (B, 2)."""
    points, normals = model.shape.boundary_samples(settings.contact_spacing_m)
    angles = np.asarray(settings.push_angles_rad)
    inward = -normals
    cos, sin = np.cos(angles), np.sin(angles)
    # rotate the inward normal by each angle (body frame), then to the world frame
    dirs = np.stack([inward[:, None, 0] * cos - inward[:, None, 1] * sin,
                     inward[:, None, 0] * sin + inward[:, None, 1] * cos], -1).reshape(-1, 2)
    contact = np.repeat(points, len(angles), axis=0)
    normal = np.repeat(normals, len(angles), axis=0)
    start_body = contact + normal * (model.pusher_radius + 0.002)
    start = to_world(slider, start_body)
    direction = rotate(slider, dirs)
    n_steps = int(math.ceil(settings.max_push_m / step))
    offsets = np.arange(n_steps + 1)[None, :, None] * step
    paths = start[:, None] + offsets * direction[:, None]
    approach = start - direction * settings.approach_m
    return paths, approach


def plan_push(model: QuasiStaticModel, slider: np.ndarray, pusher: np.ndarray,
              goal: np.ndarray, settings: PlannerSettings,
              ) -> Push | None:
    """The best next push from the current state, or None if no push improves the pose."""
    slider = np.asarray(slider, float)
    now = float(pose_cost(slider, goal))
    step = settings.fine_push_step_m if now < 3.0 else settings.push_step_m
    paths, approach = candidate_pushes(model, slider, settings, step)
    roadmap = Roadmap(model, slider, settings.clearance_m, settings.ring_nodes)
    clear = roadmap.gap(approach) >= settings.clearance_m
    paths, approach = paths[clear], approach[clear]
    if len(paths) == 0:
        return None
    poses = model.rollout(np.tile(slider, (len(paths), 1)), paths)
    costs = pose_cost(poses, goal)  # (B, T)
    straight = np.linalg.norm(approach - pusher, axis=1)
    score = costs + settings.travel_weight * straight[:, None]
    score[:, :2] = np.inf  # a push must at least close the gap and touch
    order = np.argsort(score.ravel())
    tried: set[int] = set()
    for flat in order[:80]:
        b, t = divmod(int(flat), score.shape[1])
        if b in tried or costs[b, t] >= now - 0.02:
            continue
        tried.add(b)
        travel = roadmap.path(np.asarray(pusher, float), approach[b])
        if travel is not None:
            return Push(travel=travel, push=paths[b, : t + 1], step_m=step,
                        predicted_cost=float(costs[b, t]))
    return None


class WaypointSettings(Protocol):
    """What :class:`WaypointExpert` reads of an expert's settings."""

    @property
    def final_noise_m(self) -> float: ...
    @property
    def final_noise_rad(self) -> float: ...
    @property
    def clearance_m(self) -> float: ...
    @property
    def ring_nodes(self) -> int: ...
    @property
    def travel_step_m(self) -> float: ...


class WaypointExpert:
    """What the planner and the operator model share: a queue of pusher waypoints towards the
    episode's noisy goal, the count of pushes, and the way home around the slider."""

    settings: WaypointSettings

    def __init__(self) -> None:
        self._queue: deque[np.ndarray] = deque()
        self._going_home = False
        self._gave_up = False
        self.pushes = 0

    @property
    def gave_up(self) -> bool:
        """True when the expert stopped without reaching its goal."""
        return self._gave_up

    def reset(self, model: QuasiStaticModel, goal: np.ndarray, home: np.ndarray,
              rng: np.random.Generator) -> None:
        """Start an episode: draw the final-pose noise (the expert's own idea of the goal),
        clear the plan."""
        s = self.settings
        self.model = model
        self.goal = noisy_goal(goal, rng, s.final_noise_m, s.final_noise_rad)
        self.home = np.asarray(home, float)
        self.rng = rng
        self._queue.clear()
        self._going_home = False
        self._gave_up = False
        self.pushes = 0

    def _go_home(self, slider: np.ndarray, pusher: np.ndarray) -> None:
        s = self.settings
        points = home_waypoints(self.model, slider, pusher, self.home, s.clearance_m,
                                s.ring_nodes, s.travel_step_m)
        if points is None:
            self._gave_up = True
            return
        self._going_home = True
        self._queue.extend(points)


class PlannerExpert(WaypointExpert):
    """Closed-loop push planner; call :meth:`reset` per episode, then :meth:`act` per step.

    ``act`` returns the next pusher position, or None when the episode is finished (slider at
    its noisy goal and the pusher back home) or the planner gave up.
    """

    name = "planner"

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        self.settings: PlannerSettings = settings or PlannerSettings()
        super().__init__()

    @property
    def idle(self) -> bool:
        """True between plans: the next ``act`` plans a new push (or the way home)."""
        return not self._queue

    @property
    def going_home(self) -> bool:
        return self._going_home

    def act(self, slider: np.ndarray, pusher: np.ndarray) -> np.ndarray | None:
        """The next pusher position (x, y) given the current state."""
        if not self._queue:
            self._replan(np.asarray(slider, float), np.asarray(pusher, float))
        if not self._queue:
            return None
        return self._queue.popleft()

    def _replan(self, slider: np.ndarray, pusher: np.ndarray) -> None:
        s = self.settings
        if self._going_home or self._gave_up:
            return
        if at_goal(slider, self.goal, s) or self.pushes >= s.max_pushes:
            self._gave_up = not at_goal(slider, self.goal, s)
            if self._gave_up:
                return
            self._go_home(slider, pusher)
            return
        push = plan_push(self.model, slider, pusher, self.goal, s)
        if push is None:
            self._gave_up = True
            return
        self.pushes += 1
        self._queue.extend(stroke_waypoints(pusher, push.travel, push.push, push.step_m,
                                            s.travel_step_m, s.retreat_m))
