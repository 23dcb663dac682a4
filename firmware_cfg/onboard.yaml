# tailrightd settings. Paths are relative to this file unless absolute.
robot: robots/a1_tail.yaml
devices:
  imu: devices/lpms_be1.yaml
  tail_motors: devices/ak60_6.yaml
  differential: devices/differential.yaml
  vesc: devices/vesc.yaml
can:
  interface: socketcan             # socketcan | slcan | virtual | serial
  channel: can0
  bitrate: 1000000
loops:
  control_hz: 500                  # paced by the IMU stream
  telemetry_hz: 50
  health_hz: 10
  deadline_slack: 0.5              # fraction of a period before a missing IMU sample counts as a miss
detector:
  release_accel_g: 0.3             # |a| below this is free fall
  release_samples: 10
  touchdown_accel_g: 2.5           # vertical-acceleration spike: A1 feet give 5-10 g 2-4 ms after contact;
  touchdown_samples: 1             # worst in flight: 2.15 g over a 70-drop sweep (fast swings, retraction start)
  touchdown_min_flight_s: 0.15
phases:
  retract_tolerance_deg: 4.0
  retract_lead_s: 0.05             # start retracting this much before retraction would end too late
  stance_time_s: 1.5
  idle_damping: 0.05               # N m s/rad on the tail joints while idle
  prepare_speed_dps: 90.0          # prepare moves the tail to its start pose no faster (deg/s)
  prepare_reselect_s: 0.05         # while preparing, re-select the start pose from the attitude this often
  hold_gains:                      # joint PD while the tail holds a pose (~3 deg sag at full length)
    kp: 150.0                      # N m/rad
    kd: 6.0                        # N m s/rad
timeouts:
  imu_silence_s: 0.02
  motor_reply_s: 0.01
  vesc_reply_s: 0.2
paths:
  library: /var/lib/tailright/library/active.tlib
  library_dir: /var/lib/tailright/library
  log_dir: /var/log/tailright
  param_file: /var/lib/tailright/params.yaml
link:
  url: udpout:127.0.0.1:14550
  system_id: 1
  component_id: 1                  # MAV_COMP_ID_AUTOPILOT1: the daemon is the vehicle
  telemetry_hz: 10
  key_file: ""                     # root-readable 32-byte signing key; empty = unsigned
