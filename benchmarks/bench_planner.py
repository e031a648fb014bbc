"""./cell bench planner: our planner against pybullet_planning's plan_joint_motion, one run.

For each scene (bin poses drawn by the simulator's scene sampler from --seeds), our planner
builds its motion library (RRT* between the named configurations, cached under a fresh
directory, so it really plans), then answers every bin-to-bin request (each source-side to each
target-side configuration, the worst-case envelope held). The peer plans the same start and goal
configurations in the same scene, with the same envelope attached and the same allowed-collision
pairs (pybullet_planning: bidirectional RRT with random restarts and shortcut smoothing). Both
paths are time-parameterized the same way (toppra at the real limits, checked on the driver's
spline). An independent check (the simulator's geometry at zero distance, in a client of its own,
and the limits on the executed spline) counts violations. Cartesian descends into the source
bin are timed too.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import platform
import tempfile
import time

import numpy as np
import pybullet


class _Client:
    """pybullet functions bound to one client id (what BulletClient does, for an id we did not
    create: pybullet_planning keeps its client in a global)."""

    def __init__(self, client_id: int):
        self._id = client_id

    def __getattr__(self, name):
        return functools.partial(getattr(pybullet, name), physicsClientId=self._id)


def _peer_world(peer_id, cell, bin_poses, envelope, allowed_self_pairs):
    """The scene in the peer's client, emptied first."""
    import pybullet_planning as pp

    from cell_core.cell_bodies import create_bin, link_index_by_name, load_arm

    pybullet.resetSimulation(physicsClientId=peer_id)
    client = _Client(peer_id)
    bodies = load_arm(client, cell.arm)
    robot = bodies.body_id
    obstacles = [create_bin(client, pose, cell.bins[n].wall_thickness_m,
                            cell.bins[n].floor_thickness_m) for n, pose in bin_poses.items()]
    shape = client.createCollisionShape(pybullet.GEOM_CYLINDER, radius=envelope.radius_m,
                                        height=envelope.length_m)
    held = client.createMultiBody(0.0, shape, -1, (0, 0, 5.0))
    tool_link = bodies.tool_link_index
    attachment = pp.Attachment(robot, tool_link,
                               ((0.0, 0.0, envelope.length_m / 2), (0.0, 0.0, 0.0, 1.0)), held)
    names = link_index_by_name(client, robot)
    tool_side = [names[cell.arm.flange_link]] + [i for i in range(client.getNumJoints(robot))
                                                 if i > names[cell.arm.flange_link]]
    extra = {((robot, link), (held, -1)) for link in tool_side}
    links = [-1] + list(range(client.getNumJoints(robot)))
    disabled = {(a, b) for a in links for b in links if a < b
                and (a, b) not in allowed_self_pairs}
    return pp, robot, bodies.joint_indices, obstacles, attachment, disabled, extra


