"""Global path planning on a costmap: A* over cells, and a planner that speaks metres.

The cost model (exact, and what the tests check against an independent
Dijkstra): the grid is 8-connected; a diagonal step is allowed only when both
orthogonally adjacent cells are passable (no corner cutting); cells with a
cost >= 253 (inscribed, lethal, unknown) are impassable; a step into a cell of
cost ``c`` costs its length in cells (1 or sqrt(2)) times
``1 + cost_weight * c / 252``. The heuristic is the octile distance, which is
admissible and consistent for this model, so A* returns a least-cost path.

Ties are broken deterministically: lower f, then lower h (deeper first), then
lower flat cell index.

The kernels are compiled with numba (cached on disk after the first run).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from .config import require_non_negative, require_positive, require_range
from .costmap import INSCRIBED_INFLATED_OBSTACLE, Costmap
from .geometry import Pose2D

__all__ = [
    "distance_field",
    "PlanFailureReason",
    "PlanFailure",
    "CellPath",
    "Path",
    "PlannerConfig",
    "GridPlanner",
    "astar",
]

_SQRT2 = math.sqrt(2.0)


class PlanFailureReason(enum.Enum):
    """Why no path was produced."""

    START_OFF_MAP = "start_off_map"
    GOAL_OFF_MAP = "goal_off_map"
    START_BLOCKED = "start_blocked"
    GOAL_BLOCKED = "goal_blocked"
    NO_PATH = "no_path"
    INVALID_INPUT = "invalid_input"


@dataclass(frozen=True)
class PlanFailure:
    """A typed planning failure: ``reason`` for code, ``message`` for people."""

    reason: PlanFailureReason
    message: str

    ok = False

    def __str__(self) -> str:
        return f"{self.reason.value}: {self.message}"


@dataclass(frozen=True)
class CellPath:
    """A cell path from :func:`astar`: ``cells`` (N, 2) int as (ix, iy), start first.

    cost: total path cost under the module's cost model [cell-length units];
    expansions: number of cells A* closed (a measure of the search effort).
    """

    cells: np.ndarray
    cost: float
    expansions: int = 0

    ok = True

    def __len__(self) -> int:
        return len(self.cells)


@dataclass(frozen=True)
class Path:
    """A path in the map frame (nav_msgs/Path): ``poses`` (N, 3) of [x, y, yaw] [m, rad].

    Each yaw points along the path to the next pose; the last pose carries the
    goal's yaw. ``cost`` is the A* cost of the cell path it came from.
    """

    poses: np.ndarray
    cost: float = 0.0
    frame_id: str = "map"
    _length: float = field(default=-1.0, repr=False, compare=False)

    ok = True

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
            raise ValueError(f"poses must be a non-empty (N, 3) array (got shape {poses.shape})")
        poses.flags.writeable = False
        object.__setattr__(self, "poses", poses)

    @property
    def xy(self) -> np.ndarray:
        """(N, 2) positions [m]."""
        return self.poses[:, :2]

    @property
    def length(self) -> float:
        """Arc length of the polyline [m] (worked out at the first call)."""
        if self._length < 0.0:
            seg = self.poses[1:, :2] - self.poses[:-1, :2]  # np.diff, without its overhead
            object.__setattr__(self, "_length", float(np.hypot(seg[:, 0], seg[:, 1]).sum()))
        return self._length

    @property
    def goal(self) -> Pose2D:
        """The last pose."""
        return Pose2D.from_array(self.poses[-1])

    def __len__(self) -> int:
        return len(self.poses)

    @classmethod
    def from_xy(cls, xy: np.ndarray, goal_yaw: float | None = None, cost: float = 0.0) -> "Path":
        """A path through the (N, 2) points [m], with yaws along the segments."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return cls(_poses_from_xy(xy, goal_yaw), cost)


def _poses_from_xy(xy: np.ndarray, goal_yaw: float | None) -> np.ndarray:
    poses = np.empty((len(xy), 3))
    poses[:, :2] = xy
    if len(xy) > 1:
        d = xy[1:] - xy[:-1]
        poses[:-1, 2] = np.arctan2(d[:, 1], d[:, 0])
        poses[-1, 2] = poses[-2, 2] if goal_yaw is None else goal_yaw
    else:
        poses[0, 2] = 0.0 if goal_yaw is None else goal_yaw
    return poses


