"""`ros2 service call SERVICE std_srvs/srv/Trigger` in its own process: prints
`success=<bool> message=<text>`, exit 0; exit 1 if the service did not appear in 20 s."""
import sys

import rclpy
from std_srvs.srv import Trigger


def main() -> int:
    rclpy.init()
    node = rclpy.create_node('trigger_call')
    try:
        client = node.create_client(Trigger, sys.argv[1])
        if not client.wait_for_service(timeout_sec=20.0):
            print(f'{sys.argv[1]} not available', flush=True)
            return 1
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
        resp = future.result()
        print(f'success={resp.success} message={resp.message}', flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
