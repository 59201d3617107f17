"""The end of every helper node's main: spin until Ctrl-C or an external shutdown, then clean up
the way `ros2 run` expects (exit 0, no traceback)."""
import rclpy
from rclpy.executors import ExternalShutdownException


def spin_until_shutdown(node, spin=None) -> int:
    """Spin `node` (or call `spin()` instead) until SIGINT/SIGTERM; destroy it; return 0."""
    try:
        if spin is None:
            rclpy.spin(node)
        else:
            spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
