"""Relation-based SLAM accuracy (the metric of Kümmerle et al., "On measuring the accuracy of SLAM
algorithms", Autonomous Robots 27(4), 2009): trajectories compared through the relative poses of
chosen pairs of scans, not through absolute poses.

A *relation* (i, j) is the pose of scan j seen from scan i. For an estimated
trajectory ``x`` and a reference ``x*`` its error is
``(x*_i^-1 x*_j)^-1 (x_i^-1 x_j)``, whose translation norm [m] and absolute
angle [rad] are the translational and rotational relation errors. The
metric does not depend on where the map frame lies, and it separates local
accuracy (pairs close in time) from global consistency (pairs of scans at
the same place visited at different times).

:func:`sample_relations` draws both kinds from a reference trajectory: for
every scan, one later scan fewer than ``local_max_gap`` scans on (the
*local* relations), and pairs of scans that lie within ``revisit_distance``
of each other, face within ``revisit_heading`` of each other and have at
least ``revisit_min_travel`` of driving between them (the *revisit*
relations). The draws come from a seeded generator, so the same reference
and seed give the same relations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Relations", "RelationErrors", "relative_poses", "relation_errors", "sample_relations"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def relative_poses(poses: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(K, 3) poses of scans ``j`` in the frames of scans ``i`` (``x_i^-1 x_j``), for (N, 3) poses."""
    poses = np.asarray(poses, dtype=np.float64)
    xi, xj = poses[i], poses[j]
    c, s = np.cos(xi[:, 2]), np.sin(xi[:, 2])
    dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
    return np.column_stack((c * dx + s * dy, -s * dx + c * dy, _wrap(xj[:, 2] - xi[:, 2])))


@dataclass(frozen=True)
class Relations:
    """Pairs of scan indices (K,) each and which kind each pair is (True: a revisit)."""

    i: np.ndarray
    j: np.ndarray
    revisit: np.ndarray

    def __len__(self) -> int:
        return len(self.i)


@dataclass(frozen=True)
class RelationErrors:
    """Per-relation translational [m] and rotational [rad] errors, and which are revisits."""

    translation: np.ndarray
    rotation: np.ndarray
    revisit: np.ndarray

    def mean(self, which: str = "all") -> tuple[float, float]:
        """Mean (translational [m], rotational [rad]) error over ``all``, ``local`` or ``revisit`` relations."""
        if which == "all":
            mask = np.ones(len(self.translation), dtype=bool)
        elif which == "local":
            mask = ~self.revisit
        elif which == "revisit":
            mask = self.revisit
        else:
            raise ValueError(f"which must be 'all', 'local' or 'revisit' (got {which!r})")
        if not mask.any():
            return math.nan, math.nan
        return float(np.mean(self.translation[mask])), float(np.mean(self.rotation[mask]))


def relation_errors(estimate: np.ndarray, reference: np.ndarray, relations: Relations) -> RelationErrors:
    """The relation errors of an (N, 3) [x, y, theta] estimate against an (N, 3) reference."""
    estimate = np.asarray(estimate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if estimate.shape != reference.shape or estimate.ndim != 2 or estimate.shape[1] != 3:
        raise ValueError(f"estimate and reference must both be (N, 3) (got {estimate.shape} and {reference.shape})")
    if not np.all(np.isfinite(estimate)):
        raise ValueError("the estimate holds a non-finite pose")
    d_est = relative_poses(estimate, relations.i, relations.j)
    d_ref = relative_poses(reference, relations.i, relations.j)
    # d_ref^-1 d_est
    c, s = np.cos(d_ref[:, 2]), np.sin(d_ref[:, 2])
    ex, ey = d_est[:, 0] - d_ref[:, 0], d_est[:, 1] - d_ref[:, 1]
    trans = np.hypot(c * ex + s * ey, -s * ex + c * ey)
    rot = np.abs(_wrap(d_est[:, 2] - d_ref[:, 2]))
    return RelationErrors(trans, rot, relations.revisit.copy())


def sample_relations(reference: np.ndarray, seed: int = 0, local_max_gap: int = 10, revisit_distance: float = 1.0,
                     revisit_heading: float = math.radians(45.0), revisit_min_travel: float = 10.0,
                     max_revisits: int = 1000) -> Relations:
    """Local and revisit relations of an (N, 3) reference trajectory (see the module's docstring).

    local_max_gap: a local relation joins scan i to scan i + k, k drawn from 1 .. local_max_gap - 1;
    revisit_distance [m], revisit_heading [rad]: how close two scans must lie and face for a revisit;
    revisit_min_travel [m]: the driving between them; max_revisits: at most this many revisits, drawn
    evenly at random from all that qualify.
    """
    ref = np.asarray(reference, dtype=np.float64)
    if ref.ndim != 2 or ref.shape[1] != 3 or len(ref) < 2:
        raise ValueError(f"the reference must be (N, 3) with N >= 2 (got {ref.shape})")
    if local_max_gap < 2:
        raise ValueError(f"local_max_gap must be >= 2 (got {local_max_gap})")
    rng = np.random.default_rng(seed)
    n = len(ref)
    li = np.arange(n - 1)
    lj = np.minimum(li + rng.integers(1, local_max_gap, size=len(li)), n - 1)
    travel = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(ref[:, :2], axis=0).T))))
    d = np.hypot(ref[:, None, 0] - ref[None, :, 0], ref[:, None, 1] - ref[None, :, 1])
    dth = np.abs(_wrap(ref[:, None, 2] - ref[None, :, 2]))
    far = travel[None, :] - travel[:, None] >= revisit_min_travel  # j after i, driven far enough
    ri, rj = np.nonzero(far & (d <= revisit_distance) & (dth <= revisit_heading))
    if len(ri) > max_revisits:
        keep = np.sort(rng.choice(len(ri), size=max_revisits, replace=False))
        ri, rj = ri[keep], rj[keep]
    i = np.concatenate((li, ri)).astype(np.int64)
    j = np.concatenate((lj, rj)).astype(np.int64)
    revisit = np.concatenate((np.zeros(len(li), dtype=bool), np.ones(len(ri), dtype=bool)))
    return Relations(i, j, revisit)