def _percentile(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell bench planner",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3", help="scene seeds, comma separated")
    parser.add_argument("--grid", type=int, default=5, choices=(1, 5),
                        help="approach configurations per bin")
    parser.add_argument("--rrt-star-budget", type=float, default=1.5, help="[s] per motion")
    parser.add_argument("--cartesian", type=int, default=10, help="descends timed per scene")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args(argv)

    from benchmarks.trajectory_audit import IndependentChecker, first_violation
    from cell_core.description import load_cell_description
    from cell_core.robot_model import joint_position_limits
    from planner_node.motion_library import LibrarySettings
    from planner_node.planner import CartesianRequest, JointRequest, MotionPlanner, PlannerSettings
    from planner_node.planning_scene import AttachedBody
    from planner_node.time_parameterization import TimingFailed, densify, time_optimal
    from sim_bridge_node.scene import sample_scene

    # pybullet_planning calls pybullet with the client id it imported (0): its world must be
    # client 0, so it connects before any client of ours.
    peer_id = pybullet.connect(pybullet.DIRECT)
    if peer_id != 0:
        raise RuntimeError(f"the peer's client is {peer_id}, but pybullet_planning uses 0")
    cell = load_cell_description()
    arm = cell.arm
    velocity = np.array(arm.velocity_limits_rad_s)
    acceleration = np.array(arm.acceleration_limits_rad_s2)
    limits = np.array(joint_position_limits(arm))
    envelope = AttachedBody.envelope_of(cell.objects.values())
    settings = PlannerSettings(library=LibrarySettings(
        grid_points_per_bin=args.grid, clearance_m=0.03, rrt_star_budget_s=args.rrt_star_budget,
        simplify_budget_s=0.5, resolution_rad=0.01, padding_m=0.01))
    figures = {"query_ms": [], "peer_query_ms": [], "transfer_s": [], "peer_transfer_s": [],
               "ideal_transfer_s": [], "path_rad": [], "peer_path_rad": [], "cartesian_ms": [],
               "library_s": [], "peer_failures": 0}
    violations = []
    rng = np.random.default_rng(0)

    def audit(checker, trajectory, label):
        problem = first_violation(trajectory.spline(), trajectory.duration_s, limits[:, 0],
                                  limits[:, 1], velocity, acceleration, checker)
        if problem:
            violations.append(f"{label}: {problem}")

    for seed in [int(s) for s in args.seeds.split(",")]:
        bin_poses = sample_scene(cell, seed, 0, randomize_bins=True).bins
        planner = MotionPlanner(cell, settings, bin_poses)
        with tempfile.TemporaryDirectory() as cache:
            library = planner.prepare_library(cache, log=lambda _: None)
        figures["library_s"].append(library.report.time_s)
        scene_cell = _with_bins(cell, bin_poses)
        checker = IndependentChecker(scene_cell)
        allowed = set(planner.scene._self_pairs)
        pp, robot, joints, obstacles, attachment, disabled, extra = _peer_world(
            peer_id, cell, bin_poses, envelope, allowed)
        configurations = library.configurations
        sources = [n for n in configurations if n.startswith("above_source")]
        targets = [n for n in configurations if n.startswith("above_target")]
        for start in sources:
            for goal in targets:
                request = JointRequest(arm.joint_names, configurations[start],
                                       configurations[goal], "envelope")
                began = time.perf_counter()
                result = planner.plan_joint(request)
                figures["query_ms"].append(1000 * (time.perf_counter() - began))
                figures["transfer_s"].append(result.trajectory.duration_s)
                figures["ideal_transfer_s"].append(result.trajectory.ideal_duration_s)
                figures["path_rad"].append(result.path_length_rad)
                audit(checker, result.trajectory, f"ours {seed} {start}->{goal}")

                pp.set_joint_positions(robot, joints, configurations[start])
                attachment.assign()
                began = time.perf_counter()
                path = pp.plan_joint_motion(robot, joints, configurations[goal],
                                            obstacles=obstacles, attachments=[attachment],
                                            self_collisions=True, disabled_collisions=disabled,
                                            extra_disabled_collisions=extra)
                figures["peer_query_ms"].append(1000 * (time.perf_counter() - began))
                if path is None:
                    figures["peer_failures"] += 1
                    continue
                path = np.array(path)
                figures["peer_path_rad"].append(
                    float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))))
                try:
                    peer = time_optimal(densify(path, 0.1), velocity, acceleration)
                except TimingFailed as error:
                    violations.append(f"peer {seed} {start}->{goal}: timing {error}")
                    continue
                figures["peer_transfer_s"].append(peer.duration_s)
                audit(checker, peer, f"peer {seed} {start}->{goal}")
        for _ in range(args.cartesian):
            start = configurations[str(rng.choice(sources))]
            top = planner.scene.kinematics.tool_pose_world(start)
            bottom = top.copy()
            pose = bin_poses["source"]
            local = rng.uniform(-1, 1, 2) * (np.array(pose.inner_size_m[:2]) / 2 - 0.07)
            bottom[:2, 3] = np.array(pose.center_xy_m) + pose.matrix[:2, :2] @ local
            bottom[2, 3] = rng.uniform(0.06, 0.15)
            began = time.perf_counter()
            result = planner.plan_cartesian(CartesianRequest(arm.joint_names, start, (bottom,)))
            figures["cartesian_ms"].append(1000 * (time.perf_counter() - began))
            audit(checker, result.trajectory, f"cartesian {seed}")
        planner.close()
    pybullet.disconnect(physicsClientId=peer_id)

    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": datetime.date.today().isoformat(),
        "seeds": args.seeds, "grid_points_per_bin": args.grid,
        "bin_to_bin_pairs": len(figures["query_ms"]),
        "query_ms_p50": _percentile(figures["query_ms"], 50),
        "query_ms_max": max(figures["query_ms"]),
        "peer_query_ms_p50": _percentile(figures["peer_query_ms"], 50),
        "transfer_s_p50": _percentile(figures["transfer_s"], 50),
        "ideal_transfer_s_p50": _percentile(figures["ideal_transfer_s"], 50),
        "peer_transfer_s_p50": _percentile(figures["peer_transfer_s"], 50),
        "path_rad_p50": _percentile(figures["path_rad"], 50),
        "peer_path_rad_p50": _percentile(figures["peer_path_rad"], 50),
        "peer_failures": figures["peer_failures"],
        "cartesian_ms_p50": _percentile(figures["cartesian_ms"], 50),
        "library_build_s_p50": _percentile(figures["library_s"], 50),
        "violations": len(violations),
        "violation_details": violations[:10],
    }
    report["query_speedup"] = report["peer_query_ms_p50"] / report["query_ms_p50"]
    report["transfer_ratio"] = report["peer_transfer_s_p50"] / report["transfer_s_p50"]
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            stream.write(text + "\n")
    return 0 if report["violations"] == 0 else 1


def _with_bins(cell, bin_poses):
    """The cell with these bin poses as nominal (for the independent checker)."""
    import dataclasses

    bins = {n: dataclasses.replace(b, nominal=bin_poses[n]) for n, b in cell.bins.items()}
    return dataclasses.replace(cell, bins=bins)


if __name__ == "__main__":
    raise SystemExit(main())
