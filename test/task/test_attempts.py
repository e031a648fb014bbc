"""The task's failed-attempt counts: an object told by where it was picked and its name."""

from __future__ import annotations

import numpy as np

from task_node.attempts import AttemptCounts


def _at(x, y, z):
    pose = np.eye(4)
    pose[:3, 3] = (x, y, z)
    return pose


def test_a_pick_a_few_millimetres_off_across_a_grid_edge_is_the_same_object():
    counts = AttemptCounts(same_object_m=0.04)
    # The shoe box of seed 1021 fell back a few mm off after each drop: 0.399 -> 0.401 crossed
    # the edge of the 2 cm cell the counts were keyed on before.
    for x in (0.399, 0.401, 0.405):
        counts.add(_at(x, -0.2, 0.12), "shoe_box")
    assert counts.failures(_at(0.402, -0.2, 0.12), "shoe_box") == 3
    assert len(counts) == 1


def test_another_object_or_one_farther_away_is_not_counted_against():
    counts = AttemptCounts(same_object_m=0.04)
    counts.add(_at(0.40, -0.20, 0.12), "shoe_box", failures=3)
    assert counts.failures(_at(0.41, -0.20, 0.12), "cube") == 0  # its neighbour
    assert counts.failures(_at(0.45, -0.20, 0.12), "shoe_box") == 0  # 5 cm away
    assert counts.failures(_at(0.40, -0.20, 0.17), "shoe_box") == 0  # one on top of it
    assert counts.failures(_at(0.41, -0.20, 0.12)) == 3  # name not known: where it is decides
    counts.add(_at(0.42, -0.20, 0.12))  # unnamed: counted on the nearest
    assert counts.failures(_at(0.42, -0.20, 0.12), "shoe_box") == 4


def test_the_nearest_of_two_counts_and_it_follows_the_object():
    counts = AttemptCounts(same_object_m=0.04)
    counts.add(_at(0.30, 0.0, 0.1), "cube")
    counts.add(_at(0.36, 0.0, 0.1), "cube", failures=2)
    assert counts.failures(_at(0.34, 0.0, 0.1), "cube") == 2  # nearer the second
    counts.add(_at(0.39, 0.0, 0.1), "cube")  # the second, moved on by 3 cm
    assert counts.failures(_at(0.42, 0.0, 0.1), "cube") == 3  # found where it is now
    counts.clear()
    assert counts.failures(_at(0.39, 0.0, 0.1), "cube") == 0 and len(counts) == 0


def test_an_object_that_failed_is_put_off_until_another_comes_out():
    counts = AttemptCounts()
    counts.add(_at(0.40, -0.20, 0.12), "shoe_box")
    assert counts.deferred(_at(0.401, -0.20, 0.12), "shoe_box")
    assert not counts.deferred(_at(0.30, -0.20, 0.12), "cube")
    counts.pile_changed()
    assert not counts.deferred(_at(0.40, -0.20, 0.12), "shoe_box")
    assert counts.failures(_at(0.40, -0.20, 0.12), "shoe_box") == 1  # the count stays


def test_a_push_forgets_the_failures_of_the_objects_along_it_only():
    counts = AttemptCounts()
    counts.add(_at(0.40, -0.30, 0.05), "soap_bar", failures=3)  # on the push's line
    counts.add(_at(0.52, -0.38, 0.05), "cube", failures=3)  # 8 cm beyond its end
    counts.add(_at(0.602, -0.30, 0.05), "jar", failures=3)  # 10.2 cm beyond its end
    forgotten = counts.clear_near((0.30, -0.30), (0.50, -0.30), within_m=0.10)
    assert forgotten == 2 and len(counts) == 1
    assert counts.failures(_at(0.40, -0.30, 0.05), "soap_bar") == 0
    assert counts.failures(_at(0.52, -0.38, 0.05), "cube") == 0
    assert counts.failures(_at(0.602, -0.30, 0.05), "jar") == 3  # not moved: still left out
    assert counts.clear_near((0.30, -0.30), (0.30, -0.30), within_m=0.10) == 0  # a point


def test_the_pick_that_found_no_seal_is_known_again_only_unchanged():
    """Within 4 mm and 2 deg of the pick that found no seal on the object: the same pick;
    moved more, turned more, another object, or a failure that was not a seal's: not."""
    from scipy.spatial.transform import Rotation

    counts = AttemptCounts()
    failed = _at(0.509, -0.487, 0.066)
    failed[:3, :3] = np.diag([1.0, -1.0, -1.0])
    counts.add(failed, "soap_bar", unsealed=True)

    def offered(dx=0.0, turn_deg=0.0):
        pose = failed.copy()
        pose[0, 3] += dx
        pose[:3, :3] = Rotation.from_euler("x", turn_deg, degrees=True).as_matrix() @ \
            failed[:3, :3]
        return pose

    assert counts.repeats_unsealed(offered(0.003), "soap_bar")
    assert counts.repeats_unsealed(offered(turn_deg=1.5), "soap_bar")
    assert not counts.repeats_unsealed(offered(0.006), "soap_bar")
    assert not counts.repeats_unsealed(offered(turn_deg=3.0), "soap_bar")
    assert not counts.repeats_unsealed(failed, "cube")
    assert counts.failures(offered(0.003), "soap_bar") == 1
    counts.add(offered(0.001), "soap_bar")  # then refused, say: not a seal's failure
    assert counts.failures(failed, "soap_bar") == 2
    assert not counts.repeats_unsealed(failed, "soap_bar")
