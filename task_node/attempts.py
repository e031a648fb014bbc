"""Failed pick attempts per object, for the task's limit on them. No rclpy here.

The task sees objects anew in each look, with no identity from one look to the next; an object
is told by where its pick point was and what perception took it for. A pick within
``SAME_OBJECT_M`` of one that failed, on an object of the same name (or either unnamed), counts
against the same object.

Keyed before on the 2 cm grid cell of the pick point, a shoe box pinned in the pile (dropped
by overload in its lift, 51-167 N against the cup's 40 N, held 1 cm off its centre of mass)
fell back a few millimetres off each time, often across a cell's edge, and was tried 15 times
in a row in a 12-object scene (seed 1021 at rtf 0): the limit of 3 never applied. Told by
distance, it is left after its third failure (until a stir clears the counts).

An object that failed is also put off until another object has come out of the bin (lifted
and still held: ``deferred``):
the next pick goes to another object where a look offers one, and the pile around the first
changes before it is tried again (the shoe box above came out once the objects leaning on it
were gone). Where a look offers only objects put off, they are tried: putting off reorders,
only the limit leaves an object in the bin, until a stir pushes near it (``clear_near``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SAME_OBJECT_M = 0.04  # picks this close (3D) on objects of one name count as one object [m]
# A pick this close to the one that last found no seal on the object, its approach axis this
# close to that one's, is the same pick: the task asks for it as it did then (with the same
# retries), nothing it touches is different, and the cup finds no seal again (a soap bar by a
# wall, 75-81 % of the lip on it, three times in seed 1048 of the 600-pick soak at 58f14db)
# [m, deg].
SAME_PICK_M = 0.004
SAME_PICK_DEG = 2.0


@dataclass
class _Entry:
    xyz_world: np.ndarray
    name: str | None
    failures: int
    deferred: bool = False
    unsealed_world: np.ndarray | None = None  # (4, 4) the pick that last found no seal


class AttemptCounts:
    """Failures per object, the object told by its pick point and name (see the module)."""

    def __init__(self, same_object_m: float = SAME_OBJECT_M):
        self.same_object_m = same_object_m
        self._entries: list[_Entry] = []

    def _find(self, pose_world: np.ndarray, name: str | None) -> _Entry | None:
        xyz = np.asarray(pose_world, dtype=float)[:3, 3]
        best, best_m = None, self.same_object_m
        for entry in self._entries:
            if name is not None and entry.name is not None and name != entry.name:
                continue
            distance_m = float(np.linalg.norm(entry.xyz_world - xyz))
            if distance_m <= best_m:
                best, best_m = entry, distance_m
        return best

    def failures(self, pose_world: np.ndarray, name: str | None = None) -> int:
        """Failed attempts at the object picked at ``pose_world`` (a (4, 4) pose)."""
        entry = self._find(pose_world, name)
        return 0 if entry is None else entry.failures

    def add(self, pose_world: np.ndarray, name: str | None = None, failures: int = 1,
            unsealed: bool = False) -> int:
        """One more failure (or ``failures``) at that object; it is then known where it was
        last picked (``pose_world``, (4, 4), its z the approach into the face), and whether
        the cup found no seal there (``unsealed``). Returns its count."""
        entry = self._find(pose_world, name)
        xyz = np.asarray(pose_world, dtype=float)[:3, 3].copy()
        if entry is None:
            entry = _Entry(xyz, name, 0)
            self._entries.append(entry)
        entry.xyz_world, entry.failures = xyz, entry.failures + failures
        entry.deferred = True
        entry.unsealed_world = np.asarray(pose_world, dtype=float).copy() if unsealed else None
        if entry.name is None:
            entry.name = name
        return entry.failures

    def repeats_unsealed(self, pose_world: np.ndarray, name: str | None = None,
                         same_m: float = SAME_PICK_M, same_deg: float = SAME_PICK_DEG) -> bool:
        """Whether the pick at ``pose_world`` ((4, 4)) is the one that last found no seal on
        that object: within ``same_m`` of it, its approach axis within ``same_deg``."""
        entry = self._find(pose_world, name)
        if entry is None or entry.unsealed_world is None:
            return False
        pose = np.asarray(pose_world, dtype=float)
        apart_m = float(np.linalg.norm(pose[:3, 3] - entry.unsealed_world[:3, 3]))
        cos_apart = float(np.clip(pose[:3, 2] @ entry.unsealed_world[:3, 2], -1.0, 1.0))
        return apart_m <= same_m and np.degrees(np.arccos(cos_apart)) <= same_deg

    def deferred(self, pose_world: np.ndarray, name: str | None = None) -> bool:
        """Whether the object picked at ``pose_world`` failed since an object last came out."""
        entry = self._find(pose_world, name)
        return entry is not None and entry.deferred

    def pile_changed(self) -> None:
        """An object came out of the bin: nothing is put off any more."""
        for entry in self._entries:
            entry.deferred = False

    def clear(self) -> None:
        self._entries.clear()

    def clear_near(self, start_xy, end_xy, within_m: float) -> int:
        """Forget the objects last picked within ``within_m`` (horizontally) of the segment
        from ``start_xy`` to ``end_xy`` [m, world], the line a push swept: they were moved.
        The others keep their counts. Returns how many were forgotten."""
        start, end = np.asarray(start_xy, dtype=float)[:2], np.asarray(end_xy, dtype=float)[:2]
        segment = end - start
        length_sq = float(segment @ segment)
        kept = []
        for entry in self._entries:
            xy = entry.xyz_world[:2]
            t = 0.0 if length_sq == 0.0 else float(np.clip((xy - start) @ segment / length_sq,
                                                           0.0, 1.0))
            if np.linalg.norm(start + t * segment - xy) > within_m:
                kept.append(entry)
        forgotten = len(self._entries) - len(kept)
        self._entries = kept
        return forgotten

    def __len__(self) -> int:
        return len(self._entries)