# --- numba kernels -------------------------------------------------------------

# The open list is a binary heap of cells with their keys (f, h) stored beside them, so sifting
# compares neighbouring slots instead of looking each cell's keys up; ``pos`` maps a cell to its
# slot for the decrease-key. Ties: lower f, then lower h, then lower cell index.

@numba.njit(cache=True, inline="always")
def _heap_less(fa, ha, a, fb, hb, b) -> bool:
    if fa != fb:
        return fa < fb
    if ha != hb:
        return ha < hb
    return a < b


@numba.njit(cache=True, inline="always")
def _sift_up(heap, hf, hh, pos, i):
    node, nf, nh = heap[i], hf[i], hh[i]
    while i > 0:
        parent = (i - 1) >> 1
        if _heap_less(nf, nh, node, hf[parent], hh[parent], heap[parent]):
            heap[i], hf[i], hh[i] = heap[parent], hf[parent], hh[parent]
            pos[heap[i]] = i
            i = parent
        else:
            break
    heap[i], hf[i], hh[i] = node, nf, nh
    pos[node] = i


@numba.njit(cache=True, inline="always")
def _sift_down(heap, hf, hh, pos, i, size):
    node, nf, nh = heap[i], hf[i], hh[i]
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        right = child + 1
        if right < size and _heap_less(hf[right], hh[right], heap[right], hf[child], hh[child], heap[child]):
            child = right
        if _heap_less(hf[child], hh[child], heap[child], nf, nh, node):
            heap[i], hf[i], hh[i] = heap[child], hf[child], hh[child]
            pos[heap[i]] = i
            i = child
        else:
            break
    heap[i], hf[i], hh[i] = node, nf, nh
    pos[node] = i


@numba.njit(cache=True)
def _astar_kernel(costs, sx, sy, gx, gy, cost_weight, g, parent, closed):
    """A* from (sx, sy) to (gx, gy); fills g, parent, closed; returns (found, expansions).

    ``g`` must hold +inf, ``parent`` -1 and ``closed`` 0 on entry. When the goal
    is unreachable every reachable cell ends closed with its least cost in g.
    """
    n = costs.shape[0] * costs.shape[1]
    h = np.empty(n, dtype=np.float64)
    heap = np.empty(n, dtype=np.int64)
    hf = np.empty(n, dtype=np.float64)
    hh = np.empty(n, dtype=np.float64)
    pos = np.full(n, -1, dtype=np.int64)
    touched = np.empty(n, dtype=np.int64)
    found, expansions, _ = _astar_core(costs, sx, sy, gx, gy, cost_weight, g, parent, closed, h, heap, hf, hh, pos,
                                       touched)
    return found, expansions


