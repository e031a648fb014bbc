"""Issue 6, supervision: perception_node, planner_node or task_node killed with SIGKILL at a
random moment of a 10-object run (the task node's first run: the moment the cup seals, low in
the source bin) is respawned by the launcher's supervisor (the one ./cell demo uses) and the run
goes on: no object is left in the source bin, the restart loses none (nothing leaves the bins
from the kill until the cell has made one whole pick with the respawned node, and the object
held at the kill is not lost), no pick comes from a frame older than its request, and the cell
is working again within 5 s of the respawned node being up. An object the cell loses outside
that window (a neighbour tipped out by a lift, one off a pile above the target bin's rim: issue
5's physics, which a run without a restart has too) is counted and printed. CELL_RESTART_RUNS
(default 3) sets the runs per node."""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cell_core.node_graph import NodeLaunch
from cell_launcher.demo import ObjectEvents
from cell_launcher.processes import NodeProcesses, node_command
from cell_launcher.supervisor import Supervisor

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RUNS = int(os.environ.get("CELL_RESTART_RUNS", "3"))
OBJECTS = 10
RESUME_S = 5.0
# The answer that shows the respawned node at work: perception's and the planner's first answer,
# the task node's first phase after it started.
WORKING_TOPIC = {"perception_node": "perception/status", "planner_node": "planner/status",
                 "task_node": "task/status"}
# A topic each node subscribes to: its subscription there is the respawned node being up.
LISTENS_ON = {"perception_node": "/perception/detect", "planner_node": "/planner/joint_request",
              "task_node": "/planner/trajectory"}


def _moved_again(arm: list, since_s: float, rest_rad_s: float = 0.02, rest_s: float = 0.25,
                 moving_rad_s: float = 0.1) -> tuple[float, float] | None:
    """(monotonic s, sim s) when the arm first moved (a joint faster than ``moving_rad_s``)
    after it had rested (every joint slower than ``rest_rad_s`` for ``rest_s`` of sim time:
    not a corner of the killed node's last trajectory) at or after ``since_s`` (monotonic);
    None if it did not. ``arm``: (monotonic s, fastest joint, sim s)."""
    rest_since, rested = None, False
    for t, speed, sim_s in arm:
        if t < since_s:
            continue
        if speed < rest_rad_s:
            rest_since = sim_s if rest_since is None else rest_since
            rested = rested or sim_s - rest_since >= rest_s
        else:
            rest_since = None
        if rested and speed > moving_rad_s:
            return t, sim_s
    return None


def _monotonic_at(arm: list, sim_s: float) -> float | None:
    """Monotonic time of the first joint state stamped at or after ``sim_s`` (``arm``: as for
    ``_moved_again``); None if none was."""
    return next((t for t, _, stamp_s in arm if stamp_s >= sim_s), None)


def _first_whole_pick_end(events: list, working_sim_s: float) -> float:
    """Sim time at which the first object sealed at or after ``working_sim_s`` was let go in the
    target bin (events: (sim s, object, from, to)); infinity when none was."""
    sealed = {e[1] for e in events if e[0] >= working_sim_s and e[3] == "held"}
    placed = [e[0] for e in events if e[1] in sealed and e[0] >= working_sim_s
              and e[2] == "held" and e[3] == "in_target_bin"]
    return min(placed, default=float("inf"))


def _stacks_and_logs(nodes: dict) -> str:
    """Every running node's Python stacks (cell_core.node_entry prints them on SIGUSR1) and the
    end of each node's log."""
    for process in nodes.values():
        if process.alive():
            os.kill(process.popen.pid, signal.SIGUSR1)
    time.sleep(1.0)
    return "\n".join(f"--- {name}:\n{process.output()[-5000:]}"
                     for name, process in nodes.items())


def _start_cell(processes, tmp_path, seed: int) -> dict:
    parameters = {
        # Real time, as a cell runs: as fast as it can, the simulator took a whole core of this
        # 2-core machine, and a respawned node found its peers over DDS seconds later (the
        # planner waited 4 s for perception's latched bin poses).
        "sim_bridge_node": {"seed": seed, "object_count": OBJECTS, "real_time_factor": 1.0,
                            "state_file": str(tmp_path / "sim_state.json")},
        "planner_node": {"library_grid_points": 1, "rrt_star_budget_s": 0.5,
                         "cache_dir": str(tmp_path / "cache"), "bins_from_perception": True},
        "perception_node": {},
        "task_node": {"time_limit_s": 600.0},
    }
    return {name: processes.start(name, node_command(name, parameters=values))
            for name, values in parameters.items()}


