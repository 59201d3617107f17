"""OptiTrack NatNet pose bridge, mocap state estimation and tilt-IMU filtering of membrane radius
and heading.
"""

__version__ = '0.1.0'
