"""perception_node: bins, objects and pick points from the RGB-D cameras, on request.

Thin rclpy wrapper around ``detect_bin_contents``. It subscribes to each camera's color, aligned
depth and camera_info (never to the simulator's ground truth), keeps the latest color/depth pair
per camera (paired by exact stamp, a few unpaired halves queued), and answers a request on
``perception/detect`` with the first frame stamped at or after the request: picks, object poses
and sizes, the bin's pose, a status and an annotated image, all stamped with the image time.
Where the driver offers ``<camera>/capture`` (std_srvs/Trigger, as triggered 3D cameras do), each
request asks it for a frame, and asks again while none comes. Detection runs on one worker
thread; callbacks only convert and queue. A request no fresh frame answers within its timeout
gets a failure status. Interfaces: docs/interfaces.md.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from cell_core.description import load_cell_description
from cell_core.errors import CellError, MessageConversionError
from cell_core.msg_to_numpy import (
    camera_matrix_from_info,
    depth_image_to_metres,
    image_to_array,
    stamp_key,
    time_to_seconds,
)
from cell_core.node_main import run_node
from cell_core.numpy_to_msg import image_msg, key_values, matrix_to_pose_msg, seconds_to_time
from cell_core.parameters import read_parameters
from perception_node.annotate import annotate
from perception_node.config import PARAMETERS, PerceptionConfig
from perception_node.detector import Detection, detect_bin_contents

RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
IMAGE_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
PAIRING_QUEUE = 4  # unpaired color or depth images kept per camera


@dataclass
class Frame:
    stamp_s: float
    rgb: np.ndarray | None = None
    depth_m: np.ndarray | None = None

    @property
    def complete(self) -> bool:
        return self.rgb is not None and self.depth_m is not None


@dataclass
class Request:
    key: str
    camera: str
    not_before_s: float
    received_wall_s: float
    header: Header
    asked_wall_s: float = float("-inf")  # when a capture was last asked for it
    paired_wall_s: float = float("nan")  # when its frame was found (then it queues)


class PerceptionNode(Node):
    def __init__(self):
        super().__init__("perception_node")
        self.config = PerceptionConfig(**read_parameters(self, PARAMETERS))
        self.cell = load_cell_description(self.config.cell_description or None)
        self._lock = threading.Lock()
        self._frames: dict[str, Frame] = {}  # camera -> latest complete pair
        self._last_bins: dict = {}  # camera -> its last measured BinEstimate (worker thread)
        self._bin_markers: dict[str, Marker] = {}  # bin -> its last published marker (worker)
        self._partial: dict[str, dict[float, Frame]] = {}  # camera -> stamp -> half a pair
        self._info: dict[str, tuple] = {}  # camera -> (K, width, height)
        self._pending: list[Request] = []
        self._work: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        for name in self.cell.cameras:
            self.create_subscription(Image, f"{name}/color/image_raw",
                                     lambda m, n=name: self._on_image(n, m, "rgb"), IMAGE_QOS)
            self.create_subscription(Image, f"{name}/aligned_depth_to_color/image_raw",
                                     lambda m, n=name: self._on_image(n, m, "depth"), IMAGE_QOS)
            self.create_subscription(CameraInfo, f"{name}/color/camera_info",
                                     lambda m, n=name: self._on_info(n, m), RELIABLE_10)
        self._capture_clients = {
            name: self.create_client(Trigger, f"{name}/capture")
            for name in self.cell.cameras} if self.config.trigger_capture else {}
        self._asks: list[tuple[float, str, object]] = []  # (wall s, camera, future) unanswered
        self.create_subscription(Header, "perception/detect", self._on_request, RELIABLE_10)
        self._picks_pub = self.create_publisher(PoseArray, "perception/picks", RELIABLE_10)
        self._objects_pub = self.create_publisher(MarkerArray, "perception/objects", RELIABLE_10)
        self._bins_pub = self.create_publisher(MarkerArray, "perception/bins", LATCHED)
        self._status_pub = self.create_publisher(DiagnosticStatus, "perception/status",
                                                 RELIABLE_10)
        self._annotated_pub = self.create_publisher(Image, "perception/annotated", IMAGE_QOS)
        self.create_timer(0.05, self._expire)
        self._worker = threading.Thread(target=self._run, name="perception", daemon=True)
        self._worker.start()

    # --- callbacks -------------------------------------------------------------------------
    def _on_info(self, camera: str, msg: CameraInfo) -> None:
        try:
            k = camera_matrix_from_info(msg)
        except MessageConversionError as error:
            self.get_logger().warning(f"{camera}: bad camera_info: {error}",
                                      throttle_duration_sec=5)
            return
        with self._lock:
            self._info[camera] = (k, int(msg.width), int(msg.height))
        self._dispatch()  # a triggered camera's first frame may wait only for this

    def _on_image(self, camera: str, msg: Image, kind: str) -> None:
        stamp_s = time_to_seconds(msg.header.stamp)
        try:
            array = image_to_array(msg) if kind == "rgb" else depth_image_to_metres(msg)
            if kind == "rgb" and msg.encoding not in ("rgb8", "bgr8"):
                raise MessageConversionError(f"color encoding '{msg.encoding}' is not rgb8/bgr8")
        except MessageConversionError as error:
            self.get_logger().warning(f"{camera} {kind}: {error}", throttle_duration_sec=5)
            return
        with self._lock:
            # An exact-stamp synchronizer with a short queue: under load the color of the next
            # frame may come before the depth of this one.
            waiting = self._partial.setdefault(camera, {})
            partial = waiting.setdefault(stamp_s, Frame(stamp_s))
            setattr(partial, "rgb" if kind == "rgb" else "depth_m", array)
            if partial.complete:
                self._frames[camera] = partial
                for stamp in [t for t in waiting if t <= stamp_s]:
                    del waiting[stamp]  # this pair, and older halves that will never pair
            while len(waiting) > PAIRING_QUEUE:
                del waiting[min(waiting)]
        self._dispatch()

    def _on_request(self, msg: Header) -> None:
        camera = self._camera_for(msg.frame_id)
        key = stamp_key(msg.stamp)
        if camera is None:
            self._publish_status(key, msg, "error", f"frame_id {msg.frame_id!r} names no camera "
                                 f"or bin; one of {', '.join(self.cell.cameras)} or "
                                 f"{', '.join(self.cell.bins)}")
            return
        request = Request(key, camera, time_to_seconds(msg.stamp), time.monotonic(), msg)
        with self._lock:
            self._pending.append(request)
        self._dispatch()
        if request in self._pending:  # no frame stamped after it yet
            self._ask_capture(request)

    def _ask_capture(self, request: Request) -> None:
        """Ask the camera for a frame, without waiting for the answer (the frame itself is
        what the request waits for, until its timeout)."""
        client = self._capture_clients.get(request.camera)
        if client is None or not client.service_is_ready():
            return  # a streaming camera: its next frame answers
        request.asked_wall_s = time.monotonic()
        future = client.call_async(Trigger.Request())
        with self._lock:
            self._asks.append((request.asked_wall_s, request.camera, future))
        future.add_done_callback(
            lambda done, camera=request.camera: self._on_captured(camera, done))

    def _on_captured(self, camera: str, future) -> None:
        error = future.exception()
        response = None if error is not None else future.result()
        if error is not None or not response.success:
            self.get_logger().warning(
                f"{camera}/capture refused: {error!r}" if error is not None else
                f"{camera}/capture refused: {response.message}", throttle_duration_sec=5)

    def _camera_for(self, name: str) -> str | None:
        if name in self.cell.cameras:
            return name
        for camera_name, camera in self.cell.cameras.items():
            if camera.looks_at_bin == (name or "source"):
                return camera_name
        return None

    def _dispatch(self) -> None:
        """Hand each pending request the first complete frame stamped at or after it."""
        ready = []
        with self._lock:
            for request in list(self._pending):
                frame = self._frames.get(request.camera)
                if request.camera not in self._info:
                    continue  # wait for camera_info (until the request's timeout)
                if frame is not None and frame.stamp_s >= request.not_before_s:
                    self._pending.remove(request)
                    request.paired_wall_s = time.monotonic()
                    ready.append((request, frame, self._info.get(request.camera)))
        for item in ready:
            self._work.put(item)

    def _expire(self) -> None:
        now = time.monotonic()
        timeout = self.config.request_timeout_s
        with self._lock:
            expired = []
            for request in [r for r in self._pending if now - r.received_wall_s > timeout]:
                self._pending.remove(request)
                frame = self._frames.get(request.camera)
                fresh = frame is not None and frame.stamp_s >= request.not_before_s
                if fresh and request.camera not in self._info:
                    reason = (f"no valid camera_info from {request.camera} within {timeout} s: "
                              "frames arrive, but depth cannot be back-projected without K")
                else:
                    reason = (f"no frame from {request.camera} stamped after the request "
                              f"within {timeout} s (is the camera publishing?)")
                expired.append((request, reason))
            again = [r for r in self._pending
                     if now - r.asked_wall_s > self.config.capture_retry_s]
            # An ask the driver never answered (it went away) is dropped at the retry time,
            # so no future is left pending.
            late = [(camera, f) for t, camera, f in self._asks
                    if not f.done() and now - t > self.config.capture_retry_s]
            self._asks = [(t, camera, f) for t, camera, f in self._asks
                          if not f.done() and now - t <= self.config.capture_retry_s]
        for camera, future in late:
            self._capture_clients[camera].remove_pending_request(future)
        for request, reason in expired:
            self._publish_status(request.key, request.header, "error", reason)
        for request in again:  # its frame was dropped, or came before the camera_info
            self._ask_capture(request)

    # --- worker ----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                request, frame, info = self._work.get(timeout=0.1)
            except queue.Empty:
                continue
            self._serve(request, frame, info)

    def _serve(self, request: Request, frame: Frame, info) -> None:
        k, width, height = info
        started = time.monotonic()
        try:
            detection = detect_bin_contents(self.cell, request.camera, frame.rgb, frame.depth_m,
                                            k, (width, height),
                                            last_bin=self._last_bins.get(request.camera))
            if detection.bin_measured:
                self._last_bins[request.camera] = next(iter(detection.bins.values()))
        except CellError as error:
            self._publish_status(request.key, request.header, "error", str(error),
                                 frame.stamp_s)
            return
        except Exception as error:  # noqa: BLE001 - odd data must not end the worker
            # A bug, not bad input (that is a CellError): said with its traceback, answered
            # as an error, and the next request is served.
            self.get_logger().error(f"request {request.key}: detection failed:\n"
                                    f"{traceback.format_exc()}")
            self._publish_status(request.key, request.header, "error",
                                 f"internal error: {type(error).__name__}: {error}",
                                 frame.stamp_s)
            return
        latency_ms = 1000 * (time.monotonic() - started)
        # Where the time before it went: waiting for a frame newer than the request, then
        # behind other requests in the worker's queue (wall clock).
        waits_ms = {"frame_wait_ms": 1000 * (request.paired_wall_s - request.received_wall_s),
                    "queue_ms": 1000 * (started - request.paired_wall_s)}
        self._publish_detection(request, frame, detection, k, latency_ms, waits_ms)

    def _publish_detection(self, request: Request, frame: Frame, detection: Detection, k,
                           latency_ms: float, waits_ms: dict[str, float]) -> None:
        camera = self.cell.cameras[request.camera]
        stamp = seconds_to_time(frame.stamp_s)
        world = self.cell.world_frame
        picks = PoseArray()
        picks.header.stamp, picks.header.frame_id = stamp, world
        picks.poses = [matrix_to_pose_msg(p.tool_pose_world) for p in detection.picks]
        objects = MarkerArray()
        for index, fit in enumerate(detection.objects):
            objects.markers.append(_object_marker(fit, index, stamp, world))
        for index, pick in enumerate(detection.picks):
            objects.markers.append(_pick_marker(pick, index, stamp, world))
        # Every bin measured so far, this detection's first, each with the stamp of its own
        # frame; latched, so a planner that starts (or restarts) later plans with them at once.
        order = list(self.cell.bins)
        for name, estimate in detection.bins.items():
            marker = _bin_marker(name, estimate, self.cell.bins[name], order.index(name),
                                 stamp, world)
            if not _bin_moved(self._bin_markers.get(name), marker):
                continue  # the same bin, measured again: its pose stays what planners use
            self._bin_markers[name] = marker
        bins = MarkerArray()
        bins.markers = [self._bin_markers[n] for n in detection.bins] + [
            m for n, m in self._bin_markers.items() if n not in detection.bins]
        self._picks_pub.publish(picks)
        self._objects_pub.publish(objects)
        self._bins_pub.publish(bins)
        if detection.picks:
            result = "ok"
        elif detection.empty:
            result = "empty"
        else:
            result = "nothing_pickable"
        message = {"ok": f"{len(detection.picks)} picks",
                   "empty": "the bin is empty",
                   "nothing_pickable": "objects in the bin, none pickable: "
                   + "; ".join(detection.rejected[:5])}[result]
        self._publish_status(request.key, request.header, result, message, frame.stamp_s, {
            "latency_ms": f"{latency_ms:.1f}",
            **{name: f"{value:.1f}" for name, value in waits_ms.items()},
            "faces": detection.faces,
            "objects": len(detection.objects), "picks": len(detection.picks),
            "occupied_px": detection.occupied_px, "invalid_px": detection.invalid_px,
            "rejected": " | ".join(detection.rejected),
            "height_grid": detection.heights.encode() if detection.heights else "",
            "bin_measured": str(detection.bin_measured).lower(),
            "objects_list": ",".join(f.model.name for f in detection.objects)})
        if self.config.publish_annotated:
            annotated = annotate(frame.rgb, detection, k, camera.extrinsics.matrix)
            self._annotated_pub.publish(image_msg(frame.stamp_s, camera.optical_frame,
                                                  annotated, "rgb8"))

    def _publish_status(self, key: str, header: Header, result: str, message: str,
                        image_stamp_s: float | None = None, extra: dict | None = None) -> None:
        level = DiagnosticStatus.OK if result in ("ok", "empty", "nothing_pickable") \
            else DiagnosticStatus.ERROR
        if level == DiagnosticStatus.ERROR:
            self.get_logger().warning(f"request {key}: {message}")
        values = {"request_id": key, "result": result, "reason": message,
                  "image_stamp_s": "" if image_stamp_s is None else f"{image_stamp_s:.9f}",
                  **(extra or {})}
        self._status_pub.publish(DiagnosticStatus(
            level=level, name="perception_node/detect", message=message, hardware_id=key,
            values=key_values(values)))

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=5.0)


# A bin measured this far off its published pose has moved. Above the rim fit's own spread:
# over 20 scenes its error reached 2.3 mm and 0.58 deg (./cell bench perception), and at 5 mm /
# 0.5 deg two looks of one bin were taken for a move, so a respawned planner missed its motion
# library's cache and planned it again (8 s) instead of loading it.
BIN_MOVED_M = 0.010  # [m]
BIN_MOVED_DEG = 1.5  # [deg]


def _bin_moved(published: Marker | None, measured: Marker) -> bool:
    """Whether a bin measured again is somewhere else: depth noise moves the rim fit by a
    millimetre or so, and a planner (its motion-library cache key) should not see that."""
    if published is None:
        return True
    a, b = published.pose, measured.pose
    shift_m = np.hypot(a.position.x - b.position.x, a.position.y - b.position.y)
    yaw = [2.0 * np.arctan2(q.z, q.w) for q in (a.orientation, b.orientation)]
    turn_deg = np.degrees(abs((yaw[0] - yaw[1] + np.pi) % (2 * np.pi) - np.pi))
    # A rectangle is the same turned half a turn.
    turn_deg = min(turn_deg, abs(turn_deg - 180.0))
    return bool(shift_m > BIN_MOVED_M or turn_deg > BIN_MOVED_DEG)


def _object_marker(fit, index: int, stamp, frame_id: str) -> Marker:
    marker = Marker()
    marker.header.stamp, marker.header.frame_id = stamp, frame_id
    marker.ns, marker.id, marker.action = fit.model.name, index, Marker.ADD
    marker.type = Marker.CUBE if fit.model.shape == "box" else Marker.CYLINDER
    marker.pose = matrix_to_pose_msg(fit.pose_world)
    marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in fit.model.size_m)
    r, g, b = fit.model.color_rgb
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = r, g, b, 0.8
    marker.text = f"{fit.model.name} fitness={fit.fitness:.3f} rmse_mm={1000 * fit.rmse_m:.2f}"
    return marker


def _pick_marker(pick, index: int, stamp, frame_id: str) -> Marker:
    marker = Marker()
    marker.header.stamp, marker.header.frame_id = stamp, frame_id
    marker.ns, marker.id, marker.action, marker.type = "picks", index, Marker.ADD, Marker.ARROW
    # An 8 cm arrow along the approach (tool z), ending at the pick point on the face.
    z_axis = pick.tool_pose_world[:3, 2]
    start = pick.tool_pose_world[:3, 3] - z_axis * 0.08
    marker.pose = matrix_to_pose_msg(_x_along(z_axis, start))
    marker.scale.x, marker.scale.y, marker.scale.z = 0.08, 0.006, 0.006
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = 1.0, 1.0, 1.0, 1.0
    marker.text = f"rank {index + 1} clearance_mm={1000 * pick.clearance_m:.0f}"
    return marker


def _x_along(direction: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """A pose whose x axis points along ``direction`` (ARROW markers point along x)."""
    x = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, np.cross(x, y), origin
    return pose


def _bin_marker(name: str, estimate, description, index: int, stamp, frame_id: str) -> Marker:
    """A CUBE of the bin's inner volume; the bin frame (floor centre on the table) is the
    marker pose moved down by floor thickness + half the inner height."""
    marker = Marker()
    marker.header.stamp, marker.header.frame_id = stamp, frame_id
    marker.ns, marker.id, marker.action, marker.type = "bins", index, Marker.ADD, Marker.CUBE
    pose = estimate.pose.matrix.copy()
    length, width, height = estimate.pose.inner_size_m
    pose[2, 3] += description.floor_thickness_m + height / 2
    marker.pose = matrix_to_pose_msg(pose)
    marker.scale.x, marker.scale.y, marker.scale.z = float(length), float(width), float(height)
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = 0.3, 0.5, 0.9, 0.3
    marker.text = f"{name} rim_points={estimate.rim_points} rms_mm={1000 * estimate.rms_m:.1f}"
    return marker


def main(args=None) -> int:
    return run_node(PerceptionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