@numba.njit(cache=True)
def _astar_core(costs, sx, sy, gx, gy, cost_weight, g, parent, closed, h, heap, hf, hh, pos, touched):
    """:func:`_astar_kernel` on scratch arrays: ``pos`` must hold -1 on entry (``h``, ``heap``,
    ``hf``, ``hh`` anything); the cells whose g it sets are listed in ``touched``.

    Returns (found, expansions, number of touched cells): resetting those
    cells of g, parent, closed and pos readies the arrays for the next search.
    """
    height, width = costs.shape
    scale = cost_weight / 252.0
    diag = 1.4142135623730951
    start = sy * width + sx
    goal = gy * width + gx
    g[start] = 0.0
    touched[0] = start
    n_touched = 1
    ddx = abs(sx - gx)
    ddy = abs(sy - gy)
    h[start] = (ddx + ddy) + (diag - 2.0) * min(ddx, ddy)
    heap[0], hf[0], hh[0] = start, h[start], h[start]
    pos[start] = 0
    size = 1
    expansions = 0
    while size > 0:
        cur = heap[0]
        size -= 1
        pos[cur] = -1
        if size > 0:
            heap[0], hf[0], hh[0] = heap[size], hf[size], hh[size]
            _sift_down(heap, hf, hh, pos, 0, size)
        closed[cur] = 1
        expansions += 1
        if cur == goal:
            return True, expansions, n_touched
        cy = cur // width
        cx = cur - cy * width
        gcur = g[cur]
        for k in range(8):  # right, left, up, down, then the diagonals (+x+y, +x-y, -x+y, -x-y)
            if k < 4:
                dx = 1 if k == 0 else (-1 if k == 1 else 0)
                dy = 0 if k < 2 else (1 if k == 2 else -1)
            else:
                dx = 1 if k < 6 else -1
                dy = 1 if k % 2 == 0 else -1
            nx = cx + dx
            ny = cy + dy
            if nx < 0 or ny < 0 or nx >= width or ny >= height:
                continue
            c = costs[ny, nx]
            if c >= 253:
                continue
            if k >= 4:
                if costs[cy, nx] >= 253 or costs[ny, cx] >= 253:
                    continue
                step = diag
            else:
                step = 1.0
            nb = ny * width + nx
            if closed[nb]:
                continue
            cand = gcur + step * (1.0 + scale * c)
            if cand < g[nb]:
                first = g[nb] == np.inf
                g[nb] = cand
                parent[nb] = cur
                if first:
                    touched[n_touched] = nb
                    n_touched += 1
                    ex = abs(nx - gx)
                    ey = abs(ny - gy)
                    h[nb] = (ex + ey) + (diag - 2.0) * min(ex, ey)
                slot = pos[nb]
                if slot < 0:  # a new entry at the end, else a decrease-key where it stands
                    slot = size
                    size += 1
                heap[slot], hf[slot], hh[slot] = nb, cand + h[nb], h[nb]
                _sift_up(heap, hf, hh, pos, slot)
    return False, expansions, n_touched


@numba.njit(cache=True)
def _forget_search(g, parent, closed, pos, touched, count):
    """Reset the cells a search touched: g +inf, parent -1, closed 0, pos -1."""
    for k in range(count):
        c = touched[k]
        g[c] = np.inf
        parent[c] = -1
        closed[c] = 0
        pos[c] = -1


@numba.njit(cache=True)
def _trace(parent, goal, width):
    n = 0
    cur = goal
    while cur >= 0:
        n += 1
        cur = parent[cur]
    out = np.empty((n, 2), dtype=np.int64)
    cur = goal
    for i in range(n - 1, -1, -1):
        out[i, 0] = cur % width
        out[i, 1] = cur // width
        cur = parent[cur]
    return out


@numba.njit(cache=True)
def _line_max_cost(costs, x0, y0, x1, y1):
    """Highest cost over the cells a segment between two cell centres touches.

    A supercover walk: when the segment passes exactly through a cell corner,
    both cells beside the corner count, so a line never slips between two
    diagonal obstacles.
    """
    dx = x1 - x0
    dy = y1 - y0
    nx = abs(dx)
    ny = abs(dy)
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    x = x0
    y = y0
    worst = costs[y, x]
    ix = 0
    iy = 0
    while ix < nx or iy < ny:
        # compare (ix + 0.5) / nx with (iy + 0.5) / ny without division
        decision = (1 + 2 * ix) * ny - (1 + 2 * iy) * nx
        if decision == 0:
            a = costs[y, x + sx]
            b = costs[y + sy, x]
            if a > worst:
                worst = a
            if b > worst:
                worst = b
            x += sx
            y += sy
            ix += 1
            iy += 1
        elif decision < 0:
            x += sx
            ix += 1
        else:
            y += sy
            iy += 1
        c = costs[y, x]
        if c > worst:
            worst = c
    return worst


@numba.njit(cache=True)
def _shortcut(costs, cells):
    """Indices of the cells kept by greedy line-of-sight shortcutting.

    A segment may replace the sub-path between two kept cells only if it
    touches no cell costlier than the costliest cell of that sub-path, so a
    shortcut never brings the robot closer to an obstacle than A*'s path did.
    """
    n = cells.shape[0]
    keep = np.empty(n, dtype=np.int64)
    m = 0
    i = 0
    keep[m] = 0
    m += 1
    while i < n - 1:
        best = i + 1
        worst = max(costs[cells[i, 1], cells[i, 0]], costs[cells[i + 1, 1], cells[i + 1, 0]])
        j = i + 2
        while j < n:
            c = costs[cells[j, 1], cells[j, 0]]
            if c > worst:
                worst = c
            if _line_max_cost(costs, cells[i, 0], cells[i, 1], cells[j, 0], cells[j, 1]) > worst:
                break
            best = j
            j += 1
        keep[m] = best
        m += 1
        i = best
    return keep[:m]


