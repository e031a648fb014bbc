"""run_node: a call that fails because the rclpy context went down is a clean stop, not a crash.

rclpy's SIGINT handler shuts the context down before our Python-level handler runs, so a call in
progress can fail on the dead context first (CI saw it once in 50 start/stop cycles: the
executor's wait timer, "the given context is not valid"). The node must still exit 0; any other
error must still end it with a traceback.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

from cell_launcher.processes import node_environment

_SCRIPT = textwrap.dedent(
    """
    import sys
    import rclpy
    from rclpy.node import Node
    from cell_core.node_main import run_node

    SHUT_DOWN_FIRST = sys.argv[1] == "shutdown"

    class Failing(Node):
        def __init__(self):
            super().__init__("node_main_probe")
            self.create_timer(0.01, self._tick)

        def _tick(self):
            if SHUT_DOWN_FIRST:
                rclpy.try_shutdown()   # what rclpy's SIGINT handler does from its thread
                self.create_timer(1.0, lambda: None)  # fails on the dead context
            raise RuntimeError("a real failure")

    sys.exit(run_node(Failing, args=[]))
    """
)


def _run(case: str, domain_id: int) -> subprocess.CompletedProcess:
    """The probe node in its own process (reaped by ``run``'s timeout), in this session's
    domain, discovery on this host only."""
    return subprocess.run([sys.executable, "-c", _SCRIPT, case], capture_output=True, text=True,
                          timeout=60, env=node_environment(domain_id))


def test_a_call_failing_on_the_shut_down_context_is_a_clean_stop(domain_id):
    result = _run("shutdown", domain_id)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "during shutdown" in result.stderr, result.stderr[-2000:]


def test_a_failure_while_the_context_is_up_still_ends_the_node_with_its_error(domain_id):
    result = _run("fail", domain_id)
    assert result.returncode != 0
    assert "RuntimeError: a real failure" in result.stderr, result.stderr[-2000:]
