"""The soak bench's own arithmetic, without a graph: memory of a process tree read from a
/proc laid out by hand, growth, and the figures against issue 6's targets."""

from __future__ import annotations

import os

import pytest

from benchmarks.bench_soak import (
    PAGE_KB,
    BenchError,
    lost_during,
    memory_growth,
    process_tree_peak_rss_kb,
    process_tree_rss_kb,
    soak_figures,
)


def _proc(tmp_path, pid: int, ppid: int, pages: int, comm: str = "python3",
          peak_kb: int = 0) -> None:
    folder = tmp_path / str(pid)
    folder.mkdir()
    (folder / "stat").write_text(f"{pid} ({comm}) S {ppid} {pid} {pid} 0 -1 4194560\n")
    (folder / "statm").write_text(f"{pages * 3} {pages} 100 1 0 50 0\n")
    (folder / "status").write_text(f"Name:\t{comm}\nVmPeak:\t{3 * peak_kb} kB\n"
                                   f"VmHWM:\t{peak_kb} kB\nVmRSS:\t{pages * PAGE_KB} kB\n")


def test_a_process_tree_counts_its_children_and_nothing_else(tmp_path):
    _proc(tmp_path, 100, 1, 1000, "sim_bridge (node)")  # spaces and parentheses in comm
    _proc(tmp_path, 101, 100, 200)  # its render worker
    _proc(tmp_path, 102, 101, 30)  # and one below that
    _proc(tmp_path, 200, 1, 5000)  # another node
    (tmp_path / "self").mkdir()  # not a pid
    assert process_tree_rss_kb(100, str(tmp_path)) == 1230 * PAGE_KB
    assert process_tree_rss_kb(200, str(tmp_path)) == 5000 * PAGE_KB
    os.remove(tmp_path / "102" / "statm")  # ended while read
    assert process_tree_rss_kb(100, str(tmp_path)) == 1200 * PAGE_KB


def test_the_peak_of_a_process_tree_is_the_sum_of_its_processes_high_water_marks(tmp_path):
    _proc(tmp_path, 100, 1, 1000, "sim_bridge (node)", peak_kb=9000)
    _proc(tmp_path, 101, 100, 200, peak_kb=1500)
    _proc(tmp_path, 200, 1, 5000, peak_kb=70000)
    assert process_tree_peak_rss_kb(100, str(tmp_path)) == 10500
    assert process_tree_peak_rss_kb(200, str(tmp_path)) == 70000
    (tmp_path / "101" / "status").write_text("Name:\tworker\n")  # a kernel thread: no VmHWM
    assert process_tree_peak_rss_kb(100, str(tmp_path)) == 9000
    os.remove(tmp_path / "100" / "status")  # ended while read
    assert process_tree_peak_rss_kb(100, str(tmp_path)) == 0


def test_growth_and_targets():
    assert memory_growth({"a": 100, "b": 200}, {"a": 105, "b": 260}) == pytest.approx(
        {"a": 0.05, "b": 0.30})
    with pytest.raises(BenchError, match="one end only"):
        memory_growth({"a": 100}, {"b": 100})
    run = {"seed": 1, "objects_total": 12, "objects_transferred": 12, "objects_lost": 0,
           "attempts": 100, "failed_attempts": 1, "stop_reason": "source bin empty"}
    good = soak_figures([run] * 10, {"a": 100}, {"a": 109}, [],
                        baseline_peak_kb={"a": 120}, final_peak_kb={"a": 125})
    assert good["success_rate"] == pytest.approx(0.99) and all(good["targets"].values())
    assert good["descends_refused"] == 0 and good["success_rate_of_descends"] == \
        pytest.approx(0.99)
    refused = dict(run, attempts=10, failed_attempts=3,
                   picks=[{"result": "transferred"}] * 7 + [{"result": "plan_failed"},
                                                              {"result": "not_run"},
                                                              {"result": "no_seal"}])
    figures = soak_figures([refused], {"a": 100}, {"a": 100}, [])
    assert figures["success_rate"] == pytest.approx(0.7)  # the target's figure counts all
    assert figures["descends_refused"] == 2  # by the planner, and not run by the driver
    assert figures["success_rate_of_descends"] == pytest.approx(7 / 8)
    assert figures["descends_planned_by_retry"] == {}
    bad = soak_figures([run, dict(run, failed_attempts=5, stop_reason="failed: no lift")],
                       {"a": 100}, {"a": 111}, ["planner_node"])
    assert bad["unrecovered_faults"] == 2 and not any(bad["targets"].values())
    # The peaks judged beside the samples, each against the same limit.
    samples_high = soak_figures([run] * 10, {"a": 100}, {"a": 114}, [],
                                baseline_peak_kb={"a": 130}, final_peak_kb={"a": 133})
    assert samples_high["rss_peak_growth"] == pytest.approx({"a": 3 / 130})
    assert samples_high["targets"]["rss_peak_growth"]
    assert not samples_high["targets"]["rss_growth"]
    leaking = soak_figures([run] * 10, {"a": 100}, {"a": 105}, [],
                           baseline_peak_kb={"a": 100}, final_peak_kb={"a": 120})
    assert leaking["targets"]["rss_growth"] and not leaking["targets"]["rss_peak_growth"]
    unmeasured = soak_figures([run] * 10, {"a": 100}, {"a": 109}, [])
    assert unmeasured["rss_peak_growth"] == {} and not unmeasured["targets"]["rss_peak_growth"]


