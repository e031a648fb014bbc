"""Jazzy-safe ``main()`` for every node (ros2/demos pattern; rclpy.init() returns None there).

A node that cannot start because of a bad parameter or cell description prints one line naming
what was wrong and exits with status 2, without a traceback.

Ctrl-C (SIGINT) stops a node by shutting its rclpy context down from a thread kept for that,
which wakes the executor and ends ``spin()`` with ExternalShutdownException. Python's
KeyboardInterrupt is not raised on the first Ctrl-C: raised at an arbitrary bytecode it can land
inside rclpy's message conversion (which then reports "Unable to convert call argument '0' to
Python object" and loses the interrupt) or between a lock's acquire and its ``try``, where it
leaves a thread of a MultiThreadedExecutor waiting for ever. Nor is rclpy's own SIGINT handling
relied on alone: in about one stop in twelve it left the executor waiting, and so did a wake
lost in the context's shutdown, so the executor never waits longer than SPIN_CHECK_S before it
looks. A second Ctrl-C raises KeyboardInterrupt as usual.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading

from cell_core.errors import CellDescriptionError, ParameterError

EXIT_BAD_CONFIGURATION = 2
SPIN_CHECK_S = 0.1  # longest the executor waits before it looks for a shutdown again [s]


class _Interrupts:
    """SIGINT's Python-level handler: the first asks the stopper thread to shut the context
    down, the second raises KeyboardInterrupt.

    The handler runs in the main thread between two bytecodes, possibly while that thread holds
    an rclpy lock, so it only sets an event; the shutdown itself runs on the stopper thread."""

    def __init__(self, shutdown):
        self.count = 0
        self._asked = threading.Event()
        self._stopper = threading.Thread(target=self._stop, args=(shutdown,),
                                         name="sigint_stopper", daemon=True)
        self._stopper.start()

    def __call__(self, signum, frame) -> None:
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        self._asked.set()

    def _stop(self, shutdown) -> None:
        self._asked.wait()
        try:
            shutdown()
        except Exception as error:  # noqa: BLE001 - before rclpy.init; run_node sees count
            print(f"[shutdown] {type(error).__name__}: {error}", file=sys.stderr, flush=True)


def run_node(node_factory, args=None, executor_factory=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from cell_core.parameter_sources import check_files_readable

    try:  # before rcl reads them: it would fail on a missing file with a traceback
        check_files_readable(sys.argv if args is None else args)
    except CellDescriptionError as error:
        print(f"[FATAL] refusing to start: {error}", file=sys.stderr, flush=True)
        return EXIT_BAD_CONFIGURATION
    # `kill -USR1 <pid>` prints every thread's stack to stderr (the node's log): a stuck node
    # can be asked where it is.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    interrupts = _Interrupts(rclpy.try_shutdown)
    # Before rclpy.init: rclpy's C handler chains to the one it finds, so this only replaces
    # the Python-level action (signal.signal after init would uninstall rclpy's handler).
    signal.signal(signal.SIGINT, interrupts)
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = node_factory()
        executor = (executor_factory or SingleThreadedExecutor)()
        executor.add_node(node)
        # spin(), with a bounded wait: the executor's wake on the context's shutdown is lost
        # now and then (the wait set then waits for ever), so the loop looks again.
        while not interrupts.count and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_CHECK_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (CellDescriptionError, ParameterError) as error:
        source = None
        if isinstance(error, ParameterError):
            from cell_core.parameter_sources import where_set

            source = where_set(error.node_name, error.name, sys.argv if args is None else args)
        print(f"[FATAL] refusing to start: {error}" + (f" (set in {source})" if source else ""),
              file=sys.stderr, flush=True)
        status = EXIT_BAD_CONFIGURATION
    except Exception as error:
        # rclpy's own SIGINT handler shuts the context down from its thread and only then
        # chains to ours, so a call in progress can fail on the dead context (the executor's
        # wait timer: "failed to create timer: the given context is not valid") before
        # interrupts.count is set. A context that is down is the shutdown asked for.
        if not interrupts.count and rclpy.ok():
            raise
        # The context went down under a call in progress (a take, a publish, an entity being
        # created): that is the shutdown asked for, not a failure.
        print(f"[shutdown] {type(error).__name__} during shutdown: {error}",
              file=sys.stderr, flush=True)
        if node is None:
            # Stopped while the node was being made: the half-made node cannot be destroyed,
            # and the interpreter's teardown of its entities on a dead context hung past 5 s
            # (1 start/stop cycle in 50). Nothing is left to save: leave now.
            rclpy.try_shutdown()
            sys.stdout.flush()
            os._exit(0)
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
