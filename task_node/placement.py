"""Where in the target bin the next object goes. No rclpy here.

The target camera's height grid (cell_core.height_grid), read a cycle late, plus the objects let go
since that look, is the pile. A held object's footprint (the box it fills in tool axes, seen from
above: a rectangle turned as the tool is over the slot it arrives at) is tried at every position,
on a 1 cm lattice, where it lies wholly inside the bin's walls with a margin and within ``reach_m``
of a slot (the planner's precomputed configurations over the target bin, from which the lowering
runs straight, diagonally if need be). The spot kept is the lowest support, then one that leaves
room on the floor for the largest object still in the source bin (``keep_free_m``: a tea box set
down across the bin left no floor for the shoe box, which went onto it askew), then the flattest
(least difference between the highest and the mean top under the footprint), then the least turn of
the cup (it turns on the way down to line the footprint up with the bin's length or width where
that gives a lower or flatter support: a large box held askew fits only lined up), then the one
whose footprint reaches least far from the bin's -x wall, then from its -y wall (bottom-left fill,
as packing heuristics do: objects set down in the middle or in every corner first cut the floor
into pieces too small for the large ones that come later), then the nearest its slot. Inside the
walls, an object that lands tilted or slides stays in the bin; on the lowest support the pile fills
from the floor up instead of growing a heap that spills. Before all of these, a spot where the
object's top stays under the rim (``BELOW_RIM_TOLERANCE_M``) beats every spot where it would stand
above it, and of those the lowest top (``TOP_ROUND_M``) comes first: under the rim the walls and
the neighbours hold an object in, above it objects rolled off the pile, and the transfers, which
keep the held object's bottom just above the rim, swept them out (in the c03cbea bench 45 % of the
objects went onto supports above the rim; a jar set on a level top 0.31 m up, a shoe box on its
end, was swept off by the next transfer). Then: a spot where the object would not rest level (it
would be carried by a few cells on one side, a can under the corner of a shoe box) is taken only
where no other is left (``_tilts``): a shoe box set on a can lay askew, and the jar set on it next
rolled off the pile. A spot carried by what was not seen (cells the camera did not see, objects let
go since the look, whose tops are as they were held) is not known to be level, and counts as one
that tilts: a cereal box let go on its end had fallen over, and the jar set on its predicted top
fell out of the bin. Then: an object set on the pile (not the floor) that will stand above the rim
goes no nearer a wall than ``high_wall_margin_m`` where any spot allows it (a can and a jar let go
on a pile above the rim against the -x wall, where the fill starts, rolled off over it). On the
floor the walls hold it: a tall box stood upright goes against them, not into the middle, where it
cut the floor into pieces too small for a shoe box; and an object that will stand above the rim is
lined up with the bin's length or width (within ``ASKEW_DEG``) before the cup's turn is spared: a
cereal box let go on its end 35 deg askew stood clear of the walls, and the shoe box after it found
no floor wide enough, went onto its top and fell out of the bin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.height_grid import HeightGrid

LATTICE_M = 0.01  # spacing of the positions tried [m]
SUPPORT_ROUND_M = 0.01  # supports this close count as equally low [m]
FILL_ROUND_M = 0.02  # footprint edges this close count as equally far along the fill [m]
ON_PILE_M = 0.02  # a support this far above the lowest cell is on the pile, not the floor [m]
TILT_TOLERANCE_M = 0.015  # cells this close to the highest under a footprint carry it [m]
MIN_CARRIED_SHARE = 0.3  # ... and an object carried by fewer of its cells than this tilts
BELOW_RIM_TOLERANCE_M = 0.02  # a top this far above the rim still counts as under it [m]
TOP_ROUND_M = 0.03  # tops above the rim this close count as equally high [m]
ASTRIDE = 0.9  # a cell whose centre is within this share of its half width of an axis is on both
ASKEW_DEG = 5.0  # a footprint turned less than this from the bin's axes counts as lined up


@dataclass(frozen=True)
class LetGo:
    """An object let go in the target bin that the target camera has not seen yet: its footprint
    where it was let go, its top as it was held (on the support chosen for it)."""
    index: int  # the pick's index
    xy_world: np.ndarray  # where the tool let go [m]
    x_axis_world: np.ndarray  # the footprint's x axis (the tool's), world xy
    footprint_m: tuple[float, float]  # its extents along that axis and across it [m]
    top_z_m: float  # [m]


@dataclass(frozen=True)
class PlaceChoice:
    slot: str  # the named configuration over the target bin the lowering starts from
    xy_world: np.ndarray  # the tool's position when the object is let go [m]
    support_z_m: float | None  # highest top under the footprint [m]; None: not known
    turn_rad: float = 0.0  # the cup's turn about its axis on the way down, from the slot's
    x_axis_world: np.ndarray | None = None  # the footprint's x axis (the tool's) when let go


def choose_place(heights: HeightGrid, let_go: list[LetGo], slots_world: dict[str, np.ndarray],
                 footprint_m: tuple[float, float], inner_size_m: tuple[float, float],
                 wall_margin_m: float, reach_m: float, unseen_z_m: float,
                 height_m: float = 0.0, high_wall_margin_m: float = 0.0,
                 footprint_yaw_rad: float = 0.0,
                 keep_free_m: tuple[float, float] | None = None) -> PlaceChoice | None:
    """The best spot for a footprint of ``footprint_m`` (its extents along its own axes, the
    first ``footprint_yaw_rad`` from the tool's x about the tool's z: the held object's own
    outline, not its bounding box in tool axes, which for a box held askew is far larger) in the
    bin of ``heights`` (its measured centre and yaw; ``inner_size_m`` its inner length and
    width). ``slots_world``: slot name -> the tool's pose there (4x4, world). Cells the camera
    did not see count as ``unseen_z_m`` (the rim: nothing known). An object ``height_m`` tall
    set on the pile whose top would stand above ``unseen_z_m`` avoids spots nearer a wall than
    ``high_wall_margin_m``. ``keep_free_m``: the footprint of an object still to come (the
    largest left in the source bin); of spots on equally low supports, those that leave it
    room on the floor come first. None when the footprint fits nowhere (larger than the bin
    less its margins)."""
    to_bin, centre = _bin_frame(heights)
    cells = _cell_centres_bin(heights)
    tops, unknown = _tops_with(heights, cells, let_go, to_bin, centre, unseen_z_m)
    cell_tops, unknown = tops.ravel(), unknown.ravel()
    floor_z = float(np.min(cell_tops))  # the lowest seen: the floor, or the pile's lowest
    half_l, half_w = inner_size_m[0] / 2 - wall_margin_m, inner_size_m[1] / 2 - wall_margin_m
    # The floor left free for the object still to come: cells on the floor, wholly inside the
    # walls' margins. Where it no longer fits there, it is not kept free.
    keep_m, free_floor = None, None
    if keep_free_m is not None:
        free_floor = (cell_tops <= floor_z + ON_PILE_M) & (
            np.abs(cells[:, 0]) <= half_l - heights.cell_m / 2 + 1e-9) & (
            np.abs(cells[:, 1]) <= half_w - heights.cell_m / 2 + 1e-9)
        if _fits(free_floor[None, :], heights.top_z_m.shape, keep_free_m, heights.cell_m)[0]:
            keep_m = keep_free_m
    best, best_key = None, None
    for name, tool_world, turn in _turned_slots(slots_world, to_bin, footprint_yaw_rad):
        slot_bin = to_bin @ (tool_world[:2, 3] - centre)
        axis_x = to_bin @ footprint_axis_world(tool_world, footprint_yaw_rad + turn)
        axis_y = np.array([-axis_x[1], axis_x[0]])
        hx, hy = footprint_m[0] / 2, footprint_m[1] / 2
        reach_x = hx * abs(axis_x[0]) + hy * abs(axis_y[0])  # the footprint's half extents
        reach_y = hx * abs(axis_x[1]) + hy * abs(axis_y[1])  # along the bin's axes
        if reach_x > half_l or reach_y > half_w:
            continue
        xs = np.arange(-half_l + reach_x, half_l - reach_x + 1e-9, LATTICE_M)
        ys = np.arange(-half_w + reach_y, half_w - reach_y + 1e-9, LATTICE_M)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        spots = np.stack([gx.ravel(), gy.ravel()], axis=1)
        spots = spots[np.linalg.norm(spots - slot_bin, axis=1) <= reach_m]
        if not len(spots):
            continue
        offsets = cells[None, :, :] - spots[:, None, :]
        under = _under(offsets, axis_x, axis_y, (hx, hy), heights.cell_m)
        highest = np.where(under, cell_tops[None, :], -np.inf).max(axis=1)
        mean = (np.where(under, cell_tops[None, :], 0.0).sum(axis=1)
                / np.maximum(under.sum(axis=1), 1))
        tilts = _tilts(under, cell_tops, highest, offsets @ axis_x, offsets @ axis_y,
                       heights.cell_m / 2)
        # Carried by what was not seen (an object let go since the look, its top as it was
        # held; a cell the camera did not see): whether it is level is not known. A cereal
        # box let go standing on its end, taken for a level top 0.525 m up, had fallen over;
        # the jar set on it fell out of the bin.
        tilts |= np.any(under & unknown[None, :] & (
            cell_tops[None, :] >= highest[:, None] - TILT_TOLERANCE_M), axis=1)
        # Bottom-left fill: from the -x wall, then the -y wall, so the floor left free stays
        # in one piece for the large objects that come later.
        # A turn of the cup (it costs time) only for a lower or flatter support.
        to_wall = np.minimum(inner_size_m[0] / 2 - (np.abs(spots[:, 0]) + reach_x),
                             inner_size_m[1] / 2 - (np.abs(spots[:, 1]) + reach_y))
        spills = (highest > floor_z + ON_PILE_M) & (highest + height_m > unseen_z_m) & (
            to_wall < high_wall_margin_m - 1e-9)
        # Held in by the walls and its neighbours: a spot where the object's top stays under
        # the rim comes first; above it, the lowest top, ahead of a level support (a jar set
        # on a level top 0.31 m up, a shoe box on its end, was swept off by the next transfer,
        # which clears the rim and no more).
        above_rim = highest + height_m > unseen_z_m + BELOW_RIM_TOLERANCE_M
        top_above = np.where(above_rim, np.round((highest + height_m) / TOP_ROUND_M), 0.0)
        # Standing above the rim, lined up with the bin before the cup's turn is spared: a
        # cereal box let go on its end 35 deg askew (no turn: the supports were alike) stood
        # clear of the walls and cut the floor in two; the shoe box after it found no floor
        # wide enough, went onto the cereal box's top and fell out of the bin.
        askew = np.where(above_rim, np.floor(np.degrees(_askew_rad(axis_x)) / ASKEW_DEG), 0.0)
        # Room kept on the floor for the largest object still to come: a tea box set down
        # across the middle of the bin left no floor wide enough for the shoe box, which went
        # onto it askew, and the next objects onto the shoe box, a pile high above the rim.
        crowds = np.zeros(len(spots), dtype=bool) if keep_m is None else ~_fits(
            free_floor[None, :] & ~under, heights.top_z_m.shape, keep_m, heights.cell_m)
        keys = np.stack([above_rim.astype(float), top_above, tilts.astype(float),
                         spills.astype(float),
                         np.round(highest / SUPPORT_ROUND_M),
                         crowds.astype(float),
                         np.round((highest - mean) / SUPPORT_ROUND_M),
                         askew,
                         np.full(len(spots), round(abs(turn), 3)),
                         np.round((spots[:, 0] - reach_x + half_l) / FILL_ROUND_M),
                         np.round((spots[:, 1] - reach_y + half_w) / FILL_ROUND_M),
                         np.linalg.norm(spots - slot_bin, axis=1)], axis=1)
        i = int(np.lexsort(keys.T[::-1])[0])
        key = tuple(keys[i])
        if best_key is None or key < best_key:
            best_key = key
            best = PlaceChoice(name, centre + to_bin.T @ spots[i], float(highest[i]), turn,
                               to_bin.T @ axis_x)
    return best


def straight_down_from_z(heights: HeightGrid, let_go: list[LetGo], slot_tool_world: np.ndarray,
                         choice: PlaceChoice, footprint_m: tuple[float, float], height_m: float,
                         low_tool_z_m: float, unseen_z_m: float, clearance_m: float,
                         samples: int = 25) -> float | None:
    """The tool's height over ``choice`` from which its lowering must go straight down, for
    the held object (``footprint_m`` along ``choice.x_axis_world``, ``height_m`` below the
    tool) to pass ``clearance_m`` over the pile on the straight line from the slot's pose
    ``slot_tool_world`` (the highest top under the footprint, as it is at the spot, at each of
    ``samples`` points on the line); None where the one line from the slot down to
    ``low_tool_z_m`` over the spot clears it. The planner does not know the pile: a jar set on
    the pile was knocked out of the bin by the next object's line down to the floor beside the
    pile (seeds 5 and 7). At most the slot's height."""
    if choice.x_axis_world is None:
        return None
    to_bin, centre = _bin_frame(heights)
    cells = _cell_centres_bin(heights)
    tops = _tops_with(heights, cells, let_go, to_bin, centre, unseen_z_m)[0].ravel()
    axis_x = to_bin @ np.asarray(choice.x_axis_world, dtype=float)[:2]
    axis_x = axis_x / max(float(np.linalg.norm(axis_x)), 1e-9)
    axis_y = np.array([-axis_x[1], axis_x[0]])
    start_bin = to_bin @ (slot_tool_world[:2, 3] - centre)
    end_bin = to_bin @ (np.asarray(choice.xy_world, dtype=float) - centre)
    start_z = float(slot_tool_world[2, 3])
    t = np.linspace(0.0, 1.0, samples)[1:]
    points = start_bin[None, :] + t[:, None] * (end_bin - start_bin)[None, :]
    offsets = cells[None, :, :] - points[:, None, :]
    under = _under(offsets, axis_x, axis_y, (footprint_m[0] / 2, footprint_m[1] / 2),
                   heights.cell_m)
    highest = np.where(under, tops[None, :], -np.inf).max(axis=1)
    # The bottom at t on the line to tool height z: (start_z - h) + t (z - start_z), at least
    # the highest top there plus the clearance.
    need = start_z + (highest + clearance_m - (start_z - height_m)) / t
    over_z = float(np.max(need))
    if over_z <= low_tool_z_m + SUPPORT_ROUND_M:
        return None
    return min(over_z + SUPPORT_ROUND_M, start_z)


