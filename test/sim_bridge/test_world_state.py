"""The world kept across a restart of sim_bridge_node (sim_bridge_node/world_state.py): saved
atomically, read back exactly, refused by name when it is not a saved world or not of this
scene, and restored into a new bridge: objects where they were, the arm holding, suction off,
sim time going on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_bridge_node.bridge import SimBridge
from sim_bridge_node.config import SimBridgeConfig
from sim_bridge_node.world_state import (
    WorldState,
    WorldStateError,
    load_state,
    save_state,
)


def _state(**changes) -> WorldState:
    values = dict(seed=7, models=("can", "cube"), time_s=12.5,
                  joint_positions_rad=(0.1, -0.2, 0.3, -1.2, 0.0, 1.0, 0.5),
                  object_poses=(((0.4, -0.3, 0.05), (0.0, 0.0, 0.0, 1.0)),
                                ((0.5, -0.35, 0.03), (0.0, 0.0, 0.7071068, 0.7071068))))
    values.update(changes)
    return WorldState(**values)


def test_saved_state_reads_back_exactly_and_a_missing_file_is_none(tmp_path):
    path = str(tmp_path / "run" / "sim_state.json")
    assert load_state(path) is None
    save_state(path, _state())
    assert load_state(path) == _state()
    save_state(path, _state(time_s=13.0))  # replaced, no temporary left beside it
    assert load_state(path).time_s == 13.0
    assert [p.name for p in (tmp_path / "run").iterdir()] == ["sim_state.json"]


@pytest.mark.parametrize("content, says", [
    ("{not json", "not a saved world"),
    (json.dumps({"format": "something else"}), "format 'something else'"),
    (json.dumps({"format": "pick_place_cell.sim_world_state/1", "seed": 1}),
     "missing or malformed field"),
])
def test_what_is_not_a_saved_world_is_refused_naming_the_file(tmp_path, content, says):
    path = tmp_path / "sim_state.json"
    path.write_text(content)
    with pytest.raises(WorldStateError, match=says) as raised:
        load_state(str(path))
    assert str(path) in str(raised.value)


def test_a_state_with_a_nan_or_a_pose_per_missing_object_is_refused(tmp_path):
    path = str(tmp_path / "sim_state.json")
    save_state(path, _state(time_s=float("nan")))
    with pytest.raises(WorldStateError, match="not finite"):
        load_state(path)
    save_state(path, _state(models=("can", "cube", "jar")))
    with pytest.raises(WorldStateError, match="2 poses for 3 objects"):
        load_state(path)


def test_a_new_bridge_resumes_the_saved_world(cell):
    config = SimBridgeConfig.defaults(seed=3, object_count=4, cameras_enabled=False,
                                      randomize_bins=False)
    first = SimBridge(cell, config)
    try:
        # The world moves on: the arm away from home, an object carried off.
        moved = np.array(cell.arm.home_positions_rad) + 0.2
        first.world.reset_joints(moved)
        first.controller.hold_at(moved)
        first.client.resetBasePositionAndOrientation(first.world.object_ids[0],
                                                     (0.5, 0.4, 0.2), (0, 0, 0, 1))
        for _ in range(24):
            first.step()
        saved = first.capture_state()
    finally:
        first.close()
    second = SimBridge(cell, config)  # as a respawned node builds it: the scene from the seed
    try:
        assert not np.allclose(second.world.object_poses_world()[0][0], saved.object_poses[0][0],
                               atol=0.01)
        second.set_suction(True)
        second.restore_state(saved, saved.time_s + 0.2)
        assert second.time_s == pytest.approx(saved.time_s + 0.2)
        for (position, orientation), (p, q) in zip(second.world.object_poses_world(),
                                                   saved.object_poses, strict=True):
            np.testing.assert_allclose(position, p, atol=1e-9)
            np.testing.assert_allclose(orientation, q, atol=1e-9)
        np.testing.assert_allclose(second.joint_state()[0], saved.joint_positions_rad,
                                   atol=1e-9)
        assert not second.suction.suction_on
        for _ in range(48):  # it holds there: nothing left of a trajectory
            second.step()
        np.testing.assert_allclose(second.joint_state()[0], saved.joint_positions_rad,
                                   atol=2e-3)
        with pytest.raises(WorldStateError, match="seed 4"):
            second.restore_state(_state(seed=4, models=saved.models), 0.0)
    finally:
        second.close()


def test_each_hold_is_logged_with_how_it_ended_and_its_peak_load(cell):
    from sim_bridge_node.suction import HoldEnd

    config = SimBridgeConfig.defaults(seed=3, object_count=2, cameras_enabled=False,
                                      randomize_bins=False)
    bridge = SimBridge(cell, config)
    try:
        client, body = bridge.client, bridge.world.object_ids[0]
        mass_kg = client.getDynamicsInfo(body, -1)[0]

        def under_the_cup():  # the object's top face 2 mm into the lip, at rest
            tool = bridge.world.tool_pose_world()
            low, high = client.getAABB(body)
            half_z = (high[2] - low[2]) / 2
            position = tool[:3, 3] + np.array([0.0, 0.0, -half_z + 0.002])
            client.resetBasePositionAndOrientation(body, position.tolist(), (0, 0, 0, 1))
            client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
        assert bridge.world.tool_pose_world()[2, 2] < -0.99  # the cup points down at home
        under_the_cup()
        bridge.set_suction(True)
        for _ in range(48):
            bridge.step()
        assert bridge.suction.held_body == body
        bridge.set_suction(False)
        (released,) = bridge.suction.hold_log
        assert released.end is HoldEnd.RELEASED and released.object_index == 0
        assert 0.7 * mass_kg * 9.81 < released.peak_load_n < 1.5 * mass_kg * 9.81, released
        # Too heavy for the cup: torn off, the peak above the holding force.
        client.changeDynamics(body, -1, mass=6.0)
        under_the_cup()
        bridge.set_suction(True)
        for _ in range(48):
            bridge.step()
        torn = bridge.suction.hold_log[-1]
        assert torn.end is HoldEnd.OVERLOAD and bridge.suction.held_body is None
        assert torn.peak_load_n > bridge.suction.tool.max_holding_force_n
    finally:
        bridge.close()
