# VESC driving the Antigravity 5008 through a 10:1 worm gear for the telescoping length.
transport: can                     # can | uart
can_id: 10
host_can_id: 254                   # the Pi's own id on the bus for COMM replies
can_bitrate: 1000000               # must equal the shared bus rate (the VESC default is 500k)
uart_port: /dev/ttyUSB0
uart_baud: 115200
motor_poles: 28                    # 24N28P: 14 pole pairs
worm_ratio: 10.0
length_per_output_turn: 0.44       # m of tail length per worm output turn (scissor linkage)
length_source: tachometer          # tachometer | encoder
extend_positive: false             # tachometer counts down when the tail extends
current_limit: 30.0                # A, motor current
erpm_limit: 40000.0
command_timeout_s: 1.0             # firmware App Settings timeout
keepalive_period_s: 0.05
length_kp: 20.0                    # (m/s) per m, length loop closed on the Pi
length_tolerance: 0.005            # m
stall_current_fraction: 0.95
stall_time_s: 0.03
stall_min_speed: 0.05              # m/s
homing_speed: 0.1                  # m/s: at start-up the tail retracts onto its end stop (the length reference)
homing_timeout_s: 6.0              # full stroke 0.37 m at 0.1 m/s is 3.7 s
