"""task_node: runs the bin-transfer program against the cell's topics.

The node is the program's ``CellIo``: callbacks only store what arrives (joint states, vacuum,
planner and perception answers) under one condition variable; the program runs on its own
thread and waits on that condition with deadlines in sim time (joint-state stamps). It moves the
arm only with planner trajectories on the driver's trajectory topic and knows the world only
from perception, joint states and the vacuum signal, never from ground truth. Its progress is on
``task/status`` (DiagnosticStatus, on every phase change) and its record of every pick on
``task/report`` (a JSON document in a std_msgs/String, latched) when it finishes.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from cell_core.arm_controller import joint_limits_for
from cell_core.bin_markers import bin_poses_from_markers
from cell_core.description import BinPose, load_cell_description
from cell_core.errors import CellError
from cell_core.height_grid import HeightGrid, HeightGridError
from cell_core.kinematics import ArmKinematics
from cell_core.msg_to_numpy import (
    joint_state_positions,
    pose_msg_to_matrix,
    stamp_key,
    time_to_seconds,
)
from cell_core.node_main import run_node
from cell_core.numpy_to_msg import (
    joint_trajectory_msg,
    key_values,
    matrix_to_pose_msg,
    seconds_to_time,
)
from cell_core.parameters import ParameterSpec, accept_updates, read_parameters
from cell_core.robot_model import tool_collision_cylinders
from task_node.answering_peer import GONE, RETURNED, AnsweringPeer
from task_node.camera_view import TOOL_MARGIN_M as TOOL_VIEW_MARGIN_M
from task_node.camera_view import BinView, arm_spheres
from task_node.grasp import SeenObject
from task_node.program import BinTransferProgram, ExecutionFailed, TaskFailed, TaskSettings
from task_node.reach import ReachShapeError, WristReach
from task_node.request_store import STORE_HORIZON_S, expired, stamp_s
from task_node.wall_clearance import ToolWallClearance

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
# State topics: only the latest counts. A deep queue on a busy 2-core machine made the program
# act on joint states 0.4 s old (50 messages at 120 Hz) and time its moves from them.
LATEST = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
PICK_BIN = "source"  # the bin whose looks are read for picks
CAMERA_INFO = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)  # the driver's
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
ARRIVAL_TOLERANCE_RAD = 0.01
REST_VELOCITY_RAD_S = 0.02  # below the driver's 0.05 rad/s start tolerance
SUCTION_DEADLINE_S = 15.0  # sim time for the gripper service to answer, all calls together
SETTLED_RAD = 0.006  # within the driver's 0.01 rad start tolerance, with room
SETTLE_WAIT_S = 0.5
SHORTEST_MOVE_S = 0.1  # no move is taken as arrived sooner after it was sent (sim time)
PEER_RETURN_TIMEOUT_S = 90.0  # wall: longest wait for a node that left the graph to return
PEER_CHECK_S = 0.1  # how often (wall) a wait looks whether its answering node is still there
REQUEST_RESENDS = 2  # a request unanswered by its deadline is sent again at most this often
# A node that has just (re)joined may not have matched our publisher yet when we see its
# subscription: a request sent then is lost (volatile topics). Unanswered this long (sim) after
# such a sending, it is sent once more, before the full deadline.
REJOIN_RETRY_S = 1.0
# No joint states this long (wall clock): the driver is down [s]. Joint states come at 100 Hz or
# more; with the 0.1 s check and the status on DDS, noticed 0.8-0.9 s after a kill (the contract:
# within 1.5 s; at 1.0 s here one kill was noticed 1.48 s after it).
DRIVER_SILENT_S = 0.75
DRIVER_CHECK_S = 0.1  # the period of that check (wall clock) [s]
# Not one joint state this long (wall) after the start: this process hears nothing of the
# graph, and the node exits non-zero for its launcher to start it again [s]. In one suite run
# a task node respawned after kill -9 took no joint state, no /clock and no vacuum signal for
# 10 min while the driver published them; a new process starts with a new DDS participant.
NEVER_HEARD_EXIT_S = 90.0


class NeverHeard(TaskFailed):
    """No joint state arrived within NEVER_HEARD_EXIT_S of the node's start."""


def driver_silent(silent_s: float, since_last_check_s: float) -> bool:
    """Whether joint states unheard for ``silent_s`` mean the driver is down. Not when this
    check itself ran more than half of DRIVER_SILENT_S late: then this node stood still (its
    executor or its process starved), and the joint states that came meanwhile wait in its
    queue, to be taken right after this check. On 2 loaded cores such a stall halted moves
    mid-run twice in a 16-scene bench ("no joint states for 0.77 s", and "back" 1-14 ms
    later); a dead driver is still noticed one check later at most."""
    return silent_s > DRIVER_SILENT_S and since_last_check_s < DRIVER_SILENT_S / 2

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = default"),
    ParameterSpec("mode", "async", "async (overlap sensing and planning with motion) or "
                  "sequential (sense, plan, move)", choices=("async", "sequential")),
    ParameterSpec("time_limit_s", 900.0, "scene time limit [s of sim time]", 1.0, 1e6),
    ParameterSpec("autostart", True, "start a run at once; otherwise on task/start"),
    ParameterSpec("approach_from_target", True, "the next pick's approach straight from over "
                  "the target slot (a joint move to just above it) once its look is in; "
                  "false: back over the source bin first, and down from there"),
    ParameterSpec("corner_blend_m", 0.02, "the approach and the lift round the corner at "
                  "just above the pick without stopping, the tool at most this far off it [m] "
                  "(the planner's blend_m, at most 0.05); 0: at rest there", 0.0, 0.05),
)
# may change between runs (ros2 param set)
RUNTIME_PARAMETERS = ("mode", "time_limit_s", "approach_from_target", "corner_blend_m")


def rest_of_approach(waypoints_world: list, options: str, tool_z_m: float):
    """What is left of an approach (a ``via`` request: a joint move onto its first waypoint,
    the tool never lower than it, then straight lines down through the rest) stopped with the
    tool at ``tool_z_m``: on the way down, straight on through the waypoints still below it,
    without ``via``; still over on the joint move, all of it again. Never a joint move to the
    last waypoint: it would meet the object at speed, not from just above it."""
    below = [p for p in waypoints_world if p[2, 3] < tool_z_m - 0.005]
    if below and len(below) < len(waypoints_world):
        plain = ";".join(o for o in options.split(";") if not o.strip().startswith("via="))
        return below, plain
    return list(waypoints_world), options


