"""The differential-drive controller enforcing a.v = 0 with k(r) and v(r) tables, and the vehicle
it drives: the vehicle link, its driver and the firmware emulator.
"""

__version__ = '0.1.0'