def _tilts(under, cell_tops, highest, along_x, along_y, half_cell_m: float) -> np.ndarray:
    """Per spot: the footprint would not rest level on what carries it. The cells under it
    within TILT_TOLERANCE_M of the highest carry it; it tilts unless they are at least
    MIN_CARRIED_SHARE of its cells and found on every side of its centre (in each quadrant of
    its own axes; a cell astride an axis counts on both sides, ``ASTRIDE``): over a can under
    one corner, a shoe box rests on the can and the pile beside it, askew, and what is set on
    it next rolls off."""
    carried = under & (cell_tops[None, :] >= highest[:, None] - TILT_TOLERANCE_M)
    share = carried.sum(axis=1) / np.maximum(under.sum(axis=1), 1)
    sides = True
    for sign_x in (1.0, -1.0):
        for sign_y in (1.0, -1.0):
            sides = sides & np.any(carried & (sign_x * along_x > -ASTRIDE * half_cell_m)
                                   & (sign_y * along_y > -ASTRIDE * half_cell_m), axis=1)
    return ~sides | (share < MIN_CARRIED_SHARE)


def _fits(free: np.ndarray, shape: tuple[int, int], size_m: tuple[float, float],
          cell_m: float) -> np.ndarray:
    """Per row of ``free`` (cells, in the grid's ``shape`` row major): a rectangle of
    ``size_m`` lined up with the bin's length or width lies wholly on free cells."""
    rows, cols = shape
    masks = free.reshape(-1, rows, cols).astype(np.int32)
    summed = np.zeros((masks.shape[0], rows + 1, cols + 1), dtype=np.int32)
    summed[:, 1:, 1:] = masks.cumsum(axis=1).cumsum(axis=2)
    fits = np.zeros(masks.shape[0], dtype=bool)
    along = [int(np.ceil(extent / cell_m - 0.1)) for extent in size_m]
    for n_x, n_y in (along, along[::-1]):
        if n_x > rows or n_y > cols:
            continue
        window = (summed[:, n_x:, n_y:] - summed[:, :-n_x or None, n_y:]
                  - summed[:, n_x:, :-n_y or None] + summed[:, :-n_x or None, :-n_y or None])
        fits |= np.any(window == n_x * n_y, axis=(1, 2))
    return fits


