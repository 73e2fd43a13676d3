"""The SE(2) pose graph: edge errors and Jacobians, hand-made graphs with known optima, the robust kernel."""

import math

import numpy as np
import pytest

from nav_core.geometry import Pose2D
from nav_core.pose_graph import PoseGraph, information_matrix, relative_pose_error


def test_edge_error_is_zero_for_the_measured_relative_pose_and_wraps_the_angle():
    a, b = Pose2D(1.0, 2.0, 3.0), Pose2D(-0.5, 0.7, -3.0)
    z = b.relative_to(a)
    e = relative_pose_error(np.array([[a.x, a.y, a.theta]]), np.array([[b.x, b.y, b.theta]]),
                            np.array([[z.x, z.y, z.theta]]))
    assert np.abs(e).max() < 1e-12
    # node j 0.1 m further along z's own x axis than measured: error (0.1, 0, 0)
    b2 = a.compose(z).compose(Pose2D(0.1, 0.0, 0.0))
    e = relative_pose_error(np.array([[a.x, a.y, a.theta]]), np.array([[b2.x, b2.y, b2.theta]]),
                            np.array([[z.x, z.y, z.theta]]))
    assert e[0] == pytest.approx([0.1, 0.0, 0.0], abs=1e-12)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 3))
    z = rng.normal(size=(6, 3))
    ei, ej = np.arange(6), np.roll(np.arange(6), -1)
    a_blk, b_blk = PoseGraph._jacobians(x, ei, ej, z)
    eps = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num_a = (relative_pose_error(x[ei] + d, x[ej], z) - relative_pose_error(x[ei] - d, x[ej], z)) / (2 * eps)
        num_b = (relative_pose_error(x[ei], x[ej] + d, z) - relative_pose_error(x[ei], x[ej] - d, z)) / (2 * eps)
        assert np.abs(num_a - a_blk[:, :, k]).max() < 1e-6
        assert np.abs(num_b - b_blk[:, :, k]).max() < 1e-6


def test_a_square_of_consistent_edges_is_recovered_from_a_bad_start():
    truth = [Pose2D(0, 0, 0), Pose2D(1, 0, math.pi / 2), Pose2D(1, 1, math.pi), Pose2D(0, 1, -math.pi / 2)]
    graph = PoseGraph()
    graph.add_node(truth[0])
    for p, (dx, dy, dth) in zip(truth[1:], [(0.2, -0.1, 0.3), (-0.15, 0.2, -0.4), (0.1, 0.25, 0.5)]):
        graph.add_node(Pose2D(p.x + dx, p.y + dy, p.theta + dth))
    info = information_matrix(0.01, math.radians(1.0))
    for a in range(4):
        b = (a + 1) % 4
        graph.add_edge(a, b, truth[b].relative_to(truth[a]), info)
    result = graph.optimize()
    assert result.converged and result.final_cost < 1e-12 < result.initial_cost
    for k, p in enumerate(truth):
        got = graph.pose(k)
        assert got.distance_to(p) < 1e-8
        assert abs(math.remainder(got.theta - p.theta, 2 * math.pi)) < 1e-8


def test_conflicting_edges_meet_at_the_least_squares_answer():
    # along x: 0 -> 1 measured 1.0, 1 -> 2 measured 1.0, 0 -> 2 measured 2.3, equal weights.
    # minimising (x1 - 1)^2 + (x2 - x1 - 1)^2 + (x2 - 2.3)^2: x1 = 1.1, x2 = 2.2
    graph = PoseGraph()
    for x in (0.0, 0.5, 3.0):
        graph.add_node(Pose2D(x, 0.0, 0.0))
    info = information_matrix(0.05, 0.01)
    graph.add_edge(0, 1, Pose2D(1.0, 0.0, 0.0), info)
    graph.add_edge(1, 2, Pose2D(1.0, 0.0, 0.0), info)
    graph.add_edge(0, 2, Pose2D(2.3, 0.0, 0.0), info)
    graph.optimize()
    poses = graph.poses()
    assert poses[:, 0] == pytest.approx([0.0, 1.1, 2.2], abs=1e-9)
    assert np.abs(poses[:, 1:]).max() < 1e-9
    # weights matter: the direct edge 4x as sure pulls x2 to (2 + 4 * 2.3 * 1.5) / ... solved exactly
    graph = PoseGraph()
    for x in (0.0, 0.5, 3.0):
        graph.add_node(Pose2D(x, 0.0, 0.0))
    graph.add_edge(0, 1, Pose2D(1.0, 0.0, 0.0), info)
    graph.add_edge(1, 2, Pose2D(1.0, 0.0, 0.0), info)
    graph.add_edge(0, 2, Pose2D(2.3, 0.0, 0.0), 4.0 * info)
    graph.optimize()
    # (x1 - 1)^2 + (x2 - x1 - 1)^2 + 4 (x2 - 2.3)^2: x2 = 2 x1, 5 x2 - x1 = 10.2 -> x1 = 10.2 / 9
    assert graph.poses()[1:, 0] == pytest.approx([10.2 / 9, 20.4 / 9], abs=1e-9)