# --- cell-level API -------------------------------------------------------------


def _validate_cell(cell: tuple[int, int], shape: tuple[int, int], what: str) -> PlanFailure | None:
    ix, iy = int(cell[0]), int(cell[1])
    if not (0 <= ix < shape[1] and 0 <= iy < shape[0]):
        reason = PlanFailureReason.START_OFF_MAP if what == "start" else PlanFailureReason.GOAL_OFF_MAP
        return PlanFailure(reason, f"{what} cell {(ix, iy)} lies off the {shape[1]}x{shape[0]} grid")
    return None


def _search(costs: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cost_weight: float):
    n = costs.size
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.uint8)
    found, expansions = _astar_kernel(
        costs, int(start[0]), int(start[1]), int(goal[0]), int(goal[1]),
        float(cost_weight), g, parent, closed,
    )
    return found, expansions, g, parent, closed


def astar(
    costs: np.ndarray,
    start_cell: tuple[int, int],
    goal_cell: tuple[int, int],
    cost_weight: float = 3.0,
) -> CellPath | PlanFailure:
    """Least-cost 8-connected path over a uint8 cost grid ``costs[iy, ix]``.

    start_cell, goal_cell: ``(ix, iy)``; cost_weight: how much a cell's cost
    lengthens a step into it (see the module docstring). Returns the
    :class:`CellPath` or a :class:`PlanFailure` naming the reason.
    """
    costs = np.ascontiguousarray(costs, dtype=np.uint8)
    if costs.ndim != 2 or costs.size == 0:
        return PlanFailure(PlanFailureReason.INVALID_INPUT, f"costs must be a 2D grid (got {costs.shape})")
    if not (math.isfinite(cost_weight) and cost_weight >= 0):
        return PlanFailure(PlanFailureReason.INVALID_INPUT, f"cost_weight must be >= 0 (got {cost_weight!r})")
    for cell, what in ((start_cell, "start"), (goal_cell, "goal")):
        failure = _validate_cell(cell, costs.shape, what)
        if failure is not None:
            return failure
    sx, sy = int(start_cell[0]), int(start_cell[1])
    gx, gy = int(goal_cell[0]), int(goal_cell[1])
    if costs[sy, sx] >= INSCRIBED_INFLATED_OBSTACLE:
        return PlanFailure(PlanFailureReason.START_BLOCKED, f"start cell {(sx, sy)} has cost {costs[sy, sx]}")
    if costs[gy, gx] >= INSCRIBED_INFLATED_OBSTACLE:
        return PlanFailure(PlanFailureReason.GOAL_BLOCKED, f"goal cell {(gx, gy)} has cost {costs[gy, gx]}")
    found, expansions, g, parent, _ = _search(costs, (sx, sy), (gx, gy), cost_weight)
    if not found:
        return PlanFailure(
            PlanFailureReason.NO_PATH,
            f"no path from {(sx, sy)} to {(gx, gy)} ({expansions} cells reachable)",
        )
    goal = gy * costs.shape[1] + gx
    return CellPath(_trace(parent, goal, costs.shape[1]), float(g[goal]), int(expansions))


