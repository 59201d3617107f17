"""Motion capture (OptiTrack NatNet), the state estimate and the tilt-IMU radius filter of the gr-
robot vehicle.
"""

__version__ = '0.1.0'
