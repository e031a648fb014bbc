"""Jazzy-safe ``main()`` for every node (ros2/demos pattern; rclpy.init() returns None there).

A node that cannot start because of a bad parameter or cell description prints one line naming
what was wrong and exits with status 2, without a traceback.
"""

from __future__ import annotations

import sys

from cell_core.errors import CellDescriptionError, ParameterError

EXIT_BAD_CONFIGURATION = 2


def run_node(node_factory, args=None, executor_factory=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = node_factory()
        executor = (executor_factory or SingleThreadedExecutor)()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (CellDescriptionError, ParameterError) as error:
        print(f"[FATAL] refusing to start: {error}", file=sys.stderr, flush=True)
        status = EXIT_BAD_CONFIGURATION
    finally:
        if node is not None and getattr(node, "fatal_error", None) is not None:
            status = 1
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