@dataclass
class Plan:
    failed: bool
    reason: str = ""
    msg: JointTrajectory | None = None
    duration_s: float = 0.0
    ideal_duration_s: float = 0.0
    final_q: np.ndarray | None = None
    sent_s: float = 0.0  # sim time it was sent to the driver
    requested_s: float = 0.0  # sim time the request went to the planner
    answered_s: float = 0.0  # sim time its answer arrived
    # How it was asked for, to plan the rest of it again from where an e-stop left the arm:
    # ("joint", goal) or ("cartesian", waypoint poses), and the request's options.
    request: tuple = ()
    options: str = ""
    presses_at_start: int = 0  # e-stop presses counted when it was sent

    @property
    def path_q(self) -> np.ndarray | None:
        """(N, dof) the trajectory's points [rad]; None for a failed plan."""
        if self.msg is None:
            return None
        return np.array([point.positions for point in self.msg.points], dtype=float)


@dataclass
class Detection:
    result: str
    reason: str
    picks: list
    objects: list
    requested_s: float = 0.0  # sim time of the request (the frame must be newer)
    answered_s: float = 0.0  # sim time the answer arrived
    rejected: str = ""  # perception's reasons for the objects it would not pick
    occupied_px: int = 0  # bin pixels clearly above its floor
    image_stamp_s: float | None = None  # sim time of the frame it was computed from
    heights: HeightGrid | None = None  # how high the bin's contents stand
    # Perception's own account [ms, wall]: waiting for a frame newer than the request, in
    # its queue, and computing (None where its status does not say)
    frame_wait_ms: float | None = None
    queue_ms: float | None = None
    latency_ms: float | None = None


def _sure_inside(bin_description) -> tuple[str, float, float, float, float, float, float]:
    """(name, centre x, centre y, yaw, half length, half width, rim z) of the part of a bin's
    inside that is inside it wherever the scene's spread puts it (nominal pose, inner size less
    the size spread, the centre and yaw spreads taken off) [m, rad]."""
    nominal = bin_description.nominal
    shift_m = math.hypot(*bin_description.randomize_center_xy_m)
    half = [(n - d) / 2.0 for n, d in zip(nominal.inner_size_m[:2],
                                           bin_description.randomize_inner_size_m[:2],
                                           strict=True)]
    turn = math.sin(bin_description.randomize_yaw_rad)
    return (bin_description.name, float(nominal.center_xy_m[0]), float(nominal.center_xy_m[1]),
            float(nominal.yaw_rad), max(half[0] - shift_m - turn * half[1], 0.0),
            max(half[1] - shift_m - turn * half[0], 0.0),
            float(bin_description.floor_thickness_m + nominal.inner_size_m[2]))


