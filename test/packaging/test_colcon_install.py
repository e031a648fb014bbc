"""colcon build and `ros2 run`: the package builds with colcon (colcon-core and colcon-ros from
PyPI, as on a Jazzy install), installs what `ros2 run pick_place_cell <node>` executes, and an
installed node, started from the install space alone, joins the graph.

`ros2 run P N` runs ``<prefix of P>/lib/P/N`` after ``source install/setup.sh``; this test does
exactly that, without ros2cli (not on the registries).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import pytest

from cell_core.node_graph import NODE_EXECUTABLES
from cell_launcher.processes import ManagedProcess, stop_process

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PACKAGE = "pick_place_cell"
NOT_SOURCES = (".venv", ".git", "runs", "build", "install", "log", "__pycache__",
               ".pytest_cache", ".ruff_cache", "*.egg-info")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(ROOT, root / "src" / PACKAGE, ignore=shutil.ignore_patterns(*NOT_SOURCES))
    colcon = os.path.join(os.path.dirname(sys.executable), "colcon")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run([colcon, "build", "--event-handlers", "console_direct-"],
                            cwd=root, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return root


def test_install_space_has_what_ros2_run_and_ros2_launch_use(workspace):
    prefix = workspace / "install" / PACKAGE
    for node in NODE_EXECUTABLES:
        executable = prefix / "lib" / PACKAGE / node
        assert executable.is_file() and os.access(executable, os.X_OK), executable
        assert f"'{node}'" in executable.read_text()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    share = prefix / "share" / PACKAGE
    for relative in ("package.xml", "launch/cell.launch.py", "config/cell_nodes.yaml",
                     "config/cells/bin_transfer.yaml", "models/kuka_iiwa14/model.urdf",
                     *(f"config/{node}.yaml" for node in NODE_EXECUTABLES)):
        assert (share / relative).is_file(), relative


def _sourced(workspace, command: str) -> list[str]:
    return ["sh", "-c", f". {workspace}/install/setup.sh && {command}"]


def test_installed_node_runs_from_the_install_space_and_joins_the_graph(workspace, domain_id,
                                                                        ros_context, tmp_path):
    import rclpy

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["ROS_DOMAIN_ID"] = str(domain_id)
    where = subprocess.run(_sourced(workspace, f"{sys.executable} -c 'import cell_core.node_graph"
                                    " as g, task_node; print(task_node.__file__);"
                                    " print(g.default_node_graph_path())'"),
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    code_path, graph_path = where.stdout.split()
    install = str(workspace / "install" / PACKAGE)
    assert code_path.startswith(install), code_path
    assert graph_path.startswith(install), graph_path

    log = tmp_path / "task_node.log"
    executable = f"{install}/lib/{PACKAGE}/task_node"
    with open(log, "w") as stream:
        popen = subprocess.Popen(
            _sourced(workspace, f"exec {executable} --ros-args -r __node:=installed_task_node"
                     " -p autostart:=false"),
            cwd=tmp_path, env=env, stdout=stream, stderr=subprocess.STDOUT,
            start_new_session=True)
    process = ManagedProcess("installed_task_node", popen, str(log))
    probe = rclpy.create_node("colcon_probe", context=ros_context)
    try:
        deadline = time.monotonic() + 60.0
        seen = False
        while time.monotonic() < deadline and process.alive() and not seen:
            seen = "installed_task_node" in [n for n, _ in probe.get_node_names_and_namespaces()]
            time.sleep(0.2)
        assert seen, process.output()[-2000:]
    finally:
        probe.destroy_node()
        stop_process(process)
