"""Path planning on small hand-made maps: clearance, costs, frontiers, shortest paths, pursuit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover import planning


def room(rows: int = 20, cols: int = 30) -> np.ndarray:
    grid = np.zeros((rows, cols), bool)
    grid[1:-1, 1:-1] = True
    return grid


def path_length(cells) -> float:
    pts = np.asarray(cells, float)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def test_clearance_is_distance_to_the_nearest_wall_or_map_edge():
    free = room(11, 11)
    clearance = planning.clearance_map(free)
    assert clearance[0, 0] == 0
    assert clearance[1, 5] == pytest.approx(1.0)
    assert clearance[5, 5] == pytest.approx(5.0)
    edge = planning.clearance_map(np.ones((5, 5), bool))
    assert edge[0, 2] == pytest.approx(1.0) and edge[2, 2] == pytest.approx(3.0)


def test_cost_rises_near_walls_and_is_infinite_on_them():
    clearance = planning.clearance_map(room(11, 11))
    cost = planning.traversal_cost(clearance, margin=3.0, weight=6.0)
    assert math.isinf(cost[0, 0])
    assert cost[5, 5] == pytest.approx(1.0)
    assert cost[1, 5] > cost[2, 5] > cost[3, 5] >= cost[5, 5]


def test_shortest_path_in_the_open_is_straight():
    cost = planning.traversal_cost(planning.clearance_map(np.ones((20, 20), bool)), 0.5, 0.0)
    goals = np.zeros((20, 20), bool)
    goals[5, 15] = True
    cells = planning.shortest_path(cost, (2, 5), goals, target=(15, 5))
    assert cells[0] == (2, 5) and cells[-1] == (15, 5)
    assert path_length(cells) == pytest.approx(13.0)


def test_shortest_path_goes_around_a_wall_through_its_gap():
    free = room(20, 30)
    free[1:15, 15] = False  # a wall from the top, a gap at rows 15..18
    cost = planning.traversal_cost(planning.clearance_map(free), 1.0, 0.0)
    goals = np.zeros_like(free)
    goals[3, 25] = True
    cells = planning.shortest_path(cost, (3, 3), goals, target=(25, 3))
    assert cells[-1] == (25, 3)
    assert all(free[y, x] for x, y in cells)
    assert any(x == 15 and y >= 15 for x, y in cells)
    steps = np.abs(np.diff(np.asarray(cells), axis=0))
    assert steps.max() == 1  # 8-connected steps only


def test_no_corner_cutting_between_diagonal_walls():
    free = np.ones((3, 3), bool)
    free[0, 1] = free[1, 0] = False
    cost = planning.traversal_cost(planning.clearance_map(free), 0.5, 0.0)
    cost[np.isinf(cost) & free] = 1.0  # let the free cells all be enterable
    goals = np.zeros_like(free)
    goals[0, 0] = True
    assert planning.shortest_path(cost, (1, 1), goals) is None


def test_unreachable_goal_gives_none():
    free = room(10, 20)
    free[:, 10] = False
    cost = planning.traversal_cost(planning.clearance_map(free), 1.0, 0.0)
    goals = np.zeros_like(free)
    goals[5, 15] = True
    assert planning.shortest_path(cost, (3, 5), goals) is None


def test_wall_margin_keeps_the_path_in_the_middle_of_a_wide_corridor():
    free = np.zeros((13, 40), bool)
    free[1:12, 1:39] = True  # corridor rows 1..11, middle row 6
    goals = np.zeros_like(free)
    goals[1, 37] = True  # the goal hugs the top wall
    hugging = planning.shortest_path(planning.traversal_cost(planning.clearance_map(free), 1.0, 0.0),
                                     (2, 1), goals, target=(37, 1))
    margin = planning.shortest_path(planning.traversal_cost(planning.clearance_map(free), 4.0, 6.0),
                                    (2, 1), goals, target=(37, 1))
    mid = lambda cells: np.mean([abs(y - 6) for x, y in cells if 8 <= x <= 30])  # noqa: E731
    assert mid(margin) < mid(hugging)
    assert mid(margin) <= 2.5


def test_nearest_of_many_goals_is_found():
    cost = planning.traversal_cost(planning.clearance_map(np.ones((10, 30), bool)), 0.5, 0.0)
    goals = np.zeros((10, 30), bool)
    goals[5, 25] = goals[5, 8] = True
    cells = planning.shortest_path(cost, (2, 5), goals)
    assert cells[-1] == (8, 5)


def test_arrival_costs_pick_the_goal_cheapest_to_reach_and_arrive_at():
    cost = planning.traversal_cost(planning.clearance_map(np.ones((10, 30), bool)), 0.5, 0.0)
    goals = np.zeros((10, 30), bool)
    goals[5, 25] = goals[5, 8] = True
    arrival = np.zeros((10, 30))
    arrival[5, 8] = 30.0  # 6 cells away, but dear to arrive at: the goal 23 cells away wins
    cells = planning.shortest_path(cost, (2, 5), goals, arrival=arrival)
    assert cells[-1] == (25, 5) and len(cells) == 24
    arrival[5, 8] = 10.0  # 6 + 10 < 23: the near goal again
    assert planning.shortest_path(cost, (2, 5), goals, arrival=arrival)[-1] == (8, 5)
    assert planning.shortest_path(cost, (2, 5), goals, arrival=np.zeros((10, 30))) == \
        planning.shortest_path(cost, (2, 5), goals)


def test_known_share_is_the_known_part_of_the_square_around_a_cell_walls_and_the_map_edge_left_out():
    known = np.zeros((12, 12), bool)
    known[:, :6] = True
    share = planning.known_share(known, 2)
    assert share[6, 3] == 1.0 and share[6, 9] == 0.0 and share[6, 6] == pytest.approx(2 / 5)
    assert share[0, 9] == 0.0 and share[0, 6] == pytest.approx(2 / 5)  # rows beyond the edge count neither way
    assert planning.known_share(known, 0)[6].tolist() == [1.0] * 6 + [0.0] * 6
    # A corridor's mouth: known floor at its end, known walls either side, unknown ground along it.
    walls = np.zeros((12, 12), bool)
    walls[:, 4:6] = walls[:, 7:9] = True
    corridor = walls.copy()
    corridor[9:, :] = True  # the floor the rover came from, row 9 on, and the walls: all known
    assert planning.known_share(corridor, 2)[8, 6] == pytest.approx(22 / 25)  # walls counted as known
    assert planning.known_share(corridor, 2, walls=walls)[8, 6] == pytest.approx(2 / 5)  # only ground counted
    assert planning.known_share(np.ones((12, 12), bool), 2, walls=np.ones((12, 12), bool))[6, 6] == 1.0


def test_frontier_is_navigable_ground_next_to_unknown_in_big_enough_clusters():
    known = np.zeros((10, 10), bool)
    known[:, :6] = True
    navigable = known.copy()
    navigable[:, 0] = False
    frontier = planning.frontier_mask(navigable, known)
    assert frontier[:, 5].all() and not frontier[:, :5].any() and not frontier[:, 6:].any()
    known[4, 8] = navigable[4, 8] = True  # an isolated speck of known ground
    assert planning.frontier_mask(navigable, known, min_cells=1)[4, 8]
    assert not planning.frontier_mask(navigable, known, min_cells=3)[4, 8]


def test_fully_known_map_has_no_frontier_and_the_map_edge_is_not_one():
    navigable = np.ones((8, 8), bool)
    assert not planning.frontier_mask(navigable, np.ones((8, 8), bool)).any()


def test_disk_mask_marks_cells_within_the_radius():
    mask = planning.disk_mask((20, 20), [(10.5, 10.5)], 3.0)
    assert mask[10, 10] and mask[10, 13] and not mask[10, 14] and not mask[0, 0]


def test_pursuit_point_is_lookahead_ahead_and_never_slides_back():
    path = planning.cell_centres([(x, 0) for x in range(20)])
    point, index = planning.pursuit_point(path, (5.5, 0.5), 3.0)
    assert index == 5 and point[0] == pytest.approx(8.5)
    point, index = planning.pursuit_point(path, (2.5, 0.5), 3.0, start_index=index)
    assert index >= 5
    point, _ = planning.pursuit_point(path, (19.0, 0.5), 3.0, start_index=15)
    assert point[0] == pytest.approx(19.5)  # the end of the path


def test_straight_run_ends_at_the_first_bend_or_the_path_end():
    straight = planning.cell_centres([(x, 0) for x in range(30)])
    assert planning.straight_run(straight, (0.5, 0.5), 0, 2.5, 25.0) == pytest.approx(29.0)
    elbow = planning.cell_centres([(x, 0) for x in range(10)] + [(9, y) for y in range(1, 15)])
    run = planning.straight_run(elbow, (0.5, 0.5), 0, 2.5, 25.0)
    assert 9.0 <= run <= 11.0