def _askew_rad(axis_bin: np.ndarray) -> float:
    """How far a footprint whose x axis is ``axis_bin`` (bin xy) is turned from lying along the
    bin's length or width: 0 to pi/4."""
    angle = float(np.arctan2(axis_bin[1], axis_bin[0])) % (np.pi / 2)
    return min(angle, np.pi / 2 - angle)


def footprint_axis_world(tool_world: np.ndarray, yaw_in_tool_rad: float) -> np.ndarray:
    """World xy unit direction of the tool-frame axis ``yaw_in_tool_rad`` from the tool's x
    about the tool's z (the cup's turn, task_node.grasp.turned_about_z, adds to it). With the
    tool pointing down, a positive angle turns clockwise seen from above."""
    c, s = np.cos(yaw_in_tool_rad), np.sin(yaw_in_tool_rad)
    axis = c * tool_world[:2, 0] + s * tool_world[:2, 1]
    return axis / max(float(np.linalg.norm(axis)), 1e-9)


def _turned_slots(slots_world, to_bin, footprint_yaw_rad: float):
    """(slot, tool pose, cup turn) to try: as the tool arrives, and turned the least that lines
    the footprint up with the bin's length, and with its width (a box askew in a bin wastes
    the floor beside it, and a large one fits only lined up)."""
    for name, tool_world in sorted(slots_world.items()):
        axis_x = to_bin @ footprint_axis_world(tool_world, footprint_yaw_rad)
        askew = float(np.arctan2(axis_x[1], axis_x[0]))
        # A turn about the tool's z turns the footprint this way seen from above (the bin's z).
        sense = 1.0 if tool_world[2, 2] >= 0.0 else -1.0
        turns = {0.0}
        for target in (0.0, np.pi / 2):
            turn = (sense * (target - askew) + np.pi / 2) % np.pi - np.pi / 2  # [-90, 90) deg
            turns.add(round(turn, 6))
        for turn in sorted(turns, key=abs):
            yield name, tool_world, turn


