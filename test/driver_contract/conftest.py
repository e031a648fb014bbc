"""The driver under test: sim_bridge_node and mock_driver_node by default, or the driver the
``--driver-command`` option (or ``CELL_DRIVER_COMMAND``) starts, e.g.

    ./cell test test/driver_contract --driver-command "ros2 run my_iiwa_driver driver_node"

The command runs in the test's ROS_DOMAIN_ID (LOCALHOST discovery) in its own process group and
is stopped at the end. ``CELL_DRIVER_CAMERAS=1`` makes the camera items required (default for
sim_bridge_node), ``0`` skips them (a driver without cameras, like the mock by default); unset,
they are checked when the driver publishes images.
"""

from __future__ import annotations

import os
import shlex
from dataclasses import dataclass

import pytest
from graph_probe import GraphProbe

from cell_launcher.processes import NodeProcesses

BUILT_IN = {
    # real time: rates and the e-stop deadline are judged in the driver's own time, as on a
    # real robot; no objects, so nothing can seal on the cup. The cameras stream at their
    # described rate (the cell's default streams slowly and captures on request).
    "sim_bridge_node": {"real_time_factor": 1.0, "object_count": 0, "cameras_enabled": True,
                        "camera_rate_hz": 0.0},
    "mock_driver_node": {},
}


@dataclass
class DriverUnderTest:
    name: str
    probe: GraphProbe
    process: object
    arm: object
    cameras: bool | None  # True: required, False: absent, None: check if published


def pytest_generate_tests(metafunc):
    if "driver" in metafunc.fixturenames:
        command = metafunc.config.getoption("--driver-command")
        names = ["external"] if command else list(BUILT_IN)
        metafunc.parametrize("driver", names, indirect=True, scope="module")


@pytest.fixture(scope="module")
def driver(request, ros_context, domain_id, tmp_path_factory, cell):
    request.getfixturevalue("robot_description_ok")
    name = request.param
    cameras_env = os.environ.get("CELL_DRIVER_CAMERAS")
    cameras = {"1": True, "0": False}.get(cameras_env) if cameras_env is not None else None
    log_dir = tmp_path_factory.mktemp(f"driver_{name}")
    with NodeProcesses(domain_id, log_dir=str(log_dir)) as processes:
        if name == "external":
            command = shlex.split(request.config.getoption("--driver-command"))
            process = processes.start("driver", command)
        else:
            process = processes.start_node(name, parameters=BUILT_IN[name])
            if cameras is None:
                cameras = name == "sim_bridge_node"
        probe = GraphProbe(ros_context, f"contract_probe_{name}")
        try:
            try:
                probe.wait_for_graph(timeout_s=60.0)
                probe.wait_for_trajectory_path()
            except TimeoutError as error:
                raise AssertionError(f"{error}; driver log:\n{process.output()[-3000:]}"
                                     ) from error
            yield DriverUnderTest(name, probe, process, cell.arm, cameras)
        finally:
            probe.close()
