"""./cell bench cell: the whole cell over several scenes and both task modes, in one run.

The four nodes start once; each (seed, mode) run resets the simulator to that seed
(``ros2 param set /sim_bridge_node seed N`` then ``/sim/reset``), sets the task node's mode
(``ros2 param set /task_node mode ...``) and calls ``task/start``. The scenes are run back to
back without restarting a process. Bins stay at their nominal poses (``randomize_bins`` false)
so the planner's motion library is planned once (the demo and the perception bench cover moved
bins). Each run's figures are the demo's report.json summary (ground truth for what reached the
target bin, the task node's record for the rest); the aggregate adds ``async_over_sequential``,
the ratio of picks per hour measured here. One run's timeline.png is written beside the JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import random
import threading
import time
from types import SimpleNamespace

from cell_core.node_graph import read_node_graph
from cell_launcher.demo import ObjectEvents, parse_param_overrides, summarize
from cell_launcher.processes import REPO_ROOT, NodeProcesses, interrupt_on_termination
from cell_launcher.timeline import write_timeline

SERVICE_DEADLINE_S = 30.0
# A request that is safe to send again (setting a parameter) is sent again after this long
# without an answer: just after start-up a server can answer before its response writer has
# matched our reader, and the answer is lost ("failed to send response (timeout)"; the soak at
# fb0f0a4 stopped there, on its first call).
IDEMPOTENT_DEADLINE_S = 5.0
IDEMPOTENT_ATTEMPTS = 6
MEANS = ("picks_per_hour", "success_rate", "mean_picks_per_hour", "idle_fraction",
         "overlapped_fraction", "mean_cycle_s", "ideal_cycle_s",
         "real_time_factor")  # averaged over runs per mode
FIGURES = ("objects_total", "objects_transferred", "objects_lost", "attempts",
           "failed_attempts") + MEANS


class BenchError(RuntimeError):
    pass


class NodeExited(BenchError):
    def __init__(self, names: list[str], output: str):
        self.names = names
        super().__init__(f"{', '.join(names)} exited: {output[-1500:]}")


def output_dir(out: str | None, prefix: str) -> str:
    """``out``, or ``runs/<prefix>-<time>``; created."""
    out = out or os.path.join(REPO_ROOT, "runs", time.strftime(f"{prefix}-%Y%m%d-%H%M%S"))
    os.makedirs(out, exist_ok=True)
    return out


def bench_domain_id() -> int:
    return int(os.environ.get("ROS_DOMAIN_ID", random.SystemRandom().randint(101, 200)))


def cell_parameters(sim_bridge: dict, time_limit_s: float, overrides: dict) -> dict:
    """The nodes' parameters for scenes run back to back: bins at their nominal poses (one
    motion library), the task node started by ``task/start``; ``-p`` overrides last."""
    parameters = {
        "sim_bridge_node": {**sim_bridge, "randomize_bins": False},
        "task_node": {"autostart": False, "time_limit_s": time_limit_s},
    }
    for node_name, values in overrides.items():
        parameters.setdefault(node_name, {}).update(values)
    return parameters


def check_alive(nodes: dict) -> None:
    """NodeExited, with the first dead node's output, when any node has exited."""
    dead = [n for n, p in nodes.items() if not p.alive()]
    if dead:
        raise NodeExited(dead, nodes[dead[0]].output())


