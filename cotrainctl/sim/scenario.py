"""Scenarios: the whole description of one planar-pushing environment, loaded from YAML.

A scenario is pure data (frozen pydantic models, ``extra="forbid"``). The presets ``sim`` and
``target`` in ``cotrainctl/sim/scenarios/`` carry the paper's sim2target gap; a preset file may
``extends:`` another and apply ``shifts:``. Shifts are named scenario parameters (see
:data:`SHIFTS`); :func:`apply_shifts` returns a new scenario and never mutates its input.

:data:`ENVIRONMENTS` is the one list of environment names (entry-point group
``cotrainctl.environments``): the preset files, plus entries that name a scenario YAML file (a
``Path`` or a path string) or a :class:`Scenario`. :data:`PHYSICS_MODELS` lists the physics
models a scenario may name.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cotrainctl.errors import UsageError
from cotrainctl.registry import Registry

SCENARIO_DIR = Path(__file__).parent / "scenarios"
#: the physics models (``physics.model``): Drake's quasi-static pushing model (sim) and a
#: MultibodyPlant with hydroelastic contact (target)
PHYSICS_MODELS: tuple[str, ...] = ("quasi_static", "multibody")
PhysicsModel = Literal[PHYSICS_MODELS]  # type: ignore[valid-type]

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Light(_Frozen):
    """A directional light shining from ``position`` (world frame) toward the goal."""

    color: Vec3 = (1.0, 1.0, 1.0)
    position: Vec3 = (0.0, 0.0, 1.0)
    intensity: float = 1.0


class CameraPlacement(_Frozen):
    """A pinhole camera looking from ``position`` at ``look_at``; up is +x of the table."""

    position: Vec3
    look_at: Vec3
    fov_y_deg: float = 45.0


class Visual(_Frozen):
    """Everything that changes pixels and nothing else."""

    lights: tuple[Light, ...] = (Light(),)
    shadows: bool = False
    shadow_map_size: int = 512
    table_color: Vec3 = (0.7, 0.7, 0.7)
    pusher_color: Vec3 = (1.0, 0.345, 0.1)
    slider_color: Vec3 = (0.1, 0.1, 0.1)
    background_color: Vec3 = (0.47, 0.39, 0.27)
    #: per-episode uniform offset of every colour channel, ± this much
    color_jitter: float = 0.0
    overhead_camera: CameraPlacement
    #: wrist camera, in the pusher's frame (moves with it)
    wrist_camera: CameraPlacement
    #: per-episode overhead camera offsets, ± metres and ± degrees
    camera_jitter_m: float = 0.0
    camera_jitter_deg: float = 0.0
    #: shift γ: colours move by γ·u_i along fixed unit vectors (from this scenario's colours)
    color_mean_shift: float = 0.0
    #: shift r: per-episode colours drawn uniformly from the ball B_r(c_i) ∩ [0, 1]³
    color_randomization: float = 0.0
    #: shift β: overhead camera rotated by β about the z axis of a frame at the goal
    camera_yaw_rad: float = 0.0


class Physics(_Frozen):
    """Everything that changes dynamics and nothing else."""

    model: PhysicsModel
    slider_mass_kg: float = 0.1
    friction_table_slider: float = 0.5
    friction_pusher_slider: float = 0.1
    #: shift: centre-of-mass offset along the slider's body y axis
    com_y_offset_m: float = 0.0
    pusher_radius_m: float = 0.015
    max_pusher_speed_m_s: float = 0.3
    # MultibodyPlant settings (target physics)
    time_step_s: float = 0.01
    hydroelastic_margin_m: float = 1e-3
    hydroelastic_modulus_pa: float = 1e6
    pusher_kp: float = 3000.0
    pusher_kd: float = 150.0


class Task(_Frozen):
    """The goal, the start, the limits: what success means."""

    goal: Vec3 = (0.587, -0.0355, 0.0)
    #: shift: goal moved along world y
    goal_y_offset_m: float = 0.0
    pusher_home: Vec2 = (0.587, 0.15)
    object: str = "T"
    control_hz: float = 10.0
    time_limit_s: float = 75.0
    position_tolerance_m: float = 0.015
    angle_tolerance_rad: float = math.radians(3.5)
    home_tolerance_m: float = 0.04
    table_center: Vec2 = (0.587, 0.0)
    table_size: Vec2 = (0.8, 1.0)
    ic_box_size: Vec2 = (0.35, 0.5)


class Scenario(_Frozen):
    """One environment: physics, visuals and task."""

    name: str
    physics: Physics
    visual: Visual
    task: Task = Field(default_factory=Task)
    #: shifts applied to reach this scenario (recorded for provenance)
    shifts: dict[str, float | str] = Field(default_factory=dict)

    @property
    def goal(self) -> Vec3:
        """The goal slider pose including the goal shift."""
        x, y, theta = self.task.goal
        return (x, y + self.task.goal_y_offset_m, theta)


#: shift name → (section, field, paper levels)
SHIFTS: dict[str, tuple[str, str, tuple[Any, ...]]] = {
    "color_mean": ("visual", "color_mean_shift", (0.0, 0.05, 0.2, 0.5)),
    "color_randomization": ("visual", "color_randomization", (0.025, 0.1, 0.5, math.sqrt(3))),
    "camera_yaw": ("visual", "camera_yaw_rad", (0.0, -math.pi / 16, -math.pi / 8, -math.pi / 4)),
    "com_y_offset": ("physics", "com_y_offset_m", (0.0, 0.03, -0.03, -0.06)),
    "goal_y_offset": ("task", "goal_y_offset_m", (0.0, -0.025, -0.05, -0.10)),
    "object": ("task", "object", ("square", "bar", "L", "plus", "U", "Z", "mixed")),
    # whole-section swaps: "no visual gap" is visual=target, "no physics gap" is physics=target
    "visual": ("visual", "", ("sim", "target")),
    "physics": ("physics", "", ("sim", "target")),
}


#: shifts that change appearance only (the visual section): no physics, initial condition or
#: expert decision depends on them, so data shifted only in these can be re-rendered
VISUAL_SHIFTS: frozenset[str] = frozenset(
    name for name, (section, _, _) in SHIFTS.items() if section == "visual")


def split_visual(shifts: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(appearance-only shifts, the rest) of a shift mapping: a dataset that differs from
    another only in the first part can be re-rendered from the other's states."""
    return ({k: v for k, v in shifts.items() if k in VISUAL_SHIFTS},
            {k: v for k, v in shifts.items() if k not in VISUAL_SHIFTS})


