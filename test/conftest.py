"""Shared fixtures. Every run gets its own ROS_DOMAIN_ID and LOCALHOST discovery, set here
before any rclpy context exists, and every process a test starts is reaped by NodeProcesses."""

from __future__ import annotations

import os
import random

import pytest

DOMAIN_ID = random.SystemRandom().randint(1, 100)
os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

ROBOT_DESCRIPTION_DIR = os.path.join("test", "robot_description")
_description_failures: list[str] = []


def pytest_collection_modifyitems(session, config, items):
    """The robot-description check runs before any simulation test."""
    items.sort(key=lambda item: ROBOT_DESCRIPTION_DIR not in str(item.fspath))


def pytest_runtest_logreport(report):
    if report.failed and ROBOT_DESCRIPTION_DIR in report.nodeid.replace("/", os.sep):
        _description_failures.append(report.nodeid)


@pytest.fixture(scope="session")
def domain_id() -> int:
    return DOMAIN_ID


@pytest.fixture(scope="session")
def robot_description_ok():
    if _description_failures:
        pytest.fail("robot description check failed: " + ", ".join(_description_failures))


@pytest.fixture(scope="session")
def ros_context():
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture(scope="session")
def cell():
    from cell_core.description import load_cell_description

    return load_cell_description()


def pytest_addoption(parser):
    parser.addoption(
        "--driver-command", default=os.environ.get("CELL_DRIVER_COMMAND", ""),
        help="test/driver_contract/ against the driver this command starts (it joins the "
             "test's ROS_DOMAIN_ID); default: sim_bridge_node and mock_driver_node")
