"""The task program's own decisions, without a graph: a fake CellIo records what it is asked."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from task_node.attempts import AttemptCounts
from task_node.grasp import along_tool_z, toward_vertical, turned_about_z
from task_node.program import (
    BinTransferProgram,
    ExecutionFailed,
    PickRecord,
    PlannedPick,
    TaskFailed,
    TaskSettings,
)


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

    measured_bins: dict = {}

    def bin_pose(self, name):
        from cell_core.description import BinPose

        return BinPose((5.0, 5.0), 0.0, (0.44, 0.32, 0.16))  # far from every pick here

    def measured_bin_pose(self, name):
        return self.measured_bins.get(name)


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


def test_a_retreat_without_a_seal_that_fails_is_planned_again_from_where_the_arm_rests():
    class RetreatIo(FakeIo):
        def current_q(self):
            return np.zeros(7)

        def plan_cartesian(self, start, poses, options):
            assert options == "start=planned" and poses == ["up"]
            return self.replan()

    io = RetreatIo({"lift": ["refused"], "replan1": ["ok"]})
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    program(io)._retreat(FakePlan("lift"), ["up"], np.zeros(7), record)
    assert io.executed == ["lift:refused", "replan1:ok"] and io.rests == 1


def test_a_retreat_that_ends_in_another_posture_is_followed_by_a_move_onto_above_source():
    """The next descend is planned from above_source: a retreat that ends off it (the posture
    its straight line leaves the arm in, or a raised lift's end) is followed by a joint move
    onto it, and one that ends on it is not."""
    class RetreatIo(FakeIo):
        def __init__(self, outcomes):
            super().__init__(outcomes)
            self.goals = []

        def current_q(self):
            return np.zeros(7)

        def plan_joint(self, start, goal, options):
            self.goals.append((np.asarray(goal), options))
            return self.replan()

    above_source = np.full(7, 0.3)
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    io = RetreatIo({"lift": ["ok"], "replan1": ["ok"]})
    lift = FakePlan("lift")
    lift.final_q = above_source + np.array([0, 0, 0.02, -0.01, 0, 0.015, 0])
    program(io)._retreat(lift, ["up"], above_source, record)
    assert io.executed == ["lift:ok", "replan1:ok"]
    assert len(io.goals) == 1 and np.array_equal(io.goals[0][0], above_source)
    assert io.goals[0][1] == "start=planned"
    io = RetreatIo({"lift": ["ok"]})
    lift.final_q = above_source + 0.0005  # a lift along the line it came down
    program(io)._retreat(lift, ["up"], above_source, record)
    assert io.executed == ["lift:ok"] and io.goals == []


class ContactIo(FakeIo):
    """Moves into contact; configurations are tool positions (x, y, z). The driver does not
    run the first ``not_run`` moves it is sent (the arm stays where it is); the others end at
    ``stop_at`` (an object in the way) or at the plan's end."""

    def __init__(self, not_run: int, stop_at=None):
        super().__init__({})
        self.q = np.array([0.5, -0.4, 0.45])
        self.not_run, self.stop_at = not_run, stop_at
        self.asked: list = []

    def tool_pose(self, q):
        pose = np.eye(4)
        pose[:3, 3] = np.asarray(q, dtype=float)[:3]
        return pose

    def current_q(self):
        return self.q.copy()

    def execute(self, plan, contact=False):
        assert contact
        self.executed.append(plan.name)
        if self.not_run > 0:
            self.not_run -= 1
        else:
            self.q = np.array(plan.final_q if self.stop_at is None else self.stop_at)
        return self.current_q()

    def plan_cartesian(self, start, poses, options):
        self.asked.append((np.array(start), poses, options))
        return self.replan()

    def wait_plan(self, key, timeout_s):
        plan = FakePlan(key)
        plan.final_q = np.array([0.5, -0.4, 0.12])
        plan.request, plan.options = ("cartesian", ["pre", "contact"]), "start=planned"
        return plan


def descend_plan():
    plan = FakePlan("descend")
    plan.final_q = np.array([0.5, -0.4, 0.12])
    plan.request, plan.options = ("cartesian", ["pre", "contact"]), "start=planned;blend_m=0.02"
    return plan


def test_a_descend_the_driver_did_not_run_is_planned_again_from_where_the_arm_rests():
    """Refused, the arm stands where it stood: that is no contact (taken for one, the cup was
    grasped 0.3 m above its pick). The same request is asked for again from where the arm
    rests, and the move that then runs ends on the object."""
    from task_node.program import PickRecord

    io = ContactIo(not_run=1, stop_at=[0.5, -0.4, 0.13])
    at = program(io)._execute_into_contact(descend_plan(), "descend", PickRecord(1))
    assert io.executed == ["descend", "replan1"]
    assert len(io.asked) == 1
    start, poses, options = io.asked[0]
    assert np.array_equal(start, [0.5, -0.4, 0.45])
    assert poses == ["pre", "contact"] and options == "start=planned;blend_m=0.02"
    assert at == pytest.approx([0.5, -0.4, 0.13])  # stopped on the object, 1 cm short


def test_a_move_into_contact_that_ran_is_never_planned_again():
    from task_node.program import PickRecord

    for stop_z in (0.446, 0.40, 0.12):  # 4 mm down, 5 cm down, at its end
        io = ContactIo(not_run=0, stop_at=[0.5, -0.4, stop_z])
        at = program(io)._execute_into_contact(descend_plan(), "descend", PickRecord(1))
        assert io.executed == ["descend"] and io.asked == []
        assert at == pytest.approx([0.5, -0.4, stop_z])


def test_a_descend_the_driver_never_runs_is_raised_after_the_retries():
    from task_node.program import MoveNotRun, PickRecord

    io = ContactIo(not_run=10)
    with pytest.raises(MoveNotRun, match="did not run the descend .*3 times"):
        program(io)._execute_into_contact(descend_plan(), "descend", PickRecord(1))
    assert io.executed == ["descend", "replan1", "replan2"]  # motion_retries=2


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


def test_a_plan_left_unanswered_is_asked_for_again_from_rest_and_the_failure_raised_after():
    io = FakeIo({}, unplannable=("replan1",))
    record = PickRecord(1)
    plan = program(io)._planned_again(FakePlan("return", failed=True), io.replan, "return",
                                      record)
    assert plan.name == "replan2" and io.rests == 2 and "return asked for again" in record.note
    io = FakeIo({}, unplannable=("replan1", "replan2"))
    with pytest.raises(TaskFailed, match="no return motion: no path .3 times"):
        program(io)._planned_again(FakePlan("return", failed=True), io.replan, "return",
                                   PickRecord(1))
    assert io.requests == 2
    io = FakeIo({})
    assert program(io)._planned_again(FakePlan("return"), io.replan, "return",
                                      PickRecord(1)).name == "return" and io.requests == 0


class PlanarIo(FakeIo):
    """Named configurations are tool positions (x, y); the tool points down, its x along x."""

    def tool_pose(self, q):
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:2, 3] = q
        return pose


def test_place_spot_before_the_target_camera_looked_is_over_the_least_filled_slot():
    task = program(PlanarIo({}))
    named = {"above_source": np.zeros(2), "above_target": np.zeros(2),
             "above_target_1": np.array([0.1, 0.0]), "above_target_2": np.array([0.0, 0.1])}
    task._placed_area = {"above_target": 0.03, "above_target_1": 0.01}
    spot = task._place_spot(named, (0.05, 0.05, 0.05))
    assert spot.slot == "above_target_2" and spot.support_z_m is None
    assert spot.xy_world == pytest.approx([0.0, 0.1])
    task._placed_area["above_target_2"] = 0.02
    assert task._place_spot(named, (0.05, 0.05, 0.05)).slot == "above_target_1"


def test_place_spot_after_a_look_is_off_the_pile_and_counts_what_was_let_go_since():
    from cell_core.height_grid import HeightGrid
    task = program(PlanarIo({}))
    top = np.full((10, 8), 0.01)
    top[:5, :] = 0.12  # a pile over the -x half
    task._target_heights = HeightGrid((0.0, 0.0), 0.0, 0.04, top)
    named = {"above_source": np.zeros(2), "above_target": np.zeros(2),
             "above_target_1": np.array([-0.1, 0.0]), "above_target_2": np.array([0.1, 0.0])}
    spot = task._place_spot(named, (0.06, 0.06, 0.04))
    assert spot.support_z_m == pytest.approx(0.01) and spot.xy_world[0] > 0.03
    from task_node.placement import LetGo
    task._unseen_placements = [  # all of the +x half
        LetGo(3, np.array([0.1, 0.0]), np.array([1.0, 0.0]), (0.2, 0.32), 0.3)]
    assert task._place_spot(named, (0.06, 0.06, 0.04)).support_z_m == pytest.approx(0.12)


def test_placements_keep_inside_the_target_bin_perception_measured():
    """Before perception has measured the target bin, a placement keeps inside the smallest
    bin the cell allows; after, inside the bin as measured (seed 10's, 3 cm larger each way,
    had room on its floor that the smallest did not)."""
    from cell_core.description import BinPose
    from cell_core.height_grid import HeightGrid
    io = PlanarIo({})
    task = program(io)
    task._target_heights = HeightGrid((0.0, 0.0), 0.0, 0.04, np.full((11, 8), 0.01))
    named = {"above_source": np.zeros(2), "above_target": np.zeros(2)}
    long_box = (0.39, 0.2, 0.05)  # longer than the smallest bin less its wall margins
    assert task._place_spot(named, long_box).support_z_m is None  # fits nowhere: a slot
    io.measured_bins = {"target": BinPose((0.0, 0.0), 0.0, (0.44, 0.32, 0.16))}
    spot = task._place_spot(named, long_box)
    assert spot.support_z_m == pytest.approx(0.01)
    assert abs(spot.xy_world[0]) <= 0.44 / 2 - 0.02 - 0.39 / 2 + 1e-9
    io.measured_bins = {"target": BinPose((0.0, 0.0), 0.0, (0.42, 0.32, 0.16))}
    assert task._place_spot(named, long_box).support_z_m is None  # 2 mm too short


def test_turned_about_z_keeps_the_approach_axis():
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]])  # tool pointing down
    turned = turned_about_z(pose, np.pi / 2)
    assert np.allclose(turned[:3, 2], pose[:3, 2])
    assert np.allclose(turned[:3, 0], pose[:3, 1])


def test_toward_vertical_relieves_tilt_up_to_the_limit_and_keeps_the_point():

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


def test_a_pick_by_a_wall_is_approached_leaning_away_from_it():
    """Within wall_tilt_within_m of a wall, on a level face: the tool leans 12 deg into the
    bin about the lip centre; near two walls (a corner), away from both; a tilted face, or a
    pick away from the walls, as it was."""
    from cell_core.description import BinPose
    from task_node.grasp import tilted_from_walls

    bin_pose = BinPose((0.5, -0.4), np.radians(50.0), (0.44, 0.32, 0.16))
    to_world = bin_pose.matrix

    def down_at(x_local, y_local):
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = (to_world @ [x_local, y_local, 0.07, 1.0])[:3]
        return pose

    def lean(pose):  # where the tool's up axis (-z) points, in the bin's axes
        return to_world[:3, :3].T @ -pose[:3, 2]

    by_wall = down_at(0.22 - 0.0175, 0.0)  # 17.5 mm from the +x wall
    tilted = tilted_from_walls(by_wall, by_wall, bin_pose, 0.023, 12.0, 3.0)
    np.testing.assert_allclose(tilted[:3, 3], by_wall[:3, 3])  # about the lip centre
    up = lean(tilted)
    assert np.degrees(np.arccos(up[2])) == pytest.approx(12.0)
    assert up[0] < -0.2 and abs(up[1]) < 1e-9  # leaning in, away from the +x wall
    corner = down_at(-0.22 + 0.02, 0.16 - 0.02)
    up = lean(tilted_from_walls(corner, corner, bin_pose, 0.023, 12.0, 3.0))
    assert up[0] > 0.1 and up[1] < -0.1 and up[0] == pytest.approx(-up[1])
    middle = down_at(0.0, 0.05)
    np.testing.assert_allclose(tilted_from_walls(middle, middle, bin_pose, 0.023, 12.0, 3.0),
                               middle)

    face_tilted = by_wall.copy()  # a face 5 deg off level
    face_tilted[:3, :3] = Rotation.from_euler("x", 5.0, degrees=True).as_matrix() @ \
        by_wall[:3, :3]
    np.testing.assert_allclose(tilted_from_walls(by_wall, face_tilted, bin_pose, 0.023, 12.0,
                                                 3.0), by_wall)
    outside = down_at(0.25, 0.0)  # beyond the wall: not this bin's pick
    np.testing.assert_allclose(tilted_from_walls(outside, outside, bin_pose, 0.023, 12.0, 3.0),
                               outside)