class CellClient:
    """The bench's node: parameter and service calls with deadlines, the latest reports."""

    def __init__(self, context):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rcl_interfaces.srv import SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        self.node = rclpy.create_node("cell_bench", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.report: dict | None = None
        self.summary: dict = {}
        self.events = ObjectEvents()
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.node.create_subscription(String, "task/report", self._on_report, latched)
        self.node.create_subscription(DiagnosticStatus, "sim/scene_summary", self._on_summary, 10)
        self.reset_client = self.node.create_client(Trigger, "sim/reset")
        self.start_client = self.node.create_client(Trigger, "task/start")
        self.parameter_clients = {
            name: self.node.create_client(SetParameters, f"/{name}/set_parameters")
            for name in ("sim_bridge_node", "task_node")
        }
        self._trigger = Trigger.Request

    def _on_report(self, msg) -> None:
        with self.lock:
            self.report = json.loads(msg.data)

    def _on_summary(self, msg) -> None:
        with self.lock:
            self.summary = {v.key: v.value for v in msg.values}
            self.events.update(self.summary)

    def spin_until(self, predicate, timeout_s: float, what: str, alive=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
            result = predicate()
            if result:
                return result
            if alive is not None:
                alive()
        raise BenchError(f"no {what} within {timeout_s:.0f} s")

    def call(self, client, request, what: str, idempotent: bool = False):
        """The answer to ``request``. An idempotent one is sent again, up to
        IDEMPOTENT_ATTEMPTS times, when no answer came within IDEMPOTENT_DEADLINE_S; any
        other is sent once (a reset or a start sent twice would do twice)."""
        self.spin_until(lambda: client.service_is_ready(), SERVICE_DEADLINE_S, f"{what} service")
        attempts, deadline_s = (IDEMPOTENT_ATTEMPTS, IDEMPOTENT_DEADLINE_S) if idempotent \
            else (1, SERVICE_DEADLINE_S)
        for attempt in range(1, attempts + 1):
            future = client.call_async(request)
            try:
                self.spin_until(future.done, deadline_s, f"answer from {what}")
                return future.result()
            except BenchError:
                client.remove_pending_request(future)  # a late answer is not kept
                if attempt == attempts:
                    raise BenchError(f"no answer from {what} to {attempts} requests, "
                                     f"{deadline_s:.0f} s each") from None
        raise AssertionError("unreachable")

    def set_parameter(self, node_name: str, name: str, value) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]
        )
        result = self.call(
            self.parameter_clients[node_name], request, f"{node_name} set_parameters",
            idempotent=True).results[0]
        if not result.successful:
            raise BenchError(f"{node_name} refused {name}={value!r}: {result.reason}")

    def trigger(self, client, what: str) -> str:
        response = self.call(client, self._trigger(), what)
        if not response.success:
            raise BenchError(f"{what} failed: {response.message}")
        return response.message


def run_scene(cell: CellClient, seed: int, mode: str, run_number: int, timeout_s: float, alive):
    cell.set_parameter("sim_bridge_node", "seed", seed)
    cell.trigger(cell.reset_client, "sim/reset")
    cell.spin_until(lambda: cell.summary.get("seed") == str(seed), 30.0, f"scene {seed}")
    cell.set_parameter("task_node", "mode", mode)
    began = time.monotonic()
    cell.trigger(cell.start_client, "task/start")
    report = cell.spin_until(
        lambda: cell.report if cell.report and cell.report.get("run") == run_number else None,
        timeout_s,
        f"report of run {run_number}",
        alive,
    )
    wall_s = time.monotonic() - began
    cell.spin_until(
        lambda: float(cell.summary.get("sim_time_s", 0)) >= report["end_s"],
        10.0,
        "the scene summary after the run",
    )
    result = summarize(report, dict(cell.summary), SimpleNamespace(seed=seed, mode=mode), wall_s,
                       sim_s=report["end_s"] - report.get("start_s", report["end_s"]))
    result["object_events"] = cell.events.since(report.get("start_s", 0.0))
    # What injected faults would show: drops in transit, and detections from frames older
    # than their request (the task node refuses those; there should be none to refuse).
    result["dropped"] = sum(1 for p in report.get("picks", []) if p.get("result") == "dropped")
    result["stale_detections"] = sum(
        1 for requested_s, image_s, *_ in report.get("detections", [])
        if image_s is not None and image_s < requested_s - 1e-6)
    # (requested, frame, result, answered, frame wait, queue, latency): in --out's runs.json
    result["detections"] = report.get("detections", [])
    # per transfer, sim s from the task's start call to the driver's start (the look is timed
    # from the latter)
    result["start_lags_s"] = report.get("start_lags_s", [])
    result["unholdable_picks"] = report.get("unholdable_picks", [])
    result["out_of_reach_put_off"] = report.get("out_of_reach_put_off", 0)
    result["against_wall_put_off"] = report.get("against_wall_put_off", 0)
    result["put_after_resting"] = report.get("put_after_resting", 0)
    result["under_resting_put_off"] = report.get("under_resting_put_off", 0)
    result["same_unsealed_left"] = report.get("same_unsealed_left", 0)
    result["seeks"] = report.get("seeks", 0)
    result["sealed_by_seek"] = report.get("sealed_by_seek", 0)
    result["approaches_moved"] = report.get("approaches_moved", 0)
    return result


