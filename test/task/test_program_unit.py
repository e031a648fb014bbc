"""The task program's own decisions, without a graph: a fake CellIo records what it is asked."""

from __future__ import annotations

import numpy as np
import pytest

from task_node.grasp import toward_vertical, turned_about_z
from task_node.program import BinTransferProgram, ExecutionFailed, TaskFailed, TaskSettings


class FakePlan:
    def __init__(self, name: str, failed: bool = False):
        self.name, self.failed, self.reason = name, failed, "no path" if failed else ""
        self.ideal_duration_s = 1.0
        self.requested_s = self.answered_s = 0.0


class FakeIo:
    """Executes plans from a script: each plan name maps to 'ok' or 'refused'."""

    def __init__(self, outcomes: dict[str, list[str]], unplannable: tuple[str, ...] = ()):
        self.outcomes = outcomes
        self.unplannable = unplannable
        self.executed: list[str] = []
        self.requests = 0
        self.rests = 0

    def now_s(self) -> float:
        return 0.0

    def arm_moving(self) -> bool:
        return True

    def wait_rest(self, timeout_s: float) -> None:
        self.rests += 1

    def wait_plan(self, key, timeout_s):
        return FakePlan(key, failed=key in self.unplannable)

    def execute(self, plan, contact=False):
        outcome = self.outcomes[plan.name].pop(0)
        self.executed.append(f"{plan.name}:{outcome}")
        if outcome == "refused":
            raise ExecutionFailed("refused")
        return np.zeros(7)

    def replan(self) -> str:
        self.requests += 1
        return f"replan{self.requests}"


def program(io) -> BinTransferProgram:
    return BinTransferProgram(io, TaskSettings(motion_retries=2))


def test_a_refused_move_is_planned_again_from_where_the_arm_rests():
    io = FakeIo({"lift": ["refused"], "replan1": ["refused"], "replan2": ["ok"]})
    task = program(io)
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    task._execute_replanning(FakePlan("lift"), io.replan, "lift", record)
    assert io.executed == ["lift:refused", "replan1:refused", "replan2:ok"]
    assert io.rests == 2  # each replan waits for the arm to rest first


def test_retries_are_bounded_and_the_failure_is_raised():
    io = FakeIo({"lift": ["refused"], "replan1": ["refused"], "replan2": ["refused"]})
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    with pytest.raises(ExecutionFailed):
        program(io)._execute_replanning(FakePlan("lift"), io.replan, "lift", record)
    assert len(io.executed) == 3


def test_a_plan_refused_by_the_planner_is_asked_for_again_from_rest():
    io = FakeIo({"replan2": ["ok"]}, unplannable=("replan1",))
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    program(io)._execute_replanning(FakePlan("lift", failed=True), io.replan, "lift", record)
    assert io.executed == ["replan2:ok"] and io.rests == 2


def test_a_plan_that_cannot_be_made_is_a_task_failure():
    io = FakeIo({}, unplannable=("replan1", "replan2"))
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    with pytest.raises(TaskFailed, match="no lift motion"):
        program(io)._execute_replanning(FakePlan("lift", failed=True), io.replan, "lift", record)
    assert io.executed == []


def test_place_slot_before_the_target_camera_looked_is_the_least_filled():
    task = program(FakeIo({}))
    named = {"above_source": 0, "above_target": 0, "above_target_1": 0, "above_target_2": 0}
    task._placed_area = {"above_target": 0.03, "above_target_1": 0.01}
    assert task._place_slot(named, 0.05) == ("above_target_2", None)
    task._placed_area["above_target_2"] = 0.02
    assert task._place_slot(named, 0.05) == ("above_target_1", None)


def test_turned_about_z_keeps_the_approach_axis():
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]])  # tool pointing down
    turned = turned_about_z(pose, np.pi / 2)
    assert np.allclose(turned[:3, 2], pose[:3, 2])
    assert np.allclose(turned[:3, 0], pose[:3, 1])


def test_toward_vertical_relieves_tilt_up_to_the_limit_and_keeps_the_point():
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = (Rotation.from_euler("y", 30, degrees=True)
                    * Rotation.from_euler("x", 180, degrees=True)).as_matrix()
    pose[:3, 3] = (0.5, -0.3, 0.1)
    relieved = toward_vertical(pose, 10.0)
    tilt = np.degrees(np.arccos(-relieved[2, 2]))
    assert tilt == pytest.approx(20.0, abs=1e-6)
    assert np.allclose(relieved[:3, 3], pose[:3, 3])
    assert np.allclose(relieved[:3, :3] @ relieved[:3, :3].T, np.eye(3))
    slight = toward_vertical(pose, 45.0)  # never past vertical
    assert slight[2, 2] == pytest.approx(-1.0)


def test_place_slot_is_where_the_target_pile_is_lowest():
    from cell_core.height_grid import HeightGrid

    class Io(FakeIo):
        def tool_pose(self, q):
            pose = np.eye(4)
            pose[:2, 3] = q
            return pose

    top = np.full((4, 2), 0.01)
    top[0, :] = 0.12  # a pile at the -x end
    top[3, 1] = np.nan  # unseen: counts as the rim
    grid = HeightGrid((0.0, 0.0), 0.0, 0.1, top)
    task = program(Io({}))
    task._target_heights = grid
    named = {"above_target": np.array([0.0, 0.0]), "above_target_1": np.array([-0.15, 0.0]),
             "above_target_2": np.array([0.15, 0.05])}
    slot, pile = task._place_slot(named, 0.03)
    assert slot == "above_target" and pile == pytest.approx(0.01)
    task._target_heights = HeightGrid((0.0, 0.0), 0.0, 0.1, np.full((4, 2), 0.05))
    task._placed_area = {"above_target": 0.02, "above_target_1": 0.01}
    assert task._place_slot(named, 0.03)[0] == "above_target_2"  # level: least placed there


def test_height_grid_round_trips_and_refuses_garbage():
    from cell_core.height_grid import HeightGrid, HeightGridError

    top = np.array([[0.01, 0.123], [np.nan, 0.2]])
    grid = HeightGrid((0.4366, 0.3664), 2.2689, 0.04, top)
    back = HeightGrid.decode(grid.encode())
    assert np.allclose(back.top_z_m, top, equal_nan=True, atol=5e-4)
    assert back.center_xy_m == pytest.approx(grid.center_xy_m, abs=5e-4)
    with pytest.raises(HeightGridError, match="not a height grid"):
        HeightGrid.decode("2x2@40:1,2:nonsense")