def test_a_pick_by_a_wall_moves_along_its_face_away_from_it_as_far_as_the_lip_stays_on():
    """grasp.shifted_from_walls: a level box face by a wall, moved into the bin until the lip
    is the margin inside the face's far edge (or the cap); in a corner, away from both walls;
    a can's end disc tilted toward the wall, along the disc to its rim less lip and margin; a
    lying can along its top line; unmoved on a can lying along the wall, away from the walls,
    or on a face no wider than the lip."""
    from cell_core.description import BinPose
    from task_node.grasp import SeenObject, shifted_from_walls

    bin_pose = BinPose((0.5, -0.4), np.radians(50.0), (0.44, 0.32, 0.16))
    to_world = bin_pose.matrix

    def in_bin(x_local, y_local, z=0.07):
        return (to_world @ [x_local, y_local, z, 1.0])[:3]

    def down_at(point, rotation=None):
        pose = np.eye(4)
        pose[:3, :3] = (np.eye(3) if rotation is None else rotation) @ np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = point
        return pose

    def box(centre, size, rotation=None, cylinder=False):
        pose = np.eye(4)
        pose[:3, :3] = to_world[:3, :3] @ (np.eye(3) if rotation is None else rotation)
        pose[:3, 3] = centre
        return SeenObject("box", pose, np.asarray(size, dtype=float), cylinder)

    def shift(pick, seen, max_m=0.03):
        return shifted_from_walls(pick, seen, bin_pose, 0.08, 0.015, 0.005, max_m)

    # A 5 cm cube against the +x wall, picked at its top's centre, 25 mm from the wall:
    # 25 - 15 - 5 = 5 mm of room toward -x.
    cube = box(in_bin(0.195, 0.0, 0.025), [0.05, 0.05, 0.05])
    pick = down_at(in_bin(0.195, 0.0, 0.05))
    moved, shift_m = shift(pick, cube)
    assert shift_m == pytest.approx(0.005)
    np.testing.assert_allclose(to_world[:3, :3].T @ (moved[:3, 3] - pick[:3, 3]),
                               [-0.005, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(moved[:3, :3], pick[:3, :3])
    # A shoe box's top across the wall, 75 mm from it: the cap, not the face's 55 mm of room.
    shoe = box(in_bin(0.145, 0.0, 0.05), [0.15, 0.25, 0.10])
    assert shift(down_at(in_bin(0.145, 0.0, 0.10)), shoe)[1] == pytest.approx(0.03)
    assert shift(down_at(in_bin(0.145, 0.0, 0.10)), shoe, max_m=0.5)[1] == \
        pytest.approx(0.055)
    # In the (+x, -y) corner: inward along both, as far as the tighter side allows.
    corner = box(in_bin(0.15, -0.09, 0.05), [0.15, 0.25, 0.10])
    moved, shift_m = shift(down_at(in_bin(0.15, -0.09, 0.10)), corner)
    step = to_world[:3, :3].T @ (moved[:3, 3] - in_bin(0.15, -0.09, 0.10))
    assert step[0] < 0.0 and step[1] > 0.0 and step[0] == pytest.approx(-step[1])
    assert shift_m == pytest.approx(0.03)
    # A can leaning 30 deg toward the +x wall, its end disc's centre 30 mm from it: the pick
    # slides along the tilted disc (not horizontally) until the lip is 5 mm inside its rim.
    lean = Rotation.from_euler("y", 30.0, degrees=True).as_matrix()
    end_centre = in_bin(0.19, 0.0, 0.12)
    can = box(end_centre - to_world[:3, :3] @ lean @ [0, 0, 0.06], [0.066, 0.066, 0.12],
              lean, cylinder=True)
    pick = down_at(end_centre, to_world[:3, :3] @ lean)
    moved, shift_m = shift(pick, can)
    assert shift_m == pytest.approx(0.033 - 0.015 - 0.005)
    step = moved[:3, 3] - pick[:3, 3]
    assert abs(step @ pick[:3, 2]) < 1e-12  # on the disc's plane
    assert (to_world[:3, :3].T @ step)[0] < -0.01  # away from the wall
    # A can lying with its axis toward the wall, picked on its top line: along the line, to
    # the lip 5 mm from the can's end (60 - 15 - 5 = 40 mm; the cap); lying along the wall:
    # no way off it on the line, unmoved.
    toward = box(in_bin(0.14, 0.0, 0.033), [0.066, 0.066, 0.12],
                 Rotation.from_euler("y", 90.0, degrees=True).as_matrix(), cylinder=True)
    pick = down_at(in_bin(0.14, 0.0, 0.066))
    moved, shift_m = shift(pick, toward, max_m=0.5)
    assert shift_m == pytest.approx(0.04)
    np.testing.assert_allclose(to_world[:3, :3].T @ (moved[:3, 3] - pick[:3, 3]),
                               [-0.04, 0.0, 0.0], atol=1e-12)
    lying = box(in_bin(0.19, 0.0, 0.033), [0.066, 0.066, 0.12],
                Rotation.from_euler("x", 90.0, degrees=True).as_matrix(), cylinder=True)
    assert shift(down_at(in_bin(0.19, 0.0, 0.066)), lying)[1] == 0.0
    # Unmoved: a pick away from every wall, a face without room.
    middle = box(in_bin(0.0, 0.0, 0.025), [0.05, 0.05, 0.05])
    assert shift(down_at(in_bin(0.0, 0.0, 0.05)), middle)[1] == 0.0
    narrow = box(in_bin(0.19, 0.0, 0.03), [0.09, 0.035, 0.06])  # a soap bar on its side
    moved, shift_m = shift(down_at(in_bin(0.19, 0.0, 0.06)), narrow)
    assert shift_m == 0.0 and np.allclose(moved[:3, 3], in_bin(0.19, 0.0, 0.06))


def test_height_grid_round_trips_and_refuses_garbage():
    from cell_core.height_grid import HeightGrid, HeightGridError

    top = np.array([[0.01, 0.123], [np.nan, 0.2]])
    grid = HeightGrid((0.4366, 0.3664), 2.2689, 0.04, top)
    back = HeightGrid.decode(grid.encode())
    assert np.allclose(back.top_z_m, top, equal_nan=True, atol=5e-4)
    assert back.center_xy_m == pytest.approx(grid.center_xy_m, abs=5e-4)
    with pytest.raises(HeightGridError, match="not a height grid"):
        HeightGrid.decode("2x2@40:1,2:nonsense")


class HoldingIo(FakeIo):
    """An arm that holds an object when the program starts (its task node was restarted)."""

    def __init__(self):
        super().__init__({"joint1": ["ok"], "cartesian2": ["ok"], "joint3": ["ok"]})
        self.calls: list = []
        self.vacuum_on = True

    def current_q(self):
        return np.zeros(7)

    def tool_pose(self, q):
        pose = np.eye(4)
        pose[2, 3] = 0.45
        return pose

    def plan_joint(self, start, goal, options):
        self.requests += 1
        self.calls.append(("joint", options))
        return f"joint{self.requests}"

    def plan_cartesian(self, start, poses, options):
        self.requests += 1
        self.calls.append(("cartesian", options, round(float(poses[-1][2, 3]), 3)))
        return f"cartesian{self.requests}"

    def set_suction(self, on):
        self.calls.append(("suction", on))
        self.vacuum_on = on

    def wait_vacuum(self, value, timeout_s):
        return self.vacuum_on == value


def test_an_object_held_at_start_is_carried_and_lowered_into_the_source_and_let_go():
    io = HoldingIo()
    settings = TaskSettings(target_rim_z_m=0.17, largest_extent_m=0.2)
    task = BinTransferProgram(io, settings)
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    task._put_back_held(np.ones(7), record)
    lowered_to = round(settings.target_rim_z_m + settings.place_clearance_m, 3)
    assert io.calls == [("joint", "held=envelope;start=planned"),
                        ("cartesian", "start=planned;speed=0.3", lowered_to),
                        ("suction", False), ("joint", "start=planned")]
    assert io.executed == ["joint1:ok", "cartesian2:ok", "joint3:ok"]
    assert task.put_back_at_start and not io.vacuum_on


def test_an_object_held_at_start_over_the_source_already_is_lowered_from_there():
    """Killed between the lift and the transfer: the arm holds at above_source already, and a
    move of no length there (toppra has no timing for it) is not asked for."""
    class ThereIo(HoldingIo):
        def __init__(self):
            super().__init__()
            self.outcomes = {"cartesian1": ["ok"], "joint2": ["ok"]}

        def current_q(self):
            return np.ones(7) + 1e-4
    io = ThereIo()
    task = BinTransferProgram(io, TaskSettings(target_rim_z_m=0.17, largest_extent_m=0.2))
    task._put_back_held(np.ones(7), type("R", (), {"waits": [], "ideal_s": 0.0})())
    assert [c[0] for c in io.calls] == ["cartesian", "suction", "joint"]
    assert io.executed == ["cartesian1:ok", "joint2:ok"] and not io.vacuum_on


class HoldingLowIo(HoldingIo):
    """Holding, with the cup down in the bin: the task node was killed mid-pick."""

    def __init__(self):
        super().__init__()
        self.outcomes = {"cartesian1": ["ok"], "joint2": ["ok"], "cartesian3": ["ok"],
                         "joint4": ["ok"]}

    def tool_pose(self, q):
        pose = np.eye(4)
        if np.any(q):  # above_source is np.ones(7), over (0.3, 0.2); the arm is at 0, low
            pose[:3, 3] = (0.3, 0.2, 0.45)
        else:
            pose[2, 3] = 0.1
        return pose

    def plan_cartesian(self, start, poses, options):
        self.rise_poses = getattr(self, "rise_poses", []) + [poses]
        return super().plan_cartesian(start, poses, options)


def test_an_object_held_low_in_the_bin_at_start_rises_straight_up_before_the_envelope_move():
    io = HoldingLowIo()
    settings = TaskSettings(target_rim_z_m=0.17, largest_extent_m=0.2)
    task = BinTransferProgram(io, settings)
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    task._put_back_held(np.ones(7), record)
    assert io.calls[:2] == [("cartesian", "start=planned", 0.45),
                            ("joint", "held=envelope;start=planned")]
    assert io.executed[0] == "cartesian1:ok" and task.put_back_at_start
    up, = [p for p in io.rise_poses[0][1:]]
    assert np.allclose(up[:2, 3], 0.0)  # straight up where the cup is (the fake's tool at 0,0)


def test_a_held_object_that_cannot_rise_straight_goes_out_on_the_diagonal():
    io = HoldingLowIo()
    io.unplannable = ("cartesian1",)  # the straight rise
    io.outcomes = {"cartesian2": ["ok"], "joint3": ["ok"], "cartesian4": ["ok"],
                   "joint5": ["ok"]}
    task = BinTransferProgram(io, TaskSettings(target_rim_z_m=0.17, largest_extent_m=0.2))
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    task._put_back_held(np.ones(7), record)
    assert io.executed[:2] == ["cartesian2:ok", "joint3:ok"] and task.put_back_at_start


def test_a_request_still_unanswered_outlives_the_answers_nobody_read():
    """A planner killed with requests in flight: those wait through deadlines and resends for
    more than the store's horizon, and sending one again needs its entry."""
    from task_node.request_store import ABANDONED_S, STORE_HORIZON_S, expired

    requested = {"answered_long_ago": 0.0, "pending": 0.0, "answered_recently": 50.0}
    answered = {"answered_long_ago", "answered_recently"}
    assert expired(requested, answered, STORE_HORIZON_S + 40.0) == ["answered_long_ago"]
    assert sorted(expired(requested, answered, ABANDONED_S + 1.0)) == sorted(requested)


def test_a_detection_key_from_elsewhere_on_the_topic_is_oldest_not_an_error():
    from task_node.request_store import stamp_s

    assert stamp_s("812.250001") == 812.250001
    assert stamp_s("perception_node") == float("-inf")


def test_an_object_held_with_the_cup_down_in_a_bin_is_let_go_there_before_any_move():
    # The fake's cup is at (0, 0, 0.1): down in a bin around the origin, rim at 0.17.
    inside = ("source", 0.0, 0.0, 0.5, 0.1, 0.05, 0.17)
    io = HoldingLowIo()
    task = BinTransferProgram(io, TaskSettings(bin_insides=(inside,)))
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    task._put_back_held(np.ones(7), record)
    assert io.calls[0] == ("suction", False)  # before the cup moves at all
    assert io.calls[1] == ("cartesian", "start=planned", 0.45)  # out, for the arm alone
    assert ("joint", "start=planned") in io.calls[2:]
    assert not any("envelope" in str(c) or "speed" in str(c) for c in io.calls)
    assert "source bin" in task.put_back_at_start and not io.vacuum_on
    # Beside that bin, or the cup higher than place_clearance_m above its rim: carried over
    # the source bin and lowered onto the pile there, as before.
    for beside in [("source", 0.2, 0.0, 0.0, 0.1, 0.05, 0.17),
                   ("source", 0.0, 0.0, 0.0, 0.1, 0.05, 0.05)]:
        io = HoldingLowIo()
        task = BinTransferProgram(io, TaskSettings(bin_insides=(beside,)))
        task._put_back_held(np.ones(7), record)
        assert io.calls[0][0] == "cartesian" and ("joint", "held=envelope;start=planned") \
            in io.calls, beside
        assert task.put_back_at_start.startswith("carried")


def test_the_carry_speed_keeps_the_cups_peak_load_within_its_holding_force():
    from task_node.grasp import carry_speed

    def speed(mass_kg, centre):
        return carry_speed(mass_kg, np.array(centre), holding_force_n=40.0, cup_radius_m=0.015,
                           shear_friction=0.5, full_speed_acceleration_m_s2=21.0, slowest=0.3)
    shoe_box = speed(0.6, [0.0, 0.0, 0.05])  # held at its top face's centre
    assert 0.45 < shoe_box < 0.55
    assert speed(0.08, [0.0, 0.0, 0.025]) == 1.0  # a cube
    # Held by its end face, the centre 10 cm under the cup: slower than flat (2.5 cm).
    assert speed(0.35, [0.0, 0.0, 0.10]) < 0.7 < speed(0.35, [0.0, 0.0, 0.025]) == 1.0
    # Off the centre, the weight alone peels: slower, down to the slowest share.
    assert speed(0.6, [0.03, 0.0, 0.05]) < shoe_box
    assert speed(0.6, [0.1, 0.0, 0.05]) == 0.3
    # The peak load at the speed returned is the holding force (the model in the docstring).
    mass, depth, s = 0.6, 0.05, shoe_box
    load = mass * 9.81 + mass * 21.0 * s * (1 / 0.5 + depth / 0.015)
    assert load == pytest.approx(40.0, rel=1e-6)


def test_a_tilted_cup_carries_the_weights_shear_and_moment_and_so_goes_slower():
    """The simulated cup's rule (sim_bridge_node/suction.py) at rest: a shoe box sealed 5.5 cm
    above its centre with the cup tilted 33 deg puts 23 N on the cup (6 N straight down); the
    soak's shoe boxes held so tore off at half speed."""
    from task_node.grasp import carry_speed, still_load_n

    tilt = np.radians(33.0)
    tilted_up = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])  # the world's up, in tool axes
    centre = np.array([0.0, 0.0, 0.055])
    down = still_load_n(0.6, centre, np.array([0.0, 0.0, -1.0]), 0.015, 0.5)
    assert down == pytest.approx(0.6 * 9.81)
    tilted = still_load_n(0.6, centre, tilted_up, 0.015, 0.5)
    expected = 0.6 * 9.81 * (np.cos(tilt) + np.sin(tilt) / 0.5 + 0.055 * np.sin(tilt) / 0.015)
    assert tilted == pytest.approx(expected) and 22.0 < tilted < 24.0
    # Upside down, the cup pushes: no pull, and the weight rests on the lip.
    assert still_load_n(0.6, centre, np.array([0.0, 0.0, 1.0]), 0.015, 0.5) == 0.0

    def speed(up):
        return carry_speed(0.6, centre, holding_force_n=40.0, cup_radius_m=0.015,
                           shear_friction=0.5, full_speed_acceleration_m_s2=21.0, slowest=0.3,
                           up_in_tool=up)
    assert speed(np.array([0.0, 0.0, -1.0])) > 0.45
    mild = np.radians(10.0)
    assert 0.3 < speed(np.array([np.sin(mild), 0.0, -np.cos(mild)])) < \
        speed(np.array([0.0, 0.0, -1.0]))
    assert speed(tilted_up) == 0.3


