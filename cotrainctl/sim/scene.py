"""The pydrake planar-pushing scene: table, slider, cylindrical pusher, two cameras.

One function, :func:`make_scene`, builds the diagram once; the environment reuses it (and its
context) for every reset and step. The same diagram serves both physics models: the target
physics advances it with a :class:`~pydrake.systems.analysis.Simulator` (MultibodyPlant, SAP,
hydroelastic contact with margin); the quasi-static physics only writes poses into the plant's
context and renders (the plan replayed kinematically).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cotrainctl.sim.geometry import SliderShape
from cotrainctl.sim.scenario import CameraPlacement, Scenario

PUSHER_LENGTH_M = 0.05
PUSHER_CLEARANCE_M = 0.003
PUSHER_MASS_KG = 1.0
TABLE_THICKNESS_M = 0.05
CAMERA_NAMES: tuple[str, ...] = ("overhead_camera", "wrist_camera")


@dataclass
class Scene:
    """Handles into one built diagram (owned by the environment that built it)."""

    diagram: Any
    context: Any
    plant: Any
    plant_context: Any
    scene_graph: Any
    slider_body: Any
    pusher_x: Any
    pusher_y: Any
    pusher_instance: Any
    simulator: Any = None
    sensors: dict[str, Any] = field(default_factory=dict)
    #: object name (table, slider, pusher, background) → geometry ids with a perception role
    geometry_ids: dict[str, list[Any]] = field(default_factory=dict)

    def set_state(self, slider_pose: np.ndarray, pusher_xy: np.ndarray) -> None:
        """Place slider and pusher (zero velocities)."""
        from pydrake.math import RigidTransform, RollPitchYaw

        x, y, theta = (float(v) for v in slider_pose)
        pose = RigidTransform(RollPitchYaw(0, 0, theta), [x, y, 0.0])
        self.plant.SetFreeBodyPose(self.plant_context, self.slider_body, pose)
        self.plant.SetFreeBodySpatialVelocity(self.plant_context, self.slider_body,
                                              _zero_velocity())
        self.set_pusher(pusher_xy)

    def set_pusher(self, pusher_xy: np.ndarray, velocity: np.ndarray | None = None) -> None:
        self.pusher_x.set_translation(self.plant_context, float(pusher_xy[0]))
        self.pusher_y.set_translation(self.plant_context, float(pusher_xy[1]))
        vel = np.zeros(2) if velocity is None else velocity
        self.pusher_x.set_translation_rate(self.plant_context, float(vel[0]))
        self.pusher_y.set_translation_rate(self.plant_context, float(vel[1]))

    def slider_pose(self) -> np.ndarray:
        """Planar slider pose (x, y, θ) read from the plant."""
        from pydrake.math import RollPitchYaw

        pose = self.plant.EvalBodyPoseInWorld(self.plant_context, self.slider_body)
        yaw = RollPitchYaw(pose.rotation()).yaw_angle()
        return np.array([pose.translation()[0], pose.translation()[1], yaw])

    def slider_height(self) -> float:
        pose = self.plant.EvalBodyPoseInWorld(self.plant_context, self.slider_body)
        return float(pose.translation()[2])

    def pusher_xy(self) -> np.ndarray:
        return np.array([self.pusher_x.get_translation(self.plant_context),
                         self.pusher_y.get_translation(self.plant_context)])

    def command_pusher(self, target_xy: np.ndarray, velocity_xy: np.ndarray) -> None:
        """Set the PD set-point of the pusher actuators."""
        desired = np.concatenate([target_xy, velocity_xy])
        self.plant.get_desired_state_input_port(self.pusher_instance).FixValue(
            self.plant_context, desired)

    def render(self, name: str) -> np.ndarray:
        """The RGB image (H, W, 3) uint8 of one camera for the current state."""
        sensor = self.sensors[name]
        sensor_context = sensor.GetMyContextFromRoot(self.context)
        image = sensor.color_image_output_port().Eval(sensor_context)
        return np.array(image.data[:, :, :3], copy=True)

    def set_camera_pose(self, name: str, X_PB: Any) -> None:
        sensor = self.sensors[name]
        sensor.SetX_PB(sensor.GetMyMutableContextFromRoot(self.context), X_PB)

    def set_color(self, name: str, rgb: np.ndarray) -> None:
        """Replace the perception colour of one object (table, slider, pusher, background)."""
        from pydrake.geometry import PerceptionProperties, Role

        sg_context = self.scene_graph.GetMyMutableContextFromRoot(self.context)
        inspector = self.scene_graph.model_inspector()
        for gid in self.geometry_ids[name]:
            old = inspector.GetPerceptionProperties(gid)
            props = PerceptionProperties(old)
            props.UpdateProperty("phong", "diffuse", _rgba(rgb))
            # kReplace is not supported for perception: remove the role, then assign anew
            source = self.plant.get_source_id()
            self.scene_graph.RemoveRole(sg_context, source, gid, Role.kPerception)
            self.scene_graph.AssignRole(sg_context, source, gid, props)


def _zero_velocity() -> Any:
    from pydrake.multibody.math import SpatialVelocity

    return SpatialVelocity(w=np.zeros(3), v=np.zeros(3))


def _rgba(rgb: Any, alpha: float = 1.0) -> Any:
    from pydrake.geometry import Rgba

    r, g, b = (float(np.clip(v, 0.0, 1.0)) for v in rgb)
    return Rgba(r, g, b, alpha)


def _rgba_vec(rgb: Any) -> np.ndarray:
    return np.array([*np.clip(np.asarray(rgb, dtype=float), 0.0, 1.0), 1.0])


def camera_transform(placement: CameraPlacement, offset_z: float = 0.0) -> Any:
    """Camera pose (Drake's camera frame: z forward, y down) from position and look-at.

    Image "up" is world +y (the T's bar at the top), unless the camera looks along y.
    """
    from pydrake.math import RigidTransform, RotationMatrix

    position = np.asarray(placement.position, dtype=float) - [0, 0, offset_z]
    target = np.asarray(placement.look_at, dtype=float) - [0, 0, offset_z]
    forward = target - position
    forward /= np.linalg.norm(forward)
    up_hint = np.array([0.0, 1.0, 0.0])
    if abs(forward @ up_hint) > 0.99:
        up_hint = np.array([1.0, 0.0, 0.0])
    down = -(up_hint - (up_hint @ forward) * forward)
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    R = np.column_stack([right, down, forward])
    return RigidTransform(RotationMatrix(R), position)


def make_scene(scenario: Scenario, shape: SliderShape, *, image_size: int, render: bool,
               dynamics: bool) -> Scene:
    """Build the diagram for ``scenario`` with ``shape`` as the slider.

    Args:
        scenario: physics, visuals and task (table size) to build.
        shape: the slider footprint.
        image_size: square image side in pixels.
        render: add the VTK renderer and both cameras.
        dynamics: build for simulation (contact, PD-driven pusher, a Simulator); otherwise the
            plant is only a pose container for rendering.
    """
    from pydrake.geometry import (
        AddCompliantHydroelasticProperties,
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        Box,
        Cylinder,
        ProximityProperties,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import (
        AddMultibodyPlant,
        CoulombFriction,
        MultibodyPlantConfig,
    )
    from pydrake.multibody.tree import PdControllerGains, PrismaticJoint
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    physics, visual, task = scenario.physics, scenario.visual, scenario.task
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=physics.time_step_s,
                                  discrete_contact_approximation="sap",
                                  contact_model="hydroelastic_with_fallback")
    plant, scene_graph = AddMultibodyPlant(config, builder)
    geometry_ids: dict[str, list[Any]] = {"table": [], "slider": [], "pusher": [],
                                          "background": []}

    def proximity(mu: float, compliant: bool, hint: float = 0.01) -> ProximityProperties:
        props = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(mu, mu), properties=props)
        if compliant:
            AddCompliantHydroelasticProperties(hint, physics.hydroelastic_modulus_pa, props)
        else:
            AddRigidHydroelasticProperties(hint, props)
        props.AddProperty("hydroelastic", "margin", physics.hydroelastic_margin_m)
        return props

    world = plant.world_body()
    table_pose = RigidTransform([task.table_center[0], task.table_center[1],
                                 -TABLE_THICKNESS_M / 2])
    table_box = Box(task.table_size[0], task.table_size[1], TABLE_THICKNESS_M)
    geometry_ids["table"].append(plant.RegisterVisualGeometry(
        world, table_pose, table_box, "table_visual", _rgba_vec(visual.table_color)))
    floor_pose = RigidTransform([task.table_center[0], task.table_center[1], -0.4])
    geometry_ids["background"].append(plant.RegisterVisualGeometry(
        world, floor_pose, Box(6.0, 6.0, 0.01), "background_visual",
        _rgba_vec(visual.background_color)))

    # slider: a free body made of boxes; body frame at the footprint centroid, on the table
    slider_instance = plant.AddModelInstance("slider")
    slider = plant.AddRigidBody("slider", slider_instance,
                                _slider_inertia(shape, physics.slider_mass_kg,
                                                physics.com_y_offset_m))
    for i, box in enumerate(shape.boxes):
        pose = RigidTransform([box.cx, box.cy, shape.height / 2])
        geom = Box(box.width, box.height, shape.height)
        geometry_ids["slider"].append(plant.RegisterVisualGeometry(
            slider, pose, geom, f"slider_visual_{i}", _rgba_vec(visual.slider_color)))
        if dynamics:
            mu = physics.friction_table_slider
            plant.RegisterCollisionGeometry(slider, pose, geom, f"slider_collision_{i}",
                                            proximity(mu, compliant=True, hint=0.01))

    # pusher: a cylinder on two prismatic joints (x, then y), PD-driven
    pusher_instance = plant.AddModelInstance("pusher")
    carriage = plant.AddRigidBody("carriage", pusher_instance, _point_inertia(0.1))
    pusher = plant.AddRigidBody("pusher", pusher_instance, _point_inertia(PUSHER_MASS_KG))
    joint_x = plant.AddJoint(PrismaticJoint("pusher_x", world.body_frame(),
                                            carriage.body_frame(), [1, 0, 0]))
    pusher_z = PUSHER_CLEARANCE_M + PUSHER_LENGTH_M / 2
    joint_y = plant.AddJoint(PrismaticJoint(
        "pusher_y", plant.AddFrame(_fixed_frame("pusher_base", carriage, [0, 0, pusher_z])),
        pusher.body_frame(), [0, 1, 0]))
    cylinder = Cylinder(physics.pusher_radius_m, PUSHER_LENGTH_M)
    geometry_ids["pusher"].append(plant.RegisterVisualGeometry(
        pusher, RigidTransform(), cylinder, "pusher_visual", _rgba_vec(visual.pusher_color)))
    if dynamics:
        plant.RegisterCollisionGeometry(pusher, RigidTransform(), cylinder, "pusher_collision",
                                        proximity(physics.friction_pusher_slider, True, 0.005))
        plant.RegisterCollisionGeometry(world, table_pose, table_box, "table_collision",
                                        proximity(physics.friction_table_slider, False, 1.0))
        for joint in (joint_x, joint_y):
            actuator = plant.AddJointActuator(f"{joint.name()}_motor", joint)
            actuator.set_controller_gains(PdControllerGains(p=physics.pusher_kp,
                                                            d=physics.pusher_kd))
    plant.Finalize()

    sensors = _add_cameras(builder, scenario, plant, scene_graph, pusher, pusher_z,
                           image_size) if render else {}
    diagram = builder.Build()
    simulator = None
    if dynamics:
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
    else:
        context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    if dynamics:
        plant.get_desired_state_input_port(pusher_instance).FixValue(plant_context, np.zeros(4))
    return Scene(diagram=diagram, context=context, plant=plant, plant_context=plant_context,
                 scene_graph=scene_graph, slider_body=slider, pusher_x=joint_x,
                 pusher_y=joint_y, pusher_instance=pusher_instance, simulator=simulator,
                 sensors=sensors, geometry_ids=geometry_ids)


def _fixed_frame(name: str, body: Any, offset: list[float]) -> Any:
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import FixedOffsetFrame

    return FixedOffsetFrame(name, body.body_frame(), RigidTransform(offset))


def _point_inertia(mass: float) -> Any:
    from pydrake.multibody.tree import SpatialInertia

    return SpatialInertia.SolidSphereWithMass(mass, 0.01)


def _slider_inertia(shape: SliderShape, mass: float, com_y_offset: float) -> Any:
    """Uniform-density inertia of the boxes, with the CoM moved by ``com_y_offset``."""
    from pydrake.multibody.tree import RotationalInertia, SpatialInertia

    density = mass / shape.area
    ixx = iyy = izz = 0.0
    h = shape.height
    for box in shape.boxes:
        m = density * box.width * box.height
        ixx += m * (box.height ** 2 + h ** 2) / 12 + m * box.cy ** 2
        iyy += m * (box.width ** 2 + h ** 2) / 12 + m * box.cx ** 2
        izz += m * (box.width ** 2 + box.height ** 2) / 12 + m * (box.cx ** 2 + box.cy ** 2)
    central = RotationalInertia(ixx, iyy, izz)
    return SpatialInertia.MakeFromCentralInertia(mass, [0.0, com_y_offset, h / 2], central)


def render_engine_params(scenario: Scenario) -> Any:
    """VTK render-engine settings for the scenario's lights and shadows."""
    from pydrake.geometry import LightParameter, RenderEngineVtkParams

    visual = scenario.visual
    # VTK casts shadows from directional and spot lights only: each light shines from its
    # position toward the goal
    aim = np.array([*scenario.goal[:2], 0.0])
    lights = [LightParameter(type="directional", color=_rgba(light.color),
                             direction=list(aim - np.asarray(light.position)), frame="world",
                             intensity=light.intensity)
              for light in visual.lights]
    return RenderEngineVtkParams(lights=lights, cast_shadows=visual.shadows,
                                 shadow_map_size=visual.shadow_map_size,
                                 default_clear_color=list(visual.background_color))


def _add_cameras(builder: Any, scenario: Scenario, plant: Any, scene_graph: Any, pusher: Any,
                 pusher_z: float, image_size: int) -> dict[str, Any]:
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        MakeRenderEngineVtk,
        RenderCameraCore,
    )
    from pydrake.math import RigidTransform
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(render_engine_params(scenario)))
    sensors = {}
    placements = {
        "overhead_camera": (scenario.visual.overhead_camera, scene_graph.world_frame_id(), 0.0),
        "wrist_camera": (scenario.visual.wrist_camera,
                         plant.GetBodyFrameIdOrThrow(pusher.index()), pusher_z),
    }
    for name, (placement, parent, offset_z) in placements.items():
        info = CameraInfo(width=image_size, height=image_size,
                          fov_y=np.radians(placement.fov_y_deg))
        core = RenderCameraCore("vtk", info, ClippingRange(0.01, 5.0), RigidTransform())
        color = ColorRenderCamera(core, False)
        depth = DepthRenderCamera(core, DepthRange(0.02, 4.0))
        sensor = builder.AddSystem(RgbdSensor(parent, camera_transform(placement, offset_z),
                                              color, depth))
        sensor.set_name(name)
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        sensors[name] = sensor
    return sensors
