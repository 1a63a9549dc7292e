"""Expert A* to a viewpoint set on hand-made grids."""
import numpy as np
import pytest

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


def _double_wall_with_gap():
    occ = np.zeros((80, 80), dtype=bool)  # 8 m x 8 m at 0.1 m
    occ[0:34, 40:44] = True  # lower wall, x 4.0-4.3 m, up to y 3.3 m
    occ[46:80, 40:44] = True  # upper wall from y 4.6 m: a 1.2 m gap centred at y 3.95 m
    return OccupancyGrid(occ, 0.1, (0.0, 0.0))


def test_the_comfort_term_puts_the_expert_through_the_middle_of_a_gap():
    g = _double_wall_with_gap()
    start, target = np.array([1.5, 2.2]), np.array([6.8, 2.0])  # target behind the lower wall
    plain = plan_expert(g, start, target, ExpertConfig())
    comfy = plan_expert(g, start, target, ExpertConfig(comfort_weight=4.0, comfort_m=1.0))
    assert plain is not None and comfy is not None
    dist = g.distance_m()

    def least_clearance(points):
        ts = np.linspace(0.0, 1.0, 50)[:, None]
        pts = np.concatenate([a + ts * (b - a) for a, b in zip(points[:-1], points[1:])])
        return float(min(dist[g.world_to_cell(x, y)] for x, y in pts))

    assert least_clearance(plain.points_world) < 0.35  # string pulled tight round the gap's corner
    assert least_clearance(comfy.points_world) >= 0.5  # near the middle of the 1.2 m gap
    infl = g.inflate(0.3)
    assert segments_free(infl.occupied, infl, comfy.points_world[:-1], comfy.points_world[1:]).all()


def test_the_comfort_term_is_off_by_default_and_validated():
    assert ExpertConfig().step_cost(_double_wall_with_gap().distance_m()) is None
    cost = ExpertConfig(comfort_weight=2.0, comfort_m=0.5).step_cost(_double_wall_with_gap().distance_m())
    assert cost.min() == 1.0 and cost.max() == 3.0  # 1 far away, 1 + w on an obstacle
    with pytest.raises(ValueError, match="comfort"):
        ExpertConfig(comfort_m=0.0)
    with pytest.raises(ValueError, match="comfort"):
        ExpertConfig(comfort_weight=-1.0)


def test_the_comfort_tube_keeps_the_shortest_route_through_a_narrow_gap():
    occ = np.zeros((80, 100), dtype=bool)  # 10 m x 8 m
    occ[0:36, 40:44] = True  # a wall at x 4.0-4.3 m with a 0.9 m gap at y 3.6-4.5 m...
    occ[45:60, 40:44] = True  # ...ending at y 6.0 m, with room to go round it
    g = OccupancyGrid(occ, 0.1, (0.0, 0.0))
    start, target = np.array([1.5, 4.0]), np.array([8.5, 3.0])
    plain = plan_expert(g, start, target, ExpertConfig())
    free = plan_expert(g, start, target, ExpertConfig(comfort_weight=8.0, comfort_m=1.0))
    tubed = plan_expert(g, start, target, ExpertConfig(comfort_weight=8.0, comfort_m=1.0, comfort_tube_m=1.0))
    assert plain.points_world[:, 1].max() < 4.6  # through the gap
    assert free.points_world[:, 1].max() > 6.0  # the priced search prefers the long way round the wall
    assert tubed.points_world[:, 1].max() < 4.6  # the tube keeps it in the gap
    with pytest.raises(ValueError, match="comfort"):
        ExpertConfig(comfort_tube_m=-1.0)