def test_a_held_object_is_lifted_carried_and_lowered_at_its_carry_speed():
    from task_node.grasp import SeenObject
    from task_node.placement import PlaceChoice

    settings = TaskSettings(object_masses_kg=(("shoe_box", 0.6), ("cube", 0.08)),
                            cup_holding_force_n=40.0)
    task = BinTransferProgram(HoldingIo(), settings)
    contact = np.eye(4)
    contact[:3, :3] = np.diag([1.0, -1.0, -1.0])  # cup down
    contact[:3, 3] = [0.5, 0.0, 0.10]

    def seen(name, size):
        pose = np.eye(4)
        pose[:3, 3] = [0.5, 0.0, 0.10 - size[2] / 2]
        return SeenObject(name, pose, np.array(size), False)
    shoe_box = task._carry_speed(seen("shoe_box", [0.25, 0.15, 0.10]), contact)
    assert 0.45 < shoe_box < 0.55
    # The box tilted 30 deg with the cup on its top face: its weight's moment about the lip
    # and its shear slow it down. (Its centre straight under the lip would have no moment.)
    turn = Rotation.from_euler("x", 30, degrees=True).as_matrix()
    tilted = contact.copy()
    tilted[:3, :3] = turn @ contact[:3, :3]
    box = seen("shoe_box", [0.25, 0.15, 0.10])
    box.pose_world[:3, :3] = turn
    box.pose_world[:3, 3] = tilted[:3, 3] + 0.05 * tilted[:3, 2]
    assert task._carry_speed(box, tilted) == settings.slowest_carry_speed < shoe_box
    assert task._carry_speed(seen("cube", [0.05, 0.05, 0.05]), contact) == 1.0
    assert task._carry_speed(seen("unknown", [0.3, 0.3, 0.3]), contact) == 1.0
    io = task.io
    named = {"above_source": np.zeros(7), "above_target": np.ones(7)}
    spot = PlaceChoice("above_target", np.array([0.1, 0.0]), 0.05)
    task._request_place(named["above_source"], spot, named, "box:0.1,0.1,0.1", 0.1,
                        f";speed={shoe_box:.2f}")
    carrying = [c for c in io.calls if "held=" in c[1]]
    assert carrying and all(f"speed={shoe_box:.2f}" in c[1] for c in carrying)
    returning = [c for c in io.calls if "held=" not in c[1]]
    assert returning and not any("speed" in c[1] for c in returning)  # back empty: full speed


def test_a_long_held_object_is_lifted_above_the_tallest_neighbour_and_carried_from_there():
    from task_node.grasp import SeenObject, top_z_m
    from task_node.placement import PlaceChoice

    def box(z, size, up_axis=2):
        pose = np.eye(4)
        if up_axis == 0:  # standing on its end: its x axis vertical
            pose[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]
        pose[2, 3] = z
        return SeenObject("box", pose, np.array(size), False)
    cereal_on_end = box(0.11, [0.20, 0.14, 0.05], up_axis=0)
    assert top_z_m(cereal_on_end) == pytest.approx(0.21)
    shoe_on_end = box(0.135, [0.25, 0.15, 0.10], up_axis=0)
    detection = type("D", (), {"objects": [shoe_on_end, cereal_on_end]})()
    task = BinTransferProgram(HoldingIo(), TaskSettings(lift_clearance_m=0.03))
    # Held, the shoe box's bottom 0.26 m under the cup at 0.45 m: 0.04 m under the cereal
    # box's top plus the clearance, so the lift ends that much higher.
    assert task._lift_raise_m(shoe_on_end, detection, 0.45 - 0.26) == pytest.approx(0.05)
    assert task._lift_raise_m(shoe_on_end, detection, 0.45 - 0.10) == 0.0  # held flat
    assert task._lift_raise_m(cereal_on_end, detection, 0.10) == pytest.approx(0.12)  # capped
    assert task._lift_raise_m(None, detection, 0.0) == 0.0
    # Its transfer is planned from where the raised lift ends, not from above the source bin.
    io = task.io
    named = {"above_source": np.zeros(7), "above_target": np.ones(7)}
    spot = PlaceChoice("above_target", np.array([0.1, 0.0]), 0.05)
    starts = []
    io.plan_joint = lambda start, goal, options: starts.append(np.asarray(start)) or "joint"
    raised_q = np.full(7, 0.3)
    task._request_place(named["above_source"], spot, named, "box:0.1,0.1,0.1", 0.1,
                        transfer_from=raised_q)
    transfer_start, return_start = starts
    assert np.array_equal(transfer_start, raised_q)
    assert np.array_equal(return_start, named["above_target"])


def test_each_stir_of_a_run_pushes_the_next_highest_object():
    from task_node.grasp import SeenObject
    from task_node.program import stir_target

    def at(name, z):
        pose = np.eye(4)
        pose[2, 3] = z
        return SeenObject(name, pose, np.array([0.1, 0.1, 0.1]), False)
    objects = [at("low", 0.03), at("high", 0.12), at("middle", 0.07)]
    assert [stir_target(objects, k).name for k in range(4)] == ["high", "middle", "low", "high"]


class StirIo(FakeIo):
    """Over the bin's centre; each push planned is recorded, and runs."""

    def __init__(self, unplannable: tuple[str, ...] = ()):
        super().__init__({"stir": ["ok"] * 2, "onto": ["ok"] * 2}, unplannable)
        self.pushes = []

    def named(self):
        return {"above_source": np.zeros(7)}

    def tool_pose(self, q):
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:3, 3] = (0.45, -0.35, 0.45)  # over the bin's centre
        return pose

    def current_q(self):
        return np.zeros(7)

    def plan_cartesian(self, start, poses, options):
        self.pushes.append([np.asarray(p)[:3, 3] for p in poses])
        return "stir"

    def plan_joint(self, start, goal, options):
        return "onto"

    def report_phase(self, phase, program):
        pass

    def bin_pose(self, name):
        from cell_core.description import BinPose

        return BinPose((0.45, -0.35), 0.0, (0.44, 0.32, 0.16))  # walls at x 0.23 and 0.67


def test_a_stir_pushes_an_object_the_look_left_out_before_the_highest():
    """Put off as out of the arm's reach or over its attempt limit, an object is the one the
    stir moves, toward the bin's centre; the highest otherwise. A push starts and ends just
    above the pile, not at the height of over the bin."""
    from task_node.grasp import SeenObject

    def seen(name, x, z):
        pose = np.eye(4)
        pose[:3, 3] = (x, -0.35, z)
        return SeenObject(name, pose, np.array([0.05, 0.05, 0.05]), False)

    high, low = seen("jar", 0.55, 0.12), seen("cube", 0.33, 0.03)
    detection = type("D", (), {"objects": [high, low], "picks": []})()
    io = StirIo()
    task = BinTransferProgram(io, TaskSettings())
    task._stir(detection, np.zeros(7), 1)
    assert io.pushes[-1][1][0] > 0.55  # through the jar, from beyond it
    # from 0.15 m above the push (2 cm under the jar's centre), not from over the bin (0.45 m)
    assert [p[2] for p in io.pushes[-1]] == pytest.approx([0.25, 0.10, 0.10, 0.25])
    task = BinTransferProgram(io, TaskSettings())
    task.stuck_last_look = [low]  # put off as out of reach (or over its attempt limit)
    task._stir(detection, np.zeros(7), 1)
    start, end = io.pushes[-1][1], io.pushes[-1][2]
    assert start[0] < 0.33 < end[0] and end[2] == pytest.approx(0.03)  # out, toward the centre
    # Over its attempt limit, the look leaves it out, and it is the one the stir moves.
    low_pick = np.diag([1.0, -1.0, -1.0, 1.0])
    low_pick[:3, 3] = (0.33, -0.35, 0.055)
    detection.picks = [low_pick]
    attempts = AttemptCounts()
    attempts.add(low_pick, "cube", failures=3)
    task = BinTransferProgram(io, TaskSettings(max_attempts_per_object=3))
    assert task._choose(detection, attempts) is None
    assert task.stuck_last_look == [low]


def test_a_stir_that_cannot_push_toward_the_centre_or_away_pushes_along_the_wall():
    """An object by a wall: every push toward the bin's centre or away from it refused (no
    room behind it, the wall past it), at either entry height; the next push runs along the
    wall on a line 1.5 cm nearer the centre, from just above the pile."""
    from task_node.grasp import SeenObject

    class WallIo(StirIo):
        def plan_cartesian(self, start, poses, options):
            super().plan_cartesian(start, poses, options)
            points = self.pushes[-1]
            along_x = abs(points[2][0] - points[1][0]) > 1e-9
            return "refused" if along_x else "stir"  # only a push along y plans

    pose = np.eye(4)
    pose[:3, 3] = (0.62, -0.35, 0.10)  # by the +x wall, on the centre's line
    soap = SeenObject("soap_bar", pose, np.array([0.09, 0.06, 0.035]), False)
    io = WallIo(unplannable=("refused",))
    task = BinTransferProgram(io, TaskSettings())
    swept = task._stir(type("D", (), {"objects": [soap], "picks": []})(), np.zeros(7), 1)
    # Each way, the long push and the short ones cut to 25 mm at the wall (the tool's 18 mm,
    # the planner's 3 and 4 more), the same push once: 4 lines, each at two heights; then the
    # side. Uncut, the 8 lines each way ran past the wall.
    assert len(io.pushes) == 9
    assert max(p[0] for push in io.pushes for p in push) == pytest.approx(0.67 - 0.025)
    start, down, end, up = io.pushes[-1]
    assert start[0] == pytest.approx(0.62 - 0.015) == end[0]  # 1.5 cm in from the object
    assert abs(end[1] - down[1]) == pytest.approx(0.032 + 0.08)
    assert start[2] == pytest.approx(0.08 + 0.15) and down[2] == pytest.approx(0.08)
    assert task.stir_records[-1].result == "stir" and swept is not None


