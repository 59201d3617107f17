"""During tests DDS stays on loopback: no RTPS datagram appears on any other interface."""
import os
import socket
import struct
import threading
import time

import pytest
from ros_harness import wait_for

ETH_P_ALL = 0x0003


def _rtps_on_non_loopback(sock, stop, found):
    while not stop.is_set():
        try:
            frame, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        ifname = addr[0]
        if ifname == 'lo' or len(frame) < 14:
            continue
        ethertype = struct.unpack('!H', frame[12:14])[0]
        if ethertype == 0x0800:  # IPv4
            ihl = (frame[14] & 0x0F) * 4
            proto = frame[23]
            payload = frame[14 + ihl + 8:] if proto == 17 else b''
        elif ethertype == 0x86DD:  # IPv6, no extension headers assumed
            proto = frame[20]
            payload = frame[14 + 40 + 8:] if proto == 17 else b''
        else:
            continue
        if payload[:4] == b'RTPS':
            found.append((ifname, len(frame)))


@pytest.mark.skipif(os.geteuid() != 0, reason='raw packet capture needs root (CI runs as root)')
def test_dds_discovery_and_data_never_leave_loopback(ros_graph):
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    sock.settimeout(0.2)
    stop, found = threading.Event(), []
    sniffer = threading.Thread(target=_rtps_on_non_loopback, args=(sock, stop, found))
    sniffer.start()
    try:
        from std_msgs.msg import String
        got = []
        a = ros_graph.create_node('loopback_talker')
        b = ros_graph.create_node('loopback_listener')
        pub = a.create_publisher(String, 'chatter', 10)
        b.create_subscription(String, 'chatter', got.append, 10)

        def exchanged():
            pub.publish(String(data='hello'))
            return len(got) >= 5
        ros_graph.wait_for(exchanged, 20.0, what='5 messages over DDS')
        time.sleep(2.0)  # discovery announcements keep going: watch a little longer
    finally:
        stop.set()
        sniffer.join()
        sock.close()
    interfaces = {name for _, name in socket.if_nameindex()} - {'lo'}
    assert not found, f'RTPS packets seen on {sorted({f[0] for f in found})} of {interfaces}'


def test_tests_run_with_localhost_discovery_range():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    wait_for(lambda: True, 0.1)
