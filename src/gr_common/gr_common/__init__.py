"""The node kit every gr-robot package shares: declared parameter schemas, config file lookup,
message types and QoS, signal-safe shutdown, QoS watches and the e-stop input.
"""

__version__ = '0.1.0'
