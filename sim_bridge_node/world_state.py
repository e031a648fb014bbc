"""The simulated world kept across a restart of sim_bridge_node, as a real cell keeps it.

A real robot driver that crashes and is started again finds the arm where it stopped and the
objects where they lie. A simulator started again would build its scene from the seed: the
objects already transferred back in the source bin, the arm at home. With ``state_file`` set,
the sim bridge writes the world (object poses, joint positions, sim time) there every
``state_period_s`` of sim time, atomically, and a sim bridge that starts and finds a state of
the same scene (seed and object models) resumes from it:

- the objects are put where they were, at rest;
- the arm holds the saved joint positions, with no trajectory (the one in flight is gone,
  as it would be on a real controller);
- the suction is off: a restarted driver has not commanded it, so an object held at the crash
  falls from where it was (the task node re-senses; the evaluation counts where it lands);
- sim time goes on from the saved time plus one period, so it never runs backwards for the
  nodes on ``/clock`` (the crash came less than a period after the last save).

No rclpy, no pybullet: the bridge captures and applies the state.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass

from cell_core.errors import CellError

FORMAT = "pick_place_cell.sim_world_state/1"


class WorldStateError(CellError):
    pass


@dataclass(frozen=True)
class WorldState:
    seed: int
    models: tuple[str, ...]  # the scene's object models, in object order
    time_s: float  # sim time of the save
    joint_positions_rad: tuple[float, ...]
    object_poses: tuple[tuple[tuple[float, float, float], tuple[float, float, float, float]],
                        ...]  # per object: position [m], orientation (x, y, z, w), world

    def matches(self, seed: int, models: tuple[str, ...]) -> bool:
        return self.seed == seed and tuple(self.models) == tuple(models)


def save_state(path: str, state: WorldState) -> None:
    """Write ``state`` to ``path`` atomically (a crash mid-write leaves the last one)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=".sim_state_", dir=directory)
    try:
        with os.fdopen(handle, "w") as stream:
            json.dump({"format": FORMAT, **asdict(state)}, stream)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def load_state(path: str) -> WorldState | None:
    """The state saved at ``path``; None when there is none. Raises WorldStateError naming the
    file and what is wrong when it cannot be a saved world."""
    try:
        with open(path) as stream:
            data = json.load(stream)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as error:
        raise WorldStateError(f"{path}: not a saved world ({error})") from error
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else None
        raise WorldStateError(f"{path}: format {found!r} is not {FORMAT!r}")
    try:
        state = WorldState(
            seed=int(data["seed"]), models=tuple(str(m) for m in data["models"]),
            time_s=float(data["time_s"]),
            joint_positions_rad=tuple(float(q) for q in data["joint_positions_rad"]),
            object_poses=tuple((tuple(float(v) for v in p), tuple(float(v) for v in q))
                               for p, q in data["object_poses"]))
    except (KeyError, TypeError, ValueError) as error:
        raise WorldStateError(f"{path}: missing or malformed field ({error!r})") from error
    numbers = [state.time_s, *state.joint_positions_rad,
               *(v for p, q in state.object_poses for v in (*p, *q))]
    if not all(math.isfinite(v) for v in numbers):
        raise WorldStateError(f"{path}: a value is not finite")
    if len(state.object_poses) != len(state.models) or any(
            len(p) != 3 or len(q) != 4 for p, q in state.object_poses):
        raise WorldStateError(f"{path}: {len(state.object_poses)} poses for "
                              f"{len(state.models)} objects, or a pose of the wrong size")
    return state
