"""Vehicle entry point (MicroPython runs main.py after boot.py): config → HAL → main loop.

Stops the motors on any error and reboots after 5 s, so a crash never leaves them running;
the host's vehicle_link sees the new boot id and reconnects by itself.
"""
import time

from grfw import config
from grfw.vehicle import Vehicle
import machine


def run():
    cfg, problems = config.load(config.read_file('config.json'))
    from hal_esp32 import Esp32Hal
    hal = Esp32Hal(cfg)
    vehicle = Vehicle(hal, cfg, problems)
    wdt = machine.WDT(timeout=2000)   # hardware watchdog: a hung loop resets the chip
    try:
        while True:
            vehicle.step()
            wdt.feed()
            time.sleep_us(200)
    finally:
        hal.motor(0, 0.0)
        hal.motor(1, 0.0)


# hold the BOOT button (GPIO0) through reset for a REPL instead (mpremote, editing config.json)
if machine.Pin(0, machine.Pin.IN, machine.Pin.PULL_UP).value() == 0:
    print('BOOT held: REPL, main loop not started')
else:
    try:
        run()
    except Exception as exc:  # noqa: B902 - log, stop, reboot
        import sys
        sys.print_exception(exc)
        time.sleep(5)
        machine.reset()
