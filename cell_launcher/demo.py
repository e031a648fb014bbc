"""./cell demo: the main job. The four nodes empty the source bin into the target bin.

Starts sim_bridge_node, planner_node, perception_node and task_node as separate processes with
their parameter files (as ``ros2 launch`` would), shows live progress (objects transferred of
the total, picks per hour so far, the current phase), and stops every process cleanly at the
end, on Ctrl-C, or when a node dies. Writes ``DIR/report.json`` and ``DIR/timeline.png`` and
prints the summary; the counts of what reached the target bin come from the simulator's ground
truth (evaluation only: the task node never reads it).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import threading
import time

from cell_core.node_graph import read_node_graph
from cell_launcher.processes import (
    REPO_ROOT,
    NodeProcesses,
    live_view_command,
    recorder_command,
)
from cell_launcher.supervisor import Supervisor
from cell_launcher.timeline import write_timeline

# The ideal cycle: the planner's time-optimal durations of one pick's motions plus the suction
# dwell, vacuum build-up at contact and its release (about 0.1 s each on a real ejector).
SUCTION_DWELL_S = 0.2


def demo_overrides(args) -> dict:
    """What ./cell demo's options set on top of the node graph (config/cell_nodes.yaml)."""
    return {
        "sim_bridge_node": {"seed": args.seed, "object_count": args.objects,
                            "real_time_factor": args.rtf},
        "task_node": {"mode": args.mode},
    }


def summarize(report: dict, summary: dict, args, wall_s: float, sim_s: float | None = None
              ) -> dict:
    """report.json: the task node's record plus ground truth. The real-time factor is
    ``sim_s`` (default: the simulator's clock) over ``wall_s``."""
    picks = report.get("picks", [])
    motion = report.get("motion", [])
    first_motion_s = min((m[0] for m in motion), default=0.0)
    releases = [p["ended_s"] for p in picks if p.get("result") == "transferred"]
    last_release_s = max(releases, default=first_motion_s)
    run_s = max(last_release_s - first_motion_s, 1e-9)
    total = int(summary.get("objects_total", 0))
    transferred = int(summary.get("count_in_target_bin", 0))
    attempts = len(picks)
    moving_s = _union_length([(a, b) for a, b, _ in motion], first_motion_s, last_release_s)
    waiting_s = _union_length([(a, b) for p in picks for _, a, b in p.get("waits", [])],
                              first_motion_s, last_release_s)
    cycles = [p["ended_s"] - p["started_s"] for p in picks if p.get("result") == "transferred"]
    ideal = [p["ideal_s"] + SUCTION_DWELL_S for p in picks if p.get("result") == "transferred"]
    sim_s = float(summary.get("sim_time_s", 0.0)) if sim_s is None else sim_s
    success = transferred / attempts if attempts else 0.0
    per_hour = 3600.0 * transferred / run_s if transferred else 0.0
    return {
        "seed": args.seed, "mode": args.mode, "objects_total": total,
        "objects_transferred": transferred,
        "objects_lost": int(summary.get("count_lost", 0)),
        "objects_left_in_source": int(summary.get("count_in_source_bin", 0)),
        "attempts": attempts, "failed_attempts": report.get("failed_attempts", 0),
        "picks_per_hour": per_hour, "success_rate": success,
        "mean_picks_per_hour": per_hour * success,
        # The arm standing still waiting for perception or planning (the task records each
        # such wait); standing still for the suction dwell is part of the ideal cycle.
        "idle_fraction": waiting_s / run_s if transferred else 1.0,
        "still_fraction": max(0.0, 1.0 - moving_s / run_s) if transferred else 1.0,
        "overlapped_fraction": overlapped_fraction(report),
        "mean_cycle_s": sum(cycles) / len(cycles) if cycles else None,
        "ideal_cycle_s": sum(ideal) / len(ideal) if ideal else None,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "stop_reason": report.get("stop_reason", ""),
        "objects_not_transferred": sorted(
            f"{key} {value}" for key, value in summary.items()
            if key.startswith("object_") and not value.endswith("in_target_bin")),
        "picks": picks,
        "motion": motion, "sensing": report.get("sensing", []),
        "planning": report.get("planning", []),
    }


class ObjectEvents:
    """Where each object went, from the simulator's scene summaries (ground truth, for the
    report only): (sim s, object, from, to) whenever an object's location changes."""

    def __init__(self):
        self.events: list[tuple[float, str, str, str]] = []
        self._last: dict[str, str] = {}
        self._paths: dict[str, list[str]] = {}  # this scene's objects: locations in order

    def update(self, summary: dict) -> None:
        if summary.get("seed") != self._last.get("seed"):
            self._last = {"seed": summary.get("seed")}  # a new scene: new objects
            self._paths = {}
        for key, value in summary.items():
            if key.startswith("object_") and self._last.get(key) != value:
                where = value.split(" ", 1)[1]
                if key in self._last:
                    model, before = self._last[key].split(" ", 1)
                    self.events.append((float(summary["sim_time_s"]), f"{key} {model}",
                                        before, where))
                self._last[key] = value
                self._paths.setdefault(key, []).append(where)

    def paths(self) -> dict[str, list[str]]:
        """Per object of the current scene (``object_<id>``), every location it was in."""
        return {key: list(path) for key, path in self._paths.items()}

    def since(self, time_s: float) -> list:
        return [e for e in self.events if e[0] >= time_s]