def test_a_push_is_cut_to_keep_the_tool_off_the_walls_and_dropped_where_it_cannot_pass():
    from cell_core.description import BinPose
    from task_node.program import push_inside

    turned = BinPose((0.44, -0.37), np.radians(50.0), (0.44, 0.32, 0.16))
    along_length = np.array([np.cos(np.radians(50.0)), np.sin(np.radians(50.0))])
    centre = np.array([0.44, -0.37])
    # Through the centre along the bin's length: 0.22 - 0.025 either way is left.
    assert push_inside(centre, along_length, 0.3, 0.1, turned, 0.025) == \
        pytest.approx((0.195, 0.1))
    # 0.17 m along the length from the centre: 25 mm of it left behind, the end cut too.
    near_wall = centre - 0.17 * along_length
    assert push_inside(near_wall, along_length, 0.08, 0.08, turned, 0.025) == \
        pytest.approx((0.025, 0.08))
    assert push_inside(near_wall, -along_length, 0.08, 0.08, turned, 0.025) == \
        pytest.approx((0.08, 0.025))
    # An object whose centre lies nearer the wall than the clearance: no push starts behind
    # it; one that ends less than 20 mm past it is not a push either.
    in_corner = centre - 0.21 * along_length
    assert push_inside(in_corner, along_length, 0.08, 0.08, turned, 0.025) is None
    short_of_it = centre - 0.18 * along_length
    assert push_inside(short_of_it, -along_length, 0.08, 0.08, turned, 0.025) is None
    # Outside the bin altogether, or along a wall beyond the clearance
    across = np.array([-along_length[1], along_length[0]])
    assert push_inside(centre + 0.15 * across, along_length, 0.05, 0.05, turned, 0.025) is None


def test_a_pick_without_a_seal_says_where_the_cup_stopped_against_the_descends_end():
    class DownIo(FakeIo):
        def tool_pose(self, q):  # configurations are tool positions, the tool pointing down
            pose = np.diag([1.0, -1.0, -1.0, 1.0])
            pose[:3, 3] = np.asarray(q, dtype=float)[:3]
            return pose

    contact = np.diag([1.0, -1.0, -1.0, 1.0])
    contact[:3, 3] = (0.45, -0.30, 0.08)
    task = BinTransferProgram(DownIo({}), TaskSettings())
    seen = type("D", (), {"image_stamp_s": 812.25})()
    stopped_early = task._unsealed({"contact": contact}, np.array([0.45, -0.30, 0.113]), seen)
    assert stopped_early.startswith("no seal: the cup stopped 33 mm short of the descend's end")
    assert "(0.450, -0.300, 0.080) m, tilted 0.0 deg" in stopped_early
    assert stopped_early.endswith("the face seen in the frame of 812.250 s")
    at_end = task._unsealed({"contact": contact}, np.array([0.45, -0.30, 0.0802]), object())
    assert at_end.startswith("no seal: the cup stopped at the descend's end at (0.450,")
    assert "frame" not in at_end
    past = task._unsealed({"contact": contact}, np.array([0.45, -0.30, 0.075]), object())
    assert past.startswith("no seal: the cup stopped 5 mm past the descend's end")


class SeekIo(FakeIo):
    """Configurations are tool positions, the tool pointing down. The face lies at
    ``face_z`` (None: nothing under the cup); the cup seals once its lip comes within the
    bellows' 8 mm of it, if ``sealable``, and cannot go lower than the face; no line below
    ``floor_z`` plans (the bin's floor)."""

    def __init__(self, face_z, sealable=True, floor_z=0.0):
        super().__init__({})
        self.face_z, self.sealable, self.floor_z = face_z, sealable, floor_z
        self.sealed = False
        self.asked: list[tuple] = []

    def tool_pose(self, q):
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[:3, 3] = np.asarray(q, dtype=float)[:3]
        return pose

    def plan_cartesian(self, start_q, path, options):
        self.asked.append((np.asarray(start_q, dtype=float), path[-1][:3, 3].copy(), options))
        return len(self.asked) - 1

    def wait_plan(self, key, timeout_s):
        goal = self.asked[key][1]
        plan = FakePlan(f"seek{key}", failed=goal[2] < self.floor_z)
        plan.final_q = np.concatenate([goal, np.zeros(4)])
        return plan

    def execute(self, plan, contact=False):
        assert contact
        self.executed.append(plan.name)
        q = plan.final_q.copy()
        if self.face_z is not None:
            q[2] = max(q[2], self.face_z)
            self.sealed = self.sealable and q[2] <= self.face_z + 0.008
        return q

    def wait_vacuum(self, value, timeout_s):
        return self.sealed

    def vacuum(self):
        return self.sealed


def seek_from_end(io):
    contact = np.diag([1.0, -1.0, -1.0, 1.0])
    contact[:3, 3] = (0.45, -0.30, 0.08)  # pressed 4 mm past the face the look saw
    task = BinTransferProgram(io, TaskSettings(seek_m=0.06, seek_step_m=0.012))
    record = PickRecord(index=1)
    return task, record, task._seek({"contact": contact}, np.array(
        [0.45, -0.30, 0.0802, 0, 0, 0, 0]), record)


def test_a_cup_without_a_seal_at_the_descends_end_goes_on_along_its_axis_until_it_seals():
    """The face 42 mm lower than seen (seed 1075's jar in every 1000-pick soak): steps of
    12 mm, slow, each from where the last ended, until the vacuum says sealed."""
    io = SeekIo(face_z=0.084 - 0.042)
    task, record, q = seek_from_end(io)
    assert q is not None and q[2] == pytest.approx(0.044)
    assert [round(goal[2], 3) for _, goal, _ in io.asked] == [0.068, 0.056, 0.044]
    assert all(options == "start=planned;speed=0.2" for _, _, options in io.asked)
    assert io.asked[1][0][2] == pytest.approx(0.068)  # from where the step before ended
    assert task.seeks == 1 and task.sealed_by_seek == 1
    assert record.note == "sealed 36 mm on along the cup's axis past the descend's end " \
        "(step 3 of 5)"


def test_a_seek_ends_at_the_floor_or_on_what_it_cannot_seal_on_and_says_so():
    io = SeekIo(face_z=None, floor_z=0.025)  # nothing there: down to the floor's plan
    task, record, q = seek_from_end(io)
    assert q[2] == pytest.approx(0.032) and len(io.asked) == 5 and len(io.executed) == 4
    assert record.note.startswith("sought 48 mm on along the cup's axis without a seal: "
                                  "step 5 not planned")
    assert task.seeks == 1 and task.sealed_by_seek == 0
    io = SeekIo(face_z=0.062, sealable=False)  # a face too steep to seal on stops step 2
    _, record, q = seek_from_end(io)
    assert q[2] == pytest.approx(0.062) and len(io.asked) == 2
    assert record.note == "sought 18 mm on along the cup's axis without a seal: step 2 " \
        "stopped 18 mm on, on something it does not seal on"
    io = SeekIo(face_z=None, floor_z=0.075)  # the floor right under it: it stays
    task, record, q = seek_from_end(io)
    assert q is None and not io.executed
    assert record.note.startswith("sought on along the cup's axis: step 1 not planned")


def test_a_cup_stopped_short_of_its_descends_end_or_a_seek_turned_off_does_not_go_on():
    contact = np.diag([1.0, -1.0, -1.0, 1.0])
    contact[:3, 3] = (0.45, -0.30, 0.08)
    io = SeekIo(face_z=0.09, sealable=False)
    task = BinTransferProgram(io, TaskSettings())
    short = np.array([0.45, -0.30, 0.09, 0, 0, 0, 0])  # something stopped it 10 mm early
    assert task._seek({"contact": contact}, short, PickRecord(index=1)) is None
    off = BinTransferProgram(io, TaskSettings(seek_m=0.0))
    assert off._seek({"contact": contact}, np.array([0.45, -0.30, 0.08, 0, 0, 0, 0]),
                     PickRecord(index=1)) is None
    assert not io.asked and task.seeks == 0


def test_a_lift_that_ends_in_another_posture_is_followed_by_a_joint_move_onto_above_source():
    class PostureIo(FakeIo):
        def current_q(self):
            return np.zeros(7)

        def plan_joint(self, start, goal, options):
            self.joint_requests = getattr(self, "joint_requests", []) + [(goal, options)]
            return "onto"
    io = PostureIo({"lift": ["ok"], "onto": ["ok"]})
    task = program(io)
    record = type("R", (), {"waits": [], "ideal_s": 0.0})()
    above_source = np.full(7, 0.5)
    lift = FakePlan("lift")
    lift.final_q = above_source + np.array([0.0, 0.0, 0.079, 0.0, -0.03, 0.0, 0.02])
    ran = task._execute_replanning(lift, io.replan, "lift", record)
    assert ran is lift
    task._onto(above_source, ran, "held=box:0.1,0.1,0.1;start=planned", "lift", record)
    assert io.executed == ["lift:ok", "onto:ok"]
    goal, options = io.joint_requests[0]
    assert np.allclose(goal, above_source) and options.startswith("held=box")
    # Ended on it (within the lift's own 0.0005 rad): no extra move.
    lift.final_q = above_source + 0.0005
    task._onto(above_source, lift, "start=planned", "lift", record)
    assert io.executed == ["lift:ok", "onto:ok"]


def test_the_next_pick_is_approached_from_over_the_target_once_its_look_is_in():
    """From over the target slot: nothing asked while the look is not in (async, the arm then
    returns as before); once it is, the approach to its best pick via above_source, coming
    down to just above the pick, or first above a taller neighbour's top and straight down
    from there; a look with nothing to pick gives "nothing" (looked at again from over the
    source bin, where the stop and stir rules apply)."""
    from task_node.grasp import SeenObject

    def seen(name, z_top):
        pose = np.eye(4)
        pose[:2, 3], pose[2, 3] = (0.5, 0.0), z_top - 0.05
        return SeenObject(name, pose, np.array([0.2, 0.1, 0.1]), False)

    class LookIo(HoldingIo):
        def __init__(self):
            super().__init__()
            self.ready, self.asked, self.looks = False, [], []

        def named(self):
            return {"above_source": np.zeros(7)}

        def detection_ready(self, key):
            return self.ready

        def wait_detection(self, key, timeout_s):
            return detection

        def plan_cartesian(self, start, poses, options):
            self.asked.append((np.asarray(start), [np.asarray(p) for p in poses], options))
            return "approach"

        def request_detection(self, not_before_s, bin_name="source"):
            self.looks.append(bin_name)
            return "later look"

    low, tall = seen("tea_box", 0.10), seen("cereal_box", 0.30)
    pick_pose = np.eye(4)
    pick_pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the cup's z down, onto the face
    pick_pose[:3, 3] = (0.5, 0.0, 0.10)
    detection = type("D", (), {"result": "ok", "picks": [pick_pose], "objects": [low],
                               "requested_s": 0.0, "answered_s": 0.0, "image_stamp_s": 0.0,
                               "frame_wait_ms": None, "queue_ms": None, "latency_ms": 200.0})()
    io = LookIo()
    task = BinTransferProgram(io, TaskSettings(approach_m=0.08, approach_clearance_m=0.05))
    slot_q = np.full(7, 0.4)
    assert task._look_ahead(slot_q, "look", AttemptCounts(), PickRecordStub()) is None
    assert io.asked == []
    io.ready = True
    key, pick, object_seen, _, check = task._look_ahead(slot_q, "look", AttemptCounts(),
                                                        PickRecordStub())
    assert key == "approach" and object_seen is low
    assert check == "later look" and io.looks == ["source"]  # the second look, asked at once
    start, poses, options = io.asked[-1]
    assert np.array_equal(start, slot_q) and "via=above_source" in options
    assert [p[2, 3] for p in poses] == pytest.approx([0.18, 0.096])  # pre, then contact
    # A cereal box standing 30 cm high beside it: first 5 cm above its top, then down.
    detection.objects = [low, tall]
    task._look_ahead(slot_q, "look", AttemptCounts(), PickRecordStub())
    _, poses, _ = io.asked[-1]
    assert [p[2, 3] for p in poses] == pytest.approx([0.35, 0.18, 0.096])
    np.testing.assert_allclose(poses[0][:2, 3], poses[1][:2, 3])  # straight down onto pre
    detection.picks = []
    assert task._look_ahead(slot_q, "look", AttemptCounts(), PickRecordStub()) == "nothing"


