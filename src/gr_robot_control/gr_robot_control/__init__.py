"""Differential-drive controller enforcing a.v = 0 with k(r) and v(r) tables, bringup of the
control graph, and MCAP recording and analysis.
"""

__version__ = '0.1.0'
