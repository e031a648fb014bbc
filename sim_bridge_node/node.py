"""sim_bridge_node: the simulated cell behind the interface a real robot driver offers.

Thin rclpy wrapper around ``SimBridge``. A dedicated sim-loop thread owns the simulator: it
steps physics, paces sim time to the wall clock (``real_time_factor``), publishes /clock, joint
states, camera frames, ground truth and diagnostics. ROS callbacks never touch the simulator; they
put commands on a queue the loop drains before each step, so the simulation stays deterministic
and single-threaded. Interfaces: docs/interfaces.md.
"""

from __future__ import annotations

import collections
import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from cell_core.arm_controller import controller_status
from cell_core.description import load_cell_description
from cell_core.joint_trajectory import TrajectoryRejected
from cell_core.msg_to_numpy import trajectory_command_from_msg
from cell_core.node_main import run_node
from cell_core.numpy_to_msg import (
    camera_info_msg,
    controller_status_msg,
    image_msg,
    joint_state_msg,
    key_values,
    seconds_to_time,
    xyz_quat_to_pose_msg,
)
from cell_core.parameters import accept_updates, read_parameters
from cell_core.stall_watchdog import StallWatchdog
from sim_bridge_node.bridge import SimBridge
from sim_bridge_node.camera_faults import CameraFaults, CameraFaultSettings
from sim_bridge_node.config import PARAMETERS, SimBridgeConfig
from sim_bridge_node.ground_truth import location_counts
from sim_bridge_node.suction import object_poses_text, seal_miss_text
from sim_bridge_node.world_state import WorldStateError, load_state, save_state

RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
IMAGE_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
RESET_TIMEOUT_S = 60.0
VACUUM_PERIOD_S = 0.05
RTF_WINDOW_S = 2.0
RENDER_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class LongCommand:
    """A command for the sim thread that may take long (a scene reset: RESET_TIMEOUT_S, which
    the stall watchdog allows it)."""
    run: Callable[[], None]

    def __call__(self) -> None:
        self.run()


