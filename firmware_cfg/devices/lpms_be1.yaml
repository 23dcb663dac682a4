# LP-Research LPMS-BE1 over LPBUS (IG1-style command set, see onboard/drivers/lpms/PROTOCOL.md).
port: /dev/ttyAMA0                 # PL011 UART (dtoverlay=disable-bt) for >= 460800 baud
baud: 921600
sensor_id: 1
stream_rate_hz: 500                # one of 5, 10, 50, 100, 250, 500
output_fields: [acc_calibrated, gyro_align_calibrated, quaternion]
precision: float32                 # float32 | fixed16
units: rad                         # rad | deg (the daemon needs rad)
baud_encoding: auto                # auto (read GET_UART_BAUDRATE) | literal | index
startup_timeout_s: 3.0
rate_tolerance: 0.05               # measured rate must be within 5 % of stream_rate_hz
mount_rpy_deg: [0.0, 0.0, 0.0]     # sensor frame in the body frame