@pytest.mark.timeout(60 * 40)
@pytest.mark.parametrize("run", range(RUNS))
@pytest.mark.parametrize("killed", ["perception_node", "planner_node", "task_node"])
def test_killed_node_is_respawned_and_the_run_finishes(ros_context, domain_id, tmp_path,
                                                       robot_description_ok, killed, run):
    rng = random.Random(f"{killed}-{run}")
    seed = 20 + run
    launches = [NodeLaunch(name, (), respawn=True, respawn_delay_s=1.0, respawn_max_retries=2)
                for name in WORKING_TOPIC] + [
        # A write into the port of a process killed while it held that port's lock can block
        # for good (Fast DDS's shared memory, the likely cause): the simulator's stall
        # watchdog then ends it, and it resumes its world (in one suite run it published
        # nothing from about the moment of a planner's kill on, and the task node waited
        # 600 s for joint states).
        NodeLaunch("sim_bridge_node", (), respawn=True, respawn_delay_s=1.0,
                   respawn_max_retries=1)]
    got: dict = {"working": []}
    lock = threading.Lock()

    def keep(key, value):
        with lock:
            got[key] = value

    def working(msg):
        with lock:
            # (monotonic s, the scene's sim time then): the loss window is in sim time
            got["working"].append((time.monotonic(),
                                   float(got.get("summary", {}).get("sim_time_s", 0.0))))
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = _start_cell(processes, tmp_path, seed)
        supervisor = Supervisor(processes, nodes, launches)
        probe = GraphProbe(ros_context, "restart_probe")
        probe.node.create_subscription(String, "task/report",
                                       lambda m: keep("report", json.loads(m.data)), LATCHED)
        places = ObjectEvents()  # where each object went

        def on_summary(msg):
            values = {v.key: v.value for v in msg.values}
            keep("summary", values)
            with lock:
                places.update(values)
        probe.node.create_subscription(DiagnosticStatus, "sim/scene_summary", on_summary, 10)
        probe.node.create_subscription(DiagnosticStatus, WORKING_TOPIC[killed], working, 50)

        def arm_speed(msg):  # (monotonic s, fastest joint [rad/s], sim s)
            with lock:
                got["arm"].append((time.monotonic(), max(map(abs, msg.velocity), default=0.0),
                                   msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec))
        got["arm"] = []
        probe.node.create_subscription(JointState, "joint_states", arm_speed, 50)

        def step() -> None:
            failed = supervisor.check()
            assert not failed, "\n".join(f"--- {n}:\n{nodes[n].output()[-3000:]}"
                                         for n in failed)
        try:
            def moving():
                step()
                with lock:
                    summary = got.get("summary", {})
                return int(summary.get("count_in_target_bin", 0)) >= 1
            probe.wait_for(moving, 400.0, "the first object in the target bin", period_s=0.1)
            if killed == "task_node" and run == 0:
                # The hardest moment for the task node: the cup has just sealed, down in the
                # source bin, so the respawned one starts low, holding an object it never saw.
                def sealed():
                    step()
                    with lock:
                        return int(got.get("summary", {}).get("count_held", 0)) >= 1
                probe.wait_for(sealed, 120.0, "an object held", period_s=0.02)
            else:
                time.sleep(rng.uniform(0.0, 8.0))  # a random moment of the run
            with lock:
                killed_sim_s = float(got.get("summary", {}).get("sim_time_s", 0.0))
            os.killpg(nodes[killed].popen.pid, signal.SIGKILL)
            def subscriptions() -> set:
                return {tuple(i.endpoint_gid) for i in
                        probe.node.get_subscriptions_info_by_topic(LISTENS_ON[killed])
                        if i.node_name == killed}
            # DDS lists the killed one until its lease runs out, which may be before or after
            # the respawned one appears: the new one is a subscription not listed at the kill.
            before = subscriptions()
            probe.wait_for(lambda: step() or supervisor.respawns[killed] == 1, 30.0,
                           f"{killed} respawned", period_s=0.05)
            respawned_s = time.monotonic()
            probe.wait_for(lambda: step() or bool(subscriptions() - before), 60.0,
                           f"the respawned {killed} up", period_s=0.05)
            up_s = time.monotonic()
            try:
                probe.wait_for(lambda: step() or got.get("report"), 600.0,
                               "the report of the run", period_s=0.1)
            except TimeoutError as error:  # where each node stood, for the next look
                raise TimeoutError(f"{error}; supervisor {supervisor.events}\n"
                                   f"{_stacks_and_logs(nodes)}") from None
            report = got["report"]
            end_s = report["end_s"]
            probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0)) > end_s,
                           30.0, "the scene summary after the run")
            summary = got["summary"]
            with lock:
                paths = places.paths()
                # Since the respawn (the killed node sends nothing then): the discovery of the
                # subscription can come after the respawned node's first answer.
                since = [(t, sim_s) for t, sim_s in got["working"] if t >= respawned_s]
                first_work_s, working_sim_s = since[0] if since else (None, None)
                if killed == "task_node":
                    # Its first phase is published once it has found the driver, perception
                    # and the gripper, a few seconds after its start: this probe may not have
                    # discovered the new publisher by then (DDS), and the phase is lost to it.
                    # The arm moving again, after it rested since the respawn, is the
                    # respawned task node at work too (nothing else commands it).
                    moved = _moved_again(got["arm"], respawned_s)
                    if moved is not None and (first_work_s is None or moved[0] < first_work_s):
                        first_work_s, working_sim_s = moved
                answered = []  # sim s: the task's record of the respawned node's answers
                if killed == "perception_node":
                    # Its status is published once it answers: this probe may discover the
                    # new publisher seconds after that (in one suite run it first heard the
                    # respawned node 6 s after "up", while the task's log shows the request
                    # it sent again answered 1 s after the node rejoined). The task's own
                    # record of the first detection made from a frame taken after the kill
                    # (only the respawned node can have made it), at its answer's sim time
                    # placed on the wall clock by the joint states' stamps, is that work too.
                    answered_at = dict(report["sensing"])  # request -> answer, sim s
                    answered = [answered_at[d[0]] for d in report["detections"]
                                if d[1] is not None and d[1] > killed_sim_s
                                and d[2] != "error" and d[0] in answered_at]
                if killed == "planner_node":
                    # The same for the planner: its first answers may come before this probe
                    # has discovered the respawned node's status publisher. The task's first
                    # plan answered after the kill, placed on the wall clock by the joint
                    # states' stamps, is its work (an answer from the killed one arrives
                    # before the respawn, which is a second after the kill).
                    answered = [a for _, a in report["planning"] if a > killed_sim_s]
                at = _monotonic_at(got["arm"], min(answered)) if answered else None
                if at is not None and at >= respawned_s and (
                        first_work_s is None or at < first_work_s):
                    first_work_s, working_sim_s = at, min(answered)
                events = list(places.events)
            logs = {n: p.output() for n, p in nodes.items()}
        finally:
            probe.close()
    (tmp_path / "report.json").write_text(json.dumps(report, indent=1))
    context = (f"killed {killed}: stop reason {report['stop_reason']!r}, peer losses "
               f"{report.get('peer_losses')}, requests sent again "
               f"{report.get('requests_sent_again')}; the report is in {tmp_path}\n"
               f"--- task log:\n{logs['task_node'][-3000:]}")
    assert supervisor.respawns[killed] == 1 and all(
        supervisor.respawns[n] == 0 for n in WORKING_TOPIC if n != killed), supervisor.events
    assert not report["stop_reason"].startswith("failed"), context
    assert summary["count_held"] == "0", (summary, context)
    if killed == "task_node" and run == 0:
        assert report.get("put_back_at_start"), ("killed holding, not put back", context)
    assert len(paths) == OBJECTS, paths
    assert first_work_s is not None, f"{killed} never worked after its respawn"
    # What the restart could lose: from the kill until the cell has made one whole pick with the
    # respawned node (an object sealed after it worked again, let go in the target bin), every
    # object that left the bins, and the object held at the kill wherever it went. Before the
    # kill and after that pick the cell works as it does without a restart; an object it loses
    # then (a neighbour tipped out by a lift, one off a pile above the target bin's rim: issue
    # 5's placement physics) is counted and printed, not a restart failure. No whole pick after
    # the respawn (the run ended first): every loss after the kill counts.
    recovered_sim_s = _first_whole_pick_end(events, working_sim_s)
    held_at_kill = {e[1] for e in events if e[0] <= killed_sim_s and e[3] == "held"} - {
        e[1] for e in events if e[0] <= killed_sim_s and e[2] == "held"}
    restart_losses = [e for e in events if e[3] == "lost" and (
        killed_sim_s <= e[0] <= recovered_sim_s or e[1] in held_at_kill)]
    assert not restart_losses, (restart_losses, recovered_sim_s, context)
    other_losses = [e for e in events if e[3] == "lost" and e not in restart_losses]
    fell_off_pile = [o for o, p in paths.items() if p[-1] != "in_target_bin"]
    left = [o for o, p in paths.items() if p[-1] == "in_source_bin"]
    assert not left, (left, context)
    stale = [d for d in report["detections"] if d[1] is not None and d[1] < d[0] - 1e-6]
    assert not stale, stale
    # From the respawned node up (subscribed: its imports and set-up done, which is the
    # process's start-up, seconds on this machine) to the cell working with it again.
    resumed_s = max(first_work_s - up_s, 0.0)
    print(f"{killed} run {run}: up {up_s - respawned_s:.1f} s after the respawn, working "
          f"again {resumed_s:.1f} s after that; peer losses {report.get('peer_losses')}, "
          f"requests sent again {report.get('requests_sent_again')}, put back "
          f"{report.get('put_back_at_start')}, stirs {len(report.get('stirs', []))}, "
          f"simulator restarted {supervisor.respawns['sim_bridge_node']} times; "
          f"{len(fell_off_pile)} not in the target bin at the end; lost outside the restart's "
          f"window (before sim {killed_sim_s:.1f} s or after {recovered_sim_s:.1f} s): "
          f"{other_losses}")
    assert resumed_s < RESUME_S, (f"the run resumed {resumed_s:.2f} s after the respawned "
                                  f"{killed} was up", context,
                                  f"--- {killed} log:\n{logs[killed][-3000:]}")
