"""A robot driver's stand-in: the simulator node without `sim/act`, only reset, step and describe.

It takes the simulator node's `--ros-args` (its parameters file section `/**/simulator`
applies: the node keeps the name `simulator`), so a test can start it where a run's launch
line starts the simulator, without the run's token. It publishes nothing: what a run records
must not depend on a driver's topics. The test episodes' services stay (a driver may have
them); a teacher with `test_env: local` does not call them.
"""

from __future__ import annotations

import sys

import rclpy
from dcur_nodes.common import run_node, shutdown_ros
from dcur_nodes.simulator import SimulatorNode, serve


def main() -> int:
    def body(stop) -> None:
        node = None
        try:
            node = SimulatorNode()
            for service in list(node.services):
                if service.srv_name == "sim/act":
                    node.destroy_service(service)
            node.publish_outbox = node.outbox.clear  # publishes nothing
            node.get_logger().info("a driver without sim/act: " + ", ".join(s.srv_name for s in node.services
                                                                          if s.srv_name.startswith("sim/")))
            executor = rclpy.executors.SingleThreadedExecutor()
            executor.add_node(node)
            serve(node, executor, stop)
        finally:
            shutdown_ros(node)

    return run_node("plain driver", body)


if __name__ == "__main__":
    sys.exit(main())
