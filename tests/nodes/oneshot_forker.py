"""An operator at a terminal, many times over: each stdin line starts one e-stop command in a
forked child, a new process with its own DDS participant, as a new `ros2 topic pub` or
`gr-estop` process would be (fork spares the interpreter start, ~1 s of CPU a try).

    python -m nodes.oneshot_forker NAMESPACE

stdin lines:
    once KIND   exactly what `ros2 topic pub --once -w 1 <ns>/estop std_msgs/msg/Bool
                "{data: true}"` does (ros2cli 0.32, pub.py): create the publisher (KIND reliable
                = the default QoS, reliable + volatile; best_effort; latched), wait for
                one matched subscription, publish once, exit 0.1 s later (`--keep-alive`);
    estop       `gr-estop --namespace <ns>`: the same main() as the console script.

Each child prints `start <CLOCK_REALTIME ns>` first and `sent <ns>` when the command starts
publishing (once: right before its publish; estop: at its start), the parent `exit <code>` when
it ended. stdin closed or SIGINT: exit 0. rclpy is imported here but never initialised: each
child inits its own.
"""
import os
import sys
import time

from gr_robot_control.cli import estop as estop_cli
from nodes.estop_pub import PROFILES    # ros2 topic pub's QoS choices
import rclpy
from std_msgs.msg import Bool


def _once(topic: str, kind: str) -> int:
    rclpy.init()
    node = rclpy.create_node(f'ros2cli_pub_{os.getpid()}')
    pub = node.create_publisher(Bool, topic, PROFILES[kind])
    while pub.get_subscription_count() < 1:          # -w 1
        rclpy.spin_once(node, timeout_sec=0.01)
    print(f'sent {time.time_ns()}', flush=True)
    pub.publish(Bool(data=True))
    time.sleep(0.1)                                   # --keep-alive 0.1
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _estop(ns: str) -> int:
    print(f'sent {time.time_ns()}', flush=True)
    return estop_cli.main(['--namespace', ns])


def main() -> int:
    try:
        return _serve(sys.argv[1])
    except KeyboardInterrupt:       # the test's stop (SIGINT)
        return 0


def _serve(ns: str) -> int:
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        pid = os.fork()
        if pid == 0:
            print(f'start {time.time_ns()}', flush=True)
            code = 1
            try:
                code = _once(f'{ns}/estop', words[1]) if words[0] == 'once' else _estop(ns)
            finally:
                sys.stdout.flush()
                os._exit(code)
        _pid, status = os.waitpid(pid, 0)
        print(f'exit {os.waitstatus_to_exitcode(status)}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
