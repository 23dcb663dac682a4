# Differential bevel gearbox: joint angles (pitch, yaw) = motor_to_joint @ motor angles (a, b).
# Torques follow by the transpose: motor torques = motor_to_joint^T @ joint torques.
motor_to_joint:
  - [0.5, 0.5]
  - [0.5, -0.5]