def test_an_approach_is_taken_only_where_a_later_look_sees_its_object_where_it_was():
    """The approach from over the target is planned on the look taken during the transfer;
    the later one must see the object's centre within approach_moved_m of where that look
    saw it. Moved farther, gone, or the bin seen empty: not taken (the arm goes back over the
    source bin and looks again), counted and said in the record. A later look that failed
    says nothing: taken, as without one; so is one where no later look was asked for."""
    from task_node.grasp import SeenObject, moved_m

    def tea_box(x, y=0.0):
        pose = np.eye(4)
        pose[:3, 3] = (x, y, 0.10)
        return SeenObject("tea_box", pose, np.array([0.12, 0.07, 0.15]), False)

    seen = tea_box(0.50)
    assert moved_m(seen, [tea_box(0.504, 0.003)]) == pytest.approx(0.005)
    assert moved_m(seen, [tea_box(0.60), tea_box(0.51)]) == pytest.approx(0.01)  # the nearest
    can = SeenObject("can", seen.pose_world, np.array([0.066, 0.066, 0.12]), True)
    assert moved_m(seen, [can]) == float("inf")  # only others of its name count

    class LaterIo(HoldingIo):
        later = None

        def wait_detection(self, key, timeout_s):
            assert key == "later look"
            return self.later

    def look(result, objects, reason=""):
        return type("D", (), {"result": result, "reason": reason, "objects": objects,
                              "requested_s": 0.0, "answered_s": 0.0, "image_stamp_s": 0.0,
                              "frame_wait_ms": None, "queue_ms": None, "latency_ms": 200.0})()

    io = LaterIo()
    task = BinTransferProgram(io, TaskSettings(approach_moved_m=0.01))
    ahead = PlannedPick("approach", {}, seen, None, "later look")
    cases = [  # (later look, moved, what the record says)
        (look("ok", [tea_box(0.506)]), False, "6.0 mm"),
        (look("ok", [tea_box(0.50, 0.014)]), True, "14.0 mm"),
        (look("ok", [can]), True, "gone"),
        (look("empty", []), True, "gone"),
        (look("error", [], "no frame"), False, "not checked: no frame"),
    ]
    for later, moved, said in cases:
        io.later, record = later, PickRecord(1)
        assert task._moved_since_seen(ahead, record) is moved, said
        assert record.next_approach_check == said
        assert ("not taken" in record.note) is moved
    assert task.approaches_moved == 3
    unchecked = PlannedPick("approach", {}, seen, None)
    assert task._moved_since_seen(unchecked, PickRecord(2)) is False


def test_a_pick_goes_to_an_object_that_has_not_just_failed_while_the_look_offers_one():
    """Perception's order, but an object that failed since an object last came out of the bin
    is put off; only objects over the attempt limit are left out."""
    from task_node.grasp import SeenObject

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

    def at(x):
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = (x, 0.0, 0.10)
        return pose

    shoe, cube = at(0.40), at(0.55)
    def box(name, x, size_m):  # lying flat, its top face at the pick's 0.10 m
        pose = np.eye(4)
        pose[:3, 3] = (x, 0.0, 0.10 - size_m[2] / 2)
        return SeenObject(name, pose, np.array(size_m), False)

    objects = [box("shoe_box", 0.40, (0.25, 0.15, 0.10)), box("cube", 0.55, (0.05,) * 3)]
    detection = type("D", (), {"picks": [shoe, cube], "objects": objects})()
    task = BinTransferProgram(ChooseIo(), TaskSettings(max_attempts_per_object=3))
    attempts = AttemptCounts()
    assert task._choose(detection, attempts)[1].name == "shoe_box"  # perception's best
    attempts.add(shoe, "shoe_box")  # its lift dropped it
    assert task._choose(detection, attempts)[1].name == "cube"
    detection.picks = [shoe]
    pick, seen_object = task._choose(detection, attempts)  # only it: tried, put off or not
    assert seen_object.name == "shoe_box" and np.allclose(pick["pose"], shoe)
    detection.picks = [shoe, cube]
    attempts.pile_changed()  # the cube came out
    assert task._choose(detection, attempts)[1].name == "shoe_box"
    attempts.add(shoe, "shoe_box", failures=2)  # three now: left in the bin
    attempts.pile_changed()
    assert task._choose(detection, attempts)[1].name == "cube"
    detection.picks = [shoe]
    assert task._choose(detection, attempts) is None


def test_a_pick_the_cup_could_not_hold_the_object_by_is_left_out_and_recorded():
    """A shoe box standing on its end, tilted 30 deg, sealed on its end face: held still it
    puts 36 N on the 40 N cup (grasp.still_load_n), past max_still_load_share, so the
    cube is picked; standing upright it is picked. Uncatalogued objects are not judged."""
    from task_node.grasp import SeenObject

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

    def standing_shoe_box(tilt_deg):
        turn = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
        face = np.eye(4)  # on its end face, tool z into it
        face[:3, :3] = turn @ np.diag([1.0, -1.0, -1.0])
        face[:3, 3] = (0.40, 0.0, 0.26)
        pose = np.eye(4)  # its long side along the tool's axis
        pose[:3, :3] = turn @ Rotation.from_euler("y", 90, degrees=True).as_matrix()
        pose[:3, 3] = face[:3, 3] + 0.125 * face[:3, 2]
        return face, SeenObject("shoe_box", pose, np.array((0.25, 0.15, 0.10)), False)

    cube_face = np.eye(4)
    cube_face[:3, :3] = np.diag([1.0, -1.0, -1.0])
    cube_face[:3, 3] = (0.55, 0.0, 0.05)
    cube_pose = np.eye(4)
    cube_pose[:3, 3] = (0.55, 0.0, 0.025)
    cube = SeenObject("cube", cube_pose, np.array((0.05,) * 3), False)
    settings = TaskSettings(object_masses_kg=(("shoe_box", 0.6), ("cube", 0.08)),
                            cup_holding_force_n=40.0, approach_tilt_relief_deg=0.0)
    task = BinTransferProgram(ChooseIo(), settings)
    tilted_face, tilted = standing_shoe_box(30.0)
    detection = type("D", (), {"picks": [tilted_face, cube_face],
                               "objects": [tilted, cube]})()
    assert task._choose(detection, AttemptCounts())[1].name == "cube"
    [left_out] = task.unholdable_picks
    assert left_out["object_name"] == "shoe_box" and left_out["tilt_deg"] == 30.0
    assert left_out["still_load_n"] > left_out["limit_n"] == 30.0
    [why] = task.left_out_last_look  # what a stop for nothing pickable says
    assert why.startswith("shoe_box: the cup could not hold it still") and "> 30.0 N" in why
    upright_face, upright = standing_shoe_box(0.0)
    detection.picks, detection.objects = [upright_face, cube_face], [upright, cube]
    assert task._choose(detection, AttemptCounts())[1].name == "shoe_box"
    unknown = SeenObject("unknown", tilted.pose_world, tilted.size_m, False)
    detection.picks, detection.objects = [tilted_face], [unknown]
    assert task._choose(detection, AttemptCounts())[1].name == "unknown"
    assert len(task.unholdable_picks) == 1


def test_the_pick_that_found_no_seal_is_left_out_while_unchanged_and_stirred_at():
    """A soap bar by a wall the cup found no seal on: offered again at the same spot (within
    perception's millimetres), it is left out, another object is picked, and with no other
    the look finds nothing pickable, the soap bar the stir's target; seen moved, it is tried."""
    from task_node.grasp import SeenObject

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

    def on_top(x, size, name):
        face = np.eye(4)
        face[:3, :3] = np.diag([1.0, -1.0, -1.0])
        face[:3, 3] = (x, 0.0, size[2])
        pose = np.eye(4)
        pose[:3, 3] = (x, 0.0, size[2] / 2)
        return face, SeenObject(name, pose, np.array(size), False)

    soap_face, soap = on_top(0.50, (0.09, 0.035, 0.06), "soap_bar")
    cube_face, cube = on_top(0.60, (0.05, 0.05, 0.05), "cube")
    task = BinTransferProgram(ChooseIo(), TaskSettings())
    counts = AttemptCounts()
    counts.add(soap_face, "soap_bar", unsealed=True)
    counts.pile_changed()  # another object came out since: no longer put off for that
    again = soap_face.copy()
    again[1, 3] += 0.002
    detection = type("D", (), {"picks": [again, cube_face], "objects": [soap, cube]})()
    assert task._choose(detection, counts)[1].name == "cube"
    assert task.same_unsealed_left == 1 and task.stuck_last_look == [soap]
    [why] = task.left_out_last_look
    assert why == "soap_bar: the same pick found no seal last time"
    detection.picks, detection.objects = [again], [soap]
    assert task._choose(detection, counts) is None and task.stuck_last_look == [soap]
    moved = soap_face.copy()
    moved[0, 3] += 0.01
    detection.picks = [moved]
    assert task._choose(detection, counts)[1].name == "soap_bar"


def test_a_pick_out_of_the_arms_reach_at_every_tilt_is_put_off_until_no_stir_is_left():
    """The wrist's reach (task_node/reach.py) says a pick cannot be reached at any approach
    tilt the task may ask for: it is not asked for (the planner would refuse it, a failed
    attempt), another is chosen, and with none left the look finds nothing pickable (a stir
    follows); once no stir is left the planner is asked all the same. A pick reached only at
    the reach relief is chosen."""
    from task_node.grasp import SeenObject

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

    class Reach:  # out of reach near the base, or with the tool more than 20 deg off down
        def beyond_m(self, pose):
            tilt_deg = np.degrees(np.arccos(-pose[2, 2]))
            return 0.05 if pose[0, 3] < 0.45 or tilt_deg > 20.0 else -0.1

    def face(x, tilt_deg=0.0):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix() @ \
            np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = (x, 0.0, 0.10)
        return pose

    def cube(x):
        pose = np.eye(4)
        pose[:3, 3] = (x, 0.0, 0.075)
        return SeenObject("cube", pose, np.array((0.05,) * 3), False)

    near, far = face(0.40), face(0.55)
    detection = type("D", (), {"picks": [near, far], "objects": [cube(0.40), cube(0.55)]})()
    settings = TaskSettings(max_stirs=2, approach_tilt_relief_deg=7.0,
                            reach_tilt_reliefs_deg=(10.0, 13.0))
    task = BinTransferProgram(ChooseIo(), settings, Reach())
    pick, _ = task._choose(detection, AttemptCounts())
    np.testing.assert_allclose(pick["pose"], far)
    [why] = task.left_out_last_look
    assert why.startswith("cube: out of the arm's reach at every approach tilt")
    assert "50 mm outside" in why and task.out_of_reach_put_off == 1
    detection.picks = [near]
    assert task._choose(detection, AttemptCounts()) is None  # nothing pickable: a stir next
    task.stir_records = [PickRecord(1, result="stir"), PickRecord(2, result="stir")]
    pick, _ = task._choose(detection, AttemptCounts())  # no stir left: the planner decides
    np.testing.assert_allclose(pick["pose"], near)
    # 30 deg: 23 at the usual relief, out; 17 at the 13 deg relief, in: chosen.
    task = BinTransferProgram(ChooseIo(), settings, Reach())
    detection.picks = [face(0.55, 30.0)]
    assert task._choose(detection, AttemptCounts()) is not None
    detection.picks = [face(0.55, 36.0)]  # 23 deg at the 13 deg relief: out
    assert task._choose(detection, AttemptCounts()) is None
    # Without a reach (an arm of another kind) every pick goes to the planner.
    assert BinTransferProgram(ChooseIo(), settings)._choose(detection, AttemptCounts())


def test_a_pick_whose_tool_meets_the_source_wall_at_every_approach_is_put_off():
    """A soap bar on its side against the wall (its 35 mm face's centre 17.5 mm from it): the
    18 mm extrusion reaches into the wall upright, and leaning 12 deg away it comes within 2.2
    mm of it (the planner keeps 3); the face has no room to move the pick off it, and a level
    face has no relief to try. It is not asked for (the
    planner would refuse it, a failed attempt) while a stir is left; the same soap bar out in
    the bin is chosen; without the tool's shape every pick goes to the planner."""
    from cell_core.description import BinPose, load_cell_description
    from cell_core.robot_model import tool_collision_cylinders
    from task_node.grasp import SeenObject
    from task_node.wall_clearance import ToolWallClearance

    source = BinPose((0.5, 0.0), 0.0, (0.44, 0.32, 0.16))

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

        def bin_pose(self, name):
            return source

    def soap_on_its_side(y):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler("x", 90.0, degrees=True).as_matrix()
        pose[:3, 3] = (0.5, y, 0.04)
        face = np.eye(4)
        face[:3, :3] = np.diag([1.0, -1.0, -1.0])
        face[:3, 3] = (0.5, y, 0.07)
        return face, SeenObject("soap_bar", pose, np.array((0.09, 0.06, 0.035)), False)

    cell = load_cell_description()
    walls = ToolWallClearance.of(tool_collision_cylinders(cell.arm.end_effector), 0.01, 0.01)
    against, soap = soap_on_its_side(0.16 - 0.0175)
    clear, other = soap_on_its_side(0.0)
    settings = TaskSettings(max_stirs=2)
    task = BinTransferProgram(ChooseIo(), settings, walls=walls)
    detection = type("D", (), {"picks": [against, clear], "objects": [soap, other]})()
    pick, seen = task._choose(detection, AttemptCounts())
    np.testing.assert_allclose(pick["pose"], clear)
    assert task.against_wall_put_off == 1 and task.stuck_last_look == [soap]
    [why] = task.left_out_last_look
    assert why.startswith("soap_bar: the tool within") and "the planner keeps 3)" in why
    assert task._wall_clearance_m(task._pick_poses(against), soap) == pytest.approx(0.0022,
                                                                                 abs=3e-4)
    assert task._wall_clearance_m(task._pick_poses(clear), other) > 0.05  # the floor 63 mm
    detection.picks, detection.objects = [against], [soap]
    assert task._choose(detection, AttemptCounts()) is None  # nothing pickable: a stir next
    task.stir_records = [PickRecord(1, result="stir"), PickRecord(2, result="stir")]
    pick, _ = task._choose(detection, AttemptCounts())  # no stir left: the planner decides
    np.testing.assert_allclose(pick["pose"], against)
    # 10 mm farther from the wall, the extrusion clears it by more than the padding.
    farther, soap = soap_on_its_side(0.16 - 0.0285)
    detection.picks, detection.objects = [farther], [soap]
    assert BinTransferProgram(ChooseIo(), settings, walls=walls)._choose(
        detection, AttemptCounts()) is not None
    detection.picks, detection.objects = [against], [soap_on_its_side(0.16 - 0.0175)[1]]
    assert BinTransferProgram(ChooseIo(), settings)._choose(detection, AttemptCounts())


