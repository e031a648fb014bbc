"""A rosbag2-compatible recorder: every topic of the graph into one MCAP file.

``./cell demo --record`` starts it beside the nodes (``ros2 bag record -a -s mcap`` needs
rosbag2, which is not on the registries). The file has the ROS 2 profile, one ``ros2msg``
schema per type (cell_launcher/message_definitions.py), CDR payloads exactly as they came off
the wire (raw subscriptions: nothing is decoded and re-encoded), the publishers' offered QoS in
each channel's ``offered_qos_profiles`` and the receive time as log time, so ``ros2 bag info``,
``ros2 bag play`` and Foxglove open it. Camera images (sensor_msgs/msg/Image and
CompressedImage) are kept at ``image_rate_hz`` per topic; everything else is kept whole. Topics
that appear later in the run are picked up by a discovery timer. SIGINT ends the recording and
writes the summary (message counts per channel), like rosbag2.
"""

from __future__ import annotations

import os
import time

import yaml
from mcap.writer import CompressionType, Writer
from rclpy.node import Node

from cell_launcher.graph_tools import GraphToolError, matching_qos, message_type
from cell_launcher.message_definitions import MessageDefinitionError, complete_definition

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def offered_qos_yaml(publishers) -> str:
    """The publishers' QoS in rosbag2's metadata form (policy names as strings, Iron on)."""
    def duration(d):
        return {"sec": int(d.nanoseconds // 10**9), "nsec": int(d.nanoseconds % 10**9)}

    profiles = []
    for info in publishers:
        qos = info.qos_profile
        profiles.append({
            "history": qos.history.name.lower(), "depth": int(qos.depth),
            "reliability": qos.reliability.name.lower(),
            "durability": qos.durability.name.lower(), "deadline": duration(qos.deadline),
            "lifespan": duration(qos.lifespan), "liveliness": qos.liveliness.name.lower(),
            "liveliness_lease_duration": duration(qos.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions)})
    return yaml.safe_dump(profiles, sort_keys=False)


class McapRecording:
    """The file side, without rclpy: schemas, channels and raw CDR messages."""

    def __init__(self, path: str):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.path = path
        self._stream = open(path, "wb")  # noqa: SIM115 - closed by finish()
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="pick_place_cell recorder")
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self._finished = False

    def add_channel(self, topic: str, type_name: str, qos_yaml: str) -> int:
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg",
                data=complete_definition(type_name).encode())
        channel = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos_yaml})
        self._sequence[channel] = 0
        self.counts[topic] = 0
        return channel

    def write(self, channel: int, topic: str, cdr: bytes, receive_time_ns: int) -> None:
        self._sequence[channel] += 1
        self._writer.add_message(channel_id=channel, log_time=receive_time_ns,
                                 publish_time=receive_time_ns, data=cdr,
                                 sequence=self._sequence[channel])
        self.counts[topic] += 1

    def finish(self) -> None:
        if not self._finished:
            self._finished = True
            self._writer.finish()
            self._stream.close()


class RecorderNode(Node):
    def __init__(self):
        super().__init__("cell_recorder")
        output_path = self.declare_parameter("output_path", "cell.mcap").value
        self.image_period_s = 1.0 / max(1e-3, float(
            self.declare_parameter("image_rate_hz", 2.0).value))
        self.recording = McapRecording(output_path)
        self._recorded: dict[str, object] = {}
        self._last_image_s: dict[str, float] = {}
        self._skipped: set[str] = set()
        self.create_timer(0.5, self._discover)
        self._discover()
        self.get_logger().info(f"recording every topic to {output_path}")

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._skipped:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            if len(types) != 1:
                self._skip(topic, f"it has several types {types}")
                continue
            try:
                message_class = message_type(types[0])
                channel = self.recording.add_channel(topic, types[0],
                                                     offered_qos_yaml(publishers))
            except (GraphToolError, MessageDefinitionError) as error:
                self._skip(topic, str(error))
                continue
            image = types[0] in IMAGE_TYPES
            self._recorded[topic] = self.create_subscription(
                message_class, topic, self._writer_for(channel, topic, image),
                matching_qos(self, topic, depth=100), raw=True)

    def _skip(self, topic: str, why: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warning(f"not recording {topic}: {why}")

    def _writer_for(self, channel: int, topic: str, image: bool):
        def on_message(cdr: bytes) -> None:
            now_s = time.monotonic()
            if image:
                if now_s - self._last_image_s.get(topic, -1e9) < self.image_period_s:
                    return
                self._last_image_s[topic] = now_s
            self.recording.write(channel, topic, cdr, time.time_ns())
        return on_message

    def close(self) -> None:
        self.recording.finish()
        # print, not the logger: after Ctrl-C the context (and /rosout) is already shut down.
        print(f"[cell_recorder] recorded {sum(self.recording.counts.values())} messages on "
              f"{len(self.recording.counts)} topics to {self.recording.path}", flush=True)


def main(args=None) -> int:
    from cell_core.node_main import run_node

    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
