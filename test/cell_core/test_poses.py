"""cell_core.poses' single-rotation conversions against scipy's Rotation (the reference)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cell_core.poses import quat_from_rotation, rotvec_from_rotation, xyz_quat_from_matrix

# Random ones, and where the formulas change branch or lose precision: the identity, tiny angles,
# half turns about each axis and about a skew one, just short of a half turn.
EDGES = [np.zeros(3), [1e-9, 0, 0], [0, 2e-4, 0], [np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi],
         np.pi * np.array([1, 1, 1]) / np.sqrt(3), [0, np.pi - 1e-7, 0], [0.4, -2.9, 1.1]]


def test_quaternion_and_rotation_vector_of_one_matrix_agree_with_scipy():
    for rotation in list(Rotation.random(500, random_state=4)) + [
            Rotation.from_rotvec(v) for v in EDGES]:
        matrix = rotation.as_matrix()
        q = quat_from_rotation(matrix)
        assert q[3] >= 0.0 and np.isclose(np.linalg.norm(q), 1.0), rotation.as_rotvec()
        reference = rotation.as_quat()
        assert min(np.abs(q - reference).max(), np.abs(q + reference).max()) < 1e-12, q
        v = rotvec_from_rotation(matrix)
        expected = rotation.as_rotvec()
        assert np.linalg.norm(v) <= np.pi + 1e-12, v
        if np.linalg.norm(expected) > np.pi - 1e-6:  # a half turn: +axis and -axis are one
            assert np.allclose(Rotation.from_rotvec(v).as_matrix(), matrix, atol=1e-9), v
        else:
            assert np.abs(v - expected).max() < 1e-9, (v, expected)


def test_a_pose_gives_its_translation_and_quaternion():
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", (0.3, -1.2, 2.5)).as_matrix()
    pose[:3, 3] = (0.1, -0.2, 0.3)
    xyz, quat = xyz_quat_from_matrix(pose)
    assert np.allclose(xyz, (0.1, -0.2, 0.3))
    assert np.allclose(Rotation.from_quat(quat).as_matrix(), pose[:3, :3], atol=1e-12)
