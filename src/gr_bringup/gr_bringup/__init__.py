"""Bringup of the gr-robot control graph: its description, the launch files, gr-bringup, gr-demo
and the lockstep vehicle rehearsal.
"""

__version__ = '0.1.0'
