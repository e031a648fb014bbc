"""Depth noise, camera projection and scene sampling without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from cell_core.camera_geometry import back_project
from sim_bridge_node.camera_model import depth_buffer_to_metres, projection_matrix
from sim_bridge_node.depth_noise import apply_depth_noise, depth_sigma_m, to_millimetres_u16
from sim_bridge_node.scene import object_counts, sample_scene


def test_depth_noise_grows_with_distance_squared_and_drops_edges(cell):
    noise = cell.cameras["source_camera"].depth_noise
    rng = np.random.default_rng(0)
    depth = np.full((200, 200), 0.5)
    depth[:, 100:] = 1.0  # a depth step down the middle
    noisy = apply_depth_noise(depth, noise, rng)
    near = noisy[:, 10:90][noisy[:, 10:90] > 0] - 0.5
    far = noisy[:, 110:190][noisy[:, 110:190] > 0] - 1.0
    assert np.std(far) / np.std(near) == pytest.approx(4.0, rel=0.1)
    assert np.std(far) == pytest.approx(depth_sigma_m(np.array(1.0), noise), rel=0.1)
    edge_dropout = np.mean(noisy[:, 99:101] == 0)
    assert edge_dropout == pytest.approx(noise.edge_dropout_probability, abs=0.08)
    mm = to_millimetres_u16(np.array([0.1, 0.5, 9.0]), 0.2, 3.0)
    assert mm.tolist() == [0, 500, 0]


def test_projection_matrix_puts_points_where_the_pinhole_model_does(cell):
    camera = cell.cameras["source_camera"]
    projection = np.array(projection_matrix(camera, 0.05, 5.0)).reshape(4, 4).T
    k = camera.camera_matrix
    point_optical = np.array([0.1, -0.05, 0.8])
    u = k[0, 0] * point_optical[0] / point_optical[2] + k[0, 2]
    v = k[1, 1] * point_optical[1] / point_optical[2] + k[1, 2]
    gl = projection @ np.array([point_optical[0], -point_optical[1], -point_optical[2], 1.0])
    ndc = gl[:3] / gl[3]
    assert (ndc[0] + 1) / 2 * camera.width_px - 0.5 == pytest.approx(u)
    assert (1 - ndc[1]) / 2 * camera.height_px - 0.5 == pytest.approx(v)
    # The depth buffer value of this point converts back to its z.
    buffer = (ndc[2] + 1) / 2
    assert depth_buffer_to_metres(np.array(buffer), 0.05, 5.0) == pytest.approx(0.8)
    points = back_project(np.array([[0.8]]), k)
    assert np.isfinite(points).all()


def test_scene_is_a_function_of_the_seed(cell):
    first, again, other = (sample_scene(cell, s, 12) for s in (4, 4, 5))
    assert first == again
    assert first != other
    assert sum(object_counts(cell.default_mix, 20).values()) == 20
    for name, pose in first.bins.items():
        nominal = cell.bins[name].nominal
        assert np.all(np.abs(np.subtract(pose.center_xy_m, nominal.center_xy_m))
                      <= np.array(cell.bins[name].randomize_center_xy_m) + 1e-12)


def test_a_scene_is_built_at_rest(cell):
    """The world settles its pile until every object has been still for a while, not at the
    first still moment: seed 1016 (bins nominal, as the benches build it) has a tea box
    balanced on a cube at the top of the pile, which tipped off 0.5 s after a single still
    sample and fell 94 mm while the first look of the scene was taken."""
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    from sim_bridge_node.world import SimWorld

    client = BulletClient(pybullet.DIRECT)
    try:
        world = SimWorld(client, cell, sample_scene(cell, 1016, 12, randomize_bins=False))
        before = np.array([p for p, _ in world.object_poses_world()])
        for _ in range(int(1.5 / world.time_step_s)):  # the look and the first descend
            world.step()
        after = np.array([p for p, _ in world.object_poses_world()])
        assert np.max(np.linalg.norm(after - before, axis=1)) < 0.005
    finally:
        client.disconnect()


def _lip_hits(surface_z, radius_m=0.015 * 0.85, rays=16):
    """Where vertical rays around the lip (cup pointing down at the origin) meet a surface."""
    angles = np.linspace(0.0, 2 * np.pi, rays, endpoint=False)
    x, y = radius_m * np.cos(angles), radius_m * np.sin(angles)
    return np.stack([x, y, surface_z(x, y)], axis=1)


def test_lip_seals_on_a_cans_side_but_not_on_a_steep_face_or_a_step():
    from sim_bridge_node.suction import lip_contact_fraction

    axis = np.array([0.0, 0.0, -1.0])
    can_r = 0.033  # a can lying along x: its top line is at z = 0
    can_side = _lip_hits(lambda x, y: np.sqrt(can_r**2 - y**2) - can_r)
    assert lip_contact_fraction(can_side, axis, 16, 15.0, 0.004) == 1.0
    slight = _lip_hits(lambda x, y: np.tan(np.radians(10)) * x)
    assert lip_contact_fraction(slight, axis, 16, 15.0, 0.004) == 1.0
    steep = _lip_hits(lambda x, y: np.tan(np.radians(25)) * x)
    assert lip_contact_fraction(steep, axis, 16, 15.0, 0.004) == 0.0
    step = _lip_hits(lambda x, y: np.where(x > 0, 0.0, -0.010))  # two surfaces 10 mm apart
    assert lip_contact_fraction(step, axis, 16, 15.0, 0.004) == 0.0
    half = can_side[can_side[:, 0] > 0]  # half the rays found nothing
    assert lip_contact_fraction(half, axis, 16, 15.0, 0.004) == pytest.approx(0.5, abs=0.07)


class _RayWorld:
    """A world for the suction cup alone: the cup points down at the origin, and each ray
    around its lip hits object body 7 where ``surface_z(x, y)`` says (NaN: no hit)."""

    def __init__(self, surface_z):
        self.surface_z = surface_z
        self.client = self

    def tool_pose_world(self):
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool z down
        return pose

    def object_index(self, body):
        return 3 if body == 7 else None

    def body_label(self, body):
        return "object 3 (tea_box)" if body == 7 else "source bin"

    def rayTestBatch(self, starts, ends):  # noqa: N802 (pybullet's name)
        hits = []
        for start in starts:
            z = float(self.surface_z(start[0], start[1]))
            hits.append((-1, -1, 1.0, (0, 0, 0), (0, 0, 1)) if np.isnan(z) else
                        (7, -1, 0.5, (start[0], start[1], z), (0, 0, 1)))
        return hits


@pytest.mark.parametrize("surface_z, why", [
    (lambda x, y: np.tan(np.radians(25)) * x, "tilted 25.0 deg"),
    (lambda x, y: 0.0 if x > -0.005 else np.nan, "of the lip (a seal needs 85%)"),
    (lambda x, y: -0.010 if x > 0 and abs(y) < 1e-9 else 0.0, "off their plane"),  # a spike
])
def test_suction_on_and_off_without_a_seal_says_what_the_lip_found(cell, surface_z, why):
    from types import SimpleNamespace

    from sim_bridge_node.suction import RAY_COUNT, SuctionGripper, seal_miss_text

    tool = cell.arm.end_effector
    gripper = SuctionGripper(_RayWorld(surface_z), tool, np.random.default_rng(0))
    gripper.update(10.0, 1 / 240)  # before the suction is on: no probe, no miss
    gripper.set_suction(True)
    for step in range(5):
        gripper.update(10.0 + step / 240, 1 / 240)
    assert not gripper.vacuum
    gripper.set_suction(False)
    assert len(gripper.miss_log) == 1
    miss = gripper.miss_log[0]
    assert miss.object_index == 3 and miss.since_s == pytest.approx(10.0)
    assert miss.until_s == pytest.approx(10.0 + 4 / 240)
    drops = [SimpleNamespace(model_name=n) for n in ("cube", "cube", "jar", "tea_box")]
    text = seal_miss_text(miss, drops, tool)
    assert "object 3 (tea_box)" in text and why in text, text
    assert f"of {RAY_COUNT} lip rays" in text
    gripper.set_suction(False)  # off again: nothing more
    assert len(gripper.miss_log) == 1


def test_a_suction_period_no_lip_ray_reached_says_where_the_cup_was_as_it_went_off(cell):
    """Nothing under the lip the whole time (the cup came down where no object was): the
    miss names where the cup ended, not where the suction came on."""
    from sim_bridge_node.suction import SuctionGripper, seal_miss_text

    class DescendingWorld(_RayWorld):
        lip_z_m = 0.10

        def tool_pose_world(self):
            pose = super().tool_pose_world()
            pose[2, 3] = self.lip_z_m
            return pose

    world = DescendingWorld(lambda x, y: np.nan)
    gripper = SuctionGripper(world, cell.arm.end_effector, np.random.default_rng(0))
    gripper.set_suction(True)
    gripper.update(10.0, 1 / 240)
    world.lip_z_m = 0.05  # the descend's end
    gripper.update(10.0 + 1 / 240, 1 / 240)
    gripper.set_suction(False)
    (miss,) = gripper.miss_log
    text = seal_miss_text(miss, [], cell.arm.end_effector)
    assert "no lip ray reached an object" in text
    assert "lip centre at [0.0, 0.0, 0.05] m as the suction went off" in text, text
    assert text.endswith("no body on the cup's axis within 300 mm"), text

    # The object lay lower than the cup went: what is on the cup's axis, and how far on.
    class LowerWorld(DescendingWorld):
        def rayTestBatch(self, starts, ends):  # noqa: N802 (pybullet's name)
            if len(starts) == 1:  # along the axis from the lip centre: the object, 23 mm on
                return [(7, -1, 0.023 / 0.3, (0.0, 0.0, 0.027), (0, 0, 1))]
            return super().rayTestBatch(starts, ends)

    gripper = SuctionGripper(LowerWorld(lambda x, y: np.nan), cell.arm.end_effector,
                             np.random.default_rng(0))
    gripper.set_suction(True)
    gripper.update(10.0, 1 / 240)
    gripper.set_suction(False)
    text = seal_miss_text(gripper.miss_log[0], [], cell.arm.end_effector)
    assert text.endswith("the first body on the cup's axis object 3 (tea_box), 23 mm on"), text


def test_a_suction_period_that_sealed_is_no_miss(cell):
    from sim_bridge_node.suction import SuctionGripper

    class SealWorld(_RayWorld):
        arm = type("Arm", (), {"body_id": 1, "tool_link_index": 8})()

        def getBasePositionAndOrientation(self, body):  # noqa: N802
            return (0.0, 0.0, -0.03), (0.0, 0.0, 0.0, 1.0)

        def createConstraint(self, *args):  # noqa: N802
            return 11

        def changeConstraint(self, *args, **kwargs):  # noqa: N802
            pass

        def removeConstraint(self, constraint):  # noqa: N802
            pass

        def getDynamicsInfo(self, body, link):  # noqa: N802
            return (0.1,)

        def getBaseVelocity(self, body):  # noqa: N802
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

        def getContactPoints(self, bodyA):  # noqa: N802, N803
            return []

    gripper = SuctionGripper(SealWorld(lambda x, y: 0.0), cell.arm.end_effector,
                             np.random.default_rng(0))
    gripper.set_suction(True)
    gripper.update(5.0, 1 / 240)
    assert gripper.vacuum
    gripper.update(5.0 + 1 / 240, 1 / 240)
    gripper.set_suction(False)
    assert gripper.miss_log == [] and len(gripper.hold_log) == 1


class _CupWorld:
    """Real physics for the cup alone: a cup on a vertical slide (its z axis down) over a
    0.6 kg box on the floor; ``move_cup`` drives the slide."""

    def __init__(self):
        import pybullet
        from pybullet_utils import bullet_client

        self.client = client = bullet_client.BulletClient(pybullet.DIRECT)
        client.setGravity(0.0, 0.0, -9.81)
        client.setTimeStep(1 / 240)
        self.floor = client.createMultiBody(0, client.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=[1, 1, 0.01]), basePosition=[0, 0, -0.01])
        self.box = client.createMultiBody(0.6, client.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=[0.125, 0.075, 0.05]), basePosition=[0, 0, 0.05])
        cup = client.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=-1, basePosition=[0, 0, 0.1],
            linkMasses=[1.0], linkCollisionShapeIndices=[-1], linkVisualShapeIndices=[-1],
            linkPositions=[[0, 0, 0]], linkOrientations=[[1, 0, 0, 0]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[pybullet.JOINT_PRISMATIC],
            linkJointAxis=[[0, 0, -1]])  # in the cup's axes: up in the world
        self.arm = type("Arm", (), {"body_id": cup, "tool_link_index": 0})()
        self.pybullet = pybullet

    def tool_pose_world(self):
        state = self.client.getLinkState(self.arm.body_id, 0, computeForwardKinematics=True)
        pose = np.eye(4)
        pose[:3, :3] = np.array(self.client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        pose[:3, 3] = state[4]
        return pose

    def object_index(self, body):
        return 0 if body == self.box else None

    def body_label(self, body):
        return {self.floor: "floor", self.box: "box"}.get(body, f"body {body}")

    def move_cup(self, z_m, gripper, steps):
        for step in range(steps):
            self.client.setJointMotorControl2(self.arm.body_id, 0,
                                              self.pybullet.POSITION_CONTROL,
                                              targetPosition=z_m - 0.1, force=200,
                                              maxVelocity=1.0)
            self.client.stepSimulation()
            ended = gripper.update(step / 240, 1 / 240)
            if ended is not None:
                return ended
        return None


def test_a_seal_pressed_onto_a_supported_object_holds_and_tears_off_once_it_carries_it(cell):
    """A cup that can hold 3 N, on a 0.6 kg box (5.9 N): pressed onto it where it rests on the
    floor, the seal forms and holds (the floor carries the box); lifted, the cup carries the
    box and the seal tears off. Counted from the box's acceleration alone, the hold tore off
    at the press."""
    import dataclasses

    from sim_bridge_node.suction import HoldEnd, SuctionGripper

    world = _CupWorld()
    try:
        tool = dataclasses.replace(cell.arm.end_effector, max_holding_force_n=3.0)
        gripper = SuctionGripper(world, tool, np.random.default_rng(0))
        assert world.move_cup(0.103, gripper, 120) is None  # above the box's top
        gripper.set_suction(True)
        assert world.move_cup(0.096, gripper, 240) is None  # 4 mm into it: a press
        assert gripper.vacuum
        assert world.move_cup(0.096, gripper, 240) is None and gripper.vacuum  # held
        assert world.move_cup(0.3, gripper, 480) is HoldEnd.OVERLOAD  # lifted: torn off
        assert not gripper.vacuum and gripper.hold_log[-1].end is HoldEnd.OVERLOAD
        assert gripper.hold_log[-1].peak_load_n > 3.0
    finally:
        world.client.disconnect()


def test_a_hold_record_says_when_and_where_it_ended_and_what_the_object_touched(cell):
    """Released on the floor: the record names the floor; torn off in the air: nothing, at
    the lip's height then and the time of the step it ended in."""
    from sim_bridge_node.suction import HoldEnd, SuctionGripper

    world = _CupWorld()
    try:
        gripper = SuctionGripper(world, cell.arm.end_effector, np.random.default_rng(0))
        world.move_cup(0.103, gripper, 120)
        gripper.set_suction(True)
        world.move_cup(0.096, gripper, 240)
        assert gripper.vacuum
        gripper.set_suction(False)
        released = gripper.hold_log[-1]
        assert released.end is HoldEnd.RELEASED and released.touching == ("floor",)
        assert released.ended_s == pytest.approx(239 / 240)
        assert released.tool_xyz_world[2] == pytest.approx(0.096, abs=2e-3)
        gripper.set_suction(True)
        world.move_cup(0.096, gripper, 60)
        assert gripper.vacuum
        world.move_cup(0.25, gripper, 240)  # lifted clear of the floor, still held
        assert gripper.vacuum
        gripper.set_suction(False)
        assert gripper.hold_log[-1].touching == ()
        assert gripper.hold_log[-1].tool_xyz_world[2] > 0.2
    finally:
        world.client.disconnect()


def test_the_object_poses_after_a_miss_name_each_object_with_its_pose():
    from types import SimpleNamespace

    from sim_bridge_node.suction import object_poses_text

    poses = [(np.array([0.31, -0.33, 0.05]), np.array([0.0, 0.0, 0.0, 1.0])),
             (np.array([0.4, -0.2, 0.1]), np.array([0.0, 0.7071068, 0.0, 0.7071068]))]
    text = object_poses_text(poses, [SimpleNamespace(model_name="can")])
    assert text == ("0 can 0.3100 -0.3300 0.0500 0.0000 0.0000 0.0000 1.0000; "
                    "1 ? 0.4000 -0.2000 0.1000 0.0000 0.7071 0.0000 0.7071")
    assert object_poses_text([], []) == ""
