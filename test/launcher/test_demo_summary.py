"""The report's figures from a task report, without a graph."""

from __future__ import annotations

import pytest

from cell_launcher.demo import overlapped_fraction


def test_the_overlapped_fraction_is_the_share_of_sensing_and_planning_with_the_arm_moving():
    report = {"motion": [(0.0, 2.0, "transfer"), (3.0, 4.0, "place")],
              # 1.0-2.5 sensing and 1.5-2.2 planning: 1.5 s at work, 1.0 of it moving;
              # 2.8-3.2: 0.4 s, 0.2 moving; 5-6 with the arm still.
              "sensing": [(1.0, 2.5), (5.0, 6.0)], "planning": [(1.5, 2.2), (2.8, 3.2)]}
    assert overlapped_fraction(report) == pytest.approx(1.2 / 2.9)
    sequential = {"motion": [(1.0, 2.0, "descend")], "sensing": [(0.0, 0.5)],
                  "planning": [(0.5, 1.0), (2.0, 2.4)]}
    assert overlapped_fraction(sequential) == 0.0
    assert overlapped_fraction({"motion": [], "sensing": [], "planning": []}) is None
