"""The planar-pushing environment: ``reset(initial_condition) → obs``, ``step(action) → obs, info``.

Observations are the pusher pose and both camera images; the action is the next pusher x, y
at the control rate (10 Hz). The scenario picks the physics: ``quasi_static`` moves the slider
with the numpy limit-surface model and only writes poses into the Drake scene to render it;
``multibody`` advances a MultibodyPlant (SAP, hydroelastic with margin) with the pusher on PD
set-points interpolated within each control period. The diagram and its context are built once
per slider shape and reused for every episode.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cotrainctl.sim.geometry import OTHER_SHAPES, SliderShape, get_shape
from cotrainctl.sim.initial_conditions import InitialCondition
from cotrainctl.sim.quasi_static import QuasiStaticModel
from cotrainctl.sim.scenario import Scenario, load_scenario
from cotrainctl.sim.scene import CAMERA_NAMES, Scene, camera_transform, make_scene
from cotrainctl.sim.success import SuccessLimits, evaluate_success

COLOR_OBJECTS: tuple[str, ...] = ("table", "slider", "pusher", "background")
#: fixed unit directions u_i of the colour-mean shift, one per object
_MEAN_SHIFT_DIRECTIONS: dict[str, np.ndarray] = {
    name: vec / np.linalg.norm(vec)
    for name, vec in zip(COLOR_OBJECTS, np.random.default_rng(20250101).normal(size=(4, 3)),
                         strict=True)
}
#: below this height the slider has fallen off the table
_FALLEN_Z_M = -0.02


@dataclass(frozen=True)
class StepInfo:
    """What happened in one step."""

    slider_pose: np.ndarray
    pusher_xy: np.ndarray
    time_s: float
    success: bool
    done: bool
    failure_reason: str | None
    position_error_m: float
    angle_error_rad: float


class PushTEnv:
    """One planar-pushing environment.

    Args:
        scenario: a :class:`Scenario`, a preset name or a YAML path.
        image_size: side of the square camera images in pixels.
        render: render both cameras into every observation; when False the images are absent
            from the observation dict and nothing is rendered (fast rollouts, planning).
    """

    def __init__(self, scenario: Scenario | str | Path, image_size: int = 96,
                 render: bool = True) -> None:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if image_size < 8:
            raise ValueError(f"image_size must be >= 8 pixels, got {image_size}")
        self.scenario = scenario
        self.image_size = int(image_size)
        self.render = bool(render)
        self.limits = SuccessLimits.from_scenario(scenario)
        self.goal = np.asarray(scenario.goal, dtype=float)
        self.time_limit_s = float(scenario.task.time_limit_s)
        self.control_period_s = 1.0 / scenario.task.control_hz
        self._max_step_m = scenario.physics.max_pusher_speed_m_s * self.control_period_s
        self._multibody = scenario.physics.model == "multibody"
        self._scenes: dict[str, Scene] = {}
        self._scene: Scene | None = None
        self.shape: SliderShape = get_shape("T" if scenario.task.object == "mixed"
                                            else scenario.task.object)
        self.model = self._make_model(self.shape)
        self.slider_pose = np.zeros(3)
        self.pusher_xy = np.asarray(scenario.task.pusher_home, dtype=float)
        self.time_s = 0.0
        self.episode_colors: dict[str, np.ndarray] = {}

    # -- episode --------------------------------------------------------------------------------
    def reset(self, ic: InitialCondition, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode at ``ic``; per-episode visual randomization is drawn from ``seed``
        (derived from the initial condition when None, so a reset is reproducible)."""
        rng = np.random.default_rng(_ic_seed(ic) if seed is None else seed)
        self.shape = get_shape(self._shape_name(ic, rng))
        self.model = self._make_model(self.shape)
        self.slider_pose = np.asarray(ic.slider_pose, dtype=float).copy()
        self.pusher_xy = np.asarray(ic.pusher_xy, dtype=float).copy()
        self.time_s = 0.0
        if self.render or self._multibody:
            self._scene = self._scene_for(self.shape)
            self._scene.set_state(self.slider_pose, self.pusher_xy)
            if self._multibody:
                self._scene.context.SetTime(0.0)
                self._scene.command_pusher(self.pusher_xy, np.zeros(2))
                self._scene.simulator.Initialize()
            if self.render:
                self._randomize_visuals(rng)
        return self._observation()

    def step(self, action: np.ndarray, *, render: bool = True,
             ) -> tuple[dict[str, np.ndarray], StepInfo]:
        """Move the pusher toward ``action`` (next x, y) for one control period.

        ``render=False`` leaves the camera images out of this step's observation and skips
        drawing them (a rollout only looks at the last observations of an action chunk); the
        physics and everything else the step returns are the same.
        """
        action = np.asarray(action, dtype=float)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be a finite array of shape (2,), got {action!r}")
        move = action - self.pusher_xy
        length = float(np.hypot(*move))
        if length > self._max_step_m:
            move *= self._max_step_m / length
        target = self.pusher_xy + move
        fallen = False
        if self._multibody:
            fallen = self._advance_multibody(target)
        else:
            self.slider_pose = self.model.step(self.slider_pose, self.pusher_xy, target)
            self.pusher_xy = target
            if self.render and render:
                self._scene_for(self.shape).set_state(self.slider_pose, self.pusher_xy)
        self.time_s = round(self.time_s + self.control_period_s, 9)
        verdict = evaluate_success(self.slider_pose, self.pusher_xy, self.goal, self.time_s,
                                   self.limits)
        reason, done = verdict.failure_reason, verdict.done
        if fallen and not verdict.success:
            reason, done = "off_table", True
        info = StepInfo(slider_pose=self.slider_pose.copy(), pusher_xy=self.pusher_xy.copy(),
                        time_s=self.time_s, success=verdict.success, done=done,
                        failure_reason=reason, position_error_m=verdict.position_error_m,
                        angle_error_rad=verdict.angle_error_rad)
        return self._observation(render), info

    def render_states(self, slider_poses: np.ndarray, pusher_xys: np.ndarray, seed: int,
                      shape: str | None = None) -> dict[str, np.ndarray]:
        """Both cameras' images of a recorded episode's states, in this env's scenario.

        The per-episode visual randomization is the one ``reset(ic, seed=seed)`` draws, so
        re-rendering an episode with the seed its generation reset with gives the images that
        generating it in this scenario would have (the physics and the expert never see
        pixels). ``shape`` is the episode's slider (default: the scenario's object).

        Returns:
            camera name → (N, H, W, 3) uint8, one image per (slider pose, pusher xy).
        """
        if not self.render:
            raise ValueError("render_states needs an environment built with render=True")
        slider_poses = np.asarray(slider_poses, dtype=float)
        pusher_xys = np.asarray(pusher_xys, dtype=float)[:, :2]
        if len(slider_poses) != len(pusher_xys) or len(slider_poses) == 0:
            raise ValueError(f"need equally many (> 0) slider poses and pusher positions, got "
                             f"{len(slider_poses)} and {len(pusher_xys)}")
        name = shape or self.scenario.task.object
        if name == "mixed":
            raise ValueError("render_states of a 'mixed' scenario needs the episode's shape")
        self.shape = get_shape(name)
        self.model = self._make_model(self.shape)
        scene = self._scene = self._scene_for(self.shape)
        scene.set_state(slider_poses[0], pusher_xys[0])
        self._randomize_visuals(np.random.default_rng(seed))
        images: dict[str, list[np.ndarray]] = {name: [] for name in CAMERA_NAMES}
        for slider, pusher in zip(slider_poses, pusher_xys, strict=True):
            scene.set_state(slider, pusher)
            for camera in CAMERA_NAMES:
                images[camera].append(scene.render(camera))
        return {camera: np.stack(frames) for camera, frames in images.items()}

    def close(self) -> None:
        """Release the Drake diagrams."""
        self._scenes.clear()
        self._scene = None

    # -- internals ------------------------------------------------------------------------------
    def _shape_name(self, ic: InitialCondition, rng: np.random.Generator) -> str:
        if ic.shape is not None:
            return ic.shape
        if self.scenario.task.object == "mixed":
            return str(OTHER_SHAPES[int(rng.integers(len(OTHER_SHAPES)))])
        return self.scenario.task.object

    def _make_model(self, shape: SliderShape) -> QuasiStaticModel:
        physics = self.scenario.physics
        return QuasiStaticModel(shape=shape, pusher_radius=physics.pusher_radius_m,
                                mu_pusher=physics.friction_pusher_slider,
                                center_of_friction=(0.0, physics.com_y_offset_m))

    def _scene_for(self, shape: SliderShape) -> Scene:
        if shape.name not in self._scenes:
            self._scenes[shape.name] = make_scene(self.scenario, shape,
                                                  image_size=self.image_size,
                                                  render=self.render, dynamics=self._multibody)
        return self._scenes[shape.name]

    def _advance_multibody(self, target: np.ndarray) -> bool:
        scene = self._scene
        if scene is None:
            raise RuntimeError("step() called before reset()")
        substeps = max(1, int(round(self.control_period_s / self.scenario.physics.time_step_s)))
        start = self.pusher_xy.copy()
        velocity = (target - start) / self.control_period_s
        t0 = scene.context.get_time()
        for k in range(1, substeps + 1):
            scene.command_pusher(start + (target - start) * (k / substeps), velocity)
            scene.simulator.AdvanceTo(t0 + self.control_period_s * k / substeps)
        self.slider_pose = scene.slider_pose()
        self.pusher_xy = scene.pusher_xy()
        return scene.slider_height() < _FALLEN_Z_M

    def _observation(self, render: bool = True) -> dict[str, np.ndarray]:
        obs = {"state": np.array([self.pusher_xy[0], self.pusher_xy[1], 0.0]),
               "target": self.goal.copy(), "slider_state": self.slider_pose.copy()}
        if self.render and render and self._scene is not None:
            for name in CAMERA_NAMES:
                obs[name] = self._scene.render(name)
        return obs

    def _randomize_visuals(self, rng: np.random.Generator) -> None:
        scene = self._scene
        assert scene is not None  # reset() built it just before
        visual = self.scenario.visual
        base = {"table": visual.table_color, "slider": visual.slider_color,
                "pusher": visual.pusher_color, "background": visual.background_color}
        colors = {}
        for name in COLOR_OBJECTS:
            color = mean_shifted_color(base[name], visual.color_mean_shift, name)
            if visual.color_jitter > 0:
                color = color + rng.uniform(-visual.color_jitter, visual.color_jitter, 3)
            color = np.clip(color, 0.0, 1.0)
            if visual.color_randomization > 0:
                color = sample_color_in_ball(rng, color, visual.color_randomization)
            colors[name] = color
            scene.set_color(name, color)
        self.episode_colors = colors
        scene.set_camera_pose("overhead_camera", self._overhead_pose(rng))

    def _overhead_pose(self, rng: np.random.Generator):  # noqa: ANN202 (pydrake type)
        from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

        visual = self.scenario.visual
        X_WC = camera_transform(visual.overhead_camera)
        if visual.camera_jitter_m > 0 or visual.camera_jitter_deg > 0:
            offset = rng.uniform(-visual.camera_jitter_m, visual.camera_jitter_m, 3)
            angles = np.radians(rng.uniform(-visual.camera_jitter_deg, visual.camera_jitter_deg,
                                            3))
            X_WC = RigidTransform(RollPitchYaw(angles).ToRotationMatrix() @ X_WC.rotation(),
                                  X_WC.translation() + offset)
        if visual.camera_yaw_rad != 0.0:
            X_WF = RigidTransform([self.goal[0], self.goal[1], 0.0])
            rotate = RigidTransform(RotationMatrix.MakeZRotation(visual.camera_yaw_rad))
            X_WC = X_WF @ rotate @ X_WF.inverse() @ X_WC
        return X_WC


