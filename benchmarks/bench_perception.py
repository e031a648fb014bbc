"""./cell bench perception: perception on simulated scenes, scored against ground truth.

For each seed the simulator builds its scene (default object mix, bins randomized, default D435
depth noise) and renders both cameras; perception runs on what a real camera would give (color,
16UC1 depth, the intrinsics) and never sees the ground truth, which only this scorer reads:
object poses, the instance mask (for what is visible) and the bin poses. While it runs, a
sim_bridge_node process runs beside it at real time with its cameras on (``--no-load`` to skip),
so the latency is that of this 2-core machine in operation.

Scores: recall over objects whose top face is at least half visible, precision of detections,
translation and symmetry-aware rotation errors of matched objects, the share of returned picks
whose cup lies inside a flat face of the object it was meant for, bin centre and yaw errors, and
the latency of one detection.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import random
import sys
import time

import numpy as np

from benchmarks.scoring import pick_on_face, rotation_error_deg, top_face_visible_fraction

MATCH_DISTANCE_M = 0.03


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell bench perception",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=",".join(str(s) for s in range(1, 21)))
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--no-load", action="store_true",
                        help="do not run a sim_bridge_node beside the measurement")
    args = parser.parse_args(argv)
    from cell_launcher.processes import interrupt_on_termination

    interrupt_on_termination()  # SIGTERM too stops the nodes this starts

    from cell_core.camera_geometry import back_project
    from cell_core.description import load_cell_description
    from cell_core.poses import matrix_from_xyz_quat, transform_points
    from perception_node.bin_detection import detect_bin
    from perception_node.detector import detect_bin_contents
    from perception_node.point_cloud import world_points
    from sim_bridge_node.bridge import SimBridge
    from sim_bridge_node.config import SimBridgeConfig

    cell = load_cell_description()
    cup_radius = cell.arm.end_effector.cup_radius_m
    scores = {"eligible": 0, "found": 0, "detections": 0, "true_detections": 0,
              "trans_mm": [], "rot_deg": [], "picks": 0, "picks_on_face": 0,
              "bin_centre_mm": [], "bin_yaw_deg": [], "latency_ms": []}
    failures: list[str] = []

    load = None
    if not args.no_load:
        from cell_launcher.processes import NodeProcesses

        domain_id = random.SystemRandom().randint(1, 101)
        load = NodeProcesses(domain_id)
        load.__enter__()
        load.start_node("sim_bridge_node", parameters={"real_time_factor": 1.0})
    try:
        for seed in [int(s) for s in args.seeds.split(",")]:
            bridge = SimBridge(cell, SimBridgeConfig.defaults(seed=seed), render_in_process=True)
            try:
                frames = {f.camera_name: f for f in bridge.request_frames(list(cell.cameras))}
                truth = [(cell.objects[d.model_name], matrix_from_xyz_quat(p, q))
                         for d, (p, q) in zip(bridge.scene.drops, bridge.object_poses(),
                                              strict=True)]
                scene_bins = bridge.scene.bins
            finally:
                bridge.close()
            for name, camera in cell.cameras.items():  # bins from both cameras
                frame = frames[name]
                points = world_points(frame.depth_mm / 1000.0, camera.camera_matrix,
                                      camera.extrinsics.matrix)
                estimate = detect_bin(points, cell.bins[camera.looks_at_bin])
                actual = scene_bins[camera.looks_at_bin]
                scores["bin_centre_mm"].append(1000 * float(np.linalg.norm(
                    np.array(estimate.pose.center_xy_m) - np.array(actual.center_xy_m))))
                scores["bin_yaw_deg"].append(abs(float(np.degrees(
                    (estimate.pose.yaw_rad - actual.yaw_rad + np.pi / 2) % np.pi - np.pi / 2))))
            camera = cell.cameras["source_camera"]
            frame = frames["source_camera"]
            began = time.perf_counter()
            detection = detect_bin_contents(cell, "source_camera", frame.rgb,
                                            frame.depth_mm / 1000.0, camera.camera_matrix)
            scores["latency_ms"].append(1000 * (time.perf_counter() - began))

            ideal = transform_points(camera.extrinsics.matrix, back_project(
                frame.depth_mm / 1000.0, camera.camera_matrix).reshape(-1, 3))
            mask = frame.instance_mask.reshape(-1)
            eligible = set()
            for index, (model, pose) in enumerate(truth):
                pixels = ideal[(mask == index + 1) & np.all(np.isfinite(ideal), axis=1)]
                fraction = top_face_visible_fraction(model, pose, pixels, camera,
                                                     camera.extrinsics.matrix)
                if fraction >= 0.5:
                    eligible.add(index)
            matched: dict[int, int] = {}  # detection -> truth index
            for d_index, fit in enumerate(detection.objects):
                candidates = [(np.linalg.norm(fit.pose_world[:3, 3] - pose[:3, 3]), t)
                              for t, (model, pose) in enumerate(truth)
                              if model.name == fit.model.name and t not in matched.values()]
                if candidates:
                    distance, t = min(candidates)
                    if distance < MATCH_DISTANCE_M:
                        matched[d_index] = t
                        scores["trans_mm"].append(1000 * float(distance))
                        if distance > 0.008:
                            failures.append(
                                f"seed {seed}: {fit.model.name} off by {1000 * distance:.0f} mm "
                                f"at {np.round(truth[t][1][:3, 3], 3).tolist()}")
                        scores["rot_deg"].append(rotation_error_deg(
                            fit.model, fit.pose_world[:3, :3], truth[t][1][:3, :3]))
                        continue
                failures.append(f"seed {seed}: {fit.model.name} at "
                                f"{np.round(fit.pose_world[:3, 3], 3).tolist()} matches nothing")
            scores["detections"] += len(detection.objects)
            scores["true_detections"] += len(matched)
            scores["eligible"] += len(eligible)
            found = eligible & set(matched.values())
            scores["found"] += len(found)
            for t in sorted(eligible - found):
                failures.append(f"seed {seed}: missed {truth[t][0].name} at "
                                f"{np.round(truth[t][1][:3, 3], 3).tolist()}")
            by_fit = {id(fit): matched.get(k) for k, fit in enumerate(detection.objects)}
            for pick in detection.picks:
                scores["picks"] += 1
                t = by_fit.get(id(pick.fit))
                if t is not None and pick_on_face(truth[t][0], truth[t][1],
                                                  pick.tool_pose_world, cup_radius):
                    scores["picks_on_face"] += 1
                else:
                    failures.append(f"seed {seed}: pick on {pick.fit.model.name} is off its face")
    finally:
        if load is not None:
            load.__exit__(None, None, None)

    def pct(values, q):
        return float(np.percentile(values, q)) if values else float("nan")

    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": datetime.date.today().isoformat(),
        "seeds": args.seeds, "scenes": len(args.seeds.split(",")),
        "load": "none" if args.no_load else "sim_bridge_node at real time, cameras on",
        "recall": scores["found"] / max(scores["eligible"], 1),
        "precision": scores["true_detections"] / max(scores["detections"], 1),
        "eligible_objects": scores["eligible"], "detections": scores["detections"],
        "trans_err_mm_p50": pct(scores["trans_mm"], 50),
        "trans_err_mm_p95": pct(scores["trans_mm"], 95),
        "rot_err_deg_p50": pct(scores["rot_deg"], 50),
        "rot_err_deg_p95": pct(scores["rot_deg"], 95),
        "picks": scores["picks"],
        "pick_on_face_rate": scores["picks_on_face"] / max(scores["picks"], 1),
        "bin_center_err_mm_max": max(scores["bin_centre_mm"]),
        "bin_yaw_err_deg_max": max(scores["bin_yaw_deg"]),
        "latency_ms_p50": pct(scores["latency_ms"], 50),
        "latency_ms_p95": pct(scores["latency_ms"], 95),
        "failures": failures[:100],
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            stream.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
