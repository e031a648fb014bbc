"""sim_bridge_node refuses to start on a bad parameter or cell description, with one message
naming what was wrong (exit status 2), and leaves no process behind."""

from __future__ import annotations

import subprocess

import pytest

from cell_launcher.processes import node_command, node_environment


@pytest.mark.parametrize("parameters, expected", [
    ({"real_time_factor": -1.0}, "real_time_factor"),
    ({"slip_probability": 2.0}, "slip_probability"),
    ({"joint_state_rate_hz": 20.0}, "joint_state_rate_hz"),
    ({"seed": "seven"}, "seed"),
    ({"cell_description": "/nonexistent/cell.yaml"}, "/nonexistent/cell.yaml"),
])
def test_refuses_to_start(domain_id, parameters, expected):
    result = subprocess.run(node_command("sim_bridge_node", parameters=parameters),
                            env=node_environment(domain_id), capture_output=True, text=True,
                            timeout=60, start_new_session=True)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "refusing to start" in result.stderr and expected in result.stderr
    assert "Traceback" not in result.stderr
