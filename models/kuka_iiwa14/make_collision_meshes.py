"""Writes ``meshes/link_5_collision.obj``: link 5's mesh as a few convex pieces (V-HACD, built
into PyBullet), the geometry the URDF gives link 5 for collisions.

Why: PyBullet collides a mesh as its single convex hull. Link 5's mesh is concave where joint 6
sits, and its hull fills that hollow, so with one hull links 5 and 7 overlap for |q6| > ~111 deg
(13 mm at joint 6's 120 deg limit), though on the real arm the limit is what keeps them apart.
The planner then refused reachable descends ("collision lbr_iiwa_link_5 - lbr_iiwa_link_7").
With the pieces the two links stay 14 mm apart at the limit, and every vertex of the mesh lies
inside a piece (``test/robot_description``).

Run from the repository: ``.venv/bin/python models/kuka_iiwa14/make_collision_meshes.py``.
"""

from __future__ import annotations

import pathlib
import tempfile

import pybullet

MESHES = pathlib.Path(__file__).resolve().parent / "meshes"
RESOLUTION = 400_000  # V-HACD voxels: finer than its 100,000 default, for the joint-6 hollow


def main() -> None:
    client = pybullet.connect(pybullet.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as scratch:
            pybullet.vhacd(str(MESHES / "link_5.obj"), str(MESHES / "link_5_collision.obj"),
                           str(pathlib.Path(scratch) / "vhacd.log"), resolution=RESOLUTION,
                           physicsClientId=client)
    finally:
        pybullet.disconnect(client)
    print(f"wrote {MESHES / 'link_5_collision.obj'}")


if __name__ == "__main__":
    main()
