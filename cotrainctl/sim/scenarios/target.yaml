# The target simulator (stands in for the real world): Drake MultibodyPlant with SAP and
# hydroelastic contact with a 1 mm margin at a 10 ms time step, two warm lights with shadows,
# a lighter slider, a warmer background and an overhead camera moved off the vertical.
name: target
physics:
  model: multibody
  friction_table_slider: 0.5
  friction_pusher_slider: 0.25
  time_step_s: 0.01
  hydroelastic_margin_m: 0.001
visual:
  lights:
    - {color: [1.0, 0.98, 0.957], position: [0.5, 0.0, 1.0], intensity: 0.5}
    - {color: [1.0, 0.98, 0.957], position: [-0.5, 0.0, 1.0], intensity: 0.5}
  shadows: true
  shadow_map_size: 512
  table_color: [0.7, 0.7, 0.7]
  pusher_color: [1.0, 0.345, 0.1]
  slider_color: [0.15, 0.15, 0.15]
  background_color: [0.55, 0.45, 0.35]
  overhead_camera: {position: [0.62, -0.10, 0.88], look_at: [0.587, -0.03, 0.0], fov_y_deg: 42.0}
  wrist_camera: {position: [0.0, 0.12, 0.2], look_at: [0.0, -0.08, 0.0], fov_y_deg: 60.0}
