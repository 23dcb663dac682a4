# Flight-phase test platform: a cuboid body with the same 3-DoF tail [PAPER].
name: test_platform
gravity: 9.81
body:
  kind: cuboid
  mass: 11.5                       # kg [PAPER]
  inertia_diag: [0.05, 0.25, 0.22] # kg m^2 [PAPER]
  # Uniform box with the paper's inertia: a^2 = 6(Iy+Iz-Ix)/m etc. (derived, [EST])
  box_size: [0.468, 0.102, 0.204]
tail:
  joint_order: [pitch, yaw, length]
  base_position: [-0.234, 0.0, 0.06]   # m: the rear face of the cuboid
  mass: 1.25
  link_inertia_diag: [0.0, 0.0, 0.0]
  length_range: [0.12, 0.49]
  retract_speed: 2.0
  landing_length_fraction: 0.25
  pitch_range_deg: [-90.0, 180.0]
  yaw_range_deg: [-80.0, 80.0]
  torque_limit: [9.0, 9.0]
  joint_velocity_limit: [40.0, 40.0]
  cone_min_cos: -0.5
legs: null                          # the platform has none
imu:
  mount_position: [0.0, 0.0, 0.0]
  mount_rpy_deg: [0.0, 0.0, 0.0]
landing:
  cushion_stiffness: 3000.0          # N/m, soft cushion the platform is dropped onto
  cushion_damping: 300.0