def _mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def aggregate(runs: list[dict], mode: str) -> dict:
    chosen = [r for r in runs if r["mode"] == mode]
    total = sum(r["objects_total"] for r in chosen)
    transferred = sum(r["objects_transferred"] for r in chosen)
    return {
        "runs": len(chosen),
        "objects_total": total,
        "objects_transferred": transferred,
        "transferred_fraction": transferred / total if total else None,
        "objects_lost": sum(r["objects_lost"] for r in chosen),
        "runs_with_lost_objects": sum(1 for r in chosen if r["objects_lost"]),
        "dropped": sum(r.get("dropped", 0) for r in chosen),
        "stale_detections": sum(r.get("stale_detections", 0) for r in chosen),
        **{f"{key}_mean": _mean([r[key] for r in chosen]) for key in MEANS},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell bench cell", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3,4,5,6,7,8,9,10", help="comma separated")
    parser.add_argument("--objects", type=int, default=-1, help="-1: the default mix")
    parser.add_argument("--modes", default="async,sequential", help="comma separated")
    parser.add_argument("--rtf", type=float, default=1.0, help="real-time factor; 0 = max")
    parser.add_argument("--time-limit", type=float, default=400.0, help="[sim s] per scene")
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument(
        "--out", default=None, help="logs and timeline (default runs/bench-<time>)"
    )
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.NAME:=VALUE",
                        help="set a node parameter for every run, e.g. injected faults: "
                        "sim_bridge_node.slip_probability:=0.1 (repeatable)")
    args = parser.parse_args(argv)
    interrupt_on_termination()  # SIGTERM too stops the nodes this starts
    graph = read_node_graph()
    overrides = parse_param_overrides(args.param, {launch.node for launch in graph})
    seeds = [int(s) for s in args.seeds.split(",")]
    modes = args.modes.split(",")
    for mode in modes:
        if mode not in ("async", "sequential"):
            parser.error(f"unknown mode {mode!r}: async or sequential")

    import rclpy
    from rclpy.context import Context
    from rich.console import Console
    from rich.table import Table

    console = Console()
    out = output_dir(args.out, "bench")
    domain_id = bench_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    runs: list[dict] = []
    try:
        with NodeProcesses(domain_id, log_dir=out) as processes:
            sim_bridge = {"seed": seeds[0], "object_count": args.objects,
                          "real_time_factor": args.rtf}
            nodes = processes.start_graph(
                graph, cell_parameters(sim_bridge, args.time_limit, overrides))

            def alive():
                check_alive(nodes)

            cell = CellClient(context)
            number = 0
            for seed in seeds:
                for mode in modes:
                    number += 1
                    console.print(f"seed {seed}, {mode}: running")
                    wall_limit_s = 60.0 + args.time_limit / max(args.rtf, 0.5)
                    result = run_scene(cell, seed, mode, number, wall_limit_s, alive)
                    runs.append(result)
                    console.print(
                        "  "
                        + ", ".join(
                            f"{k} {result[k]:.3f}"
                            if isinstance(result[k], float)
                            else f"{k} {result[k]}"
                            for k in FIGURES
                        )
                        + f"; stop: {result['stop_reason']}"
                    )
            cell.node.destroy_node()
            processes.stop_all()
    finally:
        rclpy.try_shutdown(context=context)

    table = Table(title="./cell bench cell")
    for column in (
        "seed",
        "mode",
        "transferred",
        "lost",
        "attempts",
        "picks/h",
        "idle",
        "overlap",
        "cycle s",
        "ideal s",
        "rtf",
    ):
        table.add_column(column, justify="right")
    for r in runs:
        table.add_row(
            str(r["seed"]),
            r["mode"],
            f"{r['objects_transferred']}/{r['objects_total']}",
            str(r["objects_lost"]),
            str(r["attempts"]),
            f"{r['picks_per_hour']:.0f}",
            f"{r['idle_fraction']:.3f}",
            _text(r.get("overlapped_fraction")),
            _text(r["mean_cycle_s"]),
            _text(r["ideal_cycle_s"]),
            _text(r["real_time_factor"]),
        )
    console.print(table)
    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": datetime.date.today().isoformat(),
        "seeds": args.seeds,
        "objects": args.objects,
        "real_time_factor": args.rtf,
        "parameters": overrides,
        "per_mode": {mode: aggregate(runs, mode) for mode in modes},
        "runs": [
            {k: v for k, v in r.items()
             if k not in ("picks", "motion", "sensing", "planning", "detections",
                          "start_lags_s")}
            for r in runs
        ],
    }
    if {"async", "sequential"} <= set(modes):
        fast, slow = (
            report["per_mode"][m]["picks_per_hour_mean"] for m in ("async", "sequential")
        )
        report["async_over_sequential"] = fast / slow if fast and slow else None
    console.print_json(json.dumps({k: v for k, v in report.items() if k != "runs"}))
    if runs:
        write_timeline(runs[0], os.path.join(out, "timeline.png"))
        with open(os.path.join(out, "runs.json"), "w", encoding="utf-8") as stream:
            json.dump(runs, stream, indent=1, default=float)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            json.dump(report, stream, indent=2, default=float)
    return 0


def _text(value) -> str:
    return "-" if value is None else f"{value:.2f}"


if __name__ == "__main__":
    raise SystemExit(main())
