# The source simulator of the paper's sim2target study: quasi-static pusher-slider physics
# (the planner's own model, replayed kinematically for rendering), one white light without
# shadows, colours and the overhead camera offset from the target and jittered per episode.
name: sim
physics:
  model: quasi_static
  friction_table_slider: 0.5
  friction_pusher_slider: 0.1
visual:
  lights:
    - {color: [1.0, 1.0, 1.0], position: [0.3, 0.2, 1.2], intensity: 1.0}
  shadows: false
  table_color: [0.7, 0.7, 0.7]
  pusher_color: [1.0, 0.345, 0.1]
  slider_color: [0.1, 0.1, 0.1]
  background_color: [0.47, 0.39, 0.27]
  color_jitter: 0.05
  overhead_camera: {position: [0.587, -0.0355, 0.9], look_at: [0.587, -0.0355, 0.0], fov_y_deg: 42.0}
  wrist_camera: {position: [0.0, 0.12, 0.2], look_at: [0.0, -0.08, 0.0], fov_y_deg: 60.0}
  camera_jitter_m: 0.01
  camera_jitter_deg: 1.0
