"""gr-robot vehicle firmware (MicroPython on an ESP32; the same modules run under CPython).

Every hardware access goes through a HAL object (grfw.hal documents the interface):
hal_esp32.Esp32Hal on the vehicle, gr_robot_control.core.vehicle_emulator.SimHal in the
emulator. No module here imports `machine`, `network` or a socket.
"""
VERSION = '1.0.0'
