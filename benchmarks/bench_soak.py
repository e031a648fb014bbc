"""./cell bench soak: the cell for a shift, scene after scene, until a number of picks.

The four nodes start once and stay up; scenes are run back to back as in ``./cell bench cell``
(seed after seed from ``--first-seed``, async mode) until the task node has made ``--picks``
pick attempts. Measured (issue 6, item 11):

- ``success_rate``: successful attempts over all attempts (a transfer is a success; a drop, a
  failed seal or a descend that could not be planned is not); beside it
  ``success_rate_of_descends``, over the attempts the arm went down for (a refused descend left
  out: the arm did not move);
- each node's resident memory (its process and its children, from ``/proc``), at the end of
  the first scene that brings the picks to ``--baseline-picks`` (100) and at the end, and the
  growth between them (``rss_growth``: two samples, which catch a node at a high or a low
  point of what it holds); beside it the growth of the peak resident memory between the same
  two moments (``rss_peak_growth``, each process's ``VmHWM``), which a leak keeps raising;
- ``unrecovered_faults``: runs that ended in a task failure, and nodes that exited.

Linux only (``/proc``). The figures go to ``--json``; per-scene lines are printed as it goes.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import platform
import re
import time

import numpy as np

from benchmarks.bench_cell import (
    BenchError,
    CellClient,
    NodeExited,
    bench_domain_id,
    cell_parameters,
    check_alive,
    output_dir,
    run_scene,
)
from cell_core.node_graph import read_node_graph
from cell_launcher.demo import parse_param_overrides
from cell_launcher.processes import NodeProcesses, interrupt_on_termination

PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024


def process_tree_pids(root_pid: int, proc_dir: str = "/proc") -> set[int]:
    """``root_pid`` and every process below it (render workers and other helpers a node
    starts), from each ``/proc/<pid>/stat``'s parent."""
    parents: dict[int, int] = {}
    for entry in os.listdir(proc_dir):
        if not entry.isdigit():
            continue
        try:
            with open(os.path.join(proc_dir, entry, "stat"), encoding="ascii") as stream:
                stat = stream.read()
        except OSError:  # ended meanwhile
            continue
        # pid (comm) state ppid ...: comm may hold spaces and parentheses, so split after it.
        parents[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, frontier = {root_pid}, [root_pid]
    while frontier:
        parent = frontier.pop()
        children = [pid for pid, ppid in parents.items() if ppid == parent and pid not in tree]
        tree.update(children)
        frontier.extend(children)
    return tree


def process_tree_rss_kb(root_pid: int, proc_dir: str = "/proc") -> int:
    """Resident memory [kB] of ``root_pid``'s process tree now, from each ``statm`` (pages)."""
    total = 0
    for pid in process_tree_pids(root_pid, proc_dir):
        try:
            with open(os.path.join(proc_dir, str(pid), "statm"), encoding="ascii") as stream:
                total += int(stream.read().split()[1]) * PAGE_KB
        except OSError:
            continue
    return total


def process_tree_peak_rss_kb(root_pid: int, proc_dir: str = "/proc") -> int:
    """The peak resident memory [kB] each process of ``root_pid``'s tree has had since it
    started (``VmHWM`` in its ``status``), summed. Unlike a sample of the resident memory, it
    does not depend on the moment it is read: a Python node's resident memory goes up and down
    by 10 % from one scene's end to the next (what is alive then, what the allocator gave
    back), and a leak shows as a peak that keeps rising."""
    total = 0
    for pid in process_tree_pids(root_pid, proc_dir):
        try:
            with open(os.path.join(proc_dir, str(pid), "status"), encoding="ascii") as stream:
                total += next((int(line.split()[1]) for line in stream
                               if line.startswith("VmHWM:")), 0)
        except (OSError, ValueError):
            continue
    return total


def memory_growth(baseline_kb: dict[str, int], final_kb: dict[str, int]) -> dict[str, float]:
    """Per node, the fraction its resident memory grew from the baseline to the end."""
    missing = set(baseline_kb) ^ set(final_kb)
    if missing:
        raise BenchError(f"memory measured at one end only for {sorted(missing)}")
    return {name: final_kb[name] / baseline_kb[name] - 1.0 for name in baseline_kb
            if baseline_kb[name] > 0}


def pick_outcomes(runs: list[dict], top: int = 12) -> dict:
    """What the attempts ended in, over all runs: picks per result, and the commonest reasons
    of those that did not transfer (the note up to its first colon), and in detail (the
    note's last clause, the planner's own reason where it gave one, its figures as #)."""
    results: collections.Counter = collections.Counter()
    reasons: collections.Counter = collections.Counter()
    details: collections.Counter = collections.Counter()
    for run in runs:
        for pick in run.get("picks", []):
            result = pick.get("result") or "unfinished"
            results[result] += 1
            if result != "transferred":
                clauses = [c.strip() for c in str(pick.get("note") or "").split(":")]
                reasons[f"{result}: {clauses[0]}" if clauses[0] else result] += 1
                last = re.sub(r"-?\d+(\.\d+)?", "#", clauses[-1])
                details[f"{result}: {last}" if last else result] += 1
    return {"by_result": dict(results.most_common()),
            "failure_reasons": dict(reasons.most_common(top)),
            "failure_details": dict(details.most_common(top))}


def descend_retries(runs: list[dict]) -> dict:
    """The descends a retry planned after the first was refused (the task's
    ``descend_retry``: the other posture, the reach relief), by retry and by what
    the attempt then ended in."""
    retries: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for run in runs:
        for pick in run.get("picks", []):
            if pick.get("descend_retry"):
                retries[pick["descend_retry"]][pick.get("result") or "unfinished"] += 1
    return {retry: dict(ended.most_common()) for retry, ended in sorted(retries.items())}


def lag_summary(runs: list[dict]) -> dict:
    """Sim seconds from the task's start of a transfer (settling onto its first point, then
    sending) to the driver's start as the joint states show it (the look during the transfer
    is timed from that start): median, 95th percentile, largest."""
    lags = [lag for run in runs for lag in run.get("start_lags_s", [])]
    if not lags:
        return {}
    median, p95 = np.percentile(lags, [50, 95], method="higher")  # values that occurred
    return {"transfers": len(lags), "median": float(median), "p95": float(p95),
            "max": float(max(lags))}


def lost_during(runs: list[dict]) -> dict[str, int]:
    """How many times an object left the bins for good (or for a while: each time counts),
    by the arm's motion running then ("lift", "transfer", ...; "standing" between moves), from
    each run's object events and motion intervals (evaluation: the simulator's ground
    truth)."""
    counts: dict[str, int] = {}
    for run in runs:
        motion = run.get("motion", [])
        for event in run.get("object_events", []):
            t_s, _, before, after = event
            if after != "lost" or before == "lost":
                continue
            during = next((label for start, end, label in motion if start <= t_s <= end),
                          "standing")
            counts[during] = counts.get(during, 0) + 1
    return dict(sorted(counts.items(), key=lambda item: -item[1]))


def soak_figures(runs: list[dict], baseline_kb, final_kb, exited: list[str],
                 growth_limit: float = 0.10, success_target: float = 0.99,
                 baseline_peak_kb=None, final_peak_kb=None) -> dict:
    attempts = sum(r["attempts"] for r in runs)
    failed = sum(r["failed_attempts"] for r in runs)
    task_failures = [{"seed": r["seed"], "stop_reason": r["stop_reason"]} for r in runs
                     if str(r["stop_reason"]).startswith("failed")]
    growth = memory_growth(baseline_kb, final_kb) if baseline_kb and final_kb else {}
    peak_growth = memory_growth(baseline_peak_kb, final_peak_kb) \
        if baseline_peak_kb and final_peak_kb else {}
    success_rate = (attempts - failed) / attempts if attempts else None
    outcomes = pick_outcomes(runs)
    # Of the attempts the arm went down for: a descend the planner refused or the driver
    # did not run (the arm does not move, and the next pick is chosen) is a failed attempt
    # above, as issue 6 is read here, and left out of this one, which is what a pick rate on
    # a real cell counts.
    refused = sum(outcomes["by_result"].get(result, 0) for result in ("plan_failed", "not_run"))
    descended = attempts - refused
    return {
        "scenes": len(runs),
        "attempts": attempts,
        "failed_attempts": failed,
        "success_rate": success_rate,
        "descends_refused": refused,
        # picks the task left out, the object too heavy for the cup held so (not attempts)
        "picks_left_out_unholdable": sum(len(r.get("unholdable_picks", [])) for r in runs),
        # picks the task put off as out of the arm's reach (task_node/reach.py), per look: an
        # object seen in three looks counts three times (not attempts)
        "picks_put_off_out_of_reach": sum(r.get("out_of_reach_put_off", 0) for r in runs),
        "picks_put_off_against_wall": sum(r.get("against_wall_put_off", 0) for r in runs),
        # looks whose pick was put after one on an object another lies on (not attempts)
        "picks_put_after_resting": sum(r.get("put_after_resting", 0) for r in runs),
        "picks_put_off_under_resting": sum(r.get("under_resting_put_off", 0) for r in runs),
        # picks left out as the same that found no seal on the object (per look, not attempts)
        "picks_left_out_same_unsealed": sum(r.get("same_unsealed_left", 0) for r in runs),
        # descends that ended without a seal and went on along the cup's axis, and those that
        # sealed so (task_node/program.py, _seek; within their attempts, not more of them)
        "descends_sought_on": sum(r.get("seeks", 0) for r in runs),
        "sealed_by_seek": sum(r.get("sealed_by_seek", 0) for r in runs),
        # approaches from over the target not taken: a later look saw their object moved (the
        # arm went back over the source bin and looked again; not attempts)
        "approaches_not_taken_moved": sum(r.get("approaches_moved", 0) for r in runs),
        "success_rate_of_descends": (attempts - failed) / descended if descended > 0 else None,
        "objects_total": sum(r["objects_total"] for r in runs),
        "objects_transferred": sum(r["objects_transferred"] for r in runs),
        "objects_lost": sum(r["objects_lost"] for r in runs),
        "objects_lost_during": lost_during(runs),
        "rss_kb_baseline": baseline_kb,
        "rss_kb_final": final_kb,
        "rss_growth": growth,
        "rss_peak_kb_baseline": baseline_peak_kb or {},
        "rss_peak_kb_final": final_peak_kb or {},
        "rss_peak_growth": peak_growth,
        "pick_outcomes": outcomes,
        "descends_planned_by_retry": descend_retries(runs),
        "transfer_start_lag_s": lag_summary(runs),
        "unrecovered_faults": len(task_failures) + len(exited),
        "task_failures": task_failures,
        "nodes_exited": exited,
        "targets": {
            "success_rate": success_rate is not None and success_rate >= success_target,
            "rss_growth": bool(growth) and all(g < growth_limit for g in growth.values()),
            "rss_peak_growth": bool(peak_growth) and all(
                g < growth_limit for g in peak_growth.values()),
            "unrecovered_faults": not task_failures and not exited,
        },
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell bench soak",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=1000, help="pick attempts to make")
    parser.add_argument("--baseline-picks", type=int, default=100,
                        help="memory growth is measured from the scene that reaches this")
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--rtf", type=float, default=0.0, help="real-time factor; 0 = max")
    parser.add_argument("--time-limit", type=float, default=400.0, help="[sim s] per scene")
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--out", default=None,
                        help="logs and runs.json (default runs/soak-<time>)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.NAME:=VALUE",
                        help="set a node parameter for every scene (repeatable)")
    args = parser.parse_args(argv)
    interrupt_on_termination()  # SIGTERM too stops the nodes this starts
    if args.picks < 1 or not 0 <= args.baseline_picks < args.picks:
        parser.error("--picks must be positive and --baseline-picks in [0, --picks)")
    graph = read_node_graph()
    overrides = parse_param_overrides(args.param, {launch.node for launch in graph})

    import rclpy
    from rclpy.context import Context
    from rich.console import Console

    console = Console()
    out = output_dir(args.out, "soak")
    domain_id = bench_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    runs: list[dict] = []
    baseline_kb: dict[str, int] = {}
    final_kb: dict[str, int] = {}
    baseline_peak_kb: dict[str, int] = {}
    final_peak_kb: dict[str, int] = {}
    exited: list[str] = []
    started = time.monotonic()
    try:
        with NodeProcesses(domain_id, log_dir=out) as processes:
            nodes = processes.start_graph(graph, cell_parameters(
                {"seed": args.first_seed, "real_time_factor": args.rtf}, args.time_limit,
                overrides))

            def memory() -> dict[str, int]:
                return {n: process_tree_rss_kb(p.popen.pid) for n, p in nodes.items()}

            def peak_memory() -> dict[str, int]:
                return {n: process_tree_peak_rss_kb(p.popen.pid) for n, p in nodes.items()}

            def alive():
                try:
                    check_alive(nodes)
                except NodeExited as error:
                    exited.extend(error.names)
                    raise

            cell = CellClient(context)
            attempts = 0
            seed = args.first_seed
            try:
                while attempts < args.picks:
                    result = run_scene(cell, seed, "async", len(runs) + 1,
                                       60.0 + args.time_limit / max(args.rtf, 0.5), alive)
                    result["rss_kb"] = memory()  # the curve, not just its ends
                    result["rss_peak_kb"] = peak_memory()
                    runs.append(result)
                    before = attempts
                    attempts += result["attempts"]
                    if before < args.baseline_picks <= attempts or (
                            args.baseline_picks == 0 and not baseline_kb):
                        baseline_kb, baseline_peak_kb = memory(), peak_memory()
                    console.print(
                        f"seed {seed}: {result['objects_transferred']}/"
                        f"{result['objects_total']} transferred, {result['attempts']} attempts "
                        f"({result['failed_attempts']} failed), {attempts}/{args.picks} picks, "
                        f"{(time.monotonic() - started) / 60:.1f} min; stop: "
                        f"{result['stop_reason']}")
                    seed += 1
                final_kb, final_peak_kb = memory(), peak_memory()
            except BenchError as error:  # a node died or stopped answering: an unrecovered fault
                console.print(f"[red]stopped: {error}")
                if not exited:
                    exited.append(f"no answer: {error}")
            cell.node.destroy_node()
            processes.stop_all()
    finally:
        rclpy.try_shutdown(context=context)
    figures = soak_figures(runs, baseline_kb, final_kb, exited,
                           baseline_peak_kb=baseline_peak_kb, final_peak_kb=final_peak_kb)
    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": datetime.date.today().isoformat(),
        "picks_requested": args.picks,
        "baseline_picks": args.baseline_picks,
        "first_seed": args.first_seed,
        "real_time_factor": args.rtf,
        "parameters": overrides,
        "wall_s": time.monotonic() - started,
        **figures,
        "runs": [{k: r[k] for k in ("seed", "objects_total", "objects_transferred",
                                    "objects_lost", "attempts", "failed_attempts",
                                    "picks_per_hour", "stop_reason", "rss_kb",
                                    "rss_peak_kb")} for r in runs],
    }
    console.print_json(json.dumps({k: v for k, v in report.items() if k != "runs"}))
    with open(os.path.join(out, "runs.json"), "w", encoding="utf-8") as stream:
        json.dump(runs, stream, default=float)  # each pick, wait and detection, as in bench cell
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            json.dump(report, stream, indent=2, default=float)
    return 0 if figures["unrecovered_faults"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