def test_a_wrong_robust_loop_edge_is_outvoted_but_a_plain_one_drags_the_chain():
    def chain(robust: bool) -> PoseGraph:
        graph = PoseGraph()
        info = information_matrix(0.01, math.radians(0.5))
        for k in range(11):
            graph.add_node(Pose2D(0.1 * k, 0.0, 0.0))
        for k in range(10):
            graph.add_edge(k, k + 1, Pose2D(0.1, 0.0, 0.0), info)
        # a right loop edge and a wrong one (0.5 m off) of the same weight
        graph.add_edge(0, 10, Pose2D(1.0, 0.0, 0.0), info, robust=robust)
        graph.add_edge(0, 10, Pose2D(1.0, 0.5, 0.0), info, robust=robust)
        return graph

    robust, plain = chain(True), chain(False)
    robust.optimize(max_iterations=50)
    plain.optimize(max_iterations=50)
    # quadratic costs split the difference; the Huber kernel caps the wrong edge's pull
    assert abs(plain.pose(10).y) > 0.05
    assert abs(robust.pose(10).y) < abs(plain.pose(10).y)


def test_fixed_nodes_hold_the_gauge_and_bad_edges_are_refused():
    graph = PoseGraph()
    graph.add_node(Pose2D(1.0, 2.0, 0.5))
    graph.add_node(Pose2D(0.0, 0.0, 0.0))
    graph.add_edge(0, 1, Pose2D(1.0, 0.0, 0.0), information_matrix(0.01, 0.01))
    graph.optimize()
    assert graph.pose(0) == Pose2D(1.0, 2.0, 0.5)
    expected = Pose2D(1.0, 2.0, 0.5).compose(Pose2D(1.0, 0.0, 0.0))
    assert graph.pose(1).distance_to(expected) < 1e-9
    with pytest.raises(ValueError, match="two different"):
        graph.add_edge(0, 0, Pose2D(), np.eye(3))
    with pytest.raises(ValueError, match="two different"):
        graph.add_edge(0, 5, Pose2D(), np.eye(3))
    with pytest.raises(ValueError, match="symmetric"):
        graph.add_edge(0, 1, Pose2D(), np.ones((2, 2)))


def test_scaling_a_consistent_graph_keeps_it_consistent():
    rng = np.random.default_rng(4)
    g = PoseGraph()
    poses = [Pose2D(*rng.normal(size=3)) for _ in range(5)]
    for p in poses:
        g.add_node(p)
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 4), (0, 3)):
        g.add_edge(i, j, poses[j].relative_to(poses[i]), information_matrix(0.01, 0.01), robust=(i == 0))
    x0, y0 = poses[0].x, poses[0].y
    g.scale(1.05, x0, y0)
    assert np.abs(g.edge_errors()).max() < 1e-12
    assert g.pose(0).x == pytest.approx(x0) and g.pose(0).y == pytest.approx(y0)
    assert g.pose(3).x == pytest.approx(x0 + 1.05 * (poses[3].x - x0))
    assert g.pose(3).theta == pytest.approx(poses[3].theta)
    assert g.optimize().final_cost < 1e-18
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="scale factor"):
            g.scale(bad)


def test_steps_reach_the_optimum_optimize_reaches():
    # a noisy ring with a robust loop edge: step() a step at a time ends where optimize() ends
    rng = np.random.default_rng(3)
    graph = PoseGraph()
    angles = np.linspace(0, 2 * math.pi, 25)[:-1]
    truth = [Pose2D(3.0 * math.cos(a), 3.0 * math.sin(a), a + math.pi / 2) for a in angles]
    for p in truth:
        graph.add_node(Pose2D(p.x + rng.normal(0, 0.2), p.y + rng.normal(0, 0.2), p.theta + rng.normal(0, 0.1)))
    info = information_matrix(0.05, math.radians(2.0))
    for k in range(24):
        z = truth[(k + 1) % 24].relative_to(truth[k])
        graph.add_edge(k, (k + 1) % 24, Pose2D(z.x + rng.normal(0, 0.02), z.y, z.theta), info, robust=k == 23)
    a, b = PoseGraph(), PoseGraph()
    for g in (a, b):
        for p in graph.poses():
            g.add_node(Pose2D(*p))
        for k in range(graph.n_edges):
            g.add_edge(graph._edges_i[k], graph._edges_j[k], Pose2D(*graph._z[k]), graph._info[k], graph._robust[k])
    a.optimize(max_iterations=50, tolerance=1e-12)
    damping, taken_any = 1e-4, False
    for _ in range(50):
        taken, damping, change = b.step(damping)
        taken_any |= taken
        if taken and change < 1e-12:
            break
    assert taken_any
    assert np.abs(a.poses() - b.poses()).max() < 1e-8
    # a step that cannot lower the cost is not taken: at the optimum nothing moves
    before = b.poses()
    taken, _, change = b.step(1e-4)
    assert np.abs(b.poses() - before).max() < 1e-9


