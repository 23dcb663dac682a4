# Unitree A1 LOWLEVEL leg link (unitree_legged_sdk v3.2/3.3.x over UDP; onboard/drivers/a1/PROTOCOL.md).
# Joint ranges, postures and gains are the robot's (robots/a1_tail.yaml).
robot_ip: 192.168.123.10           # the leg controller board (SDK UDP_SERVER_IP_BASIC)
robot_port: 8007
local_ip: 0.0.0.0                  # bound as the SDK does; the socket is then connected to robot_ip:robot_port
local_port: 8080                   # SDK UDP_CLIENT_PORT
rate_hz: 500                       # one command every control tick (the SDK examples' 2 ms)
reply_timeout_s: 0.02              # no valid state frame this long: fault LEG_TIMEOUT (10 command periods)
startup_timeout_s: 1.0
startup_frames: 10                 # valid state frames at start-up before the legs count as healthy
position_margin: 0.087             # rad: commands stay this far inside the joint ranges (SDK PositionProtect)
position_protect: false            # measured q beyond range - margin trips the legs (the SDK exits); off:
                                   # the harness's 1.85 m landings flex the calves 0.15 rad past it, onto their stop
torque_limit: 33.5                 # N m: feed-forward torque bound (A1 joints, URDF effort)
power_limit_w: 4000.0              # sum |tauEst dq| of the 12 joints; the SDK's factor 1 is 100 W, factor 10
                                   # 1000 W; the harness's landings peak at 1.4 kW (1 m) and 2.4 kW (1.85 m)
power_count: 5                     # the SDK trips when its counter passes 5 (up per frame above, down below)
limp_kd: 1.0                       # N m s/rad, no stiffness: PASSIVE and after a protection trip
# What the robot does where the SDK does not say (README "A1 legs": check these on the robot).
reply_pattern: per_command         # per_command (one LowState per LowCmd) | stream (at stream_rate_hz)
stream_rate_hz: 1000
command_loss_s: 0.1                # no command this long: the robot does command_loss_action
command_loss_action: brake         # hold (last command) | brake (mode 0: damping) | passive (zero torque)
foot_force_per_newton: 1.0         # raw footForce counts per N of normal force (no documented unit)
