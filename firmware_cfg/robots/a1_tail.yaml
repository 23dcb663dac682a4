# Tailed Unitree A1: the tailed single-rigid-body (tSRBD) parameters of the design paper's table
# of parameters, the reference problem's choices and the MuJoCo Menagerie A1 leg data (whose total
# mass is the paper's 12.45 kg). Tags ([PAPER], [MJ], ...) and sources: SOURCES.md beside this file.
name: a1_tail
gravity: 9.81
body:
  kind: a1                         # a1 (trunk + 12 leg joints) | cuboid (flight-phase test platform)
  mass: 12.45                      # kg, whole robot without the tail [PAPER]
  inertia_diag: [0.12, 0.39, 0.45] # kg m^2 about the body CoM, body axes [PAPER]
  box_size: [0.267, 0.194, 0.114]  # m, trunk collision box [URDF-x]
tail:
  joint_order: [pitch, yaw, length]
  base_position: [-0.183, 0.0, 0.06]   # m, body frame: above the hind hip actuators (reference problem)
  mass: 1.25                       # kg, point mass at the tail end [PAPER]
  link_inertia_diag: [0.0, 0.0, 0.0]  # kg m^2 about the end mass, tail frame; 0 = point mass (reference problem)
  length_range: [0.12, 0.49]       # m [PAPER]
  retract_speed: 2.0               # m/s, measured retraction speed [PAPER]
  landing_length_fraction: 0.25    # retract to about 1/4 of the length before touch-down [PAPER]
  pitch_range_deg: [-90.0, 180.0]  # prototype range [PAPER]
  yaw_range_deg: [-80.0, 80.0]     # reference problem (prototype +-180; stays clear of the point-mass singularity)
  torque_limit: [9.0, 9.0]         # N m, pitch and yaw joint (AK60-6 peak through the differential)
  joint_velocity_limit: [40.0, 40.0]  # rad/s, pitch and yaw joint
  cone_min_cos: -0.5               # cos(pitch) cos(yaw) >= this (tail out of the forward 60 deg cone)
legs:
  # MuJoCo Menagerie convention [MJ]; joint order per leg: hip, thigh, calf.
  order: [FR, FL, RR, RL]
  hip_offset: [0.183, 0.047]       # m, (x, y) magnitude; signs by leg
  thigh_offset_y: 0.08505          # m
  thigh_length: 0.2
  calf_length: 0.2
  foot_radius: 0.02
  foot_friction: 0.8
  hip_range: [-0.802851, 0.802851]
  thigh_range: [-1.0472, 4.18879]
  calf_range: [-2.69653, -0.916298]
  torque_limit: 33.5               # N m, all 12 joints
  velocity_limit: 21.0             # rad/s
  link_mass: [0.696, 1.013, 0.226] # kg: hip, thigh, calf+foot [MJ]
  link_com:                        # m, in each link's frame, left leg [MJ]
    - [-0.003311, 0.000635, 0.000031]
    - [-0.003237, -0.022327, -0.027326]
    - [0.00472659, 0.0, -0.131975]
  link_inertia_diag:               # kg m^2, principal, [MJ] (axes approximated as the link axes)
    - [0.000807752, 0.00055293, 0.000468983]
    - [0.00555739, 0.00513936, 0.00133944]
    - [0.00340344, 0.00339393, 0.0000354834]
  flight_posture: [0.0, 1.1, -2.2] # rad per leg, tucked in the air: trunk + legs then have exactly the tSRBD inertia
                                   # (the paper's postures are not published)
  landing_posture: [0.0, 1.0, -2.0] # between the tucked flight posture and Menagerie home: a small swing at
                                   # RETRACT (no in-flight IMU spike) and stroke enough for 1.85 m (sim_harness drops)
  flight_kp: 60.0                  # N m/rad, stiff enough to hold the posture in the air
  flight_kd: 2.0
  stance_kp: 60.0                  # compliant stance PD: softer tips over (the loaded legs sag), stiffer
  stance_kd: 8.0                   # bounces the 1.85 m landings over backwards (sim_harness drop scenarios)
imu:
  mount_position: [0.0, 0.0, -0.05]  # m, body frame; the real mount is unknown (placeholder, on the trunk bottom)
  mount_rpy_deg: [0.0, 0.0, 0.0]
