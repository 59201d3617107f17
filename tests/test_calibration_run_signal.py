"""The calibration run node as a process (`python -m gr_robot_control.nodes.calibration_run`,
`gr-calibration-run`): it drives on a fed state and exits 0 within 2 s of SIGINT or SIGTERM
(serial phase: the 2 s bound is the product's, measured on a machine not running other tests)."""
import signal
import subprocess
import time

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import pytest


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_the_player_process_exits_cleanly_on_a_stop_signal_while_driving(
        ros_graph, node_process, sig):
    proc = node_process('gr_robot_control.nodes.calibration_run',
                        ros_args=['-r', '__ns:=/gr', '-p', 'estop_settle_s:=0.0',
                                  '-p', 'start_delay_s:=0.2'])
    src = ros_graph.create_node('fake_state', namespace='gr')
    pub = src.create_publisher(Odometry, 'state/odom', 10)
    cmds = []
    src.create_subscription(TwistStamped, 'cmd_vel', lambda m: cmds.append(m.twist.linear.x), 10)

    def publish():
        msg = Odometry()
        msg.header.stamp = src.get_clock().now().to_msg()
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)
    src.create_timer(0.01, publish)
    ros_graph.wait_for(lambda: any(abs(v) > 0.01 for v in cmds), 30.0, 'the routine driving')
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        code = proc.proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        pytest.fail(f'no exit 5 s after {sig.name}:\n{proc.stderr()[-2000:]}')
    assert code == 0, proc.stderr()[-2000:]
    assert time.monotonic() - t0 < 2.0
    assert 'Traceback' not in proc.stderr()
