"""cell_core.stall_watchdog: a loop that stops turning ends its process (status 1, with the
tracebacks of where it stood), even blocked in a C call that holds the GIL; one that turns, or
announces a long step, is left alone. Each case runs in its own interpreter: the watchdog ends
the process it is in."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from cell_core.stall_watchdog import StallWatchdog, WatchdogInUse
from cell_launcher.processes import REPO_ROOT


def _run(body: str, timeout_s: float = 30.0) -> tuple[subprocess.CompletedProcess, float]:
    code = "from cell_core.stall_watchdog import StallWatchdog\n" + textwrap.dedent(body)
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True,
                            text=True, timeout=timeout_s)
    return result, time.monotonic() - started


def test_a_loop_blocked_in_a_c_call_holding_the_gil_ends_the_process_with_its_traceback():
    # libc's sleep through ctypes.PyDLL keeps the GIL: no Python thread could run meanwhile
    result, took_s = _run("""
        import ctypes
        def blocked_in_the_middleware():
            ctypes.PyDLL(None).sleep(20)
        with StallWatchdog(0.8, "the test loop") as watchdog:
            for _ in range(5):
                watchdog.feed()
            blocked_in_the_middleware()
        print("returned")
    """)
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr)
    assert "returned" not in result.stdout
    assert "the test loop not progressing for 0.8 s" in result.stderr
    assert "Timeout" in result.stderr and "blocked_in_the_middleware" in result.stderr, \
        result.stderr
    assert took_s < 10.0, took_s  # not the 20 s of the call


def test_a_loop_that_turns_or_announces_its_long_step_is_left_alone():
    result, took_s = _run("""
        import time
        with StallWatchdog(0.4, "the test loop") as watchdog:
            end = time.monotonic() + 1.6  # four limits, fed every 50 ms
            while time.monotonic() < end:
                watchdog.feed()
                time.sleep(0.05)
            watchdog.feed(1.5)  # a long step (a scene reset) announced
            time.sleep(0.9)
            watchdog.feed()
            time.sleep(0.1)
        watchdog.feed()  # stopped: a late feed arms nothing
        time.sleep(0.8)  # no limit any more
        print("finished")
    """)
    assert result.returncode == 0, (result.returncode, result.stderr)
    assert "finished" in result.stdout


def test_after_a_long_step_the_usual_limit_holds_again():
    result, _ = _run("""
        import time
        with StallWatchdog(0.4, "the test loop") as watchdog:
            watchdog.feed(3.0)
            time.sleep(0.1)
            watchdog.feed()  # the long step is over
            time.sleep(2.5)
        print("finished")
    """)
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr)
    assert "finished" not in result.stdout


def test_one_watchdog_per_process_and_a_limit_above_zero():
    with pytest.raises(ValueError, match="stall limit must be > 0 s, got 0.0 \\(the loop\\)"):
        StallWatchdog(0.0, "the loop")
    with StallWatchdog(60.0, "the first loop"):
        with pytest.raises(WatchdogInUse, match="the stall watchdog of the first loop"):
            StallWatchdog(60.0, "the second loop").start()
    with StallWatchdog(60.0, "the second loop"):  # free again once the first stopped
        pass
