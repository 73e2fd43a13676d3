"""A* planning benchmark: yellow nest to blue nest on the Eurobot table costmap at 2 cm and 1 cm.

Run: ``python -m benchmarks.bench_planning``. Prints the median time of
nav_core.planning.astar (numba) and, as the reference computed in the same
run, of a plain heapq A* in Python over the same cost model, with their
ratio; and checks that both find the same path cost.
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np

from benchmarks.support.report import Figure, format_table, median_time
from eurobot_gym.rules import NESTS, Team
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.costmap import Costmap
from nav_core.geometry import Pose2D
from nav_core.planning import GridPlanner, astar

COST_WEIGHT = 3.0
TARGET_MS = {0.02: 2.0, 0.01: 8.0}


def heapq_astar(costs: np.ndarray, start: tuple[int, int], goal: tuple[int, int], w: float) -> float:
    """Reference: a plain Python A* with heapq over the same model; returns the path cost."""
    h, wd = costs.shape
    sqrt2 = math.sqrt(2)
    moves = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
             (1, 1, sqrt2), (1, -1, sqrt2), (-1, 1, sqrt2), (-1, -1, sqrt2)]
    gx, gy = goal

    def heuristic(x, y):
        dx, dy = abs(x - gx), abs(y - gy)
        return dx + dy + (sqrt2 - 2) * min(dx, dy)

    g = {start: 0.0}
    closed = set()
    heap = [(heuristic(*start), 0.0, start)]
    while heap:
        _, gc, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            return gc
        closed.add(cur)
        x, y = cur
        for dx, dy, step in moves:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < wd and 0 <= ny < h):
                continue
            c = costs[ny, nx]
            if c >= 253 or (dx and dy and (costs[y, nx] >= 253 or costs[ny, x] >= 253)):
                continue
            cand = gc + step * (1.0 + w * c / 252.0)
            if cand < g.get((nx, ny), math.inf):
                g[(nx, ny)] = cand
                heapq.heappush(heap, (cand + heuristic(nx, ny), cand, (nx, ny)))
    return math.inf


def run() -> list[Figure]:
    figures = []
    yellow = NESTS[Team.YELLOW].centre
    blue = NESTS[Team.BLUE].centre
    t0 = time.perf_counter()
    grid = table_occupancy_grid(0.02)
    costs = Costmap(grid).costs
    astar(costs, grid.world_to_grid(*yellow), grid.world_to_grid(*blue), COST_WEIGHT)
    first_call = time.perf_counter() - t0
    figures.append(Figure("A* first call (numba compile or cache load)", first_call, "s", note="one-off"))
    for res in (0.02, 0.01):
        grid = table_occupancy_grid(res)
        costmap = Costmap(grid)
        costs = costmap.costs
        s, g = grid.world_to_grid(*yellow), grid.world_to_grid(*blue)
        result = astar(costs, s, g, COST_WEIGHT)
        t_fast = median_time(lambda: astar(costs, s, g, COST_WEIGHT), repeats=30)
        ref_cost = heapq_astar(costs, s, g, COST_WEIGHT)
        t_ref = median_time(lambda: heapq_astar(costs, s, g, COST_WEIGHT), repeats=5, warmup=1)
        planner = GridPlanner(costmap)
        t_plan = median_time(lambda: planner.plan(Pose2D(*yellow), Pose2D(*blue)), repeats=30)
        path = planner.plan(Pose2D(*yellow), Pose2D(*blue))
        label = f"{grid.info.width}x{grid.info.height} @ {res * 100:g} cm"
        same = "same cost as reference" if abs(result.cost - ref_cost) < 1e-6 * ref_cost else f"COST DIFFERS ({result.cost} vs {ref_cost})"
        figures.append(Figure(f"A* nest to nest, {label}", t_fast * 1e3, "ms", TARGET_MS[res],
                              note=f"{result.expansions} expansions; {same}"))
        figures.append(Figure(f"plain heapq A* (reference), {label}", t_ref * 1e3, "ms",
                              note=f"ratio reference / ours = {t_ref / t_fast:.1f}x"))
        figures.append(Figure(f"GridPlanner.plan (A* + shortcut + resample), {label}", t_plan * 1e3, "ms",
                              note=f"path {path.length:.3f} m, {len(path)} poses"))
    return figures


def main() -> None:
    print(format_table("Planning (A*, Eurobot table, yellow nest -> blue nest)", run()))


if __name__ == "__main__":
    main()
