"""A task node that hears nothing of the graph exits non-zero, for its launcher to start it
again, rather than waiting for ever.

In one suite run a task node respawned after kill -9 took no joint state, no /clock and no
vacuum signal for 10 min while the driver published them (a DDS participant that matched
nothing); a new process starts with a new participant. Here no driver runs at all, in this
session's own domain.
"""

from __future__ import annotations

import re
import subprocess
import sys

from cell_launcher.processes import REPO_ROOT, node_environment
from task_node.node import NEVER_HEARD_EXIT_S


def test_a_task_node_that_hears_no_joint_states_exits_non_zero_naming_why(domain_id):
    result = subprocess.run(
        [sys.executable, "-m", "cell_core.node_entry", "task_node", "--ros-args",
         "--params-file", f"{REPO_ROOT}/config/task_node.yaml"],
        capture_output=True, text=True, timeout=NEVER_HEARD_EXIT_S + 60,
        env=node_environment(domain_id), cwd=REPO_ROOT)
    output = result.stdout + result.stderr
    assert result.returncode != 0, output[-3000:]
    assert "not one message on /joint_states" in output, output[-3000:]
    # How many publishers it discovered (0 here, unless DDS still lists one from an earlier
    # test's driver, stopped within its lease).
    assert re.search(r"\(wall\): \d+ publisher\(s\) of it discovered", output), output[-3000:]
