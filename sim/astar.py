"""A* on an occupancy grid: 8-connected, octile heuristic, no corner cutting. Pure numpy + heapq."""

from __future__ import annotations

import heapq
import math
from typing import Callable

import numpy as np

Cell = tuple[int, int]
_SQRT2 = math.sqrt(2.0)
_MOVES = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
          (-1, -1, _SQRT2), (-1, 1, _SQRT2), (1, -1, _SQRT2), (1, 1, _SQRT2))


def _octile(a: Cell, b: Cell) -> float:
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return (dr + dc) + (_SQRT2 - 2.0) * min(dr, dc)


def astar(occupied: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
    """Shortest 8-connected path of free cells from start to goal, both included.

    occupied: bool [rows, cols] (True = blocked; use an inflated grid for a body with a radius).
    start, goal: (row, col). Diagonal moves need both orthogonal neighbours free (no corner
    cutting). Returns None when start or goal is blocked / outside, or no path exists.
    """
    rows, cols = occupied.shape
    if not (0 <= goal[0] < rows and 0 <= goal[1] < cols) or occupied[goal]:
        return None
    return astar_to_goals(occupied, start, {goal: 0.0}, lambda c: _octile(c, goal))


def astar_to_goals(occupied: np.ndarray, start: Cell, goal_cost: dict[Cell, float],
                   heuristic: Callable[[Cell], float]) -> list[Cell] | None:
    """A* from `start` to the cheapest of several goals (8-connected, no corner cutting).

    Cost = path length in cells + `goal_cost[goal]`; `heuristic(cell)` must not overestimate the
    cost to the nearest goal (its terminal cost included). The goals are joined through a virtual
    sink, so one search finds the best of them. Returns the cells start..goal, or None.
    """
    rows, cols = occupied.shape
    if not (0 <= start[0] < rows and 0 <= start[1] < cols) or occupied[start] or not goal_cost:
        return None
    blocked = occupied.tolist()  # python lists index faster than numpy scalars
    sink: Cell = (-1, -1)
    g: dict[Cell, float] = {start: 0.0}
    parent: dict[Cell, Cell] = {}
    heap = [(heuristic(start), 0.0, start)]
    closed: set[Cell] = set()
    while heap:
        _, gc, cur = heapq.heappop(heap)
        if cur == sink:
            path = [parent[sink]]
            while path[-1] != start:
                path.append(parent[path[-1]])
            return path[::-1]
        if cur in closed:
            continue
        closed.add(cur)
        tc = goal_cost.get(cur)
        if tc is not None and gc + tc < g.get(sink, math.inf):
            g[sink] = gc + tc
            parent[sink] = cur
            heapq.heappush(heap, (gc + tc, gc + tc, sink))
        r, c = cur
        for dr, dc, cost in _MOVES:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or blocked[nr][nc]:
                continue
            if dr and dc and (blocked[r][nc] or blocked[nr][c]):
                continue
            nxt = (nr, nc)
            ng = gc + cost
            if ng < g.get(nxt, math.inf):
                g[nxt] = ng
                parent[nxt] = cur
                heapq.heappush(heap, (ng + heuristic(nxt), ng, nxt))
    return None


def _segment_free(blocked: np.ndarray, a: Cell, b: Cell) -> bool:
    """Whether the straight cell segment a -> b touches only free cells (supercover sampling)."""
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) * 2 + 1
    rr = np.rint(np.linspace(a[0], b[0], n + 1)).astype(int)
    cc = np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)
    if blocked[rr, cc].any():
        return False
    # also the 4-neighbours of every step, so shortcuts never clip a blocked corner
    return not (blocked[rr[:-1], cc[1:]].any() or blocked[rr[1:], cc[:-1]].any())


def simplify(occupied: np.ndarray, path: list[Cell]) -> list[Cell]:
    """Drop intermediate waypoints while the straight shortcut stays free (greedy string pulling)."""
    if len(path) <= 2:
        return list(path)
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = i + 1
        while j + 1 < len(path) and _segment_free(occupied, path[i], path[j + 1]):
            j += 1
        out.append(path[j])
        i = j
    return out