def _merged(intervals, low: float = -float("inf"), high: float = float("inf")) -> list:
    """``intervals`` (start, end) clipped to [low, high], as disjoint sorted intervals."""
    merged: list[list[float]] = []
    for a, b in sorted((max(a, low), min(b, high)) for a, b in intervals):
        if b <= a:
            continue
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return merged


def _union_length(intervals, low: float, high: float) -> float:
    return sum(b - a for a, b in _merged(intervals, low, high))


def overlapped_fraction(report: dict) -> float | None:
    """Of the time the cell was sensing or planning (the task's ``sensing`` and ``planning``
    intervals, request to answer), the share during which the arm moved (``motion``): the
    overlap the async mode is for; a sense-plan-move baseline has about none. None when
    nothing was sensed or planned."""
    def length(intervals) -> float:
        return sum(b - a for a, b in _merged(intervals))
    work = [(a, b) for a, b in report.get("sensing", []) + report.get("planning", [])]
    moving = [(a, b) for a, b, *_ in report.get("motion", [])]
    total = length(work)
    if total <= 0.0:
        return None
    return (total + length(moving) - length(work + moving)) / total  # |W n M| = |W|+|M|-|W u M|


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="./cell demo", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=-1, help="-1: the default mix")
    parser.add_argument("--rtf", type=float, default=1.0, help="real-time factor; 0 = max")
    parser.add_argument("--mode", choices=("async", "sequential"), default="async")
    parser.add_argument("--out", default=None, help="output directory (default runs/<time>)")
    parser.add_argument("--timeout", type=float, default=3600.0, help="wall seconds at most")
    parser.add_argument("--record", action="store_true",
                        help="record every topic to OUT/cell.mcap (rosbag2's MCAP format)")
    parser.add_argument("--record-image-rate-hz", type=float, default=2.0,
                        help="camera images kept per topic and wall second when recording")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve a live Foxglove view on ws://127.0.0.1:PORT")
    parser.add_argument("--foxglove-port", type=int, default=8765)
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.NAME:=VALUE",
                        help="set a node parameter on top of config/cell_nodes.yaml (repeatable)")
    return parser