class PickRecordStub:
    def __init__(self):
        self.waits = []


def test_an_approach_stopped_by_the_estop_goes_on_straight_down_or_again_from_the_top():
    from task_node.node import rest_of_approach

    def at(z):
        pose = np.eye(4)
        pose[2, 3] = z
        return pose
    high, pre, contact = at(0.35), at(0.18), at(0.096)
    options = "start=planned;via=above_source"
    # Stopped on the joint move (the tool never below its end): all of it again, via.
    waypoints, again = rest_of_approach([high, pre, contact], options, 0.40)
    assert [p[2, 3] for p in waypoints] == [0.35, 0.18, 0.096] and again == options
    # On the way down between the first two: straight on, no joint move.
    waypoints, again = rest_of_approach([high, pre, contact], options, 0.25)
    assert [p[2, 3] for p in waypoints] == [0.18, 0.096] and again == "start=planned"
    # At rest on the first point (the end of the joint move): straight down from there.
    waypoints, again = rest_of_approach([pre, contact], options, 0.18)
    assert [p[2, 3] for p in waypoints] == [0.096] and "via" not in again


def test_the_configuration_where_a_descend_meets_the_face_is_found_on_its_path():
    """The second lift planned ahead starts where the descend passes a pose short of its end:
    found on the plan's own points, interpolated between the nearest two."""
    class LineIo(FakeIo):
        def tool_pose(self, q):  # the tool 0.1 m lower per unit of joint 0, pointing down
            pose = np.diag([1.0, -1.0, -1.0, 1.0])
            pose[:3, 3] = (0.3, 0.1, 0.5 - 0.1 * q[0])
            return pose

    class PathPlan(FakePlan):
        path_q = np.array([[x, 0.2, 0.0] for x in np.linspace(0.0, 4.0, 9)])

    io = LineIo({})
    face = io.tool_pose([3.96, 0.0, 0.0])  # 4 mm short of the end, between the last two points
    q = program(io)._configuration_at(PathPlan("descend"), face)
    np.testing.assert_allclose(q, [3.96, 0.2, 0.0], atol=1e-9)
    beside = face.copy()
    beside[0, 3] += 0.01  # 1 cm off the path: not where it passes
    assert program(io)._configuration_at(PathPlan("descend"), beside) is None
    assert program(io)._configuration_at(FakePlan("descend"), face) is None  # no path carried


def test_a_descend_out_of_reach_is_tried_once_more_closer_to_vertical():
    """IK found no pose on the line (a joint limit): the face approached up to the seal's
    limit less a margin from its normal, once; a blocked line (a collision of the arm) is
    not asked again; the tool's extrusion or its cup in the way, with the relief at once (a
    turn about the cup's axis moves neither: not tried). Before the relief, the
    same pick in another posture of the arm (a via request) where the line met a joint limit
    or jumped."""

    class DescendIo(FakeIo):
        def __init__(self, reasons):
            super().__init__({})
            self.reasons, self.asked, self.options = list(reasons), [], []

        def named(self):
            return {"above_source": np.zeros(7)}

        def tool_pose(self, q):
            return np.diag([1.0, -1.0, -1.0, 1.0])

        def plan_cartesian(self, start, poses, options):
            self.asked.append([np.asarray(p) for p in poses])
            self.options.append(options)
            return f"descend{len(self.asked)}"

        def wait_plan(self, key, timeout_s):
            plan = FakePlan(key, failed=bool(self.reasons[0]))
            plan.reason = self.reasons.pop(0)
            return plan

    face = np.diag([1.0, -1.0, -1.0, 1.0])
    face[:3, :3] = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ face[:3, :3]

    def tilt_deg(pose):
        return np.degrees(np.arccos(-pose[2, 2]))

    out_of_reach = ("Cartesian path achieved 52.9 % of the line: waypoint 0: IK did not "
                    "converge in 100 iterations: 14.5 mm and 2.74 deg from the pose")
    # 10 is no relief beyond the usual one: not asked for.
    settings = TaskSettings(approach_tilt_relief_deg=10.0,
                            reach_tilt_reliefs_deg=(10.0, 12.0, 13.0))
    io = DescendIo(["", ""])
    task = BinTransferProgram(io, settings)
    pick = task._pick_poses(face)
    assert tilt_deg(pick["contact"]) == pytest.approx(20.0)
    # Approached along the cup's axis, lifted straight up from the seal, the cup as it was.
    approach = pick["contact"][:3, 3] - pick["pre"][:3, 3]
    np.testing.assert_allclose(approach / np.linalg.norm(approach), pick["contact"][:3, 2])
    np.testing.assert_allclose(pick["up"][:3, 3] - pick["contact"][:3, 3],
                               [0.0, 0.0, settings.approach_m], atol=1e-12)
    np.testing.assert_allclose(pick["up"][:3, :3], pick["contact"][:3, :3])
    failed = FakePlan("descend0", failed=True)

    def retried(reason, answers, tried=pick):
        """The retries after a descend refused for ``reason``, the planner answering each
        with the next of ``answers`` ("": planned): the io, the record, the result."""
        failed.reason = reason
        io = DescendIo(answers)
        record = PickRecord(0)
        descend, again = BinTransferProgram(io, settings)._descend_again(
            failed, tried, np.zeros(7), record)
        return io, record, descend, again

    # First the same pick by a joint move onto it in another posture (via above_source)...
    io, record, descend, again = retried(out_of_reach, [""])
    assert not descend.failed and len(io.asked) == 1 and again is pick
    assert "via=above_source" in io.options[0] and record.descend_retry == "other posture"
    np.testing.assert_allclose(io.asked[0][-1], pick["contact"])
    # ... where no posture reaches it either, the same pick on the line with its approach
    # shortened: the pre pose nearer the face along the cup's axis, the cup as it was...
    io, record, descend, again = retried(out_of_reach, [out_of_reach, ""])
    assert not descend.failed and len(io.asked) == 2 and "via=" not in io.options[1]
    assert record.descend_retry == "short approach 30 mm"
    np.testing.assert_allclose(again["contact"], pick["contact"])
    np.testing.assert_allclose(again["up"], pick["up"])
    shortened = again["contact"][:3, 3] - again["pre"][:3, 3]
    np.testing.assert_allclose(shortened, (settings.short_approach_m + settings.press_m)
                               * pick["contact"][:3, 2], atol=1e-12)
    np.testing.assert_allclose(io.asked[1][0], again["pre"])
    # ... then the face closer to vertical, on the line, the least relief first, each at the
    # usual approach and then shortened.
    io, record, descend, again = retried(out_of_reach, [out_of_reach] * 2 + [""])
    assert not descend.failed and len(io.asked) == 3 and "via=" not in io.options[2]
    assert record.descend_retry == "reach relief 12 deg"
    assert tilt_deg(again["contact"]) == pytest.approx(18.0)
    io, record, descend, again = retried(out_of_reach, [out_of_reach] * 3 + [""])
    assert not descend.failed and len(io.asked) == 4
    assert record.descend_retry == "reach relief 12 deg, short approach 30 mm"
    assert tilt_deg(again["contact"]) == pytest.approx(18.0)
    assert np.linalg.norm(again["contact"][:3, 3] - again["pre"][:3, 3]) == pytest.approx(
        settings.short_approach_m + settings.press_m)
    io, record, descend, again = retried(out_of_reach, [out_of_reach] * 4 + [""])
    assert not descend.failed and len(io.asked) == 5 and "via=" not in io.options[4]
    assert tilt_deg(io.asked[2][-1]) == pytest.approx(18.0)
    assert record.descend_retry == "reach relief 13 deg"
    assert tilt_deg(again["contact"]) == pytest.approx(17.0)
    # Every retry refused: the last relief's refusal is returned, the record says none
    # planned.
    io, record, descend, again = retried(out_of_reach, [out_of_reach] * 6)
    assert descend.failed and len(io.asked) == 6 and record.descend_retry == ""
    unpressed = along_tool_z(again["contact"], -settings.press_m)
    np.testing.assert_allclose(unpressed[:3, 3], face[:3, 3])  # the same point
    # A collision of the arm's own links: nothing more to try.
    io, record, descend, _ = retried("Cartesian path achieved 60.1 % of the line: waypoint 0: "
                                     "collision lbr_iiwa_link_4 - source_bin (-1.0 mm)", [])
    assert descend is failed and io.asked == [] and record.descend_retry == ""
    # The tool's extrusion in the way: no cup turn, no other posture; at once the face closer
    # to vertical, the tool leaning less toward the wall.
    tool_collision = ("Cartesian path achieved 76.9 % of the line: waypoint 0: collision "
                      "lbr_iiwa_tool_extrusion - source_bin (-0.5 mm)")
    io, record, descend, again = retried(tool_collision, [""])
    assert not descend.failed and len(io.asked) == 1 and "via=" not in io.options[0]
    assert record.descend_retry == "reach relief 12 deg"
    assert tilt_deg(again["contact"]) == pytest.approx(18.0)
    # ... not turned about its axis: the pose the relief alone gives
    np.testing.assert_allclose(again["contact"],
                               task._pick_poses(face, relief_deg=12.0)["contact"])
    # The cup itself against the wall: no turn (round and on the axis, a turn moves none of
    # it), at once the face closer to vertical, each relief in turn.
    cup_collision = ("Cartesian path achieved 88.2 % of the line: waypoint 1: collision "
                     "iiwa_suction_cup - source_bin (-2.5 mm)")
    io, record, descend, again = retried(cup_collision, [cup_collision, ""])
    assert not descend.failed and len(io.asked) == 2 and "via=" not in io.options[0]
    assert tilt_deg(io.asked[0][-1]) == pytest.approx(18.0)
    assert record.descend_retry == "reach relief 13 deg"
    assert tilt_deg(again["contact"]) == pytest.approx(17.0)
    # A joint jump (the same joint limit, a step earlier): the other posture, the shorter
    # approach, then the relief.
    jump = ("Cartesian path achieved 59.4 % of the line: waypoint 0: a 6.2 deg joint jump "
            "between IK steps (limit 5.7 deg; a singularity or a joint limit on the way)")
    io, record, descend, again = retried(jump, [jump, jump, ""])
    assert not descend.failed and "via=above_source" in io.options[0]
    assert "via=" not in io.options[2] and record.descend_retry == "reach relief 12 deg"
    assert tilt_deg(again["contact"]) == pytest.approx(18.0)
    # A face the usual relief already made level: the relief would ask the same again.
    level = np.diag([1.0, -1.0, -1.0, 1.0])
    level[:3, :3] = Rotation.from_euler("x", 8, degrees=True).as_matrix() @ level[:3, :3]
    level_pick = task._pick_poses(level)
    assert tilt_deg(level_pick["contact"]) == pytest.approx(0.0, abs=1e-4)
    io, record, descend, again = retried(out_of_reach, [out_of_reach] * 2, level_pick)
    assert descend.failed and len(io.asked) == 2 and "via=above_source" in io.options[0]
    assert again is level_pick and record.descend_retry == ""
    io, record, descend, again = retried(tool_collision, [], level_pick)
    assert descend.failed and io.asked == [] and record.descend_retry == ""  # nothing to try