def _bin_frame(heights: HeightGrid) -> tuple[np.ndarray, np.ndarray]:
    """(2x2 world xy -> bin xy rotation, the bin's centre in world xy) of ``heights``."""
    c, s = np.cos(heights.yaw_rad), np.sin(heights.yaw_rad)
    return np.array([[c, s], [-s, c]]), np.asarray(heights.center_xy_m, dtype=float)


def _under(offsets, axis_x, axis_y, half_m: tuple[float, float], cell_m: float) -> np.ndarray:
    """Which cells (``offsets``: cell centres less the footprint's centre, bin xy, any leading
    shape) a footprint of half extents ``half_m`` along ``axis_x``/``axis_y`` touches: a cell
    counts when its centre is within half a cell of the footprint."""
    grow = cell_m / 2
    return (np.abs(offsets @ axis_x) <= half_m[0] + grow) & \
        (np.abs(offsets @ axis_y) <= half_m[1] + grow)


def _cell_centres_bin(heights: HeightGrid) -> np.ndarray:
    rows, cols = heights.top_z_m.shape
    xs = (np.arange(rows) + 0.5) * heights.cell_m - rows * heights.cell_m / 2
    ys = (np.arange(cols) + 0.5) * heights.cell_m - cols * heights.cell_m / 2
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def _tops_with(heights, cells_bin, let_go, to_bin, centre, unseen_z_m):
    """The grid's tops (unseen cells at ``unseen_z_m``), raised under the footprint of every
    object let go since the look (the cells it touches) to its top; and which tops are not
    seen (unseen, or raised so)."""
    seen = np.where(np.isfinite(heights.top_z_m), heights.top_z_m, unseen_z_m)
    tops = seen.copy()
    cells = cells_bin.reshape(*tops.shape, 2)
    for placed in let_go:
        at = to_bin @ (np.asarray(placed.xy_world, dtype=float) - centre)
        axis_x = to_bin @ np.asarray(placed.x_axis_world, dtype=float)[:2]
        axis_x = axis_x / max(np.linalg.norm(axis_x), 1e-9)
        axis_y = np.array([-axis_x[1], axis_x[0]])
        offsets = cells - at
        under = _under(offsets, axis_x, axis_y,
                       (placed.footprint_m[0] / 2, placed.footprint_m[1] / 2), heights.cell_m)
        tops = np.where(under, np.maximum(tops, placed.top_z_m), tops)
    return tops, (tops > seen) | ~np.isfinite(heights.top_z_m)
