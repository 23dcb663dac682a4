# Two T-motor AK60-6 in MIT mode (onboard/drivers/ak60/PROTOCOL.md). The range constants belong to the
# motor firmware (V1.1), not to the datasheet: a wrong torque range silently scales every command.
bus: tail
mit_ranges:
  p_max: 12.5
  v_max: 45.0
  t_max: 15.0
  kp_max: 500.0
  kd_max: 5.0
motors:
  - name: motor_a
    can_id: 1
    direction: 1
    zero_offset: 0.0               # rad, output shaft
  - name: motor_b
    can_id: 2
    direction: 1
    zero_offset: 0.0
torque_limit: 9.0                  # N m, peak output torque
velocity_limit: 41.87              # rad/s, output side
temperature_offset_c: -40.0        # reply byte - 40 = deg C (ak60/PROTOCOL.md section 5: calibrate at power-up)
temperature_limit_c: 80.0
reply_timeout_s: 0.01
zero_settle_s: 1.5                 # no replies while the motor sets its zero
