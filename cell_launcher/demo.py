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

from cell_launcher.processes import REPO_ROOT, NodeProcesses
from cell_launcher.timeline import write_timeline

NODES = ("sim_bridge_node", "planner_node", "perception_node", "task_node")
# The ideal cycle: the planner's time-optimal durations of one pick's motions plus the suction
# dwell, vacuum build-up at contact and its release (about 0.1 s each on a real ejector).
SUCTION_DWELL_S = 0.2


def params_file(node: str) -> str:
    return os.path.join(REPO_ROOT, "config", f"{node}.yaml")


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

    def update(self, summary: dict) -> None:
        if summary.get("seed") != self._last.get("seed"):
            self._last = {"seed": summary.get("seed")}  # a new scene: new objects
        for key, value in summary.items():
            if key.startswith("object_") and self._last.get(key) != value:
                if key in self._last:
                    model, before = self._last[key].split(" ", 1)
                    self.events.append((float(summary["sim_time_s"]), f"{key} {model}",
                                        before, value.split(" ", 1)[1]))
                self._last[key] = value

    def since(self, time_s: float) -> list:
        return [e for e in self.events if e[0] >= time_s]


def _union_length(intervals, low: float, high: float) -> float:
    total, end = 0.0, low
    for a, b in sorted(intervals):
        a, b = max(a, end), min(b, high)
        if b > a:
            total += b - a
            end = b
    return total


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell demo", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=-1, help="-1: the default mix")
    parser.add_argument("--rtf", type=float, default=1.0, help="real-time factor; 0 = max")
    parser.add_argument("--mode", choices=("async", "sequential"), default="async")
    parser.add_argument("--out", default=None, help="output directory (default runs/<time>)")
    parser.add_argument("--timeout", type=float, default=3600.0, help="wall seconds at most")
    args = parser.parse_args(argv)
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
            node_parameters = {
                "sim_bridge_node": {"seed": args.seed, "object_count": args.objects,
                                    "real_time_factor": args.rtf},
                "planner_node": {"bins_from_perception": True},
                "task_node": {"mode": args.mode},
            }
            nodes = {name: processes.start_node(name, params_files=[params_file(name)],
                                                parameters=node_parameters.get(name, {}))
                     for name in NODES}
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
                    dead = [n for n, p in nodes.items() if not p.alive()]
                    if dead:
                        console.print(f"[red]{', '.join(dead)} exited; stopping the cell[/red]")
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
