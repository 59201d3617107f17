"""Tilt-IMU estimation of the membrane radius r and heading θ (ROS-free)."""
from .estimator import (kinematic_acceleration, RThetaEkf, slope_and_heading, SlopeTable,
                        SpeedInput, surface_to_horizontal_heading, TiltCounters,
                        TiltEstimate, TiltFilter, wrap_pi)
from .params import TiltFilterParams

__all__ = ['RThetaEkf', 'SlopeTable', 'SpeedInput', 'TiltCounters', 'TiltEstimate', 'TiltFilter',
           'TiltFilterParams', 'kinematic_acceleration', 'slope_and_heading',
           'surface_to_horizontal_heading', 'wrap_pi']
