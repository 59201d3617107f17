# vehicle_link lab defaults: the robot's ESP32 on the lab WiFi. Parameters: docs/vehicle_link.md.
# Set vehicle_address to the vehicle's IP (its serial log prints it at boot) and local_address to
# this host's WiFi address; the vehicle's config.json names this host (link.host, host_port).
# The rehearsal (gr-demo --vehicle-link) and the tests override the addresses to 127.0.0.1.
/**:
  ros__parameters:
    transport: udp                   # udp (WiFi) | serial (USB / Bluetooth SPP, COBS framed)
    vehicle_address: '192.168.1.30'  # the vehicle
    vehicle_port: 8870               # config.json link.port
    local_address: '0.0.0.0'         # this host (any interface; frames from others are ignored)
    local_port: 8871                 # config.json link.host_port
    serial_port: '/dev/ttyUSB0'      # serial: USB CDC / UART adapter; /dev/rfcomm0 for SPP
    baud_rate: 921600
    watchdog_ms: 200                 # the vehicle stops its motors 200 ms after the last setpoint
    cmd_timeout_s: 0.25
    setpoint_rate_hz: 50.0
    battery_low_v: 3.3               # 1S LiPo under load
