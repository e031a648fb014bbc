"""Where the task puts the next object in the target bin (task_node/placement.py), on height
grids built by hand: inside the walls, on the lowest and flattest support, turned as the tool."""

from __future__ import annotations

import numpy as np
import pytest

from cell_core.height_grid import HeightGrid
from task_node.placement import LetGo, choose_place

FLOOR_M, RIM_M = 0.01, 0.17
INNER_M = (0.40, 0.32)


def tool_over(x: float, y: float, yaw_rad: float = 0.0) -> np.ndarray:
    """The tool pointing down at (x, y), its x axis at ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    pose[:2, 3] = (x, y)
    return pose


def grid(top: np.ndarray, centre=(0.5, 0.3), yaw_rad: float = 0.0) -> HeightGrid:
    return HeightGrid(centre, yaw_rad, 0.04, top)


def choose(heights, footprint, slots, let_go=(), margin_m=0.02, reach_m=0.5):
    return choose_place(heights, list(let_go), slots, footprint, INNER_M, margin_m, reach_m,
                        RIM_M)


def in_bin(choice, heights) -> np.ndarray:
    c, s = np.cos(heights.yaw_rad), np.sin(heights.yaw_rad)
    offset = choice.xy_world - np.asarray(heights.center_xy_m)
    return np.array([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])


def test_an_empty_bin_takes_the_object_into_a_corner_from_the_nearest_slot():
    heights = grid(np.full((10, 8), FLOOR_M))
    slots = {"above_target": tool_over(0.5, 0.3), "above_target_1": tool_over(0.62, 0.4)}
    choice = choose(heights, (0.1, 0.06), slots)
    assert choice.support_z_m == pytest.approx(FLOOR_M)
    corner = np.array([INNER_M[0] / 2 - 0.02 - 0.05, INNER_M[1] / 2 - 0.02 - 0.03])
    assert np.abs(in_bin(choice, heights)) == pytest.approx(corner, abs=0.0101)
    nearest = min(slots, key=lambda n: np.linalg.norm(slots[n][:2, 3] - choice.xy_world))
    assert choice.slot == nearest


def test_the_footprint_stays_inside_the_walls_by_the_margin_even_when_the_slot_is_not():
    top = np.full((10, 8), 0.12)
    top[-4:, :] = FLOOR_M  # only a 16 cm strip along the +x wall is free
    heights = grid(top, yaw_rad=0.5)
    corner = heights.center_xy_m + np.array([np.cos(0.5), np.sin(0.5)]) * 0.2
    choice = choose(heights, (0.1, 0.06), {"above_target": tool_over(*corner, yaw_rad=0.5)})
    local = in_bin(choice, heights)
    assert choice.support_z_m == pytest.approx(FLOOR_M)
    # Its far end at least the margin from the wall, its near end off the pile's cells (they
    # end at 4 cm), as near them as the lattice allows (filling from the -x wall).
    assert 0.04 + 0.05 < local[0] <= 0.04 + 0.05 + 0.0101, local


def test_the_lowest_support_wins_then_the_flattest():
    top = np.full((10, 8), 0.10)
    top[0:3, :] = FLOOR_M  # a free region at the -x end
    top[6:10, 0:4] = 0.02
    top[6:10, 4:8] = 0.04  # lower than the middle, higher than the -x end
    heights = grid(top, centre=(0.0, 0.0))
    choice = choose(heights, (0.08, 0.08), {"above_target": tool_over(0.0, 0.0)})
    assert choice.support_z_m == pytest.approx(FLOOR_M) and in_bin(choice, heights)[0] < -0.1
    top[0:3, :] = 0.10
    choice = choose(grid(top, centre=(0.0, 0.0)), (0.08, 0.08),
                    {"above_target": tool_over(0.0, 0.0)})
    assert choice.support_z_m == pytest.approx(0.02)
    assert in_bin(choice, heights)[1] < 0, "on the lower half of the +x end, not astride"


def test_a_spot_where_the_object_would_rest_askew_on_a_can_is_not_taken_while_a_level_one_is():
    top = np.full((10, 8), FLOOR_M)
    top[1:3, 3:5] = 0.13  # a can standing in the -x half: no shoe box fits beside it there
    top[5:10, :] = 0.15  # a level box top over the whole +x half
    heights = grid(top, centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    choice = choose(heights, (0.16, 0.12), slots)
    assert choice.support_z_m == pytest.approx(0.15), "set level on the box, not askew on the can"
    assert in_bin(choice, heights)[0] > 0.0
    # With a slope there instead, every spot tilts: the object still gets the lowest.
    top[5:10, :] = np.linspace(0.19, 0.27, 5)[:, None]
    choice = choose(grid(top, centre=(0.0, 0.0)), (0.16, 0.12), slots)
    assert choice is not None and choice.support_z_m == pytest.approx(0.13)
    # On a level floor, and on a box larger than the footprint, nothing tilts.
    top = np.full((10, 8), FLOOR_M)
    top[4:8, 2:6] = 0.06  # a 16 x 16 cm box top, the only free space left on it
    top[:4, :] = top[8:, :] = 0.2
    top[4:8, :2] = top[4:8, 6:] = 0.2
    choice = choose(grid(top, centre=(0.0, 0.0)), (0.08, 0.08), slots)
    assert choice.support_z_m == pytest.approx(0.06)


def test_the_footprint_turns_with_the_tool():
    top = np.full((10, 8), 0.12)
    top[:, 3:5] = FLOOR_M  # a free trench 8 cm wide along the bin's x
    heights = grid(top, centre=(0.0, 0.0))
    along = choose(heights, (0.2, 0.06), {"above_target": tool_over(0.0, 0.0)})
    assert along.support_z_m == pytest.approx(FLOOR_M) and along.turn_rad == 0.0
    # Held across the trench: the cup turns a quarter on the way down to lay it in.
    across = choose(heights, (0.2, 0.06), {"above_target": tool_over(0.0, 0.0, np.pi / 2)})
    assert across.support_z_m == pytest.approx(FLOOR_M)
    assert abs(across.turn_rad) == pytest.approx(np.pi / 2)
    assert abs(across.x_axis_world[0]) == pytest.approx(1.0), "let go along the bin's x"
    # Askew by 30 deg on a level floor: no turn, none would give a lower support.
    askew = choose(grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0)), (0.2, 0.06),
                   {"above_target": tool_over(0.0, 0.0, np.radians(30))})
    assert askew.turn_rad == 0.0 and askew.support_z_m == pytest.approx(FLOOR_M)
    assert choose(heights, (0.5, 0.06), {"above_target": tool_over(0.0, 0.0)}) is None


def test_unseen_cells_count_as_the_rim_and_objects_let_go_since_the_look_as_their_top():
    top = np.full((10, 8), FLOOR_M)
    top[:5, :] = np.nan  # the -x half unseen
    heights = grid(top, centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    choice = choose(heights, (0.06, 0.06), slots)
    assert choice.support_z_m == pytest.approx(FLOOR_M) and in_bin(choice, heights)[0] > 0.03
    let_go = [LetGo(1, np.array([0.1, 0.0]), np.array([1.0, 0.0]), (0.2, 0.32), 0.15)]  # +x half
    assert choose(heights, (0.06, 0.06), slots, let_go).support_z_m == pytest.approx(0.15)


def test_an_object_let_go_since_the_look_is_no_level_support_it_is_not_known_to_be():
    """Seed 3: a cereal box let go on its end made a flat top 0.525 m up in the pile's
    prediction, where every seen spot would tilt; the jar set on it (it had fallen over) fell
    out of the bin. What was let go is not known to be level: the lowest spot is taken."""
    top = np.full((10, 8), FLOOR_M)
    top[:, :] = np.linspace(0.20, 0.34, 8)[None, :]  # a slope: every seen spot tilts
    heights = grid(top, centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    tower = [LetGo(1, np.array([0.1, 0.0]), np.array([1.0, 0.0]), (0.2, 0.32), 0.525)]
    choice = choose(heights, (0.08, 0.08), slots, tower)
    assert choice.support_z_m < 0.3, "on the slope's low side, not on the let-go's top"
    assert in_bin(choice, heights)[0] < 0.0
    # On a level seen floor beside it, as before.
    top[:5, :] = FLOOR_M
    choice = choose(grid(top, centre=(0.0, 0.0)), (0.08, 0.08), slots, tower)
    assert choice.support_z_m == pytest.approx(FLOOR_M)


def test_a_spot_farther_than_the_reach_of_every_slot_is_not_offered():
    top = np.full((10, 8), 0.12)
    top[0, :] = FLOOR_M
    heights = grid(top, centre=(0.0, 0.0))
    choice = choose(heights, (0.04, 0.04), {"above_target": tool_over(0.1, 0.0)}, reach_m=0.1)
    assert np.linalg.norm(choice.xy_world - [0.1, 0.0]) <= 0.1 + 1e-9
    assert choice.support_z_m == pytest.approx(0.12)


def test_an_object_let_go_since_the_look_raises_only_the_cells_under_its_footprint():
    heights = grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    # A long box let go along the bin's y axis at the centre, its top at 0.1 m.
    let_go = [LetGo(1, np.array([0.0, 0.0]), np.array([0.0, 1.0]), (0.24, 0.06), 0.1)]
    choice = choose(heights, (0.06, 0.06), slots, let_go)
    assert choice.support_z_m == pytest.approx(FLOOR_M), "beside it the floor is free"
    assert abs(in_bin(choice, heights)[0]) >= 0.03 + 0.03 - 1e-9, "off its 6 cm wide strip"
    assert abs(in_bin(choice, heights)[1]) >= 0.16 - 0.02 - 0.03 - 0.0101, "in a corner"


def test_the_bin_fills_from_the_minus_x_wall_leaving_the_free_floor_in_one_piece():
    heights = grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    let_go = []
    for index in range(3):  # three 10 x 10 cm boxes: a row along the -x wall
        choice = choose(heights, (0.1, 0.1), slots, let_go)
        assert choice.support_z_m == pytest.approx(FLOOR_M), index
        let_go.append(LetGo(index, choice.xy_world, np.array([1.0, 0.0]), (0.1, 0.1), 0.1))
    local = [in_bin(placed, heights) for placed in let_go]
    first_row = -INNER_M[0] / 2 + 0.02 + 0.05
    assert local[0][0] == pytest.approx(first_row, abs=0.0101)
    assert local[1][0] == pytest.approx(first_row, abs=0.0101), "beside the first, on the wall"
    assert abs(local[1][1] - local[0][1]) >= 0.1, local
    # Two fit along that wall (4 cm cells); the third starts the next row, just past them.
    assert 0.1 <= local[2][0] - first_row <= 0.1 + 0.04 + 0.0101, local


def test_a_spot_under_the_rim_and_then_the_lowest_top_beat_a_level_top_on_a_tower():
    """Seeds 1 and 9: a shoe box let go on its end stood 0.26-0.31 m up, its top level; every
    floor spot beside it tilted (on the slope of a pile, by an object let go since the look),
    so a jar, a cereal box and a can went onto the tower, and the next transfers swept them out
    of the bin. An object whose top stays under the rim goes beside it; one that stands above
    it wherever it goes takes the lowest top, on the slope, not the tower."""
    top = np.tile(np.linspace(FLOOR_M, 0.15, 8), (10, 1))  # a slope: every spot tilts
    top[5:9, 2:6] = 0.31  # the tower's level top, 16 x 16 cm
    heights = grid(top, centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}
    jar = choose_place(heights, [], slots, (0.1, 0.1), INNER_M, 0.02, 0.5, RIM_M,
                       height_m=0.096)
    assert jar.support_z_m + 0.096 <= RIM_M + 0.02, (jar.support_z_m, in_bin(jar, heights))
    tall = choose_place(heights, [], slots, (0.1, 0.1), INNER_M, 0.02, 0.5, RIM_M,
                        height_m=0.25)
    assert tall.support_z_m < 0.1, (tall.support_z_m, in_bin(tall, heights))
    # With nothing lower than the tower's top, it still gets a spot.
    top[:, :] = 0.31
    on_top = choose_place(grid(top, centre=(0.0, 0.0)), [], slots, (0.1, 0.1), INNER_M, 0.02,
                          0.5, RIM_M, height_m=0.096)
    assert on_top.support_z_m == pytest.approx(0.31)


def test_an_object_that_will_stand_above_the_rim_keeps_away_from_the_walls():
    top = np.full((10, 8), RIM_M - 0.03)  # a pile 3 cm under the rim, level, wall to wall
    top[:, -1] = FLOOR_M  # but for a strip of floor along the +y wall, too narrow for a can
    heights = grid(top, centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0)}

    def nearest_wall(choice):
        local = np.abs(in_bin(choice, heights))
        return min(INNER_M[0] / 2 - local[0] - 0.035, INNER_M[1] / 2 - local[1] - 0.035)
    can = choose_place(heights, [], slots, (0.07, 0.07), INNER_M, 0.02, 0.5, RIM_M,
                       height_m=0.07, high_wall_margin_m=0.06)
    assert nearest_wall(can) >= 0.06 - 1e-6, in_bin(can, heights)
    # One that stays under the rim fills from the -x wall as before.
    low = choose_place(heights, [], slots, (0.07, 0.07), INNER_M, 0.02, 0.5, RIM_M,
                       height_m=0.02, high_wall_margin_m=0.06)
    assert nearest_wall(low) == pytest.approx(0.02, abs=1e-6), in_bin(low, heights)
    # On the floor the walls hold it: a tall one stood upright goes against them as before.
    floor = grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0))
    tall = choose_place(floor, [], slots, (0.07, 0.07), INNER_M, 0.02, 0.5, RIM_M,
                        height_m=0.25, high_wall_margin_m=0.06)
    assert in_bin(tall, floor)[0] == pytest.approx(-INNER_M[0] / 2 + 0.02 + 0.035, abs=0.0101)
    # Where every spot is near a wall (the footprint nearly fills the bin), one is still given.
    big = choose_place(heights, [], slots, (0.3, 0.22), INNER_M, 0.02, 0.5, RIM_M,
                       height_m=0.07, high_wall_margin_m=0.06)
    assert big is not None


def test_an_object_that_will_stand_above_the_rim_is_lined_up_with_the_bin_against_a_wall():
    """Seed 8: a cereal box held 35 deg askew to the bin was let go on its end unturned (turning
    costs time, and every floor spot was alike), clear of the walls; the shoe box after it found
    no floor wide enough and fell off its top. Standing above the rim it is turned in line with
    the bin and set against the walls; one that stays under the rim is still not turned."""
    floor = grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0))
    slots = {"above_target": tool_over(0.0, 0.0, np.radians(35.0))}
    tall = choose_place(floor, [], slots, (0.187, 0.126), INNER_M, 0.02, 0.5, RIM_M,
                        height_m=0.213, high_wall_margin_m=0.06)
    angle = np.degrees(np.arctan2(tall.x_axis_world[1], tall.x_axis_world[0])) % 90.0
    assert min(angle, 90.0 - angle) < 1.0 and abs(np.degrees(tall.turn_rad)) > 30.0, angle
    local = np.abs(in_bin(tall, floor))
    half = sorted((0.187 / 2, 0.126 / 2), reverse=bool(abs(tall.x_axis_world[0]) > 0.5))
    assert min(INNER_M[0] / 2 - local[0] - half[0], INNER_M[1] / 2 - local[1] - half[1]) \
        == pytest.approx(0.02, abs=0.011), local
    short = choose_place(floor, [], slots, (0.187, 0.126), INNER_M, 0.02, 0.5, RIM_M,
                         height_m=0.05, high_wall_margin_m=0.06)
    assert short.turn_rad == 0.0


@pytest.mark.parametrize("tool_yaw_deg, footprint_yaw_deg", [(30, 0), (-50, 0), (10, 25)])
def test_the_turn_chosen_lays_the_footprint_where_the_cup_turned_by_it_puts_it(
        tool_yaw_deg, footprint_yaw_deg):
    from task_node.grasp import turned_about_z
    from task_node.placement import footprint_axis_world

    top = np.full((10, 8), 0.12)
    top[:, 3:5] = FLOOR_M  # a free trench 8 cm wide along the bin's x: only lined up it fits
    heights = grid(top, centre=(0.0, 0.0))
    tool = tool_over(0.0, 0.0, np.radians(tool_yaw_deg))
    choice = choose_place(heights, [], {"above_target": tool}, (0.2, 0.06), INNER_M, 0.02,
                          0.5, RIM_M, footprint_yaw_rad=np.radians(footprint_yaw_deg))
    assert choice.support_z_m == pytest.approx(FLOOR_M)
    # The cup, turned by the chosen turn about its own axis (as the lowering does), carries
    # the object's outline along the bin's x: where the choice says it lies.
    laid = footprint_axis_world(turned_about_z(tool, choice.turn_rad),
                                np.radians(footprint_yaw_deg))
    assert abs(laid[0]) == pytest.approx(1.0, abs=1e-6), laid
    assert np.allclose(np.abs(choice.x_axis_world), np.abs(laid), atol=1e-6)


def test_a_box_held_askew_has_its_own_outline_as_footprint_not_its_tool_axes_box():
    from scipy.spatial.transform import Rotation

    from task_node.grasp import SeenObject, footprint_in_tool, held_box_in_tool

    box = SeenObject("shoe_box", np.eye(4), np.array([0.25, 0.15, 0.10]), False)
    box.pose_world[:3, 3] = (0.4, 0.3, 0.06)
    tool = np.eye(4)
    tool[:3, :3] = (Rotation.from_euler("z", 40, degrees=True)
                    * Rotation.from_euler("x", 180, degrees=True)).as_matrix()
    tool[:3, 3] = (0.4, 0.3, 0.11)  # on the top face's centre, turned 40 deg from the box
    length, width, yaw = footprint_in_tool(box, tool)
    assert (length, width) == pytest.approx((0.26, 0.16), abs=1e-6)
    # Its length lies along the box's x in the world.
    from task_node.placement import footprint_axis_world
    assert abs(footprint_axis_world(tool, yaw)[0]) == pytest.approx(1.0, abs=1e-6)
    x, y, _ = held_box_in_tool(box, tool)
    assert x > 0.28 and y > 0.25  # the box in tool axes: what the planner checks, larger


def test_the_lowering_goes_over_the_spot_first_where_its_line_from_the_slot_meets_the_pile():
    from task_node.placement import PlaceChoice, straight_down_from_z

    top = np.full((10, 8), FLOOR_M)
    top[3:7, :] = 0.25  # a pile across the middle, between the slot and the spot
    heights = grid(top, centre=(0.0, 0.0))
    slot = tool_over(-0.14, 0.0)
    slot[2, 3] = 0.45
    spot = PlaceChoice("above_target", np.array([0.15, 0.0]), FLOOR_M, 0.0, np.array([1.0, 0.0]))
    held_m, low_z = 0.08, FLOOR_M + 0.04 + 0.08

    def over(heights_, let_go=()):
        return straight_down_from_z(heights_, list(let_go), slot, spot, (0.06, 0.06), held_m,
                                    low_z, RIM_M, 0.04)
    over_z = over(heights)
    assert over_z is not None and low_z < over_z <= 0.45
    # Its first leg at that height clears the pile: with the footprint still over the pile's
    # last cells (centres at x 0.06; the footprint touches them up to x 0.11), the bottom is
    # above it by the clearance.
    share = (0.10 - (-0.14)) / (0.15 - (-0.14))
    assert 0.45 - held_m + share * (over_z - 0.45) >= 0.25 + 0.04 - 0.005
    # No pile on the way: one line.
    assert over(grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0))) is None
    # A pile higher than the slot can clear: no higher than the slot.
    top[3:7, :] = 0.60
    assert over(grid(top, centre=(0.0, 0.0))) == pytest.approx(0.45)
    # What was let go since the look is on the way too (seeds 5 and 7: a jar just set on the
    # pile, knocked out of the bin by the next object's line down to the floor beside it).
    let_go = [LetGo(1, np.array([0.0, 0.0]), np.array([1.0, 0.0]), (0.08, 0.32), 0.3)]
    assert over(grid(np.full((10, 8), FLOOR_M), centre=(0.0, 0.0)), let_go) >= 0.3 + 0.04


def test_room_is_kept_on_the_floor_for_the_largest_object_still_in_the_source_bin():
    """Seed 1: with a cereal box standing at the -x wall, the tea box went beside it across the
    bin, the floor left was too short for the shoe box, and the shoe box went onto the tea box
    askew, and the next objects onto it. Keeping the shoe box's footprint free, the tea box is
    turned along the bin beside the cereal box, and the shoe box goes onto the floor after it."""
    inner = (0.40, 0.28)
    top = np.full((20, 14), FLOOR_M)  # 2 cm cells, as the target camera's grid
    top[0:4, 0:7] = 0.21  # the cereal box standing in the -x, -y corner
    heights = HeightGrid((0.0, 0.0), 0.0, 0.02, top)
    slots = {"above_target": tool_over(0.0, 0.0, np.radians(90.0))}  # the tea box across
    shoe_m = (0.25, 0.15)

    def shoe_after_tea(keep_free_m):
        tea = choose_place(heights, [], slots, (0.15, 0.075), inner, 0.02, 0.5, RIM_M,
                           height_m=0.06, keep_free_m=keep_free_m)
        assert tea.support_z_m == pytest.approx(FLOOR_M)
        let_go = [LetGo(0, tea.xy_world, tea.x_axis_world, (0.15, 0.075), FLOOR_M + 0.06)]
        return choose_place(heights, let_go, slots, shoe_m, inner, 0.02, 0.5, RIM_M,
                            height_m=0.10)
    assert shoe_after_tea(shoe_m).support_z_m == pytest.approx(FLOOR_M)
    assert shoe_after_tea(None).support_z_m > FLOOR_M + 0.02  # not kept free: on the tea box
    # A footprint that no longer fits on the floor anyway changes nothing.
    assert shoe_after_tea((0.5, 0.3)).support_z_m > FLOOR_M + 0.02


def test_the_largest_footprint_left_is_each_objects_outline_as_it_lies():
    from scipy.spatial.transform import Rotation

    from task_node.grasp import SeenObject, largest_footprint_m, resting_footprint_m

    standing = SeenObject("cereal_box", np.eye(4), np.array([0.20, 0.14, 0.05]), False)
    standing.pose_world[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    assert resting_footprint_m(standing) == pytest.approx((0.14, 0.05))
    lying = SeenObject("tea_box", np.eye(4), np.array([0.08, 0.14, 0.06]), False)
    assert resting_footprint_m(lying) == pytest.approx((0.14, 0.08))
    assert largest_footprint_m([standing, lying], margin_m=0.02) == pytest.approx((0.16, 0.10))
    assert largest_footprint_m([]) is None