class TaskNode(Node):
    def __init__(self):
        super().__init__("task_node")
        values = read_parameters(self, PARAMETERS)
        self.cell = load_cell_description(values["cell_description"] or None)
        self.arm = self.cell.arm
        self.kinematics = ArmKinematics(self.arm)
        limits = joint_limits_for(self.cell)
        try:  # picks out of it are put off before the planner is asked (task_node/reach.py)
            self.wrist_reach = WristReach.of(self.kinematics, limits.lower_rad, limits.upper_rad)
        except ReachShapeError as error:
            self.wrist_reach = None
            self.get_logger().warning(f"every pick goes to the planner unchecked: {error}")
        # picks whose tool would meet the source wall are put off (task_node/wall_clearance.py)
        source = self.cell.bins["source"]
        tool = self.arm.end_effector
        self.walls = ToolWallClearance.of(tool_collision_cylinders(tool), source.wall_thickness_m,
                                          source.floor_thickness_m) \
            if getattr(tool, "kind", "") == "suction" else None
        target = self.cell.bins["target"]
        self.settings = TaskSettings(
            mode=values["mode"], time_limit_s=values["time_limit_s"],
            approach_from_target=values["approach_from_target"],
            corner_blend_m=values["corner_blend_m"],
            target_rim_z_m=target.floor_thickness_m + target.nominal.inner_size_m[2],
            target_inner_size_m=tuple(float(n - d) for n, d in zip(
                target.nominal.inner_size_m[:2], target.randomize_inner_size_m[:2],
                strict=True)),
            largest_extent_m=max(m.max_extent_m for m in self.cell.objects.values()),
            bin_insides=tuple(_sure_inside(b) for b in self.cell.bins.values()),
            cup_holding_force_n=float(getattr(self.arm.end_effector, "max_holding_force_n",
                                              TaskSettings.cup_holding_force_n)),
            cup_radius_m=float(getattr(self.arm.end_effector, "cup_radius_m",
                                       TaskSettings.cup_radius_m)),
            tool_radius_m=max(float(getattr(self.arm.end_effector, name, 0.0)) for name in (
                "extrusion_radius_m", "cup_radius_m")) or TaskSettings.tool_radius_m,
            # a seek's step: the bellows' reach to a surface, and the usual press past it
            seek_step_m=float(getattr(self.arm.end_effector, "compliance_m",
                                      TaskSettings.seek_step_m - TaskSettings.press_m))
            + TaskSettings.press_m,
            object_masses_kg=tuple((m.name, m.mass_kg) for m in self.cell.objects.values()))
        self.fatal_error = None
        self._condition = threading.Condition()
        self._joint = None  # (stamp_s, positions, velocities)
        self._vacuum: bool | None = None  # None until the driver's first gripper/vacuum
        self._estop = False  # as the driver hears it on estop
        # No joint states for DRIVER_SILENT_S (wall clock): the driver died or hangs. Like the
        # e-stop: nothing is sent and deadlines stand still until it is heard again.
        self._driver_silent = False
        self._last_joint_wall_s: float | None = None
        self._last_driver_check_wall_s: float | None = None
        self._halts = 0  # e-stop presses and driver losses: a move under way was interrupted
        self.driver_losses: list[tuple[float, float | None]] = []  # (lost, back) sim time
        self._estop_presses = 0
        self.estop_interruptions = 0  # moves stopped by an e-stop and planned again
        self._library = None
        self._plans: dict[str, dict] = {}
        self._detections: dict[str, dict] = {}
        # key -> (request, perception's subscription ids when it was sent), kept to send again
        self._detect_requests: dict[str, tuple[Header, frozenset]] = {}
        self.peer_losses: dict[str, int] = {}  # node -> times it left the graph mid-request
        self.unanswered: dict[str, int] = {}  # node -> requests sent again after a deadline
        self._latest_picks = {}
        self._latest_objects = {}
        self._bins_by_stamp: dict[float, set[str]] = {}  # image stamp -> bins answered with it
        self._measured_bins: dict[str, BinPose] = {}  # from perception/bins
        self._frame_stamps: dict[str, float] = {}  # camera -> newest camera_info stamp [s]
        self._views: dict[str, tuple[BinPose, BinView]] = {}  # bin -> (pose, its view)
        self._counter = itertools.count(1)
        self._stop = threading.Event()
        group = ReentrantCallbackGroup()
        sub = self.create_subscription
        sub(JointState, "joint_states", self._on_joints, LATEST, callback_group=group)
        sub(Bool, "gripper/vacuum", self._on_vacuum, LATEST, callback_group=group)
        sub(Bool, "estop", self._on_estop, RELIABLE, callback_group=group)
        sub(DiagnosticStatus, "planner/library", self._on_library, LATCHED, callback_group=group)
        sub(JointTrajectory, "planner/trajectory", self._on_plan, RELIABLE, callback_group=group)
        sub(DiagnosticStatus, "planner/status", self._on_plan_status, RELIABLE,
            callback_group=group)
        sub(DiagnosticStatus, "perception/status", self._on_detection_status, RELIABLE,
            callback_group=group)
        sub(PoseArray, "perception/picks", self._on_picks, RELIABLE, callback_group=group)
        sub(MarkerArray, "perception/objects", self._on_objects, RELIABLE, callback_group=group)
        sub(MarkerArray, "perception/bins", self._on_bins, LATCHED, callback_group=group)
        for name in self.cell.cameras:  # when each camera took its latest frame
            sub(CameraInfo, f"{name}/color/camera_info",
                lambda msg, camera=name: self._on_camera_info(camera, msg), CAMERA_INFO,
                callback_group=group)
        self._trajectory_pub = self.create_publisher(JointTrajectory,
                                                     "arm_controller/joint_trajectory", RELIABLE)
        self._joint_request_pub = self.create_publisher(JointTrajectory, "planner/joint_request",
                                                        RELIABLE)
        self._waypoints_pub = self.create_publisher(PoseArray, "planner/cartesian_request",
                                                    RELIABLE)
        self._start_pub = self.create_publisher(JointState, "planner/cartesian_request/start",
                                                RELIABLE)
        self._detect_pub = self.create_publisher(Header, "perception/detect", RELIABLE)
        self._status_pub = self.create_publisher(DiagnosticStatus, "task/status", RELIABLE)
        self._report_pub = self.create_publisher(String, "task/report", LATCHED)
        self._suction = self.create_client(SetBool, "gripper/set_suction", callback_group=group)
        self._runs = 0
        self.program: BinTransferProgram | None = None
        self._thread: threading.Thread | None = None
        accept_updates(self, PARAMETERS, RUNTIME_PARAMETERS, self._on_parameter)
        self.create_service(Trigger, "task/start", self._on_start, callback_group=group)
        # Wall clock on purpose: sim time stops with the driver that publishes it.
        self._driver_timer = self.create_timer(DRIVER_CHECK_S, self._watch_driver,
                                               callback_group=group,
                                               clock=Clock(clock_type=ClockType.STEADY_TIME))
        if values["autostart"]:
            self._start_run()

    def _on_parameter(self, name: str, value) -> None:
        with self._condition:  # read by the next run
            self.settings = dataclasses.replace(self.settings, **{name: value})

    def _start_run(self) -> str:
        with self._condition:
            if self._thread is not None and self._thread.is_alive():
                raise TaskFailed(f"run {self._runs} is still going ({self.program.phase.value})")
            self._runs += 1
            self._run_counts = (self._estop_presses, self.estop_interruptions)
            self.program = BinTransferProgram(self, self.settings, self.wrist_reach, self.walls)
            self._thread = threading.Thread(target=self._run, name=f"task_run_{self._runs}",
                                            daemon=True)
            self._thread.start()
            return f"run {self._runs} started in {self.settings.mode} mode"

    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        try:
            response.message = self._start_run()
            response.success = True
        except TaskFailed as error:
            response.success, response.message = False, str(error)
        return response

    # --- callbacks: store and notify ---------------------------------------------------------
    def _notify(self, update) -> None:
        with self._condition:
            update()
            self._condition.notify_all()

    def _on_joints(self, msg):
        try:
            q = joint_state_positions(msg, self.arm.joint_names)
        except CellError:
            return
        index = {n: i for i, n in enumerate(msg.name)}
        v = np.array([msg.velocity[index[n]] if len(msg.velocity) == len(msg.name) else 0.0
                      for n in self.arm.joint_names])
        stamp_s = time_to_seconds(msg.header.stamp)

        def update():
            self._joint = (stamp_s, q, v)
            self._last_joint_wall_s = time.monotonic()
            if self._driver_silent:
                self._driver_silent = False
                self.driver_losses[-1] = (self.driver_losses[-1][0], stamp_s)
                self.get_logger().warning("joint states are back: the driver is up again")
                if self.program is not None:  # said at once, not at the next phase
                    self.report_phase(self.program.phase.value, self.program)
        self._notify(update)

    def _watch_driver(self) -> None:
        """Timer (wall clock): a driver silent for DRIVER_SILENT_S halts the task."""
        def update():
            now = time.monotonic()
            last_check, self._last_driver_check_wall_s = self._last_driver_check_wall_s, now
            if self._driver_silent or self._last_joint_wall_s is None:
                return
            silent_s = now - self._last_joint_wall_s
            if driver_silent(silent_s, now - (last_check or now)):
                self._driver_silent = True
                self._halts += 1
                self.driver_losses.append((self.now_s(), None))
                self.get_logger().error(f"no joint states for {silent_s:.2f} s: the driver is "
                                        "down; sending nothing until it is back")
                if self.program is not None:
                    self.report_phase(self.program.phase.value, self.program)
        self._notify(update)

    def _on_vacuum(self, msg):
        self._notify(lambda: setattr(self, "_vacuum", bool(msg.data)))

    def _on_estop(self, msg):
        def update():
            pressed = bool(msg.data)
            if pressed and not self._estop:
                self._estop_presses += 1
                self._halts += 1
            self._estop = pressed
        self._notify(update)

    def _on_library(self, msg):
        values = {v.key: v.value for v in msg.values}
        self._notify(lambda: setattr(self, "_library", values))

    def _on_plan(self, msg):
        key = stamp_key(msg.header.stamp)
        self._notify(lambda: self._plans.setdefault(key, {}).update(msg=msg))

    def _on_plan_status(self, msg):
        values = {v.key: v.value for v in msg.values}
        self._notify(lambda: self._plans.setdefault(msg.hardware_id, {}).update(
            status=values, answered_s=self.now_s()))

    def _on_picks(self, msg):
        stamp = round(time_to_seconds(msg.header.stamp), 6)
        self._notify(lambda: self._latest_picks.update({stamp: msg}))

    def _on_camera_info(self, camera: str, msg) -> None:
        stamp = time_to_seconds(msg.header.stamp)
        self._notify(lambda: self._frame_stamps.update(
            {camera: max(stamp, self._frame_stamps.get(camera, float("-inf")))}))

    def _on_objects(self, msg):
        stamp = round(time_to_seconds(msg.markers[0].header.stamp), 6) if msg.markers else None
        if stamp is not None:
            self._notify(lambda: self._latest_objects.update({stamp: msg}))

    def _on_bins(self, msg):
        poses = bin_poses_from_markers(msg.markers, self.cell)
        self._notify(lambda: self._measured_bins.update(poses))

    def _on_detection_status(self, msg):
        values = {v.key: v.value for v in msg.values}
        values["answered_s"] = self.now_s()

        def keep():
            self._detections[msg.hardware_id] = values
            request = self._detect_requests.get(msg.hardware_id)
            if request is not None and values.get("image_stamp_s"):
                # Which bins' looks were answered with a frame of this stamp: two bins, two
                # cameras' frames of one instant (cameras triggered together)
                stamp = round(float(values["image_stamp_s"]), 6)
                self._bins_by_stamp.setdefault(stamp, set()).add(
                    request[0].frame_id or PICK_BIN)
        self._notify(keep)

    # --- CellIo: time, state ----------------------------------------------------------------
    def _wait(self, predicate, timeout_s: float, what: str):
        """Wait (sim time) for ``predicate``; TaskFailed when the deadline passes. Time with the
        e-stop pressed does not count: everything waits for the release."""
        deadline = None
        wall_deadline = time.monotonic() + max(timeout_s * 20, 30.0)  # a stopped clock
        with self._condition:
            last_s = None
            while not self._stop.is_set():
                result = predicate()
                if result:
                    return result
                now = self._joint[0] if self._joint else None
                if now is not None:
                    deadline = deadline if deadline is not None else now + timeout_s
                    if self._halted() and last_s is not None:
                        deadline += now - last_s
                    last_s = now
                    if now > deadline:
                        break
                if self._halted():
                    wall_deadline = time.monotonic() + max(timeout_s * 20, 30.0)
                elif time.monotonic() > wall_deadline:
                    break
                self._condition.wait(0.05)
        raise TaskFailed(f"waited {timeout_s} s (sim) for {what}")

    def _wait_answer(self, answered, publisher, who: str, resend, timeout_s: float, what: str,
                     sent_to: frozenset | None = None):
        """``_wait`` for an answer from node ``who`` behind ``publisher``, sending the request
        again when it may have died with a node that crashed (the launcher respawns it):
        - another ``who`` subscribed than the ones the request was sent to (``sent_to``, the
          subscription ids when it was published; a respawned node, and DDS lists a killed one
          until its lease runs out): send again at once. Compared with the ids at sending, not
          at the start of the wait: a request sent to a dead node is often waited on only after
          its successor has subscribed;
        - ``who`` left the graph: wait for it to subscribe again (PEER_RETURN_TIMEOUT_S, wall
          clock), then send again;
        - no answer by the deadline: send again, at most REQUEST_RESENDS times (a slow node
          answers twice; the second answer is never read).
        Each sending starts the deadline again. TaskFailed when the last deadline passes or the
        node does not come back."""
        peer = AnsweringPeer(lambda: self._subscriber_ids(publisher, who), sent_to,
                             PEER_CHECK_S)

        def answered_or_changed():
            return answered() or peer.event()
        resends = 0
        rejoined = False  # the last sending went to a node that had just (re)joined
        while True:
            try:
                result = self._wait(answered_or_changed,
                                    min(REJOIN_RETRY_S, timeout_s) if rejoined else timeout_s,
                                    what)
            except TaskFailed:
                if rejoined and not self._stop.is_set():
                    rejoined = False
                    self.get_logger().info(f"no answer yet from the rejoined {who}; sending "
                                           f"{what} once more")
                    resend()
                    continue
                if resends >= REQUEST_RESENDS or self._stop.is_set():
                    raise
                resends += 1
                self.get_logger().warning(f"no answer from {who} to {what} in {timeout_s} s; "
                                          f"sending it again ({resends} of {REQUEST_RESENDS})")
                self.unanswered[who] = self.unanswered.get(who, 0) + 1
                resend()
                continue
            if result not in (GONE, RETURNED):
                return result
            self.peer_losses[who] = self.peer_losses.get(who, 0) + 1
            if result == GONE:
                self.get_logger().warning(f"{who} left the graph while {what} was pending; "
                                          f"waiting up to {PEER_RETURN_TIMEOUT_S:.0f} s for it")
                self._wait_for_subscriber(publisher, who)
            self.get_logger().info(f"{who} (re)joined the graph; sending {what} again")
            rejoined = True
            peer.clear()
            resend()

    def _subscriber_ids(self, publisher, who: str) -> frozenset:
        """Endpoint ids of the subscriptions of nodes named ``who`` on ``publisher``'s topic."""
        return frozenset(tuple(info.endpoint_gid) for info in
                         self.get_subscriptions_info_by_topic(publisher.topic_name)
                         if info.node_name == who)

    def _subscribers(self, publisher, who: str) -> int:
        """How many nodes named ``who`` subscribe to ``publisher``'s topic (by name: a recorder
        that listens to everything does not answer requests)."""
        return sum(info.node_name == who for info in
                   self.get_subscriptions_info_by_topic(publisher.topic_name))

    def _wait_for_subscriber(self, publisher, who: str) -> None:
        deadline_s = time.monotonic() + PEER_RETURN_TIMEOUT_S
        with self._condition:
            while not self._subscribers(publisher, who):
                if self._stop.is_set() or time.monotonic() > deadline_s:
                    raise TaskFailed(f"{who} did not come back within "
                                     f"{PEER_RETURN_TIMEOUT_S:.0f} s")
                self._condition.wait(PEER_CHECK_S)

    def now_s(self) -> float:
        return self._joint[0] if self._joint else 0.0

    def current_q(self) -> np.ndarray:
        return self._joint[1].copy()

    def arm_moving(self) -> bool:
        return self._joint is not None and float(np.max(np.abs(self._joint[2]))) > 1e-3

    def tool_pose(self, q) -> np.ndarray:
        return self.kinematics.tool_pose_world(q)

    def named(self) -> dict:
        return self._named

    def bin_pose(self, name: str) -> BinPose:
        """The bin where perception last measured it, else its nominal pose."""
        return self.measured_bin_pose(name) or self.cell.bins[name].nominal

    def measured_bin_pose(self, name: str) -> BinPose | None:
        """The bin as perception last measured it (pose and inner size); None before."""
        with self._condition:
            return self._measured_bins.get(name)

    def _camera_at(self, bin_name: str):
        for camera in self.cell.cameras.values():
            if camera.looks_at_bin == bin_name:
                return camera
        raise TaskFailed(f"no camera of the cell description looks at the {bin_name} bin "
                         f"(cameras: {', '.join(self.cell.cameras) or 'none'})")

    def _view(self, bin_name: str) -> BinView:
        """The camera looking at ``bin_name``, and that bin where it was last measured."""
        pose = self.bin_pose(bin_name)
        cached = self._views.get(bin_name)
        if cached is None or cached[0] != pose:
            camera = self._camera_at(bin_name)
            floor_z_m = self.cell.bins[bin_name].floor_thickness_m
            cached = (pose, BinView.of(camera, bin_name, pose, floor_z_m,
                                       floor_z_m + pose.inner_size_m[2]))
            self._views[bin_name] = cached
        return cached[1]

    def in_view(self, q, bin_name: str, held_box_m=None) -> bool:
        """The arm at ``q`` (and the box it holds, in tool axes) seen over ``bin_name`` by
        the camera looking at it."""
        view = self._view(bin_name)
        effector = self.arm.end_effector
        if view.spheres_in_view(*arm_spheres(
                self.kinematics.chain_points_world(q), effector.flange_to_tool_m,
                effector.extrusion_radius_m + TOOL_VIEW_MARGIN_M)):
            return True
        return held_box_m is not None and view.held_in_view(self.tool_pose(q), held_box_m)

    def wait_frame(self, bin_name: str, after_s: float, timeout_s: float) -> bool:
        """Until the camera looking at ``bin_name`` has taken a frame stamped at or after
        ``after_s`` (its camera_info says so); False when ``timeout_s`` passed first."""
        camera = self._camera_at(bin_name).name
        try:
            self._wait(lambda: self._frame_stamps.get(camera, float("-inf")) >= after_s - 1e-6,
                       timeout_s, f"a frame of {camera}")
        except TaskFailed:
            return False
        return True

    def wait_ready(self) -> dict:
        started = time.monotonic()
        with self._condition:
            while self._joint is None and not self._stop.is_set():
                if time.monotonic() - started > NEVER_HEARD_EXIT_S:
                    raise NeverHeard(
                        f"not one message on /joint_states in {NEVER_HEARD_EXIT_S:.0f} s "
                        f"(wall): {self._joint_states_publishers()} publisher(s) of it "
                        "discovered; exiting to be started again")
                self._condition.wait(0.05)
        self._wait(lambda: self._joint is not None and self._vacuum is not None
                   and self._detect_pub.get_subscription_count() > 0
                   and self._suction.service_is_ready(), 60.0,
                   "joint states, the vacuum signal, perception and the gripper")
        found = time.monotonic()
        # The first call over a fresh service connection is slow: make it before it matters,
        # and keep what the cup holds (a restarted task node finds the arm holding an object
        # in transit; switching the suction off here would drop it between the bins).
        self.set_suction(self._vacuum, timeout_s=30.0)
        called = time.monotonic()
        # Both bins seen once: the planner builds its motion library where they really are.
        # Only until it has: asked again at every run's start, these looks queued at
        # perception ahead of the run's first (0.23-0.64 s in a bench after the first scene),
        # and a bin that moved since is measured by the run's own looks anyway.
        with self._condition:
            library_ready = self._library is not None
        if not library_ready:
            for bin_name in self.cell.bins:
                self.request_detection(self.now_s(), bin_name)
        self._wait(lambda: self._library is not None, 600.0, "the planner's motion library")
        self.get_logger().info(
            f"ready after {time.monotonic() - started:.2f} s (wall): the driver, perception "
            f"and the gripper found in {found - started:.2f} s, the first suction call "
            f"{called - found:.2f} s, the planner's library {time.monotonic() - called:.2f} s")
        self._named = {k.split("/", 1)[1]: np.array([float(x) for x in v.split(",")])
                       for k, v in self._library.items() if k.startswith("configuration/")}
        return self._named

    def _joint_states_publishers(self) -> int:
        try:
            return self.count_publishers("joint_states")
        except Exception:  # noqa: BLE001 - only for the message; the context may be going
            return -1

    def wait_until(self, time_s: float) -> None:
        self._wait(lambda: self.now_s() >= time_s, max(time_s - self.now_s(), 0.0) + 5.0,
                   f"sim time {time_s:.2f}")

    # --- CellIo: planning -------------------------------------------------------------------
    def _stamp(self):
        return seconds_to_time(self.now_s() + next(self._counter) * 1e-6)

    def plan_joint(self, start, goal, options: str) -> str:
        msg = joint_trajectory_msg(self.arm.joint_names, [0.0, 1.0], [start, goal],
                                   [np.zeros(self.arm.dof)] * 2)
        msg.header.stamp, msg.header.frame_id = self._stamp(), options
        key = stamp_key(msg.header.stamp)
        sent_to = self._subscriber_ids(self._joint_request_pub, "planner_node")
        self._notify(lambda: self._plans.setdefault(key, {}).update(
            requested_s=self.now_s(), request=("joint", np.array(goal, dtype=float)),
            options=options, resend=lambda: self._joint_request_pub.publish(msg),
            sent_to=sent_to))
        self._joint_request_pub.publish(msg)
        return key

    def plan_cartesian(self, start, poses, options: str) -> str:
        stamp = self._stamp()
        waypoints = PoseArray()
        waypoints.header.stamp, waypoints.header.frame_id = stamp, self.cell.world_frame
        waypoints.poses = [matrix_to_pose_msg(p) for p in poses]
        state = JointState()
        state.header.stamp, state.header.frame_id = stamp, options
        state.name = list(self.arm.joint_names)
        state.position = [float(v) for v in start]
        key = stamp_key(stamp)
        def send():
            self._waypoints_pub.publish(waypoints)
            self._start_pub.publish(state)
        sent_to = self._subscriber_ids(self._joint_request_pub, "planner_node")
        self._notify(lambda: self._plans.setdefault(key, {}).update(
            requested_s=self.now_s(), request=("cartesian", [np.array(p) for p in poses]),
            options=options, resend=send, sent_to=sent_to))
        send()
        return key

    def plan_outcome(self, key: str) -> bool | None:
        """Without waiting or taking the answer: None until the planner answered ``key``,
        then whether it planned it."""
        with self._condition:
            entry = self._plans.get(key, {})
            status = entry.get("status")
            if status is None:
                return None
            if status["result"] != "ok":
                return False
            return True if "msg" in entry else None

    def wait_plan(self, key: str, timeout_s: float) -> Plan:
        def answered():
            entry = self._plans.get(key, {})
            status = entry.get("status")
            return status is not None and (status["result"] != "ok" or "msg" in entry)
        def resend():
            with self._condition:
                send = self._plans.get(key, {}).get("resend")
            if send is not None:
                send()
        try:
            with self._condition:
                sent_to = self._plans.get(key, {}).get("sent_to")
            self._wait_answer(answered, self._joint_request_pub, "planner_node", resend,
                              timeout_s, f"plan {key}", sent_to)
        except TaskFailed as error:
            return Plan(True, str(error))
        with self._condition:
            entry = self._plans.pop(key)
            for old in expired({k: e.get("requested_s", 0.0) for k, e in self._plans.items()},
                               {k for k, e in self._plans.items() if "status" in e},
                               self.now_s()):
                del self._plans[old]
        status = entry["status"]
        times = {"requested_s": entry.get("requested_s", 0.0),
                 "answered_s": entry.get("answered_s", 0.0),
                 "request": entry.get("request", ()), "options": entry.get("options", "")}
        if status["result"] != "ok":
            return Plan(True, status.get("reason", "failed"), **times)
        msg = entry["msg"]
        final = np.array(msg.points[-1].positions)
        return Plan(False, "", msg, time_to_seconds(msg.points[-1].time_from_start),
                    float(status.get("ideal_duration_s", 0.0)), final, **times)

    # --- CellIo: motion ---------------------------------------------------------------------
    def start(self, plan: Plan) -> None:
        """Send ``plan`` to start on receipt, once the arm has settled onto its first point
        (a loaded arm can lag its last setpoint by about the driver's start tolerance). Never
        while the e-stop is pressed."""
        if self._halted():
            self._wait_release()
        plan.presses_at_start = self._halts
        first = np.array(plan.msg.points[0].positions)

        def settled():  # on its first point and at rest there: the driver checks both
            return float(np.max(np.abs(self._joint[1] - first))) < SETTLED_RAD and \
                float(np.max(np.abs(self._joint[2]))) < REST_VELOCITY_RAD_S
        try:
            self._wait(settled, SETTLE_WAIT_S, "the arm to settle on the next start")
        except TaskFailed:  # the driver decides: it rejects a start beyond its tolerance
            offset = np.abs(self._joint[1] - first)
            self.get_logger().warning(
                f"sending a trajectory (planned for {stamp_key(plan.msg.header.stamp)}) whose "
                f"start is {offset.max():.4f} rad from the arm (joint {int(offset.argmax()) + 1})"
                f"; first point {np.round(first, 4).tolist()}, arm "
                f"{np.round(self._joint[1], 4).tolist()}")
        last = np.array(plan.msg.points[-1].positions)
        self.get_logger().info(
            f"sending plan {stamp_key(plan.msg.header.stamp)}: {len(plan.msg.points)} points, "
            f"{plan.duration_s:.3f} s, tool z {self.tool_pose(first)[2, 3]:.3f} -> "
            f"{self.tool_pose(last)[2, 3]:.3f} m")
        plan.msg.header.stamp = seconds_to_time(0.0)  # start on receipt
        plan.sent_s = self.now_s()
        self._trajectory_pub.publish(plan.msg)

    def wait_started(self, plan: Plan) -> float:
        """The sim time the driver began ``plan``, as the joint states show it: the first one
        after its sending with the arm moving (it was sent with the arm at rest, ``start``).
        A plan the arm is not seen to begin by its end (too short to be seen, stopped by the
        e-stop or refused) began, for this, when it was sent."""
        def moving():
            state = self._joint
            return state is not None and state[0] > plan.sent_s and \
                float(np.max(np.abs(state[2]))) > REST_VELOCITY_RAD_S
        try:
            self._wait(moving, max(plan.duration_s, SHORTEST_MOVE_S), "the arm to begin a move")
        except TaskFailed:
            return plan.sent_s
        return self._joint[0]

    def wait_arrival(self, plan: Plan, contact: bool = False) -> np.ndarray:
        """MoveIt's execution monitoring: at the goal by 1.1 x duration + 0.5 s. A move into
        contact ends where the object stops it: then it has arrived once it has come to rest
        after its duration. A move an e-stop stopped is, after the release, planned again from
        where the arm stands to the same goal and run (the driver never resumes the old one)."""
        # Not before the driver can have run it: a move shorter than the arrival tolerance (a
        # joint move onto a named configuration after a lift) was taken as arrived before the
        # driver had begun it, the next trajectory was sent while it ran, and the driver
        # refused that one's start (0.07 rad/s on joint 3).
        end_s = plan.sent_s + max(plan.duration_s, SHORTEST_MOVE_S)

        def interrupted():
            return self._halts != plan.presses_at_start

        def arrived():
            if interrupted():
                return True
            state = self._joint
            if state is None or state[0] < end_s:
                return False
            resting = float(np.max(np.abs(state[2]))) < REST_VELOCITY_RAD_S
            if contact:
                return resting
            return resting and \
                float(np.max(np.abs(state[1] - plan.final_q))) < ARRIVAL_TOLERANCE_RAD
        try:
            self._wait(arrived, 1.1 * plan.duration_s + 0.5, "the arm at the trajectory's goal")
        except TaskFailed as error:
            raise ExecutionFailed(str(error)) from None
        if interrupted():
            self.estop_interruptions += 1
            self.get_logger().warning("e-stop or driver loss: the move stopped; waiting for "
                                      "the release")
            self._wait_release()
            if float(np.max(np.abs(self.current_q() - plan.final_q))) < ARRIVAL_TOLERANCE_RAD:
                return self.current_q()  # it had arrived when the e-stop came
            if not plan.request:
                raise ExecutionFailed("stopped by the e-stop, and no request to plan again")
            final = self.execute(self._rest_of(plan), contact)
            if not contact and float(np.max(np.abs(final - plan.final_q))) > \
                    ARRIVAL_TOLERANCE_RAD:
                # A straight line to the same tool pose may end in another posture of the
                # redundant arm: end where the program planned the next move from.
                final = self.execute(self._rest_of(dataclasses.replace(
                    plan, request=("joint", plan.final_q))))
            return final
        return self.current_q()

    def wait_rest(self, timeout_s: float) -> None:
        """Until the arm is at rest, at most ``timeout_s`` (then the driver's check decides)."""
        try:
            self._wait(lambda: float(np.max(np.abs(self._joint[2]))) < REST_VELOCITY_RAD_S,
                       timeout_s, "the arm at rest")
        except TaskFailed:
            pass

    def execute(self, plan: Plan, contact: bool = False) -> np.ndarray:
        self.start(plan)
        return self.wait_arrival(plan, contact)

    def _halted(self) -> bool:
        return self._estop or self._driver_silent

    def _wait_release(self) -> None:
        """While the e-stop is pressed or the driver is silent: nothing is sent; returns once
        both are over, the arm at rest."""
        with self._condition:
            while self._halted() and not self._stop.is_set():
                self._condition.wait(0.05)
        self.wait_rest(2.0)

    def _rest_of(self, plan: Plan) -> Plan:
        """``plan``'s goal planned again from where the arm stopped (after an e-stop)."""
        kind, goal = plan.request
        options = plan.options.replace("start=current", "start=planned")
        for attempt in range(3):
            if kind == "joint":
                key = self.plan_joint(self.current_q(), goal, options)
            elif "via=" in options:  # an approach from over the other bin
                waypoints, rest_options = rest_of_approach(
                    goal, options, float(self.tool_pose(self.current_q())[2, 3]))
                key = self.plan_cartesian(self.current_q(), waypoints, rest_options)
            else:  # the straight line to the last waypoint, else through all of them
                key = self.plan_cartesian(self.current_q(), goal[-1:] if attempt == 0 else goal,
                                          options)
            rest = self.wait_plan(key, self.settings.plan_timeout_s)
            if not rest.failed:
                return rest
            if self._halted():  # pressed again meanwhile
                self._wait_release()
        raise ExecutionFailed(f"after the e-stop, the rest of the move cannot be planned: "
                              f"{rest.reason}")

    # --- CellIo: suction --------------------------------------------------------------------
    def set_suction(self, on: bool, timeout_s: float = SUCTION_DEADLINE_S,
                    attempts: int = 5) -> None:
        """Call the gripper service with a deadline per call; the call is idempotent, so one
        whose answer did not come (a response lost on the way) is made again."""
        request = SetBool.Request()
        request.data = on
        for attempt in range(1, attempts + 1):
            future = self._suction.call_async(request)
            try:
                self._wait(future.done, timeout_s / attempts,
                           f"the suction service ({'on' if on else 'off'})")
                return
            except TaskFailed:
                self._suction.remove_pending_request(future)  # no late answer is kept
                if attempt == attempts:
                    raise
                self.get_logger().warning(f"suction {'on' if on else 'off'}: no answer in "
                                          f"{timeout_s / attempts:.1f} s, calling again")

    def vacuum(self) -> bool:
        return bool(self._vacuum)

    def wait_vacuum(self, value: bool, timeout_s: float) -> bool:
        try:
            self._wait(lambda: self._vacuum == value, timeout_s, "the vacuum signal")
            return True
        except TaskFailed:
            return False

    # --- CellIo: perception -----------------------------------------------------------------
    def request_detection(self, not_before_s: float, bin_name: str = "source") -> str:
        header = Header()
        # The stamp is the request's id and the oldest frame allowed: a few microseconds more
        # keep two requests made in the same joint-state period apart.
        header.stamp = seconds_to_time(not_before_s + (next(self._counter) % 1000) * 1e-6)
        header.frame_id = bin_name
        key = stamp_key(header.stamp)
        sent_to = self._subscriber_ids(self._detect_pub, "perception_node")
        with self._condition:
            self._detect_requests[key] = (header, sent_to)
            for old in expired({k: float(k) for k in self._detect_requests}, self._detections,
                               not_before_s):
                del self._detect_requests[old]  # requests nobody waited for (the bins at start)
            # Answers without a request (theirs dropped just above, or another task node's)
            for old in [k for k in self._detections if k not in self._detect_requests
                        and stamp_s(k) < not_before_s - STORE_HORIZON_S]:
                del self._detections[old]
        self._detect_pub.publish(header)
        return key

    def wait_detection(self, key: str, timeout_s: float) -> Detection:
        """Perception's answer to ``key``, taken out of the store; results of frames long
        before it that nobody claimed are dropped, so the store stays small."""
        with self._condition:
            header, sent_to = self._detect_requests.get(key, (None, None))

        def resend():  # the same request: the frame must still be newer than its stamp
            if header is not None:
                self._detect_pub.publish(header)
        try:
            status = self._wait_answer(lambda: self._detections.get(key), self._detect_pub,
                                       "perception_node", resend, timeout_s, f"detection {key}",
                                       sent_to)
        except TaskFailed as error:  # no answer by the deadline: a failed look, not a crash
            return Detection("error", str(error), [], [], float(key), 0.0)
        finally:
            with self._condition:
                self._detections.pop(key, None)
                self._detect_requests.pop(key, None)
        times = {"requested_s": float(key), "answered_s": status["answered_s"]}
        for name in ("frame_wait_ms", "queue_ms", "latency_ms"):
            try:
                times[name] = float(status[name])
            except (KeyError, ValueError):
                pass  # an error, or a perception that does not say
        if status["result"] == "error":
            return Detection("error", status.get("reason", ""), [], [], **times)
        stamp = round(float(status["image_stamp_s"]), 6)
        if stamp < float(key) - 1e-6:  # perception promises a newer frame; held to it here
            self.get_logger().error(f"detection {key}: computed from a frame of {stamp:.6f} s, "
                                    "older than the request; not used")
            return Detection("error", f"stale frame ({stamp:.6f} s < request {key} s)", [], [],
                             image_stamp_s=stamp, **times)
        times["image_stamp_s"] = stamp
        # Picks are read from the bin picked from; a look at another bin (the target's,
        # checking a placement) needs its status alone, and leaves its picks to be dropped.
        if header is not None and header.frame_id not in ("", PICK_BIN):
            picks_msg = objects_msg = None
        else:
            try:
                self._wait(lambda: stamp in self._latest_picks and (
                    stamp in self._latest_objects or status["objects"] == "0"), 5.0,
                    "the detection's picks and objects")
            except TaskFailed as error:
                return Detection("error", str(error), [], [], **times)
            with self._condition:
                picks_msg = self._latest_picks.pop(stamp)
                objects_msg = self._latest_objects.pop(stamp, None)
                bins = sorted(self._bins_by_stamp.get(stamp, ()))
            if len(bins) > 1:  # two cameras' frames of one instant: whose picks these are?
                reason = (f"looks at {' and '.join(bins)} were "
                          f"answered with frames of one stamp ({stamp:.6f} s): whose picks "
                          "these are cannot be told")
                self.get_logger().warning(f"detection {key}: {reason}; looking again")
                return Detection("error", reason, [], [], **times)
        with self._condition:
            for store in (self._latest_picks, self._latest_objects):  # unclaimed, long ago
                for old in [s for s in store if s < stamp - STORE_HORIZON_S]:
                    del store[old]
            for old in [s for s in self._bins_by_stamp if s < stamp - STORE_HORIZON_S]:
                del self._bins_by_stamp[old]
        picks = [pose_msg_to_matrix(p) for p in picks_msg.poses] if picks_msg else []
        objects = []
        for marker in getattr(objects_msg, "markers", []):
            if marker.ns == "picks":
                continue
            objects.append(SeenObject(marker.ns, pose_msg_to_matrix(marker.pose),
                                      np.array([marker.scale.x, marker.scale.y, marker.scale.z]),
                                      marker.type == marker.CYLINDER))
        heights = None
        if status.get("height_grid"):
            try:
                heights = HeightGrid.decode(status["height_grid"])
            except HeightGridError as error:
                self.get_logger().warning(f"detection {key}: {error}")
        return Detection(status["result"], status.get("reason", ""), picks, objects,
                         rejected=status.get("rejected", ""),
                         occupied_px=int(status.get("occupied_px", 0)), heights=heights, **times)

    def detection_ready(self, key: str) -> bool:
        with self._condition:
            return key in self._detections

    # --- reporting --------------------------------------------------------------------------
    def report_phase(self, phase: str, program) -> None:
        self._status_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.OK, name="task_node", message=phase,
            values=key_values({"phase": phase, "transferred": program.transferred,
                               "attempts": len(program.picks),
                               "failed_attempts": program.failed_attempts,
                               "mode": program.settings.mode, "run": self._runs,
                               "estop": "pressed" if self._estop else "released",
                               "driver": "silent" if self._driver_silent else "ok",
                               "sim_time_s": f"{self.now_s():.3f}"})))

    def _run(self) -> None:
        try:
            reason = self.program.run()
        except NeverHeard as error:
            # Deaf to the graph: exit non-zero (node_main reads fatal_error), to be respawned.
            self.fatal_error = error
            self.get_logger().fatal(str(error))
            self.context.try_shutdown()
            return
        except (TaskFailed, CellError) as error:
            reason = f"failed: {error}"
            if self.context.ok():
                self.get_logger().error(reason)
        if not self.context.ok():  # the node is shutting down: no one to tell, and no way
            return
        try:
            self._publish_report(reason)
        except Exception:  # the context went down while publishing (RCLError)
            if self.context.ok():
                raise

    def _publish_report(self, reason: str) -> None:
        program = self.program
        report = {
            "run": self._runs, "stop_reason": reason, "mode": program.settings.mode,
            "transferred": program.transferred, "attempts": len(program.picks),
            "failed_attempts": program.failed_attempts,
            "picks": [vars(p) for p in program.picks],
            "motion": program.motion_intervals, "sensing": program.sensing_intervals,
            "start_lags_s": program.start_lags_s,
            "planning": program.planning_intervals, "start_s": program.start_s,
            "detections": program.detections, "peer_losses": dict(self.peer_losses),
            "requests_sent_again": dict(self.unanswered),
            "put_back_at_start": program.put_back_at_start,
            "driver_losses": list(self.driver_losses),
            "stirs": [vars(r) for r in program.stir_records],
            "unholdable_picks": list(program.unholdable_picks),
            "out_of_reach_put_off": program.out_of_reach_put_off,
            "against_wall_put_off": program.against_wall_put_off,
            "put_after_resting": program.put_after_resting,
            "under_resting_put_off": program.under_resting_put_off,
            "same_unsealed_left": program.same_unsealed_left,
            "seeks": program.seeks,
            "sealed_by_seek": program.sealed_by_seek,
            "approaches_moved": program.approaches_moved,
            "end_s": self.now_s(),
            "estop_presses": self._estop_presses - self._run_counts[0],
            "estop_interruptions": self.estop_interruptions - self._run_counts[1],
        }
        self._report_pub.publish(String(data=json.dumps(report, default=float)))
        self.report_phase("done" if not reason.startswith("failed") else "failed", program)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def main(args=None) -> int:
    # One executor thread (run_node's default): every callback only stores and notifies, the
    # program runs in its own thread. rclpy's MultiThreadedExecutor (9.1.2, Kilted) yields
    # a callback's task again while it still waits in the thread pool, and its spin loop then
    # busy-waits holding the GIL (ros2/rclpy#1452, fixed in 10.0.4 by #1547): with three
    # threads the task saw each motion arrive 0.05-0.3 s after the simulator had it there.
    return run_node(TaskNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
