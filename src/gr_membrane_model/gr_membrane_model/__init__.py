"""Spacetime programming, membrane physics, orbit prediction and the simulated plant for the gr-
robot analog-gravity vehicle.
"""

__version__ = '0.1.0'
