"""What the robot believes, drawn over the ground truth: particles, planned path, world-model crates."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .render import TEAM_RGB, Canvas

if TYPE_CHECKING:  # pragma: no cover
    from .mission import MissionSimulation

__all__ = ["ParticleOverlay", "PathOverlay", "BeliefCratesOverlay", "EstimateOverlay", "belief_overlays"]


class ParticleOverlay:
    """The particle cloud as small dots."""

    def __init__(self, poses: np.ndarray) -> None:
        self.poses = poses

    def draw(self, canvas: Canvas) -> None:
        step = max(1, len(self.poses) // 300)
        canvas.points(self.poses[::step, :2], (120, 0, 160), 1)


class PathOverlay:
    """The global plan as a polyline."""

    def __init__(self, xy: np.ndarray) -> None:
        self.xy = xy

    def draw(self, canvas: Canvas) -> None:
        canvas.polyline(self.xy, (20, 160, 60), 2)


class BeliefCratesOverlay:
    """World-model crates: hollow rings in the believed colour (crosses once collected)."""

    def __init__(self, crates: list) -> None:
        self.crates = crates

    def draw(self, canvas: Canvas) -> None:
        pg = canvas.pygame
        for c in self.crates:
            px = canvas.to_px(c.x, c.y)
            colour = TEAM_RGB[c.color]
            pg.draw.circle(canvas.surface, colour, px, 6, 2)
            if c.collected:
                pg.draw.line(canvas.surface, (0, 0, 0), (px[0] - 4, px[1] - 4), (px[0] + 4, px[1] + 4), 2)


class EstimateOverlay:
    """The estimated pose as a ring with a heading tick."""

    def __init__(self, x: float, y: float, theta: float) -> None:
        self.pose = (x, y, theta)

    def draw(self, canvas: Canvas) -> None:
        import math

        x, y, th = self.pose
        canvas.pygame.draw.circle(canvas.surface, (255, 255, 255), canvas.to_px(x, y), 7, 2)
        canvas.line((x, y), (x + 0.12 * math.cos(th), y + 0.12 * math.sin(th)), (255, 255, 255), 2)


def belief_overlays(sim: "MissionSimulation") -> list:
    """Overlays of the simulation's current belief, for the renderer."""
    out: list = []
    particles = sim.localizer.particles()
    if particles is not None and len(particles):
        out.append(ParticleOverlay(particles))
    if sim.navigator.path is not None and sim.navigator.goal is not None:
        out.append(PathOverlay(sim.navigator.path.xy))
    out.append(BeliefCratesOverlay(sim.world_model.crates))
    est = sim.estimate()
    out.append(EstimateOverlay(est.x, est.y, est.theta))
    return out
