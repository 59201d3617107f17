"""The vehicle's configuration file (config.json on the flash): pins, IMU, gains, WiFi, host.

`load(text)` merges the file over DEFAULTS and returns (config, problems): a missing or bad
value keeps its default and is named in `problems` (the vehicle then boots with the CONFIG
fault set and says why in its log), so a typo never leaves the robot unreachable.
"""
import json

DEFAULTS = {
    'name': 'lab_vehicle',
    'wifi': {'ssid': '', 'password': '', 'hostname': 'gr-vehicle', 'timeout_s': 20},
    'link': {'transport': 'udp', 'port': 8870, 'host': '192.168.1.10', 'host_port': 8871,
             'host_timeout_ms': 2000, 'uart': 1, 'baud': 921600, 'tx': 17, 'rx': 16},
    'motors': {'driver': 'tb6612', 'pwm_hz': 20000, 'stby': 33,
               'left': {'in1': 25, 'in2': 26, 'pwm': 27, 'invert': False},
               'right': {'in1': 14, 'in2': 12, 'pwm': 13, 'invert': True}},
    'encoders': {'counts_per_rev': 1400.0,
                 'left': {'a': 34, 'b': 35, 'invert': False},
                 'right': {'a': 39, 'b': 36, 'invert': True}},
    'imu': {'model': 'mpu6050', 'sda': 21, 'scl': 22, 'freq': 400000, 'address': 0x68,
            'rate_hz': 200, 'batch': 4, 'axes': ['+x', '+y', '+z']},
    'battery': {'adc': 32, 'divider': 2.0, 'low_v': 3.3, 'critical_v': 3.1, 'filter_s': 1.0},
    'control': {'rate_hz': 100, 'kp': 0.01, 'ki': 0.2, 'ff': 0.025, 'speed_filter': 0.5,
                'max_wheel_speed_radps': 30.0},
    'geometry': {'wheel_radius_m': 0.016, 'wheel_separation_m': 0.08},
    'watchdog_ms': 200,
    'telemetry_hz': 50,
}

_POSITIVE = ('pwm_hz', 'counts_per_rev', 'rate_hz', 'batch', 'divider', 'baud', 'freq',
             'wheel_radius_m', 'wheel_separation_m', 'max_wheel_speed_radps', 'watchdog_ms',
             'telemetry_hz', 'host_timeout_ms', 'filter_s')
_CHOICES = {'transport': ('udp', 'serial'), 'driver': ('tb6612', 'drv8833'),
            'model': ('mpu6050', 'icm20948', 'bmi270', 'none')}


def _copy(d):
    return {k: _copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def _merge(base, over, path, problems):
    for key, value in over.items():
        name = path + key
        if key not in base:
            problems.append('unknown key %s' % name)
            continue
        default = base[key]
        if isinstance(default, dict):
            if isinstance(value, dict):
                _merge(default, value, name + '.', problems)
            else:
                problems.append('%s must be an object, got %r' % (name, value))
            continue
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and key in _POSITIVE and not value > 0:
                problems.append('%s must be > 0, got %r' % (name, value))
                continue
        elif isinstance(default, list):
            ok = isinstance(value, list) and len(value) == len(default)
        else:
            ok = isinstance(value, str)
            if ok and key in _CHOICES and value not in _CHOICES[key]:
                problems.append('%s must be one of %s, got %r'
                                % (name, '|'.join(_CHOICES[key]), value))
                continue
        if not ok:
            problems.append('%s has the wrong type: %r (default %r)' % (name, value, default))
            continue
        base[key] = value


def load(text):
    """(config dict, list of problems) from the file's text (None: no file)."""
    cfg = _copy(DEFAULTS)
    problems = []
    if text is None:
        problems.append('no config.json: defaults in use')
        return cfg, problems
    try:
        doc = json.loads(text)
    except ValueError as exc:
        problems.append('config.json is not JSON: %s' % exc)
        return cfg, problems
    if not isinstance(doc, dict):
        problems.append('config.json must hold an object')
        return cfg, problems
    _merge(cfg, doc, '', problems)
    return cfg, problems


def read_file(path='config.json'):
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None
