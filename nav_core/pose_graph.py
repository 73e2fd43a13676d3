"""A 2D pose graph (SE(2) nodes, relative-pose edges) and its sparse Levenberg-Marquardt optimiser.

The graph is the back end of :mod:`nav_core.slam`: nodes are robot poses in
the map frame, edges are measured poses of one node in the frame of another
(``z = x_i^-1 x_j``), each with a 3 x 3 information matrix over (x, y, theta)
in the frame of ``z``. Optimisation minimises the sum of the squared
Mahalanobis errors, robust edges (loop closures) under a Huber kernel so
that one wrong match cannot drag the whole trajectory, with Gauss-Newton
steps damped Levenberg-Marquardt style; the normal equations are sparse
(3 x 3 blocks, one per node pair joined by an edge) and solved with
scipy.sparse. Fixed nodes (by default the first) hold the gauge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu, spsolve

from .geometry import Pose2D

__all__ = ["PoseGraph", "PoseGraphResult", "information_matrix", "relative_pose_error"]


@dataclass(frozen=True)
class PoseGraphResult:
    """Outcome of :meth:`PoseGraph.optimize`.

    iterations: LM iterations run; initial_cost, final_cost: the (robust) sum of
    squared Mahalanobis errors before and after [-]; converged: the last step
    changed no pose by more than the tolerance.
    """

    iterations: int
    initial_cost: float
    final_cost: float
    converged: bool


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def relative_pose_error(xi: np.ndarray, xj: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Errors (E, 3) of edges: ``z^-1 (x_i^-1 x_j)`` as (x, y, theta), for (E, 3) arrays of poses."""
    ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
    cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
    dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
    # x_i^-1 x_j, translation part, minus z's translation, rotated into z's frame
    lx = ci * dx + si * dy - z[:, 0]
    ly = -si * dx + ci * dy - z[:, 1]
    return np.column_stack((cz * lx + sz * ly, -sz * lx + cz * ly, _wrap(xj[:, 2] - xi[:, 2] - z[:, 2])))


