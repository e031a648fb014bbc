"""Acceptance 5 of issue 2 over DDS: the suction cup seals on a box's top-face centre and lifts
it, does not seal on an edge or a steep face, and releases. Ground truth (/sim/objects) is read
here to score the driver; no node of the cell reads it."""

from __future__ import annotations

import numpy as np
import pytest
from driving import execute
from motion import TestKinematics
from scipy.spatial.transform import Rotation
from std_srvs.srv import SetBool

from cell_core.msg_to_numpy import (
    pose_msg_to_matrix,
)

TOP_DOWN_XYZW = (1.0, 0.0, 0.0, 0.0)  # tool z along world -z


def object_poses(probe):
    msg = probe.wait_for(lambda: probe.get("objects"), 30.0, "/sim/objects")
    return [pose_msg_to_matrix(p) for p in msg.poses]


def summary(probe) -> dict:
    msg = probe.wait_for(lambda: probe.get("summary"), 30.0, "/sim/scene_summary")
    return {v.key: v.value for v in msg.values}


def flat_box(probe, cell):
    """The object that is a box lying on its largest face with the highest top: (id, pose)."""
    names = {int(k.split("_")[1]): v.split()[0] for k, v in summary(probe).items()
             if k.startswith("object_")}
    best = None
    for index, pose in enumerate(object_poses(probe)):
        model = cell.objects[names[index]]
        if model.shape != "box" or pose[2, 2] < 0.99:
            continue
        top = pose[2, 3] + model.size_m[2] / 2
        if best is None or top > best[2]:
            best = (index, pose, top, model)
    assert best is not None, "no flat box in this scene"
    return best


def go(probe, arm, goal, fraction=0.3):
    return execute(probe, arm, np.asarray(goal), fraction=fraction)


def suction(probe, on: bool):
    response = probe.call(probe.suction_client, SetBool.Request(data=on))
    assert response.success, response.message


@pytest.fixture(scope="module")
def suction_sim(request, ros_context, domain_id, tmp_path_factory, cell):
    from conftest import running_sim_bridge

    request.getfixturevalue("robot_description_ok")
    with running_sim_bridge(ros_context, domain_id, tmp_path_factory.mktemp("suction"),
                            {"cameras_enabled": False, "object_count": 4, "seed": 3}) as run:
        yield run[0], cell, TestKinematics(cell.arm)


def approach(probe, cell, kinematics, target_xyz, quat_xyzw, clearance_m=0.08):
    arm = cell.arm
    q_now = probe.last_joint_state()[1]
    axis = Rotation.from_quat(quat_xyzw).as_matrix()[:, 2]
    above = np.asarray(target_xyz) - axis * clearance_m
    q_above = kinematics.ik(above, quat_xyzw, q_now)
    go(probe, arm, q_above)
    q_contact = kinematics.ik(target_xyz, quat_xyzw, q_above)
    go(probe, arm, q_contact, fraction=0.1)
    return q_above


def test_seal_on_box_centre_lifts_it_and_release_drops_it(suction_sim):
    probe, cell, kinematics = suction_sim
    index, pose, top, _ = flat_box(probe, cell)
    target = np.array([pose[0, 3], pose[1, 3], top - 0.002])  # cup pressed 2 mm into its bellows
    suction(probe, True)
    q_above = approach(probe, cell, kinematics, target, TOP_DOWN_XYZW)
    probe.wait_for(lambda: probe.get("vacuum") and probe.get("vacuum").data, 10.0, "vacuum")
    z_before = object_poses(probe)[index][2, 3]
    go(probe, cell.arm, q_above, fraction=0.2)
    probe.wait_sim_time(0.3)
    lifted = object_poses(probe)[index]
    assert probe.get("vacuum").data
    assert lifted[2, 3] - z_before > 0.07, (z_before, lifted[2, 3])
    suction(probe, False)
    probe.wait_for(lambda: not probe.get("vacuum").data, 10.0, "vacuum off")
    probe.wait_sim_time(1.0)
    assert object_poses(probe)[index][2, 3] < lifted[2, 3] - 0.03  # it fell


@pytest.mark.parametrize("case", ["edge", "steep"])
def test_no_seal_on_edge_or_steep_face(suction_sim, case):
    probe, cell, kinematics = suction_sim
    suction(probe, False)
    probe.wait_sim_time(1.0)  # anything dropped before settles
    index, pose, top, model = flat_box(probe, cell)
    centre = np.array([pose[0, 3], pose[1, 3], top - 0.002])
    if case == "edge":
        # Cup centre on the middle of a long edge: half of the lip hangs over the side.
        target = centre + pose[:3, 1] * model.size_m[1] / 2
        quat = TOP_DOWN_XYZW
    else:
        target = centre + np.array([0.0, 0.0, 0.004])
        quat = (Rotation.from_quat(TOP_DOWN_XYZW) * Rotation.from_euler("x", 35, degrees=True)
                ).as_quat()
    z_before = object_poses(probe)[index][2, 3]
    suction(probe, True)
    q_above = approach(probe, cell, kinematics, target, quat)
    probe.wait_sim_time(0.5)
    assert not probe.get("vacuum").data
    go(probe, cell.arm, q_above, fraction=0.2)
    assert not probe.get("vacuum").data
    assert abs(object_poses(probe)[index][2, 3] - z_before) < 0.03  # nothing attached
    suction(probe, False)