def test_a_descend_with_the_cup_against_the_source_wall_is_asked_for_again_moved_from_it():
    """The cup (or the extrusion) against the source bin's wall: the pick moved along its face
    away from the wall first (grasp.shifted_from_walls), then the reliefs on the moved pick;
    against anything else, or with no object known, the reliefs alone."""
    from cell_core.description import BinPose
    from task_node.grasp import SeenObject

    bin_pose = BinPose((0.5, -0.4), 0.0, (0.44, 0.32, 0.16))

    class WallIo(FakeIo):
        def __init__(self, answers):
            super().__init__({})
            self.answers, self.asked = list(answers), []

        def named(self):
            return {"above_source": np.zeros(7)}

        def tool_pose(self, q):
            return np.diag([1.0, -1.0, -1.0, 1.0])

        def bin_pose(self, name):
            assert name == "source"
            return bin_pose

        def plan_cartesian(self, start, poses, options):
            self.asked.append([np.asarray(p) for p in poses])
            return f"descend{len(self.asked)}"

        def wait_plan(self, key, timeout_s):
            plan = FakePlan(key, failed=bool(self.answers[0]))
            plan.reason = self.answers.pop(0)
            return plan

    settings = TaskSettings(approach_tilt_relief_deg=7.0, reach_tilt_reliefs_deg=(12.0,))
    # A tea box tilted 20 deg about y, its top's centre 30 mm from the +x wall (x = 0.72).
    tilt = Rotation.from_euler("y", 20.0, degrees=True).as_matrix()
    top = np.array([0.69, -0.4, 0.08])
    box_pose = np.eye(4)
    box_pose[:3, :3], box_pose[:3, 3] = tilt, top - tilt @ [0.0, 0.0, 0.03]
    seen = SeenObject("tea_box", box_pose, np.array([0.08, 0.14, 0.06]), False)
    face = np.eye(4)
    face[:3, :3], face[:3, 3] = tilt @ np.diag([1.0, -1.0, -1.0]), top
    cup = ("Cartesian path achieved 93.2 % of the line: waypoint 1: collision "
           "iiwa_suction_cup - source_bin (2.5 mm)")
    failed = FakePlan("descend0", failed=True)
    failed.reason = cup

    def retried(answers, known=seen, reason=cup):
        io = WallIo(answers)
        task = BinTransferProgram(io, settings)
        record = PickRecord(0)
        failed.reason = reason
        descend, pick = task._descend_again(failed, task._pick_poses(face), np.zeros(7),
                                            record, known)
        return io, task, record, descend, pick

    # Along the tilted top, 40 - 15 - 5 = 20 mm toward -x: 18.8 mm of x, 6.8 mm down.
    io, task, record, descend, pick = retried([""])
    assert not descend.failed and len(io.asked) == 1
    assert record.descend_retry == "wall shift 20 mm"
    np.testing.assert_allclose(pick["pose"][:3, 3] - top,
                               0.02 * (tilt @ [-1.0, 0.0, 0.0]), atol=1e-9)
    np.testing.assert_allclose(io.asked[0][-1], task._pick_poses(pick["pose"])["contact"])
    np.testing.assert_allclose(pick["seen"], face)  # as perception offered it, for the counts
    # Moved and still against it: the relief on the moved pick.
    io, task, record, descend, pick = retried([cup, ""])
    assert not descend.failed and len(io.asked) == 2
    assert record.descend_retry == "wall shift 20 mm, reach relief 12 deg"
    np.testing.assert_allclose(pick["seen"], face)
    np.testing.assert_allclose(pick["pose"][:3, 3] - top,
                               0.02 * (tilt @ [-1.0, 0.0, 0.0]), atol=1e-9)
    # No object known, or the cup against another object: no shift, the relief at once.
    for known, reason in ((None, cup), (seen, cup.replace("source_bin", "object_3"))):
        io, task, record, descend, pick = retried([""], known, reason)
        assert record.descend_retry == "reach relief 12 deg"
        np.testing.assert_allclose(pick["pose"], face)
    # An object the cup could not hold still that far off its centre: not moved.
    def loads(mass_kg):
        heavy = TaskSettings(approach_tilt_relief_deg=7.0, reach_tilt_reliefs_deg=(12.0,),
                             object_masses_kg=(("tea_box", mass_kg),))
        task = BinTransferProgram(WallIo([]), heavy)
        moved = face.copy()
        moved[:3, 3] += 0.02 * (tilt @ [-1.0, 0.0, 0.0])
        return heavy, [task._still_load_n(seen, task._pick_poses(pose)["contact"]) /
                       (heavy.max_still_load_share * heavy.cup_holding_force_n)
                       for pose in (face, moved)]

    _, (centred, off_centre) = loads(1.0)
    settings, (centred, off_centre) = loads(2.0 / (centred + off_centre))
    assert centred < 1.0 < off_centre  # held still at the centre, not 20 mm off it
    io, task, record, descend, pick = retried([""])
    assert record.descend_retry == "reach relief 12 deg"


def test_a_lift_refused_with_the_held_body_is_asked_for_without_it_while_the_arm_descends():
    class VerdictIo(FakeIo):
        def __init__(self, outcome_at_s):
            super().__init__({})
            self.time_s, self.outcome_at_s, self.asked = 0.0, outcome_at_s, []

        def now_s(self):
            return self.time_s

        def wait_until(self, time_s):
            self.time_s = time_s

        def plan_outcome(self, key):
            return False if self.time_s >= self.outcome_at_s else None

        def plan_cartesian(self, start, poses, options):
            self.asked.append((tuple(start), options))
            return f"lift{len(self.asked)}"

    lifts = [((0.0,) * 7, "held1", True), ((0.1,) * 7, "held2", True)]
    io = VerdictIo(outcome_at_s=0.1)  # refused 0.1 s into the descend
    extra = program(io)._lifts_without_held(lifts, ["path"], ";speed=0.50", until_s=0.6)
    assert [(item[0], item[2]) for item in extra] == [((0.0,) * 7, False), ((0.1,) * 7, False)]
    assert [options for _, options in io.asked] == ["start=planned;speed=0.50"] * 2
    assert io.time_s == pytest.approx(0.1, abs=0.021)  # asked as soon as it was refused
    io = VerdictIo(outcome_at_s=1.0)  # no answer by the deadline: nothing more asked
    assert program(io)._lifts_without_held(lifts, ["path"], "", until_s=0.6) == []
    assert io.asked == [] and io.time_s == pytest.approx(0.6)


def test_a_sealed_object_with_no_lift_straight_up_is_backed_out_along_the_descend():
    """No lift straight up planned (its end beyond the arm's reach after a short approach):
    the lift backs out along the cup's axis to the pick's pre pose and on to above the source
    bin, with the held body, else without it; refused both ways, the plan is the refusal."""
    class BackIo(StirIo):
        def __init__(self, refused_options):
            super().__init__(unplannable=("refused",))
            self.refused_options, self.asked = refused_options, []

        def plan_cartesian(self, start, poses, options):
            self.asked.append(options)
            super().plan_cartesian(start, poses, options)
            return "refused" if options in self.refused_options else "back"

    pre = np.diag([1.0, -1.0, -1.0, 1.0])
    pre[:3, 3] = (0.30, -0.45, 0.16)  # 30 mm back from the contact along the cup's axis
    pick = {"pre": pre}
    held, bare = "held=box:0.1,0.1,0.1,0.0;start=planned", "start=planned;speed=0.80"
    for refused, name, options_asked in (((), "back", [held]),
                                         ((held,), "back", [held, bare]),
                                         ((held, bare), "refused", [held, bare])):
        io = BackIo(refused)
        record = PickRecord(1)
        plan, path = program(io)._back_out(pick, np.zeros(7), held, ";speed=0.80", record)
        assert plan.name == name and io.asked == options_asked
        np.testing.assert_allclose(path[0], pre)
        np.testing.assert_allclose(path[1][:3, 3], (0.45, -0.35, 0.45))  # above_source
        np.testing.assert_allclose(io.pushes[-1], [pre[:3, 3], (0.45, -0.35, 0.45)])
        assert (record.note == "lifted back along the descend") == (name == "back")


def test_a_lowering_whose_line_from_the_slot_meets_the_pile_goes_over_the_spot_first():
    from cell_core.height_grid import HeightGrid
    from task_node.placement import PlaceChoice

    class HighIo(PlanarIo):
        def __init__(self):
            super().__init__({})
            self.paths = []

        def tool_pose(self, q):
            pose = super().tool_pose(q)
            pose[2, 3] = 0.45
            return pose

        def plan_cartesian(self, start, poses, options):
            self.paths.append([np.asarray(p)[:3, 3].copy() for p in poses])
            return f"lower{len(self.paths)}"

        def plan_joint(self, start, goal, options):  # the transfer and the return
            return "joint"

    io = HighIo()
    task = program(io)
    top = np.full((10, 8), 0.01)
    top[3:7, :] = 0.25  # a pile between the slot (-x end) and the spot (+x end)
    task._target_heights = HeightGrid((0.0, 0.0), 0.0, 0.04, top)
    named = {"above_source": np.array([0.6, 0.0]), "above_target": np.array([-0.14, 0.0])}
    spot = PlaceChoice("above_target", np.array([0.15, 0.0]), 0.01, 0.0, np.array([1.0, 0.0]))
    task._request_place(named["above_source"], spot, named, "box", 0.08,
                        footprint_m=(0.06, 0.06, 0.0))
    first, *rest = io.paths
    assert len(first) == 2 and first[0][2] > 0.25 + 0.04, "over the spot, above the pile"
    np.testing.assert_allclose(first[0][:2], first[1][:2])  # then straight down
    assert first[1][2] == pytest.approx(0.01 + 0.04 + 0.08)
    assert all(len(path) == 1 for path in rest[-1:]), "over the slot: straight down"
    task._target_heights = HeightGrid((0.0, 0.0), 0.0, 0.04, np.full((10, 8), 0.01))
    io.paths = []
    task._request_place(named["above_source"], spot, named, "box", 0.08,
                        footprint_m=(0.06, 0.06, 0.0))
    assert len(io.paths[0]) == 1, "nothing on the way: one line"


class ClockIo:
    """Sim time that advances only while the program waits; planner answers and the target
    camera's look come in at set times."""

    def __init__(self, answered_at_s: dict[str, float], look_s: float = 0.3):
        self.time_s, self.answered_at_s, self.look_s = 0.0, answered_at_s, look_s
        self.looks: list[tuple[str, float]] = []

    def now_s(self) -> float:
        return self.time_s

    def wait_until(self, time_s: float) -> None:
        self.time_s = max(self.time_s, time_s)

    def plan_outcome(self, key):
        return True if self.time_s >= self.answered_at_s[key] else None

    def report_phase(self, phase, program) -> None:
        pass

    def arm_moving(self) -> bool:
        return False

    def request_detection(self, not_before_s, bin_name="source"):
        self.looks.append((bin_name, not_before_s))
        return f"look{len(self.looks)}"

    def detection_ready(self, key) -> bool:
        return False

    def wait_detection(self, key, timeout_s):
        requested_s = self.time_s
        self.time_s += self.look_s
        return type("D", (), {"result": "ok", "occupied_px": 900, "heights": None,
                              "requested_s": requested_s, "answered_s": self.time_s})()


def test_sequential_mode_waits_for_every_plan_it_asked_for_and_records_the_wait():
    from task_node.program import PickRecord

    io = ClockIo({"lift": 0.13, "lift_short": 0.21})
    task = BinTransferProgram(io, TaskSettings(mode="sequential", plan_timeout_s=5.0))
    record = PickRecord(1)
    task._wait_answered(["lift", "lift_short"], record, "lift")
    assert 0.21 <= io.time_s < 0.25  # the later answer, polled every 20 ms
    assert record.waits == [("planning lift", 0.0, io.time_s)]
    io.answered_at_s["never"] = 99.0
    task._wait_answered(["never"], record, "transfer")
    assert io.time_s == pytest.approx(0.24 + 5.0, abs=0.03)  # no longer than the deadline


@pytest.mark.parametrize("mode", ["async", "sequential"])
def test_the_target_look_due_at_the_lift_is_waited_for_only_in_sequential_mode(mode):
    from task_node.placement import PlaceChoice
    from task_node.program import Phase, PickRecord

    io = ClockIo({}, look_s=0.3)
    task = BinTransferProgram(io, TaskSettings(mode=mode))
    placed, record = PickRecord(1), PickRecord(2)
    task._target_look_due = (placed, PlaceChoice("above_target", np.zeros(2), None), 0.05)
    task._enter(Phase.LIFT, record)
    assert io.looks == [("target", 0.0)]  # asked for in both modes, the arm out of its view
    if mode == "sequential":
        assert record.waits == [("sensing target", 0.0, 0.3)]
        assert task._placement_pending is None and task.sensing_intervals == [(0.0, 0.3)]
    else:  # read a cycle later, without waiting
        assert record.waits == [] and task._placement_pending is not None
        assert io.time_s == 0.0


def test_the_driver_is_down_after_its_silence_unless_this_node_itself_stood_still():
    from task_node.node import DRIVER_CHECK_S, DRIVER_SILENT_S, driver_silent

    assert not driver_silent(DRIVER_SILENT_S - 0.01, DRIVER_CHECK_S)
    assert driver_silent(DRIVER_SILENT_S + 0.05, DRIVER_CHECK_S)  # checked on time: down
    # The check ran 0.8 s after the one before: the node stalled, and the joint states that
    # came meanwhile are still queued. Judged at the next check, on time.
    assert not driver_silent(0.81, 0.8)
    assert driver_silent(0.91, DRIVER_CHECK_S)