def _environment(entry: object) -> Path | Scenario:
    """An environment entry as loaded: a scenario, or the path of a scenario YAML file."""
    if isinstance(entry, Scenario):
        return entry
    if isinstance(entry, (str, Path)) and Path(entry).suffix in (".yaml", ".yml"):
        return Path(entry)
    raise TypeError(f"an environment entry must be a Scenario or the path of a .yaml file, "
                    f"got {entry!r}")


#: environment name → scenario (the shipped presets, then the entry points)
ENVIRONMENTS: Registry[Path | Scenario] = Registry(
    "environment", "cotrainctl.environments", adapt=_environment,
    builtins={p.stem: p for p in sorted(SCENARIO_DIR.glob("*.yaml"))})


def preset_names() -> list[str]:
    """Names of the environments (the shipped scenario presets and the registered ones)."""
    return ENVIRONMENTS.names()


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise UsageError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise UsageError(f"{path}: a scenario must be a mapping, got {type(raw).__name__}")
    return raw


def _resolve(name_or_path: str | Path) -> Path | Scenario:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or (path.exists() and str(name_or_path)
                                            not in ENVIRONMENTS):
        if not path.exists():
            raise UsageError(f"scenario file {path} does not exist")
        return path
    if str(name_or_path) not in ENVIRONMENTS:
        raise UsageError(f"unknown scenario {str(name_or_path)!r}; presets: "
                         f"{', '.join(preset_names())}, or a path to a .yaml file")
    entry = ENVIRONMENTS.get(str(name_or_path))
    if isinstance(entry, Path) and not entry.exists():
        raise UsageError(f"environment {str(name_or_path)!r}: scenario file {entry} does not "
                         "exist")
    return entry