def distance_field(costs: np.ndarray, start_cell: tuple[int, int], cost_weight: float = 0.0) -> np.ndarray:
    """Least path cost from ``start_cell`` to every cell, under the module's cost model.

    (H, W) float64 in cell-length units (+inf where unreachable); with
    cost_weight 0 it is the 8-connected shortest path length in cells, so
    multiplying by the resolution gives metres. The search is A* towards no
    goal: with a consistent heuristic every reachable cell closes with its
    least cost, so the same kernel serves as Dijkstra.
    """
    costs = np.ascontiguousarray(costs, dtype=np.uint8)
    failure = _validate_cell(start_cell, costs.shape, "start")
    if failure is not None:
        raise ValueError(failure.message)
    g = np.full(costs.size, np.inf)
    if costs[int(start_cell[1]), int(start_cell[0])] >= INSCRIBED_INFLATED_OBSTACLE:
        return g.reshape(costs.shape)
    parent = np.full(costs.size, -1, dtype=np.int64)
    closed = np.zeros(costs.size, dtype=np.uint8)
    _astar_kernel(costs, int(start_cell[0]), int(start_cell[1]), -1, -1, float(cost_weight), g, parent, closed)
    return g.reshape(costs.shape)


# --- planner in metres ------------------------------------------------------------


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the global planner (Nav2's planner_server section).

    cost_weight: how strongly inflated cost lengthens a step (0 = shortest
        path, ignoring inflation) [-].
    start_escape_radius: a start inside the inflation (impassable) escapes to
        the nearest passable cell within this distance [m]; 0 disables.
    goal_tolerance: if the goal cell is impassable or unreachable, plan to the
        nearest reachable passable cell within this distance [m] (Nav2's
        ``tolerance``), preferring cells where the footprint cannot collide
        whatever its heading; 0 disables. The same preference applies to a
        start that escapes the inflation.
    use_shortcutting: replace stair-steps by straight segments where the line
        of sight is no costlier than A*'s own path.
    path_spacing: distance between consecutive poses of the output path [m].
    """

    cost_weight: float = 3.0
    start_escape_radius: float = 0.30
    goal_tolerance: float = 0.10
    use_shortcutting: bool = True
    path_spacing: float = 0.05

    def __post_init__(self) -> None:
        require_non_negative("cost_weight", self.cost_weight)
        require_non_negative("start_escape_radius", self.start_escape_radius)
        require_non_negative("goal_tolerance", self.goal_tolerance)
        # the output path holds length / path_spacing poses: 1 mm keeps a 10 m path at 10 000
        require_range("path_spacing", self.path_spacing, 1e-3, 10.0, "m")


class GridPlanner:
    """A* on a :class:`Costmap`, in metres: the seed's nav2_global_planner role.

    ``plan(start, goal)`` returns a :class:`Path` in the map frame that starts
    at the start position and ends at the goal (or at the substitute goal cell
    chosen within ``goal_tolerance``), or a :class:`PlanFailure`.
    """

    def __init__(self, costmap: Costmap, config: PlannerConfig | None = None) -> None:
        self.costmap = costmap
        self.config = config or PlannerConfig()
        self.last_expansions = 0
        self._scratch: list | None = None  # the search's arrays, kept between plans (see _search_reusing)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_scratch"] = None  # made again on the next plan
        return state

    def _search_reusing(self, costs: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cost_weight: float):
        """:func:`_search` on arrays kept from the previous plan, reset where that search touched
        them instead of allocated and filled anew (the same results)."""
        n = costs.size
        sc = self._scratch
        if sc is None or sc[0].size != n:
            sc = self._scratch = [np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.uint8),
                                  np.empty(n), np.empty(n, dtype=np.int64), np.empty(n), np.empty(n),
                                  np.full(n, -1, dtype=np.int64), np.empty(n, dtype=np.int64), 0]
        g, parent, closed, h, heap, hf, hh, pos, touched, count = sc
        if count:
            _forget_search(g, parent, closed, pos, touched, count)
        found, expansions, sc[9] = _astar_core(costs, int(start[0]), int(start[1]), int(goal[0]), int(goal[1]),
                                               float(cost_weight), g, parent, closed, h, heap, hf, hh, pos, touched)
        return found, expansions, g, parent, closed

    def plan(self, start: Pose2D, goal: Pose2D) -> Path | PlanFailure:
        """Plan from ``start`` to ``goal`` (map frame) on the costmap's current costs."""
        for pose, what in ((start, "start"), (goal, "goal")):
            if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta)):
                return PlanFailure(PlanFailureReason.INVALID_INPUT, f"{what} pose {pose} is not finite")
        cfg = self.config
        costs = self.costmap.costs
        info = self.costmap.info
        s_cell = info.world_to_grid(start.x, start.y)
        g_cell = info.world_to_grid(goal.x, goal.y)
        for pose, cell, what in ((start, s_cell, "start"), (goal, g_cell, "goal")):
            failure = _validate_cell(cell, costs.shape, what)
            if failure is not None:
                return PlanFailure(failure.reason, f"{what} ({pose.x:.3f}, {pose.y:.3f}) m lies off the map")
        if costs[s_cell[1], s_cell[0]] >= INSCRIBED_INFLATED_OBSTACLE:
            escaped = self._nearest_passable(costs, (start.x, start.y), cfg.start_escape_radius)
            if escaped is None:
                return PlanFailure(
                    PlanFailureReason.START_BLOCKED,
                    f"start ({start.x:.3f}, {start.y:.3f}) m is in collision and no passable cell "
                    f"lies within start_escape_radius={cfg.start_escape_radius} m",
                )
            s_cell = escaped
        goal_exact = True
        target = g_cell
        if costs[g_cell[1], g_cell[0]] >= INSCRIBED_INFLATED_OBSTACLE:
            target = self._nearest_passable(costs, (goal.x, goal.y), cfg.goal_tolerance)
            goal_exact = False
            if target is None:
                return PlanFailure(
                    PlanFailureReason.GOAL_BLOCKED,
                    f"goal ({goal.x:.3f}, {goal.y:.3f}) m is in collision and no passable cell "
                    f"lies within goal_tolerance={cfg.goal_tolerance} m",
                )
        found, expansions, g, parent, closed = self._search_reusing(costs, s_cell, target, cfg.cost_weight)
        self.last_expansions = int(expansions)
        width = costs.shape[1]
        if not found:
            # every reachable cell is now closed: take the nearest one to the goal in tolerance
            target = self._nearest_reachable(closed.reshape(costs.shape), (goal.x, goal.y), cfg.goal_tolerance)
            goal_exact = False
            if target is None:
                return PlanFailure(
                    PlanFailureReason.NO_PATH,
                    f"no path from ({start.x:.3f}, {start.y:.3f}) to ({goal.x:.3f}, {goal.y:.3f}) m "
                    f"({expansions} cells reachable, none within goal_tolerance={cfg.goal_tolerance} m)",
                )
        goal_index = target[1] * width + target[0]
        cells = _trace(parent, goal_index, width)
        return self._to_path(costs, cells, float(g[goal_index]), start, goal, goal_exact)

    def _to_path(self, costs, cells, cost, start: Pose2D, goal: Pose2D, goal_exact: bool) -> Path:
        cfg = self.config
        if cfg.use_shortcutting and len(cells) > 2:
            cells = cells[_shortcut(costs, cells)]
        info = self.costmap.info
        return Path(_path_poses(cells, info.resolution, info.origin.x, info.origin.y, start.x, start.y, goal.x,
                                goal.y, goal_exact, cfg.path_spacing, goal.theta), cost)

    def _nearest_passable(self, costs, xy, radius: float) -> tuple[int, int] | None:
        return self._nearest_safe(costs, _NO_CLOSED, xy, radius)

    def _nearest_reachable(self, closed, xy, radius: float) -> tuple[int, int] | None:
        return self._nearest_safe(self.costmap.costs, closed, xy, radius)

    def _nearest_safe(self, costs, closed, xy, radius: float) -> tuple[int, int] | None:
        """Nearest cell within ``radius`` [m] of map point ``xy`` that is passable (below the
        inscribed cost), or, with a non-empty ``closed`` array ((H, W), the search's), reachable,
        preferring cells where no heading of the footprint collides (ties: lowest row, then column).

        A substitute goal below the circumscribed cost is collision-free
        whatever the robot's heading on arrival; only when none lies within
        ``radius`` is a cell inside the circumscribed radius accepted.
        """
        if radius <= 0:
            return None
        info = self.costmap.info
        lo = info.world_to_grid(xy[0] - radius, xy[1] - radius)
        hi = info.world_to_grid(xy[0] + radius, xy[1] + radius)
        ix0, iy0 = max(0, lo[0]), max(0, lo[1])
        ix1, iy1 = min(info.width - 1, hi[0]), min(info.height - 1, hi[1])
        if ix0 > ix1 or iy0 > iy1:
            return None
        args = (costs, closed, closed.size > 0, info.origin.x, info.origin.y, info.resolution, float(xy[0]),
                float(xy[1]), float(radius), ix0, iy0, ix1, iy1)
        for limit in (self.costmap.circumscribed_cost, 256):
            k = _nearest_cell(*args, limit)
            if k >= 0:
                return k % costs.shape[1], k // costs.shape[1]
        return None


