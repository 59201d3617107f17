"""The live view of the gr-robot graph: a Foxglove WebSocket server, its link to gr-bringup, topic
taps and the prediction markers.
"""

__version__ = '0.1.0'