def test_descends_a_retry_planned_are_counted_by_retry_and_by_how_they_ended():
    from benchmarks.bench_soak import descend_retries

    picks = [{"result": "transferred", "descend_retry": ""},
             {"result": "transferred", "descend_retry": "other posture"},
             {"result": "no_seal", "descend_retry": "other posture"},
             {"result": "transferred", "descend_retry": "reach relief"},
             {"result": "plan_failed"}, {"result": None, "descend_retry": "reach relief 13 deg"}]
    assert descend_retries([{"picks": picks}, {"picks": picks[1:2]}]) == {
        "reach relief 13 deg": {"unfinished": 1},
        "other posture": {"transferred": 2, "no_seal": 1},
        "reach relief": {"transferred": 1}}


def test_pick_outcomes_count_results_and_the_reasons_of_failures():
    from benchmarks.bench_soak import pick_outcomes

    picks = [{"result": "transferred", "note": ""}, {"result": "transferred"},
             {"result": "plan_failed", "note": "descend: Cartesian path achieved 64 %"},
             {"result": "plan_failed", "note": "descend: no IK"},
             {"result": "plan_failed", "note": "descend: Cartesian path achieved 6.3 % of the "
              "line: waypoint 1: collision iiwa_suction_cup - source_bin (-2.5 mm)"},
             {"result": "no_seal", "note": ""}, {"result": None}]
    outcomes = pick_outcomes([{"picks": picks}, {"picks": picks[:1]}])
    assert outcomes["by_result"] == {"transferred": 3, "plan_failed": 3, "no_seal": 1,
                                     "unfinished": 1}
    assert outcomes["failure_reasons"] == {"plan_failed: descend": 3, "no_seal": 1,
                                           "unfinished": 1}
    assert outcomes["failure_details"] == {
        "plan_failed: Cartesian path achieved # %": 1, "plan_failed: no IK": 1,
        "plan_failed: collision iiwa_suction_cup - source_bin (# mm)": 1, "no_seal": 1,
        "unfinished": 1}


def test_the_transfer_start_lags_are_summarized_over_every_run():
    from benchmarks.bench_soak import lag_summary

    runs = [{"start_lags_s": [0.01 * i for i in range(1, 11)]}, {"start_lags_s": [0.5]}, {}]
    summary = lag_summary(runs)
    assert summary["transfers"] == 11
    assert summary["median"] == pytest.approx(0.06) and summary["max"] == pytest.approx(0.5)
    assert summary["p95"] == pytest.approx(0.5)  # 10.45th of 11: the largest
    assert lag_summary([{}]) == {}  # nothing said: nothing made up


def test_objects_lost_are_counted_by_the_motion_that_was_running():
    """Each time an object leaves the bins counts, by the motion then (an event on a motion's
    end counts for it), "standing" between moves; coming back and going again counts twice."""
    runs = [{"motion": [[10.0, 11.0, "lift"], [11.0, 12.5, "transfer"]],
             "object_events": [[10.4, "object_3 cube", "in_source_bin", "lost"],
                               [10.9, "object_2 jar", "in_source_bin", "held"],
                               [11.0, "object_5 can", "in_source_bin", "lost"],
                               [12.0, "object_5 can", "lost", "in_target_bin"],
                               [13.0, "object_5 can", "in_target_bin", "lost"]]},
            {"motion": [[1.0, 2.0, "lift"]],
             "object_events": [[1.5, "object_1 tea_box", "held", "lost"]]}]
    assert lost_during(runs) == {"lift": 3, "standing": 1}
    assert lost_during([{"object_events": []}]) == {}