def test_an_object_that_came_off_the_cup_during_the_lift_is_not_carried_to_the_target():
    """Vacuum lost by the end of the lift: suction off, the raised lift's end brought onto
    above_source, the attempt counted against the object, and no transfer asked for."""
    from task_node.program import PickRecord

    class DroppedIo(HoldingIo):
        def vacuum(self):
            return self.vacuum_on

    io = DroppedIo()
    task = program(io)
    above_source = np.full(7, 0.5)
    pick = {"pose": np.eye(4), "seen": np.eye(4)}
    attempts = AttemptCounts()
    lifted = FakePlan("lift")
    lifted.final_q = above_source + 0.05  # a raised lift ends above above_source
    record = PickRecord(1, object_name="shoe_box")
    assert task._held_after_lift(record, pick, attempts, lifted, above_source)
    assert io.calls == [] and record.result == "" and task.failed_attempts == 0
    io.vacuum_on = False  # it came off on the way up
    assert not task._held_after_lift(record, pick, attempts, lifted, above_source)
    assert record.result == "dropped" and "during the lift" in record.note
    assert task.failed_attempts == 1 and attempts.failures(np.eye(4), "shoe_box") == 1
    assert attempts.failures(np.eye(4), "cube") == 0  # another object, where it was
    assert io.calls == [("suction", False), ("joint", "start=planned")]  # nothing held
    assert io.executed == ["joint1:ok"]


class StartIo(PlanarIo):
    """The start of a run: the tool stands at ``start_xy``; a camera sees the arm within 0.3 m
    of its bin's centre. Looks, frames and moves are logged in order."""

    def __init__(self, start_xy, frame_taken=True):
        super().__init__({"to source": ["ok"]})
        self.q = np.array(start_xy, dtype=float)
        self.log: list[str] = []
        self.frame_taken = frame_taken

    def vacuum(self) -> bool:
        return False

    def current_q(self):
        return self.q

    def bin_pose(self, name):
        from cell_core.description import BinPose

        return BinPose((0.6, -0.5) if name == "source" else (0.6, 0.5), 0.0, (0.44, 0.32, 0.16))

    def in_view(self, q, bin_name, held_box_m=None):
        return float(np.linalg.norm(q[:2] - self.bin_pose(bin_name).center_xy_m)) < 0.3

    def wait_frame(self, bin_name, after_s, timeout_s):
        self.log.append(f"frame {bin_name}")
        return self.frame_taken

    def plan_joint(self, start, goal, options):
        return "to source"

    def execute(self, plan, contact=False):
        self.log.append(f"move {plan.name}")
        self.q = np.array([0.6, -0.5])
        return super().execute(plan, contact)

    def request_detection(self, not_before_s, bin_name="source"):
        self.log.append(f"look {bin_name}")
        return "1.5" if bin_name == "source" else "1.6"

    def wait_detection(self, key, timeout_s):
        from types import SimpleNamespace

        self.log.append(f"read {key}")
        return SimpleNamespace(result="ok", occupied_px=0, heights=None, requested_s=0.0,
                               answered_s=0.0, reason="")


@pytest.mark.parametrize("mode, start_xy, expected", [
    # Between the bins (the simulator's home), async: the source camera looks before the arm
    # sets off, and it moves into that camera's view once the frame is taken. The target's
    # look waits for the source's answer: asked together, the two queued at perception.
    ("async", (0.5, 0.0), ["look source", "frame source", "move to source"]),
    # From over the target: the same.
    ("async", (0.6, 0.45), ["look source", "frame source", "move to source"]),
    # In the source camera's view: move, then look (the target first, then the source).
    ("async", (0.6, -0.4), ["move to source", "look target", "read 1.6", "look source"]),
    ("sequential", (0.5, 0.0), ["move to source", "look target", "read 1.6", "look source"]),
])
def test_the_first_looks_are_asked_for_before_the_arm_moves_into_the_cameras_views(
        mode, start_xy, expected):
    io = StartIo(start_xy)
    task = BinTransferProgram(io, TaskSettings(mode=mode))
    first = PickRecord(0)
    assert task._begin(np.array([0.6, -0.5]), first) == "1.5"
    assert io.log == expected
    task._ask_first_target_look()  # in the first pick, once the source's look is in
    task._ask_first_target_look()  # once only
    looks = [entry for entry in io.log if entry == "look target"]
    assert len(looks) == 1
    assert first.note == ""


def test_an_arm_whose_first_frame_never_comes_sets_off_and_says_so():
    io = StartIo((0.5, 0.0), frame_taken=False)
    first = PickRecord(0)
    BinTransferProgram(io, TaskSettings(mode="async"))._begin(np.array([0.6, -0.5]), first)
    assert io.log[-1] == "move to source"
    assert "no source frame" in first.note


def test_the_look_during_a_transfer_is_timed_from_where_the_driver_began_it():
    """The driver starts a trajectory on receipt; 0.08 s (sim) after the sending here. The
    look is asked for that far past the move's clear time too, and the lag is kept."""
    from task_node.program import PickRecord

    class DriverIo(ClockIo):
        def __init__(self):
            super().__init__({})
            self.sent_s = None

        def start(self, plan):
            self.sent_s = self.time_s

        def wait_started(self, plan):
            self.time_s = max(self.time_s, self.sent_s + 0.08)
            return self.sent_s + 0.08

        def wait_arrival(self, plan, contact=False):
            self.time_s = max(self.time_s, self.sent_s + 0.08 + plan.duration_s)
            return np.zeros(7)

    io = DriverIo()
    io.time_s = 10.0
    task = BinTransferProgram(io, TaskSettings())
    plan = FakePlan("transfer")
    plan.duration_s = 1.2
    record = PickRecord(1)
    task._execute_and_sense(plan, "transfer", record, sense_after_s=0.45)
    assert io.looks == [("source", pytest.approx(10.53))]  # not 10.45: from the start
    assert task.start_lags_s == [pytest.approx(0.08)]
    assert task.motion_intervals == [(10.0, pytest.approx(11.28), "transfer")]


def test_the_suction_goes_on_over_the_source_bin_not_over_the_target_just_let_go():
    """A descend from above_source: on at its start. An approach from over the target slot:
    on once it is half as far from above_source, not over the object just let go there."""
    from task_node.program import SUCTION_ON_NEAR_M, suction_on_after_s

    above_source = np.array([0.6, 0.0, 0.5])
    times_s = np.linspace(0.0, 2.0, 11)
    down = [above_source + [0.0, 0.0, -0.04 * k] for k in range(11)]
    assert suction_on_after_s(times_s, down, above_source) == 0.0
    # over the target 0.8 m away in y, across to the source bin, then down into it
    approach = [above_source + [0.0, -0.8 + 0.16 * k, 0.0] for k in range(6)] + \
        [above_source + [0.0, 0.0, -0.05 * k] for k in (1, 2, 3, 4, 5)]
    assert suction_on_after_s(times_s, approach, above_source) == pytest.approx(0.6)  # y -0.32
    # within SUCTION_ON_NEAR_M of above_source at its start counts as starting there
    near = [above_source + [SUCTION_ON_NEAR_M - 0.001, 0, 0]] + approach[6:]
    assert suction_on_after_s(times_s[:6], near, above_source) == 0.0
    # never half as near (a short hop): where it comes nearest
    hop = [above_source + [0.0, -0.2 + 0.05 * k, -0.1 * k] for k in range(4)]
    assert suction_on_after_s(times_s[:4], hop, above_source) == pytest.approx(0.2)


def test_while_descending_the_suction_goes_on_after_the_placement_choice_at_its_time():
    class DescendIo(ClockIo):
        def __init__(self):
            super().__init__({"lift": 0.05})
            self.suction = []

        def set_suction(self, on):
            self.suction.append((on, self.time_s))

    io = DescendIo()
    task = BinTransferProgram(io, TaskSettings(mode="async"))
    chosen = []

    def choose():
        chosen.append(io.time_s)
        io.time_s += 0.1  # the choice takes 0.1 s

    io.time_s = 3.0  # the descend started then
    lifts = [(np.zeros(7), "lift", True)]
    task._while_descending(choose, lifts, [], "", until_s=3.4, suction_after_s=1.2)
    assert chosen == [3.0]
    assert io.suction == [(True, pytest.approx(4.2))]  # 1.2 s into the move, not at 3.1 s
    assert len(lifts) == 1  # the lift with the held body was not refused: nothing added
    io.suction.clear()
    task._while_descending(None, lifts, [], "", until_s=3.4)
    assert io.suction == []  # on at the descend's start (by the caller): not again


def test_objects_lying_on_a_box_are_found_over_its_top_and_not_beside_or_far_above_it():
    """grasp.resting_on: a cube on a shoe box tilted 30 deg (its centre over the box's upper
    face), a soap bar leaning on its edge (centre 5 mm past it) count; a cube beside it, one
    under it and one 10 cm over its top (held up by something else) do not."""
    from task_node.grasp import SeenObject, resting_on, top_z_over_m

    def box(name, xyz, size_m, tilt_deg=0.0):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
        pose[:3, 3] = xyz
        return SeenObject(name, pose, np.array(size_m, dtype=float), False)

    shoe = box("shoe_box", (0.40, 0.0, 0.10), (0.25, 0.15, 0.10), tilt_deg=30.0)
    # its top over its centre: half its height over cos 30
    assert abs(top_z_over_m(shoe, (0.40, 0.0)) - (0.10 + 0.05 / np.cos(np.radians(30)))) < 1e-9
    assert top_z_over_m(shoe, (0.40, 0.30)) is None
    top = top_z_over_m(shoe, (0.45, 0.02))
    on_top = box("cube", (0.45, 0.02, top + 0.03), (0.05, 0.05, 0.05))
    edge_y = 0.075 * np.cos(np.radians(30)) + 0.05 * np.sin(np.radians(30))  # its far edge
    leaning_z = top_z_over_m(shoe, (0.40, -(edge_y + 0.005)), grown_m=0.01) + 0.02
    leaning = box("soap_bar", (0.40, -(edge_y + 0.005), leaning_z), (0.09, 0.06, 0.035))
    beside = box("cube", (0.40, 0.20, 0.05), (0.05, 0.05, 0.05))
    under = box("cube", (0.30, 0.0, 0.02), (0.04, 0.04, 0.04))
    high = box("cube", (0.35, 0.0, top_z_over_m(shoe, (0.35, 0.0)) + 0.125), (0.05,) * 3)
    objects = [shoe, on_top, leaning, beside, under, high]
    assert [o.name for o in resting_on(shoe, objects, 0.01, 0.02)] == ["cube", "soap_bar"]
    assert resting_on(shoe, objects, 0.01, 0.02)[0] is on_top
    assert resting_on(shoe, objects, 0.0, 0.02) == [on_top]  # the leaning one is past its edge
    assert resting_on(on_top, objects, 0.01, 0.02) == []


def test_a_pick_on_an_object_another_lies_on_is_taken_after_one_on_an_object_nothing_lies_on():
    """Perception's order puts the shoe box first (its face is highest); a cube lies on it, so
    the jar beside it is picked first and the put-off is counted. An object that failed since
    the pile last changed still comes after: the cube-laden shoe box before a jar that just
    failed; alone, it waits for a stir through the cube while one is left."""
    from task_node.grasp import SeenObject

    class ChooseIo(HoldingIo):
        def named(self):
            return {"above_source": np.zeros(7)}

    def face_at(x, z):
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = (x, 0.0, z)
        return pose

    def lying(name, x, size_m, bottom_z=0.0):
        pose = np.eye(4)
        pose[:3, 3] = (x, 0.0, bottom_z + size_m[2] / 2)
        return SeenObject(name, pose, np.array(size_m, dtype=float), False)

    shoe = lying("shoe_box", 0.40, (0.25, 0.15, 0.10))
    cube = lying("cube", 0.47, (0.05, 0.05, 0.05), bottom_z=0.10)  # on the shoe box's end
    jar = lying("jar", 0.65, (0.08, 0.08, 0.09))
    shoe_face, jar_face = face_at(0.36, 0.10), face_at(0.65, 0.09)
    detection = type("D", (), {"picks": [shoe_face, jar_face],
                               "objects": [shoe, cube, jar]})()
    task = BinTransferProgram(ChooseIo(), TaskSettings(max_attempts_per_object=3))
    attempts = AttemptCounts()
    assert task._choose(detection, attempts)[1].name == "jar"
    assert task.put_after_resting == 1
    detection.objects = [shoe, jar]  # the cube taken off: perception's order again
    assert task._choose(detection, attempts)[1].name == "shoe_box"
    assert task.put_after_resting == 1
    detection.objects = [shoe, cube, jar]
    attempts.add(jar_face, "jar")  # the jar found no seal
    assert task._choose(detection, attempts)[1].name == "shoe_box"
    detection.picks = [shoe_face]
    # Alone (the cube has no pick of its own): not asked for while a stir is left, and the
    # stir's target is the cube on it; with none left, the shoe box is picked.
    assert task._choose(detection, AttemptCounts()) is None
    assert task.stuck_last_look == [cube] and task.under_resting_put_off == 1
    assert task.left_out_last_look == ["shoe_box: cube lying on it"]
    task.stir_records = [PickRecord(k, result="stir") for k in range(task.settings.max_stirs)]
    assert task._choose(detection, AttemptCounts())[1].name == "shoe_box"
    assert task.under_resting_put_off == 1
