"""OptiTrack NatNet 3.0-4.1: protocol, decoder, encoder, client, emulator, pcap, frames.

ROS-free.
"""