def test_remove_edge_drops_one_edge():
    graph = PoseGraph()
    for x in (0.0, 1.0, 2.0):
        graph.add_node(Pose2D(x, 0.0, 0.0))
    info = information_matrix(0.1, 0.1)
    graph.add_edge(0, 1, Pose2D(1.0, 0.0, 0.0), info)
    graph.add_edge(1, 2, Pose2D(1.0, 0.0, 0.0), info, robust=True)
    graph.add_edge(0, 2, Pose2D(2.5, 0.0, 0.0), info)
    graph.remove_edge(1)
    assert graph.n_edges == 2 and graph._robust == [False, False]
    assert (graph._edges_i, graph._edges_j) == ([0, 0], [1, 2])
    with pytest.raises(IndexError):
        graph.remove_edge(2)


def test_the_compiled_normal_equations_equal_a_dense_assembly():
    # step()'s system, laid out straight in compressed sparse columns, against J^T W J and J^T W e built
    # densely from PoseGraph._jacobians: repeated edges between two nodes, fixed nodes, robust edges in
    # and beyond the Huber kernel
    from nav_core import pose_graph as pg

    rng = np.random.default_rng(5)
    n = 30
    graph = PoseGraph()
    for p in rng.normal(0.0, 2.0, (n, 3)):
        graph.add_node(Pose2D(*p))
    pairs = [(k, k + 1) for k in range(n - 1)] + [tuple(rng.choice(n, 2, replace=False)) for _ in range(40)]
    pairs += [(3, 4), (4, 3)]
    for i, j in pairs:
        a = rng.normal(size=(3, 3))
        graph.add_edge(int(i), int(j), Pose2D(*rng.normal(0.0, 1.0, 3)), a @ a.T + 0.5 * np.eye(3),
                       robust=bool(rng.random() < 0.5))
    graph.fixed = {0, 17}
    delta = 3.0
    x = graph.poses()
    ei, ej, z, omega, robust = graph._edge_arrays()
    free = np.ones(n, dtype=bool)
    free[list(graph.fixed)] = False
    index = np.where(free, np.cumsum(free) - 1, -1).astype(np.int64)
    n_free = int(free.sum())
    start, rows = pg._block_pattern(ei, ej, index, n_free)
    indptr, indices = pg._csc_layout(start, rows)
    data, g = np.empty(len(indices)), np.empty(3 * n_free)
    pg._normal_equations(x, ei, ej, z, omega, robust, delta, index, start, rows, indptr, data, g)
    from scipy import sparse
    h = sparse.csc_matrix((data, indices, indptr), shape=(3 * n_free, 3 * n_free)).toarray()

    e = relative_pose_error(x[ei], x[ej], z)
    a_blk, b_blk = PoseGraph._jacobians(x, ei, ej, z)
    d = np.sqrt(np.einsum("ka,kab,kb->k", e, omega, e))
    w = np.where(robust & (d > delta), delta / np.maximum(d, 1e-300), 1.0)
    assert (w < 1.0).any() and (robust & (w == 1.0)).any()  # the kernel both on and off
    h_ref, g_ref = np.zeros((3 * n, 3 * n)), np.zeros(3 * n)
    for k in range(len(ei)):
        jac = np.zeros((3, 3 * n))
        jac[:, 3 * ei[k]:3 * ei[k] + 3] += a_blk[k]
        jac[:, 3 * ej[k]:3 * ej[k] + 3] += b_blk[k]
        h_ref += w[k] * jac.T @ omega[k] @ jac
        g_ref += w[k] * jac.T @ omega[k] @ e[k]
    keep = np.repeat(free, 3)
    assert np.allclose(h, h_ref[np.ix_(keep, keep)], rtol=1e-12, atol=1e-9)
    assert np.allclose(g, g_ref[keep], rtol=1e-12, atol=1e-9)
    # the cached edge arrays follow every change to the edges
    graph.remove_edge(0)
    assert len(graph._edge_arrays()[0]) == len(pairs) - 1
    graph.add_edge(0, 1, Pose2D(1.0, 0.0, 0.0), np.eye(3))
    assert graph._edge_arrays()[0][-1] == 0 and graph._edge_arrays()[2][-1, 0] == 1.0
    graph.scale(2.0)
    assert graph._edge_arrays()[2][-1, 0] == 2.0


def test_the_edge_arrays_follow_every_added_edge():
    # the arrays grow with the edges added after they were first read, past their first capacity
    rng = np.random.default_rng(2)
    graph = PoseGraph()
    for _ in range(5):
        graph.add_node(Pose2D(*rng.normal(size=3)))
    for count in range(1, 60):
        a = rng.normal(size=(3, 3))
        i, j = rng.choice(5, 2, replace=False)
        graph.add_edge(int(i), int(j), Pose2D(*rng.normal(size=3)), a @ a.T, robust=bool(count % 3 == 0))
        ei, ej, z, omega, robust = graph._edge_arrays()
        assert len(ei) == count
        assert ei.tolist() == graph._edges_i and ej.tolist() == graph._edges_j
        assert np.array_equal(z, np.array(graph._z)) and np.array_equal(omega, np.array(graph._info))
        assert robust.tolist() == graph._robust
        assert not z.flags.writeable