class PoseGraph:
    """Nodes (poses in the map frame [m, rad]) and relative-pose edges; :meth:`optimize` moves the nodes."""

    def __init__(self) -> None:
        self._poses: list[tuple[float, float, float]] = []
        self._edges_i: list[int] = []
        self._edges_j: list[int] = []
        self._z: list[tuple[float, float, float]] = []
        self._info: list[np.ndarray] = []
        self._robust: list[bool] = []
        # the edges as arrays with room to grow (rows [:n_edges] valid), appended to by add_edge and
        # rebuilt after a removal or a scaling
        self._arrays: tuple[np.ndarray, ...] | None = None
        self.fixed: set[int] = {0}

    # --- building ---
    def add_node(self, pose: Pose2D) -> int:
        """A new node at ``pose``; returns its index."""
        self._poses.append((pose.x, pose.y, pose.theta))
        return len(self._poses) - 1

    def add_edge(
        self, i: int, j: int, measurement: Pose2D, information: np.ndarray, robust: bool = False
    ) -> int:
        """An edge saying node ``j`` lies at ``measurement`` in node ``i``'s frame; returns its index.

        information: 3 x 3 symmetric positive (semi-)definite matrix over the
        error (x [m], y [m], theta [rad]) in the measurement's frame.
        robust: the edge's error goes through the Huber kernel (loop closures).
        """
        n = len(self._poses)
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"an edge joins two different existing nodes (got {i}, {j} of {n})")
        info = np.array(information, dtype=np.float64)  # a copy: the edge arrays are kept
        if info.shape != (3, 3) or not np.all(np.isfinite(info)) or not np.allclose(info, info.T):
            raise ValueError("information must be a finite symmetric 3 x 3 matrix")
        self._edges_i.append(i)
        self._edges_j.append(j)
        self._z.append((measurement.x, measurement.y, measurement.theta))
        self._info.append(info)
        self._robust.append(robust)
        arrays = self._arrays
        k = len(self._z) - 1
        if arrays is not None and k < len(arrays[0]):
            ai, aj, az, ainfo, arobust = arrays
            ai[k], aj[k], az[k], ainfo[k], arobust[k] = i, j, self._z[k], info, robust
        else:
            self._arrays = None
        return k

    def remove_edge(self, k: int) -> None:
        """Drop edge ``k``; the edges after it move one index down."""
        if not 0 <= k < len(self._z):
            raise IndexError(f"no edge {k} (the graph has {len(self._z)})")
        for edges in (self._edges_i, self._edges_j, self._z, self._info, self._robust):
            del edges[k]
        self._arrays = None

    def scale(self, factor: float, x0: float = 0.0, y0: float = 0.0) -> None:
        """Scale the graph's geometry: node positions about (x0, y0) [m] and every edge's measured
        translation by ``factor`` (headings unchanged), so a consistent graph stays consistent."""
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"the scale factor must be positive and finite (got {factor!r})")
        self._poses = [(x0 + factor * (x - x0), y0 + factor * (y - y0), t) for x, y, t in self._poses]
        self._z = [(factor * x, factor * y, t) for x, y, t in self._z]
        self._arrays = None

    # --- reading ---
    @property
    def n_nodes(self) -> int:
        return len(self._poses)

    @property
    def n_edges(self) -> int:
        return len(self._z)

    def pose(self, i: int) -> Pose2D:
        """Node ``i``'s pose in the map frame [m, rad]."""
        x, y, t = self._poses[i]
        return Pose2D(x, y, t)

    def poses(self) -> np.ndarray:
        """All node poses, (N, 3) rows of (x [m], y [m], theta [rad])."""
        return np.array(self._poses, dtype=np.float64).reshape(-1, 3)

    def set_poses(self, poses: np.ndarray) -> None:
        """Replace all node poses ((N, 3), as :meth:`poses` returns)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape != (self.n_nodes, 3):
            raise ValueError(f"expected ({self.n_nodes}, 3) poses (got {poses.shape})")
        self._poses = [tuple(p) for p in poses.tolist()]

    def _edge_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The edges as arrays (node i, node j, measurement (E, 3), information (E, 3, 3), robust): views of
        buffers kept with room to grow, so that adding an edge writes one row (read-only)."""
        m = len(self._z)
        arrays = self._arrays
        if arrays is None:
            capacity = max(16, 2 * m)
            ai, aj = np.zeros(capacity, dtype=np.int64), np.zeros(capacity, dtype=np.int64)
            az, ainfo = np.zeros((capacity, 3)), np.zeros((capacity, 3, 3))
            arobust = np.zeros(capacity, dtype=np.bool_)
            if m:
                ai[:m], aj[:m] = self._edges_i, self._edges_j
                az[:m], ainfo[:m], arobust[:m] = self._z, self._info, self._robust
            arrays = self._arrays = (ai, aj, az, ainfo, arobust)
        views = tuple(a[:m] for a in arrays)
        for v in views:
            v.flags.writeable = False
        return views

    def edge_errors(self) -> np.ndarray:
        """The (E, 3) edge errors at the current poses (see :func:`relative_pose_error`)."""
        x = self.poses()
        i, j, z, _, _ = self._edge_arrays()
        return relative_pose_error(x[i], x[j], z)

    # --- optimisation ---
    def optimize(
        self,
        max_iterations: int = 20,
        huber_delta: float = 3.0,
        tolerance: float = 1e-6,
        initial_damping: float = 1e-4,
    ) -> PoseGraphResult:
        """Levenberg-Marquardt over the free nodes; returns what it did.

        huber_delta: Mahalanobis distance [-] beyond which a robust edge's cost
        grows linearly instead of quadratically. tolerance: stop once no pose
        moves by more than this (metres and radians alike).
        """
        n, m = self.n_nodes, self.n_edges
        if n == 0 or m == 0:
            return PoseGraphResult(0, 0.0, 0.0, True)
        x = self.poses()
        ei, ej, z, omega, robust = self._edge_arrays()
        free = np.ones(n, dtype=bool)
        for k in self.fixed:
            if 0 <= k < n:
                free[k] = False
        if not free.any():
            return PoseGraphResult(0, 0.0, 0.0, True)
        index = np.cumsum(free) - 1  # a free node's block in the reduced system
        n_free = int(free.sum())

        def cost_and_weights(xx: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
            e = relative_pose_error(xx[ei], xx[ej], z)
            d2 = np.einsum("ka,kab,kb->k", e, omega, e)
            w = np.ones(m)
            c = d2.copy()
            d = np.sqrt(np.maximum(d2, 0.0))
            big = robust & (d > huber_delta)
            w[big] = huber_delta / d[big]
            c[big] = 2.0 * huber_delta * d[big] - huber_delta**2
            return float(c.sum()), e, w

        cost, e, w = cost_and_weights(x)
        initial = cost
        damping = initial_damping
        converged = False
        it = 0
        for it in range(1, max_iterations + 1):
            a_blk, b_blk = self._jacobians(x, ei, ej, z)
            wo = omega * w[:, None, None]
            # per-edge blocks of J^T W J and J^T W e
            haa = np.einsum("kia,kij,kjb->kab", a_blk, wo, a_blk)
            hab = np.einsum("kia,kij,kjb->kab", a_blk, wo, b_blk)
            hbb = np.einsum("kia,kij,kjb->kab", b_blk, wo, b_blk)
            wea = np.einsum("kia,kij,kj->ka", a_blk, wo, e)
            web = np.einsum("kia,kij,kj->ka", b_blk, wo, e)
            rows, cols, vals = [], [], []
            g = np.zeros(3 * n_free)
            for nodes_r, nodes_c, blk in ((ei, ei, haa), (ei, ej, hab), (ej, ei, np.transpose(hab, (0, 2, 1))),
                                          (ej, ej, hbb)):
                ok = free[nodes_r] & free[nodes_c]
                r0, c0 = 3 * index[nodes_r[ok]], 3 * index[nodes_c[ok]]
                for a in range(3):
                    for b in range(3):
                        rows.append(r0 + a)
                        cols.append(c0 + b)
                        vals.append(blk[ok, a, b])
            for nodes, vec in ((ei, wea), (ej, web)):
                ok = free[nodes]
                for a in range(3):
                    np.add.at(g, 3 * index[nodes[ok]] + a, vec[ok, a])
            h = sparse.coo_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n_free, 3 * n_free)
            ).tocsc()
            diag = h.diagonal()
            while True:
                damped = h + sparse.diags(damping * np.maximum(diag, 1e-9) + 1e-12, format="csc")
                step = spsolve(damped, -g)
                if not np.all(np.isfinite(step)):
                    damping *= 10.0
                    if damping > 1e8:
                        return PoseGraphResult(it, initial, cost, False)
                    continue
                trial = x.copy()
                trial[free] += step.reshape(-1, 3)
                trial[:, 2] = _wrap(trial[:, 2])
                new_cost, new_e, new_w = cost_and_weights(trial)
                if new_cost <= cost:
                    x, cost, e, w = trial, new_cost, new_e, new_w
                    damping = max(damping / 10.0, 1e-9)
                    break
                damping *= 10.0
                if damping > 1e8:
                    self.set_poses(x)
                    return PoseGraphResult(it, initial, cost, True)
            if np.max(np.abs(step)) < tolerance:
                converged = True
                break
        self.set_poses(x)
        return PoseGraphResult(it, initial, cost, converged)

    def step(self, damping: float = 1e-4, huber_delta: float = 3.0) -> tuple[bool, float, float]:
        """One Levenberg-Marquardt step over the free nodes, for optimising a little at a time: the
        normal equations assembled in one compiled pass, straight into compressed sparse columns (the
        block pattern the edges give), and solved by a sparse LU factorisation; the step is taken if it
        lowers the (robust) cost. Returns (taken, the damping for the next step, the largest change of a
        pose coordinate [m or rad]; 0 when not taken)."""
        n, m = self.n_nodes, self.n_edges
        if n == 0 or m == 0:
            return False, damping, 0.0
        free = np.ones(n, dtype=bool)
        for k in self.fixed:
            if 0 <= k < n:
                free[k] = False
        if not free.any():
            return False, damping, 0.0
        index = np.where(free, np.cumsum(free) - 1, -1).astype(np.int64)
        n_free = int(free.sum())
        x = self.poses()
        ei, ej, z, omega, robust = self._edge_arrays()
        start, rows = _block_pattern(ei, ej, index, n_free)
        indptr, indices = _csc_layout(start, rows)
        data = np.empty(len(indices))
        g = np.empty(3 * n_free)
        _normal_equations(x, ei, ej, z, omega, robust, huber_delta, index, start, rows, indptr, data, g)
        _damp_diagonal(start, rows, indptr, data, damping)
        damped = sparse.csc_matrix((data, indices, indptr), shape=(3 * n_free, 3 * n_free))
        damped.has_sorted_indices = True
        try:
            step = splu(damped, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                        options=dict(SymmetricMode=True)).solve(-g)
        except RuntimeError:  # singular: damp harder next time
            return False, min(damping * 10.0, 1e8), 0.0
        if not np.all(np.isfinite(step)):
            return False, min(damping * 10.0, 1e8), 0.0
        trial = x.copy()
        trial[free] += step.reshape(-1, 3)
        trial[:, 2] = _wrap(trial[:, 2])
        cost = _robust_cost(x, ei, ej, z, omega, robust, huber_delta)
        if _robust_cost(trial, ei, ej, z, omega, robust, huber_delta) <= cost:
            self.set_poses(trial)
            return True, max(damping / 10.0, 1e-9), float(np.max(np.abs(step)))
        return False, min(damping * 10.0, 1e8), 0.0

    @staticmethod
    def _jacobians(x: np.ndarray, ei: np.ndarray, ej: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d error / d x_i and d error / d x_j, (E, 3, 3) each."""
        xi, xj = x[ei], x[ej]
        ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
        cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
        dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
        m = len(ei)
        # R_z^T R_i^T, and R_z^T (d R_i^T / d theta_i) (t_j - t_i)
        rzt_rit = np.empty((m, 2, 2))
        c, s = cz * ci - sz * si, cz * si + sz * ci  # cos, sin of (theta_i + theta_z)
        rzt_rit[:, 0, 0], rzt_rit[:, 0, 1] = c, s
        rzt_rit[:, 1, 0], rzt_rit[:, 1, 1] = -s, c
        dth = np.column_stack((-s * dx + c * dy, -c * dx - s * dy))
        a_blk = np.zeros((m, 3, 3))
        b_blk = np.zeros((m, 3, 3))
        a_blk[:, :2, :2] = -rzt_rit
        a_blk[:, :2, 2] = dth
        a_blk[:, 2, 2] = -1.0
        b_blk[:, :2, :2] = rzt_rit
        b_blk[:, 2, 2] = 1.0
        return a_blk, b_blk


def information_matrix(sigma_linear: float, sigma_angular: float) -> np.ndarray:
    """diag(1 / sigma^2) for independent x, y [m] and theta [rad] errors."""
    if not (sigma_linear > 0 and sigma_angular > 0 and math.isfinite(sigma_linear) and math.isfinite(sigma_angular)):
        raise ValueError("sigmas must be positive and finite")
    return np.diag([1.0 / sigma_linear**2, 1.0 / sigma_linear**2, 1.0 / sigma_angular**2])


@numba.njit(cache=True, inline="always")
def _edge_terms(x, i, j, z, k, e, a, b):
    """Error of edge ``k`` (z[k] from node i to node j) into ``e`` (3,) and its Jacobians with respect to
    x_i and x_j into ``a`` and ``b`` (3, 3) (as :func:`relative_pose_error` and :meth:`PoseGraph._jacobians`,
    one edge); ``a`` and ``b`` must hold zeros where a Jacobian does (their third rows' first two columns
    and the third columns' first two rows of ``b``), as every call leaves them."""
    ci, si = math.cos(x[i, 2]), math.sin(x[i, 2])
    cz, sz = math.cos(z[k, 2]), math.sin(z[k, 2])
    dx, dy = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1]
    lx = ci * dx + si * dy - z[k, 0]
    ly = -si * dx + ci * dy - z[k, 1]
    e[0] = cz * lx + sz * ly
    e[1] = -sz * lx + cz * ly
    e[2] = ((x[j, 2] - x[i, 2] - z[k, 2]) + math.pi) % (2.0 * math.pi) - math.pi
    c, s = cz * ci - sz * si, cz * si + sz * ci
    a[0, 0], a[0, 1], a[1, 0], a[1, 1] = -c, -s, s, -c
    a[0, 2] = -s * dx + c * dy
    a[1, 2] = -c * dx - s * dy
    a[2, 2] = -1.0
    b[0, 0], b[0, 1], b[1, 0], b[1, 1] = c, s, -s, c
    b[2, 2] = 1.0


@numba.njit(cache=True, inline="always")
def _mahalanobis2(e, omega, k):
    """e^T omega[k] e, the quadratic form summed row by row."""
    total = 0.0
    for r in range(3):
        total += e[r] * (omega[k, r, 0] * e[0] + omega[k, r, 1] * e[1] + omega[k, r, 2] * e[2])
    return total


@numba.njit(cache=True)
def _robust_cost(x, ei, ej, z, omega, robust, huber_delta):
    """The (robust) sum of squared Mahalanobis errors of the edges at poses x."""
    total = 0.0
    e = np.empty(3)
    a = np.zeros((3, 3))
    b = np.zeros((3, 3))
    for k in range(ei.shape[0]):
        _edge_terms(x, ei[k], ej[k], z, k, e, a, b)
        d2 = _mahalanobis2(e, omega, k)
        if robust[k] and d2 > huber_delta * huber_delta:
            total += 2.0 * huber_delta * math.sqrt(d2) - huber_delta * huber_delta
        else:
            total += d2
    return total


@numba.njit(cache=True)
def _block_pattern(ei, ej, index, n_free):
    """The block sparsity of J^T W J over the free nodes (index: a node's block, -1 when fixed), in the
    compressed sparse column form of its 3 x 3 blocks: every free node's own block and one per pair of
    free nodes an edge joins. Returns (start, rows): block column c holds the row blocks
    rows[start[c]:start[c + 1]], ascending."""
    count = np.ones(n_free, dtype=np.int64)  # the diagonal block
    for k in range(ei.shape[0]):
        bi, bj = index[ei[k]], index[ej[k]]
        if bi >= 0 and bj >= 0 and bi != bj:
            count[bi] += 1
            count[bj] += 1
    start = np.zeros(n_free + 1, dtype=np.int64)
    for c in range(n_free):
        start[c + 1] = start[c] + count[c]
    rows = np.empty(start[n_free], dtype=np.int64)
    fill = start[:n_free].copy()
    for c in range(n_free):
        rows[fill[c]] = c
        fill[c] += 1
    for k in range(ei.shape[0]):
        bi, bj = index[ei[k]], index[ej[k]]
        if bi >= 0 and bj >= 0 and bi != bj:
            rows[fill[bj]] = bi
            fill[bj] += 1
            rows[fill[bi]] = bj
            fill[bi] += 1
    # sort each column's row blocks and drop repeats (several edges between two nodes)
    out = np.zeros(n_free + 1, dtype=np.int64)
    w = 0
    for c in range(n_free):
        seg = np.sort(rows[start[c]:start[c + 1]])
        out[c] = w
        last = -1
        for r in seg:
            if r != last:
                rows[w] = r
                w += 1
                last = r
    out[n_free] = w
    return out, rows[:w].copy()


@numba.njit(cache=True, inline="always")
def _block_slot(start, rows, r, c):
    """Position of row block r within block column c of :func:`_block_pattern` (it is there)."""
    lo, hi = start[c], start[c + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if rows[mid] < r:
            lo = mid + 1
        else:
            hi = mid
    return lo - start[c]


@numba.njit(cache=True)
def _csc_layout(start, rows):
    """Scalar CSC (indptr, indices) of the block pattern: column 3c + b holds the rows 3r + a of every
    row block r of block column c, ascending."""
    n_free = start.shape[0] - 1
    indptr = np.zeros(3 * n_free + 1, dtype=np.int64)
    for c in range(n_free):
        size = 3 * (start[c + 1] - start[c])
        for b in range(3):
            indptr[3 * c + b + 1] = indptr[3 * c + b] + size
    indices = np.empty(indptr[3 * n_free], dtype=np.int64)
    for c in range(n_free):
        for b in range(3):
            q = indptr[3 * c + b]
            for t in range(start[c], start[c + 1]):
                for a in range(3):
                    indices[q] = 3 * rows[t] + a
                    q += 1
    return indptr, indices


@numba.njit(cache=True)
def _normal_equations(x, ei, ej, z, omega, robust, huber_delta, index, start, rows, indptr, data, g):
    """J^T W J into ``data`` (the CSC values of :func:`_csc_layout`'s layout, zeroed first) and J^T W e into
    ``g`` (zeroed first) over the free nodes (index: a node's block, -1 when fixed), robust edges weighted
    by the Huber kernel; each entry summed over the edges in their order. Plain loops over preallocated
    3 x 3 blocks: no array is allocated per edge."""
    data[:] = 0.0
    g[:] = 0.0
    e = np.empty(3)
    a = np.zeros((3, 3))
    b = np.zeros((3, 3))
    wj = np.empty((3, 3))
    for k in range(ei.shape[0]):
        i, j = ei[k], ej[k]
        _edge_terms(x, i, j, z, k, e, a, b)
        w = 1.0
        if robust[k]:
            d = math.sqrt(max(_mahalanobis2(e, omega, k), 0.0))
            if d > huber_delta:
                w = huber_delta / d
        for p in range(2):
            jp = a if p == 0 else b
            np_ = index[i] if p == 0 else index[j]
            if np_ < 0:
                continue
            # wj = jp^T (w omega[k]); its product with e into g
            for r in range(3):
                for c in range(3):
                    wj[r, c] = jp[0, r] * (w * omega[k, 0, c]) + jp[1, r] * (w * omega[k, 1, c]) \
                        + jp[2, r] * (w * omega[k, 2, c])
                g[3 * np_ + r] += wj[r, 0] * e[0] + wj[r, 1] * e[1] + wj[r, 2] * e[2]
            for q in range(2):
                jq = a if q == 0 else b
                nq = index[i] if q == 0 else index[j]
                if nq < 0:
                    continue
                # block (np_, nq): rows 3 np_ + r of columns 3 nq + c
                off = 3 * _block_slot(start, rows, np_, nq)
                for c in range(3):
                    base = indptr[3 * nq + c] + off
                    for r in range(3):
                        data[base + r] += wj[r, 0] * jq[0, c] + wj[r, 1] * jq[1, c] + wj[r, 2] * jq[2, c]


@numba.njit(cache=True)
def _damp_diagonal(start, rows, indptr, data, damping):
    """Add damping * max(H_ii, 1e-9) + 1e-12 to every diagonal entry of the CSC values (Levenberg-Marquardt)."""
    n_free = start.shape[0] - 1
    for c in range(n_free):
        off = 3 * _block_slot(start, rows, c, c)
        for b in range(3):
            q = indptr[3 * c + b] + off + b
            d = data[q]
            data[q] = d + (damping * max(d, 1e-9) + 1e-12)
