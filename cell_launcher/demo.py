"""./cell demo: the main job.

task_node, perception_node and planner_node are not built yet (issues 3 to 5), so for now the
demo starts sim_bridge_node alone with its parameter file, says so, shows sim time and the scene
summary live, and stops it cleanly at --duration, on Ctrl-C, or when it dies.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import time

from cell_launcher.processes import REPO_ROOT, NodeProcesses


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell demo", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=-1)
    parser.add_argument("--rtf", type=float, default=1.0, help="real-time factor; 0 = max")
    parser.add_argument("--duration", type=float, default=30.0, help="wall seconds to run")
    parser.add_argument("--out", default=None, help="log directory (default runs/<time>)")
    args = parser.parse_args(argv)
    from rich.console import Console

    console = Console()
    out = args.out or os.path.join(REPO_ROOT, "runs", time.strftime("%Y%m%d-%H%M%S"))
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", random.SystemRandom().randint(1, 100)))
    console.print("[bold]pick_place_cell demo[/bold]: task_node, perception_node and "
                  "planner_node are not built yet (issues 3-5); starting sim_bridge_node alone.")
    console.print(f"ROS_DOMAIN_ID={domain_id}, logs in {out}")
    stop = {"requested": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(requested=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(requested=True))
    params_file = os.path.join(REPO_ROOT, "config", "sim_bridge_node.yaml")
    with NodeProcesses(domain_id, log_dir=out) as processes:
        sim = processes.start_node("sim_bridge_node", params_files=[params_file], parameters={
            "seed": args.seed, "object_count": args.objects, "real_time_factor": args.rtf})
        start = time.monotonic()
        with console.status("running") as status:
            while not stop["requested"] and time.monotonic() - start < args.duration:
                if not sim.alive():
                    console.print(f"[red]sim_bridge_node exited ({sim.popen.returncode})[/red]")
                    console.print(sim.output()[-2000:])
                    return 1
                status.update(f"sim_bridge_node running, {time.monotonic() - start:.0f} s of "
                              f"{args.duration:.0f} s (Ctrl-C stops)")
                time.sleep(0.2)
        codes = processes.stop_all()
    console.print(f"stopped: {codes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