def mean_shifted_color(color: tuple[float, float, float] | np.ndarray, gamma: float,
                       name: str) -> np.ndarray:
    """The colour-mean shift c_i + γ·u_i of object ``name`` (unclipped; γ = 0 returns c_i).

    ``c_i`` is the scenario's own colour. The paper writes the shifted sim colour as the
    target colour plus the sim's offset o_i plus γ·u_i; the offset is already the sim preset's
    colour (its slider is 0.1 grey against the target's 0.15: o_slider = −0.05; the table and
    pusher have o_i = 0), so it is applied once, by the preset, and never again here. The shift
    is applied whatever γ is, so γ = 0 is exactly the unshifted scene.
    """
    return np.asarray(color, dtype=float) + float(gamma) * _MEAN_SHIFT_DIRECTIONS[name]


def sample_color_in_ball(rng: np.random.Generator, center: np.ndarray, radius: float,
                         ) -> np.ndarray:
    """A colour uniform in B_radius(center) ∩ [0, 1]³ (rejection sampling)."""
    if radius >= math.sqrt(3) - 1e-6:  # the recipes write √3 to 8 digits
        return rng.uniform(0.0, 1.0, 3)
    for _ in range(10_000):
        offset = rng.uniform(-radius, radius, 3)
        if np.linalg.norm(offset) <= radius:
            color = center + offset
            if np.all((color >= 0.0) & (color <= 1.0)):
                return color
    return np.clip(center, 0.0, 1.0)


def _ic_seed(ic: InitialCondition) -> int:
    values = np.round(np.array([*ic.slider_pose, *ic.pusher_xy]), 9)
    return zlib.crc32(values.tobytes())
