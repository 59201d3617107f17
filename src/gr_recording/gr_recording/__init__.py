"""rosbag2 (Jazzy) compatible MCAP recording, replay and crash recovery, and the orbit analysis of
recorded runs.
"""

__version__ = '0.1.0'