def parse_param_overrides(texts, node_names) -> dict:
    """``planner_node.library_grid_points:=1`` to {node: {name: "1"}}; a bad one names itself."""
    overrides: dict = {}
    for text in texts:
        target, separator, value = text.partition(":=")
        node, dot, name = target.partition(".")
        if not separator or not dot or not name or node not in node_names:
            raise SystemExit(f"--param '{text}' is not NODE.NAME:=VALUE with NODE one of "
                             f"{sorted(node_names)}")
        overrides.setdefault(node, {})[name] = value
    return overrides


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from std_msgs.msg import String

    console = Console()
    out = args.out or os.path.join(REPO_ROOT, "runs", time.strftime("%Y%m%d-%H%M%S"))
    os.makedirs(out, exist_ok=True)
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", random.SystemRandom().randint(1, 100)))
    console.print(f"[bold]pick_place_cell demo[/bold]: seed {args.seed}, mode {args.mode}, "
                  f"real-time factor {args.rtf}; ROS_DOMAIN_ID={domain_id}, logs in {out}")
    stop = {"requested": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(requested=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(requested=True))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    got: dict = {}
    lock = threading.Lock()
    status = 0
    try:
        with NodeProcesses(domain_id, log_dir=out) as processes:
            graph = read_node_graph()
            overrides = demo_overrides(args)
            # A sim bridge respawned after a crash resumes this run's world, not a new scene
            # (sim_bridge_node/world_state.py); a new run starts from its own scene.
            state_file = os.path.join(out, "sim_state.json")
            if os.path.exists(state_file):
                os.remove(state_file)
            overrides["sim_bridge_node"]["state_file"] = state_file
            for node_name, values in parse_param_overrides(
                    args.param, {launch.node for launch in graph}).items():
                overrides.setdefault(node_name, {}).update(values)
            helpers = {}  # recording and live view: they only listen
            if args.record:  # first, so it hears the latched and first messages
                helpers["cell_recorder"] = processes.start("cell_recorder", recorder_command(
                    os.path.join(out, "cell.mcap"), args.record_image_rate_hz))
            if args.foxglove:
                helpers["cell_live_view"] = processes.start(
                    "cell_live_view", live_view_command(args.foxglove_port))
                console.print(f"Foxglove: open ws://127.0.0.1:{args.foxglove_port}")
            nodes = processes.start_graph(graph, overrides)
            supervisor = Supervisor(processes, nodes, graph)  # keeps `nodes` current
            launches = {launch.node: launch for launch in graph}
            node = rclpy.create_node("cell_demo", context=context)
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)

            def keep(key, value):
                with lock:
                    got[key] = value
            node.create_subscription(String, "task/report",
                                     lambda m: keep("report", json.loads(m.data)), latched)
            node.create_subscription(DiagnosticStatus, "task/status", lambda m: keep(
                "status", {v.key: v.value for v in m.values}), 10)
            events = ObjectEvents()

            def on_summary(msg):
                values = {v.key: v.value for v in msg.values}
                keep("summary", values)
                events.update(values)
            node.create_subscription(DiagnosticStatus, "sim/scene_summary", on_summary, 10)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            started = time.monotonic()
            first_motion = {}
            with Progress(TextColumn("{task.description}"), BarColumn(),
                          TextColumn("{task.fields[count]}"),
                          TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[phase]}"),
                          TimeElapsedColumn(), console=console) as progress:
                bar = progress.add_task("emptying the source bin", total=None, rate="",
                                        phase="starting nodes", count="")
                while not stop["requested"] and "report" not in got:
                    executor.spin_once(timeout_sec=0.1)
                    for name in [n for n, p in helpers.items() if not p.alive()]:
                        # A recorder or viewer that fails does not stop the cell.
                        console.print(f"[yellow]{name} exited; the cell goes on without it:"
                                      f"[/yellow]\n{helpers.pop(name).output()[-1500:]}")
                    seen_events = len(supervisor.events)
                    dead = supervisor.check()
                    for event in supervisor.events[seen_events:]:
                        launch = launches[event.node]
                        if event.what == "exited":
                            console.print(
                                f"[yellow]{event.node} exited (status {event.exit_code})"
                                + ("" if event.node in dead else
                                   f"; respawning it in {launch.respawn_delay_s:.1f} s")
                                + "[/yellow]")
                        else:
                            console.print(f"[yellow]{event.node} respawned (respawn "
                                          f"{supervisor.respawns[event.node]} of at most "
                                          f"{launch.respawn_max_retries})[/yellow]")
                    if dead:
                        console.print(f"[red]{', '.join(dead)} exited and is not respawned "
                                      "again; stopping the cell[/red]")
                        for name in dead:
                            console.print(nodes[name].output()[-1500:])
                        status = 1
                        break
                    if time.monotonic() - started > args.timeout:
                        console.print(f"[red]no end after {args.timeout:.0f} s[/red]")
                        status = 1
                        break
                    with lock:
                        task_status = dict(got.get("status", {}))
                        summary = dict(got.get("summary", {}))
                    if not task_status:
                        continue
                    sim_s = float(task_status.get("sim_time_s", 0.0))
                    if task_status.get("phase") not in ("starting", None):
                        first_motion.setdefault("s", sim_s)
                    done = int(summary.get("count_in_target_bin", 0))
                    hours = (sim_s - first_motion.get("s", sim_s)) / 3600.0
                    rate = f"{done / hours:.0f} picks/h" if hours > 0 and done else ""
                    total = int(summary.get("objects_total", 0)) or None
                    progress.update(bar, completed=done, total=total, rate=rate,
                                    phase=task_status.get("phase", ""),
                                    count=f"{done}/{total or '?'} transferred")
            wall_s = time.monotonic() - started
            if "report" in got:
                end_s = got["report"].get("end_s", 0.0)
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline and float(
                        got.get("summary", {}).get("sim_time_s", 0.0)) < end_s:
                    executor.spin_once(timeout_sec=0.1)
                result = summarize(got["report"], got.get("summary", {}), args, wall_s)
                result["object_events"] = events.events
                with open(os.path.join(out, "report.json"), "w", encoding="utf-8") as stream:
                    json.dump(result, stream, indent=2, default=float)
                write_timeline(result, os.path.join(out, "timeline.png"))
                _print_summary(console, result, out)
            node.destroy_node()
            codes = processes.stop_all()
            console.print(f"all nodes stopped: {codes}")
    finally:
        rclpy.try_shutdown(context=context)
    return status


def _print_summary(console, result: dict, out: str) -> None:
    from rich.table import Table

    table = Table(title=f"report ({os.path.join(out, 'report.json')})")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key in ("objects_total", "objects_transferred", "objects_lost",
                "objects_left_in_source", "attempts", "failed_attempts", "picks_per_hour",
                "success_rate", "idle_fraction", "mean_cycle_s", "ideal_cycle_s",
                "real_time_factor", "stop_reason"):
        value = result.get(key)
        table.add_row(key, f"{value:.3f}" if isinstance(value, float) else str(value))
    console.print(table)


if __name__ == "__main__":
    raise SystemExit(main())
