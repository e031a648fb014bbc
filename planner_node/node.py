"""planner_node: motion planning for the cell on topics, with request ids.

Thin rclpy wrapper around ``MotionPlanner``. Callbacks only convert messages and queue them; one
worker thread owns the planner (its PyBullet client is not thread-safe): it first loads or plans
the motion library and publishes it (latched), then answers requests in arrival order. The
planner plans; it never commands the controller — the task node decides what to execute and
when. Interfaces: docs/interfaces.md.
"""

from __future__ import annotations

import math
import queue
import random
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from cell_core.bin_markers import bin_poses_from_markers
from cell_core.description import load_cell_description
from cell_core.errors import MessageConversionError
from cell_core.msg_to_numpy import joint_state_positions, pose_msg_to_matrix, stamp_key
from cell_core.node_main import run_node
from cell_core.numpy_to_msg import joint_trajectory_msg, key_values
from cell_core.parameters import read_parameters
from planner_node.config import PARAMETERS, PlannerConfig, default_cache_dir
from planner_node.motion_library import LibrarySettings
from planner_node.ompl_adapter import PlanningStopped
from planner_node.planner import (
    CartesianRequest,
    JointRequest,
    MotionPlanner,
    PlannerSettings,
    PlanningFailed,
    PlanResult,
)
from planner_node.requests import (
    START_CURRENT,
    RequestError,
    RequestPairer,
    describe_request,
    parse_options,
)

RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
REQUESTS_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
JOINT_STATE_MAX_AGE_S = 0.5  # wall time since the last /joint_states for start=current checks
# Longest a stop waits for the worker to finish what it is doing (a request's planning, one
# RRT* run of the library build; both end on the stop) [s], within the 5 s a Ctrl-C is given.
WORKER_STOP_WAIT_S = 3.0


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner_node")
        self.config = PlannerConfig(**read_parameters(self, PARAMETERS))
        self._fault_rng = random.Random(7)  # fault injection, reproducible
        self.cell = load_cell_description(self.config.cell_description or None)
        self.arm = self.cell.arm
        self.fatal_error = None
        self._requests: queue.Queue = queue.Queue()
        self._pairer = RequestPairer(self.config.pairing_timeout_s)
        self._pairer_lock = threading.Lock()
        self._latest_joints = None  # (wall time, positions in arm order)
        self._stop = threading.Event()

        self._trajectory_pub = self.create_publisher(JointTrajectory, "planner/trajectory",
                                                     REQUESTS_QOS)
        self._status_pub = self.create_publisher(DiagnosticStatus, "planner/status",
                                                 REQUESTS_QOS)
        self._library_pub = self.create_publisher(DiagnosticStatus, "planner/library", LATCHED)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, RELIABLE_10)
        self.create_subscription(JointTrajectory, "planner/joint_request", self._on_joint_request,
                                 REQUESTS_QOS)
        self.create_subscription(PoseArray, "planner/cartesian_request",
                                 self._on_cartesian_waypoints, REQUESTS_QOS)
        self.create_subscription(JointState, "planner/cartesian_request/start",
                                 self._on_cartesian_start, REQUESTS_QOS)
        self._measured_bins: dict = {}
        self._bins_lock = threading.Lock()
        # Latched: a planner started after perception measured the bins gets them at once.
        self.create_subscription(MarkerArray, "perception/bins", self._on_bins, LATCHED)
        self.create_timer(0.1, self._expire_halves)
        self._worker = threading.Thread(target=self._work, name="planner", daemon=True)
        self._worker.start()

    # --- callbacks: convert and queue, never plan ------------------------------------------
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            positions = joint_state_positions(msg, self.arm.joint_names)
        except MessageConversionError:  # a joint state without our arm's joints is not ours
            return
        self._latest_joints = (time.monotonic(), positions)

    def _on_bins(self, msg: MarkerArray) -> None:
        poses = bin_poses_from_markers(msg.markers, self.cell)
        with self._bins_lock:
            self._measured_bins.update(poses)

    def _wait_for_bins(self) -> dict | None:
        """Both bins as perception measured them, or None (nominal) after the wait."""
        if not self.config.bins_from_perception:
            return None
        deadline = time.monotonic() + self.config.bins_wait_s
        self.get_logger().info(f"waiting up to {self.config.bins_wait_s:.0f} s for "
                               "perception/bins")
        while not self._stop.is_set() and time.monotonic() < deadline:
            with self._bins_lock:
                if set(self._measured_bins) >= set(self.cell.bins):
                    return dict(self._measured_bins)
            self._stop.wait(0.1)
        self.get_logger().warning("no bin poses from perception: planning with the nominal "
                                  "ones from the cell description")
        return None

    def _on_joint_request(self, msg: JointTrajectory) -> None:
        key = stamp_key(msg.header.stamp)
        if not msg.points:
            self._publish_failure(key, "joint", "the request has no points (start, ..., goal)")
            return
        self._requests.put(("joint", key, msg.header.frame_id, tuple(msg.joint_names),
                            list(msg.points[0].positions), list(msg.points[-1].positions)))

    def _on_cartesian_waypoints(self, msg: PoseArray) -> None:
        key = stamp_key(msg.header.stamp)
        with self._pairer_lock:
            pair = self._pairer.add_waypoints(key, msg, time.monotonic())
        if pair is not None:
            self._queue_cartesian(key, *pair)

    def _on_cartesian_start(self, msg: JointState) -> None:
        key = stamp_key(msg.header.stamp)
        with self._pairer_lock:
            pair = self._pairer.add_start(key, msg, time.monotonic())
        if pair is not None:
            self._queue_cartesian(key, *pair)

    def _queue_cartesian(self, key: str, waypoints: PoseArray, start: JointState) -> None:
        if waypoints.header.frame_id not in ("", self.cell.world_frame):
            self._publish_failure(key, "cartesian", f"waypoints are in frame "
                                  f"{waypoints.header.frame_id!r}; send them in "
                                  f"{self.cell.world_frame!r}")
            return
        try:
            poses = tuple(pose_msg_to_matrix(p) for p in waypoints.poses)
        except MessageConversionError as error:
            self._publish_failure(key, "cartesian", f"bad waypoint: {error}")
            return
        self._requests.put(("cartesian", key, start.header.frame_id, tuple(start.name),
                            list(start.position), poses))

    def _expire_halves(self) -> None:
        with self._pairer_lock:
            expired = self._pairer.expire(time.monotonic())
        for key, missing in expired:
            self._publish_failure(key, "cartesian", f"the request's {missing} never arrived "
                                  f"(waited {self.config.pairing_timeout_s} s)")

    # --- worker ----------------------------------------------------------------------------
    def _work(self) -> None:
        try:
            planner = self._make_planner()
        except PlanningStopped:
            return  # shutting down before the library was ready
        except Exception as error:  # noqa: BLE001 - reported, and the node exits non-zero
            self.fatal_error = error
            self.get_logger().fatal(f"cannot prepare the motion library: {error}")
            # The node must not outlive its planner: without this the process stayed up,
            # answering nothing, and a demo waited on it until its test timed out.
            self.context.try_shutdown()
            return
        while not self._stop.is_set():
            try:
                item = self._requests.get(timeout=0.1)
            except queue.Empty:
                continue
            self._place_moved_bins(planner)
            self._serve(planner, item)
        planner.close()

    def _place_moved_bins(self, planner: MotionPlanner) -> None:
        """Bins perception has measured somewhere else since they were placed (a scene reset,
        a bin swapped): planned against where they are now, from the next request on.
        Perception publishes a bin again only when it moved beyond its fit's spread."""
        if not self.config.bins_from_perception:
            return
        with self._bins_lock:
            bins = dict(self._measured_bins)
        before = dict(planner.scene.bin_poses)
        try:
            moved = planner.place_bins(bins)
        except ValueError as error:  # a bin the cell does not have: the worker carries on
            self.get_logger().error(f"perception/bins not placed: {error}",
                                    throttle_duration_sec=10.0)
            return
        for name in moved:
            old, new = before[name], bins[name]
            self.get_logger().info(
                f"bin {name} moved: x={new.center_xy_m[0]:.4f} y={new.center_xy_m[1]:.4f} "
                f"yaw_deg={math.degrees(new.yaw_rad):.2f} (was x={old.center_xy_m[0]:.4f} "
                f"y={old.center_xy_m[1]:.4f} yaw_deg={math.degrees(old.yaw_rad):.2f}); "
                "planned against it from now on, the library's motions checked again")

    def _make_planner(self) -> MotionPlanner:
        config = self.config
        settings = PlannerSettings(
            online_budget_s=config.online_budget_s,
            collision_padding_m=config.collision_padding_m,
            sample_period_s=config.sample_period_s,
            library=LibrarySettings(
                grid_points_per_bin=config.library_grid_points, clearance_m=0.03,
                rrt_star_budget_s=config.rrt_star_budget_s, simplify_budget_s=0.5,
                resolution_rad=0.01, padding_m=config.collision_padding_m))
        # The scene first, with the nominal bins, while perception's latched bins are being
        # discovered; then the measured bins placed in it. Its self-collision matrix comes from
        # the cache after the first start (sampling it took 1.3-1.9 s, and a respawned planner
        # answered that much later).
        started_s = time.monotonic()
        cache_dir = config.cache_dir or default_cache_dir()
        planner = MotionPlanner(self.cell, settings, cache_dir=cache_dir,
                                log=self.get_logger().warning)
        scene_s = time.monotonic() - started_s
        bins = self._wait_for_bins()
        if self._stop.is_set():
            planner.close()
            raise PlanningStopped("stopped while waiting for the bins")
        if bins:
            planner.place_bins(bins)
        waited_s = time.monotonic() - started_s - scene_s
        library = planner.prepare_library(cache_dir,
                                          log=self.get_logger().info,
                                          should_stop=self._stop.is_set)
        report = library.report
        self.get_logger().info(
            f"motion library {report.key} from {report.source}: {report.motions} motions, "
            f"{report.direct_motions} pairs straight in joint space, {report.rrt_star_runs} RRT* "
            f"runs, {report.time_s:.1f} s (the scene took {scene_s:.1f} s, then the bins "
            f"{waited_s:.1f} s more)")
        values = {"cache_key": report.key, "source": report.source,
                  "rrt_star_runs": report.rrt_star_runs, "motions": report.motions,
                  "direct_motions": report.direct_motions,
                  "time_s": f"{report.time_s:.3f}", "path": report.path,
                  "joint_names": ",".join(self.arm.joint_names),
                  "bins_source": "perception" if bins else "description"}
        for name, pose in planner.scene.bin_poses.items():
            values[f"bin/{name}"] = (f"x={pose.center_xy_m[0]:.4f} y={pose.center_xy_m[1]:.4f} "
                                     f"yaw_deg={math.degrees(pose.yaw_rad):.2f}")
        for name, q in library.configurations.items():
            values[f"configuration/{name}"] = ",".join(f"{v:.9f}" for v in q)
        self._library_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.OK, name="planner_node/motion_library", message="ready",
            hardware_id=self.arm.name, values=key_values(values)))
        return planner

    def _serve(self, planner: MotionPlanner, item) -> None:
        kind, key, options_text, names, start, goal_or_poses = item
        received = time.perf_counter()
        try:
            options = parse_options(options_text)
            if self.config.fault_failure_rate > 0 and \
                    self._fault_rng.random() < self.config.fault_failure_rate:
                raise PlanningFailed("injected failure (fault_failure_rate)")
            if options.start == START_CURRENT:
                self._check_current(names, start)
            if kind == "joint":
                if options.via:
                    raise RequestError(f"via={options.via!r} is for Cartesian requests (a "
                                       "joint goal is already reached by a joint move)")
                if options.blend_m:
                    raise RequestError(f"blend_m={options.blend_m:g} is for Cartesian requests "
                                       "(a joint motion has no waypoints to round)")
                result = planner.plan_joint(JointRequest(
                    names, start, goal_or_poses, options.held, options.budget_s,
                    options.speed))
            else:
                result = planner.plan_cartesian(CartesianRequest(
                    names, start, goal_or_poses, options.held, options.speed, options.via,
                    options.budget_s, options.blend_m))
        except (RequestError, PlanningFailed) as error:
            self._publish_failure(key, kind, getattr(error, "reason", str(error)),
                                  time.perf_counter() - received,
                                  getattr(error, "fraction", 0.0),
                                  request=(start, goal_or_poses))
            return
        self._publish_result(key, kind, result, time.perf_counter() - received)

    def _check_current(self, names, start) -> None:
        latest = self._latest_joints
        if latest is None or time.monotonic() - latest[0] > JOINT_STATE_MAX_AGE_S:
            raise RequestError("start=current, but no /joint_states arrived in the last "
                               f"{JOINT_STATE_MAX_AGE_S} s; send start=planned with the "
                               "configuration the motion starts from")
        if sorted(names) != sorted(self.arm.joint_names) or len(start) != len(names):
            raise RequestError(f"joint_names {list(names)} with {len(start)} positions are not "
                               f"the arm's joints {list(self.arm.joint_names)}")
        current = latest[1]
        for name, value in zip(names, start, strict=True):
            error = abs(value - current[self.arm.joint_names.index(name)])
            if not error <= self.config.start_tolerance_rad:
                raise RequestError(
                    f"the start is {error:.4f} rad from the current state of {name} "
                    f"(tolerance {self.config.start_tolerance_rad} rad); plan from where the "
                    "arm is, or send start=planned")

    def _publish_result(self, key: str, kind: str, result: PlanResult, total_s: float) -> None:
        t = result.trajectory
        msg = joint_trajectory_msg(self.arm.joint_names, t.times_s, t.positions_rad,
                                   t.velocities_rad_s, t.accelerations_rad_s2)
        sec, nanosec = key.split(".")
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(nanosec)
        self._trajectory_pub.publish(msg)
        self._status_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.OK, name="planner_node/request", hardware_id=key,
            message=f"{kind} plan ({result.source}) {t.duration_s:.3f} s",
            values=key_values({
                "request_id": key, "kind": kind, "result": "ok", "source": result.source,
                "planning_time_ms": f"{1000 * result.planning_time_s:.3f}",
                "answer_time_ms": f"{1000 * total_s:.3f}",
                "duration_s": f"{t.duration_s:.4f}",
                "ideal_duration_s": f"{t.ideal_duration_s:.4f}",
                "path_length_rad": f"{result.path_length_rad:.4f}",
                # the share of the limits the timing kept to (velocity, acceleration)
                "limit_share": f"{t.velocity_scale:.3f}/{t.acceleration_scale:.3f}",
                "corners_rounded": str(result.corners_rounded),
                "start_name": result.start_name, "goal_name": result.goal_name,
                "fraction": "1.0", "reason": ""})))

    def _publish_failure(self, key: str, kind: str, reason: str, total_s: float = 0.0,
                         fraction: float = 0.0, request=None) -> None:
        asked = ""
        if request is not None:
            try:
                asked = f" [{describe_request(*request, kind)}]"
            except (TypeError, ValueError, IndexError):  # a malformed request: its reason says
                asked = ""
        self.get_logger().warning(f"request {key} ({kind}) failed: {reason}{asked}")
        self._status_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.ERROR, name="planner_node/request", hardware_id=key,
            message=reason, values=key_values({
                "request_id": key, "kind": kind, "result": "failed", "reason": reason,
                "planning_time_ms": f"{1000 * total_s:.3f}", "fraction": f"{fraction:.4f}"})))

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=WORKER_STOP_WAIT_S)
        if self._worker.is_alive():  # a daemon thread: it ends with the process
            print(f"[shutdown] the planner worker was still busy {WORKER_STOP_WAIT_S} s after "
                  "the stop; leaving it", file=sys.stderr, flush=True)


def main(args=None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