_NO_CLOSED = np.zeros((0, 0), dtype=np.uint8)


@numba.njit(cache=True)
def _nearest_cell(costs, closed, use_closed, ox, oy, res, x, y, radius, ix0, iy0, ix1, iy1, limit):
    """Flat index of the cell in columns ix0..ix1, rows iy0..iy1 whose centre lies nearest to map
    point (x, y) and within ``radius``, among the passable ones (cost below the inscribed cost;
    with ``use_closed``, those closed in the search instead) whose cost is below ``limit``;
    ties go to the lowest row, then column; -1 when there is none."""
    best = -1
    best_d2 = np.inf
    r2 = radius * radius
    for iy in range(iy0, iy1 + 1):
        cy = oy + (iy + 0.5) * res - y
        for ix in range(ix0, ix1 + 1):
            c = costs[iy, ix]
            if c >= limit:
                continue
            if use_closed:
                if closed[iy, ix] == 0:
                    continue
            elif c >= INSCRIBED_INFLATED_OBSTACLE:
                continue
            cx = ox + (ix + 0.5) * res - x
            d2 = cy * cy + cx * cx
            if d2 <= r2 and d2 < best_d2:
                best_d2 = d2
                best = iy * costs.shape[1] + ix
    return best


@numba.njit(cache=True)
def _path_poses(cells, res, ox, oy, sx, sy, gx, gy, goal_exact, spacing, goal_yaw):
    """The poses (N, 3) of a cell path: points every ``spacing`` [m] of arc along the polyline
    through the cell centres (the first point moved to the start (sx, sy), the last to the goal
    (gx, gy) when ``goal_exact``), both ends kept, each yaw towards the next point and the last
    one ``goal_yaw``. Points closer than 1e-12 m to the one before are dropped first."""
    k = cells.shape[0]
    px = np.empty(k)
    py = np.empty(k)
    for i in range(k):
        px[i] = (cells[i, 0] + 0.5) * res + ox
        py[i] = (cells[i, 1] + 0.5) * res + oy
    px[0] = sx
    py[0] = sy
    if goal_exact:
        px[k - 1] = gx
        py[k - 1] = gy
    # the distinct points and their arc lengths
    s = np.empty(k)
    s[0] = 0.0
    m = 1
    for i in range(1, k):
        d = math.hypot(px[i] - px[i - 1], py[i] - py[i - 1])
        if d > 1e-12:
            px[m] = px[i]
            py[m] = py[i]
            s[m] = s[m - 1] + d
            m += 1
    if m < 2:
        poses = np.empty((1, 3))
        poses[0, 0] = px[0]
        poses[0, 1] = py[0]
        poses[0, 2] = goal_yaw
        return poses
    total = s[m - 1]
    n = max(1, int(math.ceil(total / spacing)))
    step = total / n
    poses = np.empty((n + 1, 3))
    j = 0  # the segment s[j] <= t < s[j + 1], as np.interp finds it
    for i in range(n + 1):
        if i == n:
            poses[i, 0] = px[m - 1]
            poses[i, 1] = py[m - 1]
            break
        t = i * step
        while j < m - 2 and s[j + 1] <= t:
            j += 1
        u = t - s[j]
        ds = s[j + 1] - s[j]
        poses[i, 0] = (px[j + 1] - px[j]) / ds * u + px[j]
        poses[i, 1] = (py[j + 1] - py[j]) / ds * u + py[j]
    for i in range(n):
        poses[i, 2] = math.atan2(poses[i + 1, 1] - poses[i, 1], poses[i + 1, 0] - poses[i, 0])
    poses[n, 2] = goal_yaw
    return poses
