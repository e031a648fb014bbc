"""Rounded corners (planner_node/blending.py) on paths whose tool position is the first three
joints, so every distance can be checked by hand."""

from __future__ import annotations

import numpy as np

from planner_node.blending import round_corners


def tool_xyz(q):
    return np.asarray(q)[:3]


def polyline(*points, step=0.005):
    """The straight pieces through ``points`` sampled at ``step`` [m], and the corner indices."""
    samples, corners = [np.asarray(points[0], dtype=float)], []
    for a, b in zip(points[:-1], points[1:], strict=True):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        count = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        samples.extend(a + (b - a) * k / count for k in range(1, count + 1))
        corners.append(len(samples) - 1)
    return np.array(samples), corners[:-1]


def distance_to_segment(p, a, b):
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_a_right_angle_is_rounded_within_the_blend_distance_and_the_ends_are_kept():
    a, corner, b = np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.1]), np.array([0.2, 0.0, 0.1])
    path, corners = polyline(a, corner, b)
    rounded = round_corners(path, corners, tool_xyz, 0.02)
    assert rounded.rounded == 1 and rounded.sharp_indices == ()
    q = rounded.positions_rad
    np.testing.assert_allclose(q[0], a)
    np.testing.assert_allclose(q[-1], b)
    off = [min(distance_to_segment(p, a, corner), distance_to_segment(p, corner, b)) for p in q]
    near = np.linalg.norm(q - corner, axis=1)
    assert max(off) > 0.003  # the corner is cut ...
    assert np.all(near[np.array(off) > 1e-9] <= 0.02 + 1e-4)  # ... only within 2 cm of it
    assert np.min(near) > 0.004  # it no longer passes through the corner
    # No sample goes back: the tool travels on along the path.
    assert np.all(np.diff(q[:, 0]) >= -1e-12) and np.all(np.diff(q[:, 2]) <= 1e-12)
    assert np.max(np.linalg.norm(np.diff(q, axis=0), axis=1)) <= 0.0051


def test_a_short_piece_gives_only_part_of_itself_and_a_turn_on_the_spot_stays_sharp():
    a, corner, b = np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.1]), np.array([0.02, 0, 0.1])
    path, corners = polyline(a, corner, b, step=0.001)
    rounded = round_corners(path, corners, tool_xyz, 0.05)
    assert rounded.rounded == 1
    near = np.linalg.norm(rounded.positions_rad - corner, axis=1)
    off = np.array([min(distance_to_segment(p, a, corner), distance_to_segment(p, corner, b))
                    for p in rounded.positions_rad])
    assert np.all(near[off > 1e-9] <= 0.4 * 0.02 + 1e-4)  # 40 % of the 2 cm piece at most
    # A piece that turns the wrist on the spot (no tool travel) has nothing to give.
    turn = np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, 0.1, 0.5]])
    down = np.array([[0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 0.2, 0.0], [0.0, 0.0, 0.1, 0.0]])
    path = np.vstack([down, turn[1:], [[0.1, 0.0, 0.1, 0.5]]])
    rounded = round_corners(path, [2, 3], tool_xyz, 0.02)
    assert rounded.rounded == 0 and rounded.sharp_indices == (2, 3)
    np.testing.assert_array_equal(rounded.positions_rad, path)


def test_no_blend_leaves_every_corner_sharp():
    path, corners = polyline([0, 0, 0.3], [0, 0, 0.1], [0.2, 0, 0.1], [0.2, 0.2, 0.1])
    rounded = round_corners(path, corners, tool_xyz, 0.0)
    assert rounded.rounded == 0 and rounded.sharp_indices == tuple(corners)
    both = round_corners(path, corners, tool_xyz, 0.02)
    assert both.rounded == 2 and both.sharp_indices == ()
