"""Expert A* to a viewpoint set on hand-made grids."""
import numpy as np

from bench.planner.expert import ExpertConfig, astar_to_goal_set, plan_expert, segments_free
from sim.occupancy import OccupancyGrid


def _room_with_wall():
    occ = np.zeros((60, 60), dtype=bool)  # 6 m x 6 m at 0.1 m, cell (0, 0) centred at (0, 0)
    occ[20:40, 25:35] = True  # 1 m x 2 m box centred near (3.0, 3.0)
    return OccupancyGrid(occ, 0.1, (0.0, 0.0))


def test_segments_free():
    g = _room_with_wall()
    free = segments_free(g.occupied, g, np.array([[0.5, 3.0], [0.5, 0.5]]), np.array([[5.5, 3.0], [5.5, 0.5]]))
    assert list(free) == [False, True]


def test_expert_goes_around_and_sees_the_target():
    g = _room_with_wall()
    start, target = np.array([1.0, 3.0]), np.array([4.0, 3.0])  # target hidden behind the box
    cfg = ExpertConfig(d_min=1.0, d_star=1.5, d_max=2.0)
    ep = plan_expert(g, start, target, cfg)
    assert ep is not None
    infl = g.inflate(cfg.drone_radius_m + cfg.clearance_m)
    assert segments_free(infl.occupied, infl, ep.points_world[:-1], ep.points_world[1:]).all()
    assert segments_free(g.occupied, g, ep.points_world[-1:], target)[0]  # sees the target at the end
    assert cfg.d_min <= ep.goal_distance <= cfg.d_max
    assert not segments_free(g.occupied, g, start[None], target)[0]  # it did not see it at the start


def test_goal_set_search_prefers_cheaper_goal_and_fails_when_walled_in():
    occ = np.zeros((10, 10), dtype=bool)
    path = astar_to_goal_set(occ, (0, 0), {(0, 9): 0.0, (0, 3): 100.0}, (0, 5), 5.0)
    assert path[-1] == (0, 9)
    occ[:, 5] = True
    assert astar_to_goal_set(occ, (0, 0), {(0, 9): 0.0}, (0, 9), 1.0) is None
