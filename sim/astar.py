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
                   heuristic: Callable[[Cell], float], step_cost: np.ndarray | None = None) -> list[Cell] | None:
    """A* from `start` to the cheapest of several goals (8-connected, no corner cutting).

    Cost = path length in cells + `goal_cost[goal]`; `heuristic(cell)` must not overestimate the
    cost to the nearest goal (its terminal cost included). The goals are joined through a virtual
    sink, so one search finds the best of them. Returns the cells start..goal, or None.
    `step_cost`: optional float [rows, cols] multipliers >= 1 of the length of a move, which pays
    the mean of its two cells' values (e.g. a price for passing near obstacles); a length-based
    heuristic stays admissible.
    """
    rows, cols = occupied.shape
    if not (0 <= start[0] < rows and 0 <= start[1] < cols) or occupied[start] or not goal_cost:
        return None
    if step_cost is not None:
        if step_cost.shape != occupied.shape or not np.all(step_cost >= 1.0):
            raise ValueError(f"step_cost must be {occupied.shape} multipliers >= 1, got shape {step_cost.shape}")
        weight = (0.5 * np.asarray(step_cost, dtype=np.float64)).tolist()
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
            ng = gc + (cost if step_cost is None else cost * (weight[r][c] + weight[nr][nc]))
            if ng < g.get(nxt, math.inf):
                g[nxt] = ng
                parent[nxt] = cur
                heapq.heappush(heap, (ng + heuristic(nxt), ng, nxt))
    return None


def _segment_cells(a: Cell, b: Cell) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the samples of the straight cell segment a -> b (every half cell)."""
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) * 2 + 1
    return (np.rint(np.linspace(a[0], b[0], n + 1)).astype(int), np.rint(np.linspace(a[1], b[1], n + 1)).astype(int))


def _segment_free(blocked: np.ndarray, a: Cell, b: Cell) -> bool:
    """Whether the straight cell segment a -> b touches only free cells (supercover sampling)."""
    rr, cc = _segment_cells(a, b)
    if blocked[rr, cc].any():
        return False
    # also the 4-neighbours of every step, so shortcuts never clip a blocked corner
    return not (blocked[rr[:-1], cc[1:]].any() or blocked[rr[1:], cc[:-1]].any())


def simplify(occupied: np.ndarray, path: list[Cell], clearance: np.ndarray | None = None,
             clearance_cap: float = math.inf) -> list[Cell]:
    """Drop intermediate waypoints while the straight shortcut stays free (greedy string pulling).

    With `clearance` (float [rows, cols], e.g. metres to the nearest obstacle), a shortcut must
    also keep, at every fraction of its length, at least min(`clearance_cap`, the clearance of the
    stretch it replaces at the same fraction of that stretch's length), less one cell's worth of
    rounding: the pulled string keeps the clearance the search paid for instead of being drawn
    tight against the obstacles. Without it, plain string pulling.
    """
    if len(path) <= 2:
        return list(path)
    if clearance is not None and clearance.shape != occupied.shape:
        raise ValueError(f"clearance must have the grid's shape {occupied.shape}, got {clearance.shape}")
    if clearance is not None:
        cells = np.asarray(path, dtype=np.float64)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cells, axis=0), axis=1))])
        along = np.minimum(np.array([clearance[c] for c in path], dtype=np.float64), clearance_cap)
        slack = float(np.max(np.abs(np.diff(clearance, axis=0)), initial=0.0))

    def ok(i: int, k: int) -> bool:
        if not _segment_free(occupied, path[i], path[k]):
            return False
        if clearance is None:
            return True
        rr, cc = _segment_cells(path[i], path[k])
        frac = (arc[i:k + 1] - arc[i]) / max(arc[k] - arc[i], 1e-9)
        need = np.interp(np.linspace(0.0, 1.0, len(rr)), frac, along[i:k + 1]) - slack
        return bool(np.all(clearance[rr, cc] >= need))

    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = i + 1
        while j + 1 < len(path) and ok(i, j + 1):
            j += 1
        out.append(path[j])
        i = j
    return out
