"""./cell topics, ./cell echo TOPIC, ./cell hz TOPIC: topic inspection without ros2cli.

ros2cli is not on the package registries; these are the three `ros2 topic` commands people use
most while the cell runs, built on rclpy's graph API, with the same output shape (``name
[type]``; messages as YAML documents separated by ``---``; ``average rate`` with min, max, std
dev and window). They join the graph of ``ROS_DOMAIN_ID`` like any node: run them with the
domain the demo prints. On a ROS install, ``ros2 topic list -t``, ``ros2 topic echo`` and
``ros2 topic hz`` show the same graph.

Subscriptions take the QoS the publishers offer (reliable and transient-local only when every
publisher is), so latched topics such as ``/task/report`` are echoed like ``ros2 topic echo``
does.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import time

import numpy as np
import yaml

DISCOVERY_S = 2.0  # graph discovery on LOCALHOST settles well within this


class GraphToolError(Exception):
    """The topic or its type cannot be used (not on the graph, unknown type); says which."""


def message_type(type_name: str):
    """``sensor_msgs/msg/JointState`` to the message class."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise GraphToolError(f"'{type_name}' is not a message type like pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as error:
        raise GraphToolError(f"message type '{type_name}' is not installed here") from error


def to_plain(value, truncate: int | None = 128):
    """A message (or field value) as YAML-ready Python data; arrays cut to ``truncate``."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: to_plain(getattr(value, name), truncate)
                for name in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)):
        value = list(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        items = [to_plain(item, truncate) for item in value]
        if truncate is not None and len(items) > truncate:
            return [*items[:truncate], "..."]
        return items
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def message_yaml(message, truncate: int | None = 128) -> str:
    return yaml.safe_dump(to_plain(message, truncate), sort_keys=False, width=100) + "---\n"


def _graph_node(name: str):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(name, context=context, start_parameter_services=False)
    return context, node


def _settled_topics(node, timeout_s: float) -> dict:
    """Topic names and types once discovery has run for ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    topics = {}
    while time.monotonic() < deadline:
        topics = dict(node.get_topic_names_and_types())
        time.sleep(0.1)
    return topics


def _topic_type(node, topic: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic)
        if types and node.get_publishers_info_by_topic(topic):
            if len(types) > 1:
                raise GraphToolError(f"topic '{topic}' has several types: {types}")
            return types[0]
        if time.monotonic() > deadline:
            raise GraphToolError(f"no publisher of '{topic}' seen within {timeout_s:.1f} s "
                                 f"(ROS_DOMAIN_ID and the topic name are right?)")
        time.sleep(0.1)


def matching_qos(node, topic: str, depth: int = 10):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    publishers = node.get_publishers_info_by_topic(topic)
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                  for p in publishers)
    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def topics(args) -> int:
    context, node = _graph_node("cell_topics")
    try:
        for name, types in sorted(_settled_topics(node, args.discovery_s).items()):
            print(f"{name} [{', '.join(types)}]")
    finally:
        node.destroy_node()
        context.try_shutdown()
    return 0


def _subscribe_and_spin(args, on_message, done) -> None:
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    context, node = _graph_node("cell_inspect")
    try:
        type_name = _topic_type(node, args.topic, args.discovery_s)
        node.create_subscription(message_type(type_name), args.topic, on_message,
                                 matching_qos(node, args.topic))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + args.duration_s if args.duration_s else math.inf
        while not done() and time.monotonic() < deadline and context.ok():
            try:
                executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:  # Ctrl-C: rclpy shut the context down
                break
    finally:
        node.destroy_node()
        context.try_shutdown()


def echo(args) -> int:
    printed = [0]
    limit = 1 if args.once else args.count

    def on_message(message):
        if limit and printed[0] >= limit:
            return
        sys.stdout.write(message_yaml(message, None if args.full_length else args.truncate))
        sys.stdout.flush()
        printed[0] += 1

    _subscribe_and_spin(args, on_message, lambda: bool(limit) and printed[0] >= limit)
    return 0


def rate_summary(arrivals_s: list[float]) -> dict | None:
    """The ros2 topic hz figures for arrival times (seconds): None below two messages."""
    if len(arrivals_s) < 2:
        return None
    gaps = np.diff(np.asarray(arrivals_s))
    return {"average_rate_hz": 1.0 / float(np.mean(gaps)), "min_s": float(np.min(gaps)),
            "max_s": float(np.max(gaps)), "std_dev_s": float(np.std(gaps)),
            "window": len(gaps)}


def hz(args) -> int:
    arrivals: list[float] = []
    last_print = [time.monotonic()]

    def on_message(_message):
        now = time.monotonic()
        arrivals.append(now)
        del arrivals[:-args.window - 1]
        if now - last_print[0] >= 1.0:
            last_print[0] = now
            summary = rate_summary(arrivals)
            if summary:
                print(f"average rate: {summary['average_rate_hz']:.3f}\n"
                      f"\tmin: {summary['min_s']:.3f}s max: {summary['max_s']:.3f}s "
                      f"std dev: {summary['std_dev_s']:.5f}s window: {summary['window']}",
                      flush=True)

    _subscribe_and_spin(args, on_message, lambda: False)
    if rate_summary(arrivals) is None:
        print(f"no rate: fewer than 2 messages on {args.topic}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="./cell", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    listing = commands.add_parser("topics", help="topic names and types")
    listing.set_defaults(run=topics)
    for name, run, text in (("echo", echo, "messages as YAML"), ("hz", hz, "message rate")):
        sub = commands.add_parser(name, help=text)
        sub.add_argument("topic")
        sub.add_argument("--duration-s", type=float, default=0.0,
                         help="stop after this many seconds (0: run until Ctrl-C)")
        sub.set_defaults(run=run)
        if name == "echo":
            sub.add_argument("--once", action="store_true", help="print one message and exit")
            sub.add_argument("--count", type=int, default=0, help="exit after N messages")
            sub.add_argument("--truncate", type=int, default=128,
                             help="arrays longer than this end in '...' (default 128)")
            sub.add_argument("--full-length", action="store_true", help="never truncate")
        else:
            sub.add_argument("--window", type=int, default=1000,
                             help="messages the rate is computed over")
    for sub in commands.choices.values():
        sub.add_argument("--discovery-s", type=float, default=DISCOVERY_S,
                         help="how long to wait for the graph [s]")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "topic", "/").startswith("/") is False:
        args.topic = "/" + args.topic  # like ros2 topic: names are relative to the root
    try:
        return args.run(args)
    except GraphToolError as error:
        print(f"cell {args.command}: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
