"""A* and occupancy grid."""

import numpy as np
import pytest

from sim.astar import astar, simplify
from sim.maps import get_map
from sim.occupancy import OccupancyGrid, rasterize


def _wall_grid():
    occ = np.zeros((20, 20), dtype=bool)
    occ[2:20, 10] = True  # wall with a gap at the top rows 0..1
    return occ


def test_astar_avoids_obstacles_and_corners():
    occ = _wall_grid()
    path = astar(occ, (15, 2), (15, 17))
    assert path is not None and path[0] == (15, 2) and path[-1] == (15, 17)
    for (r0, c0), (r1, c1) in zip(path, path[1:]):
        assert not occ[r1, c1]
        assert max(abs(r1 - r0), abs(c1 - c0)) == 1
        if r1 != r0 and c1 != c0:  # no corner cutting
            assert not occ[r0, c1] and not occ[r1, c0]
    assert min(r for r, _ in path) <= 1  # went through the gap


def test_astar_optimal_open_grid_and_unreachable():
    occ = np.zeros((10, 10), dtype=bool)
    path = astar(occ, (0, 0), (9, 9))
    assert len(path) == 10  # pure diagonal
    occ[:, 5] = True
    assert astar(occ, (0, 0), (9, 9)) is None
    assert astar(occ, (0, 5), (9, 9)) is None  # start blocked


def test_simplify_keeps_free_shortcuts():
    occ = _wall_grid()
    path = astar(occ, (15, 2), (15, 17))
    short = simplify(occ, path)
    assert short[0] == path[0] and short[-1] == path[-1] and len(short) < len(path)
    for a, b in zip(short, short[1:]):
        n = 4 * max(abs(a[0] - b[0]), abs(a[1] - b[1])) + 1
        for t in np.linspace(0, 1, n):
            r, c = np.rint(a[0] + t * (b[0] - a[0])), np.rint(a[1] + t * (b[1] - a[1]))
            assert not occ[int(r), int(c)]


def test_grid_conversions_and_inflate():
    spec = get_map("occlusion_single")
    g = rasterize(spec)
    assert g.occupied.shape == (80, 80) and g.resolution == 0.2
    r, c = g.world_to_cell(0.0, 0.0)
    assert g.occupied[r, c]  # the central wall
    x, y = g.cell_to_world(r, c)
    assert abs(x) <= 0.1 and abs(y) <= 0.1
    assert g.world_to_cell(*g.cell_to_world(7, 11)) == (7, 11)
    assert not g.is_free(0.0, 0.0) and g.is_free(0.0, 3.0) and not g.is_free(100.0, 0.0)
    big = g.inflate(0.5)
    assert big.occupied.sum() > g.occupied.sum()
    assert big.occupied[g.occupied].all()
    assert not big.is_free(0.0, 0.55) and big.is_free(0.0, 0.9)
    assert big.occupied[0, :].all()  # the outside counts as occupied


def test_grid_validates():
    import pytest

    with pytest.raises(ValueError, match="resolution"):
        OccupancyGrid(np.zeros((2, 2), bool), -1.0, (0.0, 0.0))


def test_small_inflation_and_walls_clearance():
    g = rasterize(get_map("simple_room"))
    assert np.array_equal(g.inflate(0.05).occupied, g.occupied)
    walk = g.inflate(0.35 + g.resolution / 2)
    rows, cols = np.nonzero(~walk.occupied)
    xs = np.array([walk.cell_to_world(r, c)[0] for r, c in zip(rows, cols)])
    assert xs.min() >= -5 + 0.35 and xs.max() <= 5 - 0.35  # walkable cells keep off the walls


def test_a_step_cost_steers_the_search_away_from_expensive_cells_and_keeps_it_optimal_without():
    occ = np.zeros((11, 11), dtype=bool)
    cost = np.ones((11, 11))
    cost[:, 5] = 1.0  # a cheap column in the middle...
    cost[5, :] = 10.0  # ...and an expensive row across the straight line
    cost[5, 0] = 1.0  # with one cheap cell at its end
    from sim.astar import astar_to_goals
    plain = astar_to_goals(occ, (0, 5), {(10, 5): 0.0}, lambda c: 0.0)
    priced = astar_to_goals(occ, (0, 5), {(10, 5): 0.0}, lambda c: 0.0, step_cost=cost)
    assert len(plain) == 11 and all(c == 5 for _, c in plain)  # straight down the middle
    assert (5, 0) in priced and (5, 5) not in priced  # crosses the expensive row at its cheap cell
    with pytest.raises(ValueError, match="multipliers >= 1"):
        astar_to_goals(occ, (0, 5), {(10, 5): 0.0}, lambda c: 0.0, step_cost=np.zeros((11, 11)))


def test_simplify_with_clearance_keeps_the_distance_the_path_kept():
    occ = np.zeros((31, 31), dtype=bool)
    occ[15, 13:18] = True  # a short wall across the middle
    grid = OccupancyGrid(occ, 0.1, (0.0, 0.0))
    dist = grid.distance_m()
    # a hand-made path that swings wide (>= 0.5 m) round the wall's left end, from 0.8 m before it to 0.8 m after
    path = [(7, 15), (9, 13), (11, 10), (13, 8), (15, 7), (17, 8), (19, 10), (21, 13), (23, 15)]
    tight = simplify(occ, path)
    kept = simplify(occ, path, dist, clearance_cap=0.5)

    def least(p):
        rr = np.concatenate([np.rint(np.linspace(a[0], b[0], 41)) for a, b in zip(p, p[1:])]).astype(int)
        cc = np.concatenate([np.rint(np.linspace(a[1], b[1], 41)) for a, b in zip(p, p[1:])]).astype(int)
        return float(dist[rr, cc].min())

    assert least(tight) < 0.3  # plain string pulling grazes the wall's end
    assert least(kept) >= 0.5 - 0.1 and len(kept) < len(path)  # the cap, less a cell of rounding
    with pytest.raises(ValueError, match="shape"):
        simplify(occ, path, dist[:5])


def test_distance_m_is_euclidean_to_the_nearest_obstacle_and_the_outside_counts():
    occ = np.zeros((9, 9), dtype=bool)
    occ[4, 4] = True
    d = OccupancyGrid(occ, 0.1, (0.0, 0.0)).distance_m()
    assert d[4, 4] == 0.0
    assert d[4, 6] == pytest.approx(0.2, abs=1e-6)
    assert d[2, 2] == pytest.approx(min(0.1 * np.hypot(2, 2), 0.3), abs=1e-5)  # the border is 3 cells away
    assert d[0, 0] == pytest.approx(0.1, abs=1e-6)


def test_obstacle_distance_can_leave_the_outside_free():
    from sim.occupancy import obstacle_distance
    occ = np.zeros((5, 9), dtype=bool)
    occ[2, 0] = True
    d = obstacle_distance(occ, 0.1, outside_occupied=False)
    assert d[2, 8] == pytest.approx(0.8, abs=1e-6)  # to the one obstacle, not to the border
    assert obstacle_distance(occ, 0.1)[2, 8] == pytest.approx(0.1, abs=1e-6)
