"""A bench ended by SIGTERM (a CI timeout, ``timeout``) stops the nodes it started.

Before cell_launcher.processes.interrupt_on_termination, SIGTERM ended the bench at once, past
its ``with NodeProcesses``: all four nodes kept running. Started in the background by a
non-interactive shell, the bench also ignored SIGINT."""

from __future__ import annotations

import os
import signal
import subprocess
import time

from process_scan import cell_processes, node_processes, reap

from cell_launcher.processes import REPO_ROOT

UP_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 20.0


def test_sigterm_to_a_bench_stops_every_node_it_started(domain_id, tmp_path):
    environment = {**os.environ, "ROS_DOMAIN_ID": str(domain_id),
                   "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    bench = subprocess.Popen(
        [os.path.join(REPO_ROOT, "cell"), "bench", "soak", "--picks", "1",
         "--baseline-picks", "0", "--out", str(tmp_path / "soak")],
        cwd=REPO_ROOT, env=environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        start_new_session=True)
    try:
        deadline = time.monotonic() + UP_TIMEOUT_S
        while len(node_processes(domain_id)) < 4:
            assert bench.poll() is None, bench.stdout.read().decode(errors="replace")[-3000:]
            assert time.monotonic() < deadline, "the bench's four nodes did not start"
            time.sleep(0.1)
        time.sleep(2.0)  # past the nodes' imports: the bench is waiting on them
        bench.send_signal(signal.SIGTERM)
        bench.wait(timeout=STOP_TIMEOUT_S)
        assert cell_processes(domain_id) == [], "a node of the bench was left running"
    finally:
        reap(bench, domain_id)