def load_scenario(name_or_path: str | Path,
                  shifts: dict[str, float | str] | None = None) -> Scenario:
    """Load a preset by name (``sim``, ``target``, …) or a scenario YAML file, then apply shifts.

    Args:
        name_or_path: a preset name or a path to a YAML file.
        shifts: shift name → value (see :data:`SHIFTS`), applied after the file's own shifts.

    Raises:
        UsageError: unknown preset, unreadable file, invalid field or unknown shift.
    """
    path = _resolve(name_or_path)
    if isinstance(path, Scenario):
        return apply_shifts(path, shifts or {})
    raw = _read_yaml(path)
    base_name = raw.pop("extends", None)
    file_shifts = raw.pop("shifts", {}) or {}
    if base_name is not None:
        base = load_scenario(base_name).model_dump()
        raw = _deep_merge(base, raw)
        raw["shifts"] = {}
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as exc:
        problems = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']} (got {e.get('input')!r})"
                    for e in exc.errors()]
        raise UsageError(f"{path}: invalid scenario\n" + "\n".join(f"• {p}" for p in problems)
                         ) from None
    scenario = apply_shifts(scenario, file_shifts)
    return apply_shifts(scenario, shifts or {})


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def apply_shifts(scenario: Scenario, shifts: dict[str, float | str]) -> Scenario:
    """A copy of ``scenario`` with the named shifts applied.

    Raises:
        UsageError: a shift name that does not exist, or a value of the wrong type.
    """
    if not shifts:
        return scenario
    sections = {"visual": scenario.visual, "physics": scenario.physics, "task": scenario.task}
    # whole-section swaps first, then field shifts, so the result does not depend on the order
    # the mapping lists them in (task params reach a worker as sorted JSON)
    ordered = sorted(shifts.items(), key=lambda item: SHIFTS.get(item[0], ("", "x", ()))[1] != "")
    for name, value in ordered:
        if name not in SHIFTS:
            raise UsageError(f"shifts.{name}: unknown shift; known: {', '.join(SHIFTS)}")
        section, field, _ = SHIFTS[name]
        if field == "":
            if value not in ("sim", "target"):
                raise UsageError(f"shifts.{name}: must be 'sim' or 'target', got {value!r}")
            source = load_scenario(str(value))
            sections[section] = getattr(source, section)
            continue
        if name == "object":
            _check_object(value)
        elif not isinstance(value, (int, float)) or isinstance(value, bool):
            raise UsageError(f"shifts.{name}: must be a number, got {value!r}")
        sections[section] = sections[section].model_copy(update={field: value})
    merged_shifts = {**scenario.shifts, **shifts}
    return scenario.model_copy(update={**sections, "shifts": merged_shifts})


def canonical_shifts(env: str | Path, shifts: Mapping[str, float | int | str],
                     ) -> dict[str, float | str]:
    """The shifts of ``env`` that change its scenario: the one form every equal request takes.

    A shift that changes nothing (``color_mean: 0``, ``camera_yaw: 0.0``, ``object: T`` on a
    T scenario, ``visual: sim`` on ``sim``) is dropped, numbers become floats (``1`` and
    ``1.0`` are one level) and the names are sorted. So a zero-valued shift gives the scenario, the datasets and the
    tasks of no shift: the plan builder calls this on every scenario it names, and the ids of
    a dataset with ``{color_mean: 0.0}`` are those of the unshifted one.

    Raises:
        UsageError: an unknown scenario or shift, or a value of the wrong type.
    """
    if not shifts:
        return {}
    normal: dict[str, float | str] = {
        name: float(value) if isinstance(value, (int, float)) and not isinstance(value, bool)
        else value
        for name, value in shifts.items()
    }
    base = load_scenario(env)
    wanted = _content(apply_shifts(base, normal))
    kept = dict(sorted(normal.items()))
    for name in list(kept):
        trial = {k: v for k, v in kept.items() if k != name}
        if _content(apply_shifts(base, trial)) == wanted:
            kept = trial
    return kept


def _content(scenario: Scenario) -> Scenario:
    """The scenario without its provenance record of shifts (what physics and pixels see)."""
    return scenario.model_copy(update={"shifts": {}})


def _check_object(value: Any) -> None:
    from cotrainctl.sim.geometry import SHAPES

    if value != "mixed" and value not in SHAPES:
        raise UsageError(f"shifts.object: unknown slider {value!r}; known: "
                         f"{', '.join(SHAPES)}, or 'mixed' (one of the six non-T sliders per "
                         f"episode)")