class SimBridgeNode(Node):
    def __init__(self):
        super().__init__("sim_bridge_node")
        self.config = SimBridgeConfig(**read_parameters(self, PARAMETERS))
        self._last_locations: dict = {}  # (seed, object index) -> ground-truth location
        self._next_seed: int | None = None  # set with `ros2 param set ... seed N`: next reset
        accept_updates(self, PARAMETERS, ("seed", "fault_stall_s"), self._on_update)
        self.cell = load_cell_description(self.config.cell_description or None)
        self.arm = self.cell.arm
        self.bridge = SimBridge(self.cell, self.config)
        self._commands: queue.Queue = queue.Queue()
        if self.config.fault_stall_s > 0.0:
            self._on_update("fault_stall_s", self.config.fault_stall_s)
        self._stop = threading.Event()

        self._clock_pub = self.create_publisher(Clock, "/clock", RELIABLE_10)
        self._joint_pub = self.create_publisher(JointState, "joint_states", RELIABLE_10)
        self._vacuum_pub = self.create_publisher(Bool, "gripper/vacuum", RELIABLE_10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics",
                                                      RELIABLE_10)
        self._objects_pub = self.create_publisher(PoseArray, "sim/objects", RELIABLE_10)
        self._summary_pub = self.create_publisher(DiagnosticStatus, "sim/scene_summary",
                                                  RELIABLE_10)
        self._initial_pub = self.create_publisher(PoseArray, "sim/initial_objects", LATCHED)
        self._camera_pubs = {}
        if self.config.cameras_enabled:
            for name in self.cell.cameras:
                self._camera_pubs[name] = (
                    self.create_publisher(Image, f"{name}/color/image_raw", IMAGE_QOS),
                    self.create_publisher(Image, f"{name}/aligned_depth_to_color/image_raw",
                                          IMAGE_QOS),
                    self.create_publisher(CameraInfo, f"{name}/color/camera_info", IMAGE_QOS),
                    self.create_publisher(Image, f"sim/{name}/instance_mask", IMAGE_QOS),
                )
                # A triggered capture, as industrial 3D cameras (and simulators' triggered
                # cameras) offer: perception asks for the frame it needs, so the renderer is
                # not kept busy streaming frames nobody reads.
                self.create_service(Trigger, f"{name}/capture",
                                    lambda request, response, n=name:
                                    self._on_capture(n, response))
        self._captures: set[str] = set()  # cameras asked for a frame (sim thread only)
        self.create_subscription(JointTrajectory, "arm_controller/joint_trajectory",
                                 self._on_trajectory, RELIABLE_10)
        self.create_subscription(Bool, "estop", self._on_estop, RELIABLE_10)
        self.create_service(SetBool, "gripper/set_suction", self._on_set_suction)
        # The reset service waits for the sim thread to rebuild the scene (main() runs one
        # executor thread: the other callbacks wait for it).
        self.create_service(Trigger, "sim/reset", self._on_reset)

        self._rtf_samples: collections.deque = collections.deque()
        self._camera_stamps = {name: collections.deque(maxlen=20) for name in self.cell.cameras}
        self._camera_faults = CameraFaults(CameraFaultSettings(
            drop_rate=self.config.fault_camera_drop_rate,
            delay_s=self.config.fault_camera_delay_s,
            depth_hole_rate=self.config.fault_depth_hole_rate),
            np.random.default_rng([self.config.seed, 3]))
        self._last_vacuum = None
        self.fatal_error: Exception | None = None
        self._resume()
        self._publish_initial_scene()
        self._thread = threading.Thread(target=self._sim_loop, name="sim_loop", daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"cell '{self.cell.name}' seed {self.bridge.seed}, {len(self.bridge.scene.drops)} "
            f"objects, real_time_factor {self.config.real_time_factor}")

    def _on_update(self, name: str, value) -> None:
        if name == "seed":
            self._next_seed = value
        elif value > 0.0:  # fault_stall_s: the sim loop stops turning, as in a blocked write
            self._commands.put(lambda: self._stall(value))

    def _stall(self, duration_s: float) -> None:
        """Fault injection: the sim thread blocks ``duration_s`` (wall clock), publishing
        nothing; with stall_exit_s below it, the stall watchdog ends the process."""
        self.get_logger().warning(f"fault injection: the sim loop stalls for {duration_s:g} s")
        time.sleep(duration_s)

    def _resume(self) -> None:
        """Started again after a crash: the world as it was saved (``state_file``)."""
        path = self.config.state_file
        if not path:
            return
        try:
            state = load_state(path)
            if state is None:
                self.get_logger().info(f"no saved world at {path}: a new scene")
                return
            self.bridge.restore_state(state, state.time_s + self.config.state_period_s)
        except WorldStateError as error:
            self.get_logger().warning(f"not resuming: {error}; a new scene")
            return
        self.get_logger().warning(
            f"resumed the world saved at sim time {state.time_s:.3f} s ({path}): "
            f"{len(state.models)} objects where they were, the arm holding, suction off")

    # --- callbacks (any executor thread): enqueue only ---------------------------------------
    def _on_trajectory(self, msg: JointTrajectory) -> None:
        command = trajectory_command_from_msg(msg)
        self._commands.put(lambda: self._execute(command))

    def _execute(self, command) -> None:
        try:
            spline = self.bridge.submit_trajectory(command)
        except TrajectoryRejected as rejection:
            self.get_logger().error(str(rejection))
            self._publish_diagnostics()
            return
        self.get_logger().info(f"executing {len(command.points)} points over "
                               f"{spline.duration_s:.3f} s")

    def _on_estop(self, msg: Bool) -> None:
        pressed = bool(msg.data)

        def set_estop():
            changed = pressed != self.bridge.controller.estop_active
            self.bridge.set_estop(pressed)
            if changed:
                self.get_logger().warning(f"e-stop {'pressed' if pressed else 'released'}")
                self._publish_diagnostics()

        self._commands.put(set_estop)

    def _on_set_suction(self, request: SetBool.Request, response: SetBool.Response):
        on = bool(request.data)
        self._commands.put(lambda: self.bridge.set_suction(on))
        response.success = True
        response.message = f"suction {'on' if on else 'off'}"
        return response

    def _on_capture(self, camera: str, response: Trigger.Response) -> Trigger.Response:
        """Answered at once; the sim thread renders ``camera`` at its next step (or as soon as
        the renderer is free) and publishes the frame on the camera's topics, stamped then."""
        self._commands.put(lambda: self._captures.add(camera))
        response.success = True
        response.message = (f"{camera}: a frame is rendered at the next step and published on "
                            f"{camera}/color/image_raw, stamped with its sim time")
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        done: concurrent.futures.Future = concurrent.futures.Future()

        def reset():
            try:
                seed, self._next_seed = self._next_seed, None
                done.set_result(self.bridge.reset(seed))
                self._publish_initial_scene()
            except Exception as error:  # noqa: BLE001 - reported to the caller; loop goes on
                done.set_exception(error)

        self._commands.put(LongCommand(reset))
        try:
            seed = done.result(timeout=RESET_TIMEOUT_S)
        except concurrent.futures.TimeoutError:
            response.success, response.message = False, f"reset took over {RESET_TIMEOUT_S} s"
            return response
        except Exception as error:  # noqa: BLE001 - the reason goes back in the response
            response.success, response.message = False, f"reset failed: {error}"
            return response
        response.success = True
        response.message = f"seed {seed}: {len(self.bridge.scene.drops)} objects"
        self.get_logger().info(f"scene reset to seed {seed}")
        return response

    # --- the sim loop ------------------------------------------------------------------------
    def _sim_loop(self) -> None:
        try:
            if self.config.stall_exit_s > 0.0:
                with StallWatchdog(self.config.stall_exit_s, "the sim loop") as watchdog:
                    self._run_sim_loop(watchdog.feed)
            else:
                self._run_sim_loop(lambda limit_s=None: None)
        except Exception as error:  # noqa: BLE001 - the node must not outlive its simulator
            if self._stop.is_set() or not self.context.ok():
                return  # shutting down: publishers went away under the loop
            self.fatal_error = error
            self.get_logger().fatal(f"sim loop stopped: {error!r}")
            self.context.try_shutdown()
            raise

    def _run_sim_loop(self, turned) -> None:
        """``turned``: called at each turn of the loop (the stall watchdog's feed), with a
        longer limit before a scene reset."""
        config, bridge = self.config, self.bridge
        steps_per_joint_state = max(1, round(config.physics_rate_hz / config.joint_state_rate_hz))
        steps_per_clock = max(1, round(config.physics_rate_hz / config.clock_rate_hz))
        camera_period = {
            name: 1.0 / (config.camera_rate_hz or camera.rate_hz)
            for name, camera in self.cell.cameras.items()
        }
        next_camera = dict.fromkeys(camera_period, 0.0)
        next_truth = next_diagnostics = next_vacuum = next_save = 0.0
        wall_start, sim_start = time.monotonic(), bridge.time_s
        step = 0
        while not self._stop.is_set() and self.context.ok():
            turned()
            while not self._commands.empty():
                command = self._commands.get_nowait()
                if isinstance(command, LongCommand):
                    turned(RESET_TIMEOUT_S + config.stall_exit_s)
                command()
            bridge.step()
            step += 1
            now = bridge.time_s
            if step % steps_per_clock == 0:
                self._clock_pub.publish(Clock(clock=seconds_to_time(now)))
            if step % steps_per_joint_state == 0:
                positions, velocities = bridge.joint_state()
                self._joint_pub.publish(joint_state_msg(now, self.arm.joint_names, positions,
                                                        velocities))
            if bridge.vacuum != self._last_vacuum or now >= next_vacuum:
                self._last_vacuum = bridge.vacuum
                self._vacuum_pub.publish(Bool(data=bridge.vacuum))
                next_vacuum = now + VACUUM_PERIOD_S
            if self._camera_pubs:
                self._cameras(now, next_camera, camera_period)
            if now >= next_truth:
                self._publish_ground_truth(now)
                next_truth = now + 1.0 / config.ground_truth_rate_hz
            if now >= next_diagnostics:
                self._publish_diagnostics()
                next_diagnostics = now + 1.0 / config.diagnostics_rate_hz
            if config.state_file and now >= next_save:
                try:
                    save_state(config.state_file, bridge.capture_state())
                except OSError as error:  # a full disk must not stop the arm
                    self.get_logger().warning(f"could not save the world: {error}",
                                              throttle_duration_sec=10)
                next_save = now + config.state_period_s
            self._pace(wall_start, sim_start, now)

    def _pace(self, wall_start: float, sim_start: float, now: float) -> None:
        wall = time.monotonic()
        self._rtf_samples.append((wall, now))
        while self._rtf_samples and wall - self._rtf_samples[0][0] > RTF_WINDOW_S:
            self._rtf_samples.popleft()
        if self.config.real_time_factor > 0:
            ahead_s = wall_start + (now - sim_start) / self.config.real_time_factor - wall
            if ahead_s > 0:
                self._stop.wait(ahead_s)  # pacing sim time to the wall clock
                return
        # Running behind or as fast as possible: still let the executor threads take the GIL,
        # so commands and service calls are handled within a step or two.
        time.sleep(0)

    @property
    def achieved_real_time_factor(self) -> float:
        if len(self._rtf_samples) < 2:
            return 0.0
        (w0, s0), (w1, s1) = self._rtf_samples[0], self._rtf_samples[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0

    def _cameras(self, now: float, next_camera: dict, camera_period: dict) -> None:
        if self._camera_faults.settings.active:
            for frame in self._camera_faults.due(now):  # delayed by fault injection
                self._send_frame(frame)
        for frame in self.bridge.poll_frames():
            self._publish_frame(frame)
        due = [name for name, t in next_camera.items() if now >= t or name in self._captures]
        if not due:
            return
        # One camera per snapshot, a capture first: no two frames share a stamp (free-running
        # cameras never take theirs at one instant), so a look is told by its frame's stamp.
        # The others are rendered at the next steps.
        due = sorted(due, key=lambda name: name not in self._captures)[:1]
        if self.bridge.renderer_busy:
            if self.config.real_time_factor > 0:
                return  # real time: physics never waits for rendering; the frame is skipped
            # As fast as possible: lockstep, so cameras keep their rate in sim time.
            for frame in self.bridge.wait_frames(RENDER_TIMEOUT_S):
                self._publish_frame(frame)
        for name in due:  # a late renderer skips frames rather than queueing them
            if name in self._captures:  # a captured frame also stands for the streamed one
                self._captures.discard(name)
                next_camera[name] = max(next_camera[name], now + camera_period[name])
            else:
                next_camera[name] = max(next_camera[name] + camera_period[name], now)
        for frame in self.bridge.request_frames(due):
            self._publish_frame(frame)

    def _publish_frame(self, frame) -> None:
        """Through the injected camera faults (none by default: published at once)."""
        if not self._camera_faults.settings.active:
            self._send_frame(frame)
            return
        self._camera_faults.push(frame)
        for due in self._camera_faults.due(self.bridge.time_s):
            self._send_frame(due)

    def _send_frame(self, frame) -> None:
        camera = self.cell.cameras[frame.camera_name]
        color_pub, depth_pub, info_pub, mask_pub = self._camera_pubs[frame.camera_name]
        frame_id = camera.optical_frame
        color_pub.publish(image_msg(frame.stamp_s, frame_id, frame.rgb, "rgb8"))
        depth_pub.publish(image_msg(frame.stamp_s, frame_id, frame.depth_mm, "16UC1"))
        info_pub.publish(camera_info_msg(frame.stamp_s, frame_id, camera.width_px,
                                         camera.height_px, camera.camera_matrix))
        mask_pub.publish(image_msg(frame.stamp_s, frame_id, frame.instance_mask, "16UC1"))
        self._camera_stamps[frame.camera_name].append(frame.stamp_s)

    def _object_poses_msg(self, now: float) -> PoseArray:
        poses = PoseArray()
        poses.header.stamp = seconds_to_time(now)
        poses.header.frame_id = self.cell.world_frame
        poses.poses = [xyz_quat_to_pose_msg(p, q) for p, q in self.bridge.object_poses()]
        return poses

    def _publish_initial_scene(self) -> None:
        """The settled scene as built, before any step: latched, one message per scene."""
        self._initial_pub.publish(self._object_poses_msg(self.bridge.time_s))

    def _publish_ground_truth(self, now: float) -> None:
        self._objects_pub.publish(self._object_poses_msg(now))
        locations = self.bridge.object_locations()
        counts = location_counts(locations, self.bridge.scene.bins)
        summary = DiagnosticStatus(
            level=DiagnosticStatus.OK, name="scene", hardware_id=f"seed_{self.bridge.seed}",
            message=", ".join(f"{k} {v}" for k, v in counts.items()))
        values = {"seed": self.bridge.seed, "sim_time_s": f"{now:.3f}",
                  "objects_total": len(locations)}
        values.update({f"count_{k}": v for k, v in counts.items()})
        last = self._last_locations
        for index, (drop, location) in enumerate(zip(self.bridge.scene.drops, locations,
                                                     strict=True)):
            values[f"object_{drop.object_id}"] = f"{drop.model_name} {location}"
            before = last.get((self.bridge.seed, index))
            if location == "lost" and before not in (None, "lost"):
                self._say_lost(index, drop.model_name, before)
        self._last_locations = {(self.bridge.seed, i): v for i, v in enumerate(locations)}
        self._say_hold_ends()
        summary.values = key_values(values)
        self._summary_pub.publish(summary)

    def _say_hold_ends(self) -> None:
        """Evaluation only: each hold that ended, how, and the largest load the cup carried
        against its holding force (how near a transfer came to tearing the object off)."""
        suction = self.bridge.suction
        ended, suction.hold_log[:] = list(suction.hold_log), []
        force_n = suction.tool.max_holding_force_n
        drops = self.bridge.scene.drops
        for hold in ended:
            name = drops[hold.object_index].model_name if hold.object_index is not None and \
                hold.object_index < len(drops) else "?"
            self.get_logger().info(
                f"hold of object {hold.object_index} ({name}) from sim {hold.since_s:.2f} s "
                f"ended by {hold.end.value}: peak load {hold.peak_load_n:.1f} N, "
                f"{hold.peak_load_n / force_n:.0%} of the holding force; held "
                f"{np.hypot(*hold.centre_in_tool_m[:2]):.3f} m off its centre of mass, "
                f"{hold.centre_in_tool_m[2]:.3f} m below the lip; at sim {hold.ended_s:.2f} s "
                f"with the lip at {np.array2string(np.asarray(hold.tool_xyz_world), precision=3)}"
                f" m, touching {', '.join(hold.touching) or 'nothing'}")
        missed, suction.miss_log[:] = list(suction.miss_log), []
        for miss in missed:
            self.get_logger().info(seal_miss_text(miss, drops, suction.tool))
        if missed:
            self.get_logger().info(
                "objects just after that (index name x y z qx qy qz qw, m): "
                + object_poses_text(self.bridge.world.object_poses_world(), drops))

    def _say_lost(self, index: int, model_name: str, before: str) -> None:
        """Evaluation only: where an object fell out, and how fast, next to the tool."""
        position, velocity = self.bridge.object_motion(index)
        tool = self.bridge.world.tool_pose_world()[:3, 3]
        suction = self.bridge.suction
        self.get_logger().warning(
            f"object {index} ({model_name}) left {before}: now at "
            f"{np.array2string(position, precision=3)} m moving "
            f"{np.array2string(velocity, precision=2)} m/s; tool at "
            f"{np.array2string(tool, precision=3)} m, vacuum {suction.vacuum}, last hold "
            f"ended by {getattr(suction.last_hold_end, 'value', suction.last_hold_end)}")

    def _publish_diagnostics(self) -> None:
        bridge = self.bridge
        arm_status = controller_status_msg("sim_bridge_node: arm_controller", self.arm.name,
                                           controller_status(bridge.controller, bridge.time_s))
        rtf = self.achieved_real_time_factor
        simulation = DiagnosticStatus(
            level=DiagnosticStatus.OK, name="sim_bridge_node: simulation",
            hardware_id="pybullet", message=f"real time factor {rtf:.2f}")
        camera_rates = {}
        for name, stamps in self._camera_stamps.items():
            span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0
            camera_rates[f"camera_{name}_rate_hz"] = (
                f"{(len(stamps) - 1) / span:.2f}" if span > 0 else "0")
        simulation.values = key_values({
            "sim_time_s": f"{bridge.time_s:.3f}", "seed": bridge.seed,
            "real_time_factor_target": self.config.real_time_factor,
            "real_time_factor_achieved": f"{rtf:.3f}", **camera_rates})
        counts = location_counts(bridge.object_locations(), bridge.scene.bins)
        objects = DiagnosticStatus(level=DiagnosticStatus.OK, name="sim_bridge_node: objects",
                                   hardware_id="scene",
                                   message=", ".join(f"{k} {v}" for k, v in counts.items()))
        objects.values = key_values(counts)
        gripper = DiagnosticStatus(
            level=DiagnosticStatus.OK, name="sim_bridge_node: gripper", hardware_id="suction",
            message="holding" if bridge.vacuum else "empty")
        gripper.values = key_values({
            "suction_on": bridge.suction.suction_on, "vacuum": bridge.vacuum,
            "last_hold_end": bridge.suction.last_hold_end.value
            if bridge.suction.last_hold_end else "",
            "load_n": f"{bridge.suction.last_load_n:.2f}"})
        array = DiagnosticArray()
        array.header.stamp = seconds_to_time(bridge.time_s)
        array.status = [arm_status, simulation, objects, gripper]
        self._diagnostics_pub.publish(array)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.bridge.close()


def main(args=None) -> int:
    # One executor thread (run_node's default), as in task_node (see there: rclpy's
    # MultiThreadedExecutor busy-waits holding the GIL, ros2/rclpy#1452). Every callback only
    # queues a command for the sim thread; the reset service waits for its own, and the
    # commands that arrive meanwhile run after it, in order.
    return run_node(SimBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
