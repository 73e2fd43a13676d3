"""Top-down rendering of the table: rgb_array frames without a display, and a pygame window.

The only module that imports pygame, and only when a renderer is made.
Overlays let the env draw what the robot believes (particles, planned path,
world-model crates) on top of the ground truth: anything with a
``draw(canvas)`` method, using the :class:`Canvas` helpers in metres.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

from nav_core.geometry import Pose2D
from nav_core.laser import LaserScan

from . import rules
from .rules import Team

__all__ = ["TableRenderer", "Canvas", "Overlay", "TEAM_RGB"]

TEAM_RGB = {Team.BLUE: (31, 95, 191), Team.YELLOW: (242, 197, 0)}
_MAT = (233, 228, 212)
_BORDER = (40, 40, 40)
_GRANARY = (138, 109, 59)
_PANTRY = (91, 74, 47)
_LIDAR = (220, 40, 40)


class Canvas:
    """Drawing in map metres on a pygame surface (y up on the table, down in pixels)."""

    def __init__(self, pygame: Any, surface: Any, px_per_m: float, margin_px: int) -> None:
        self.pygame = pygame
        self.surface = surface
        self.scale = px_per_m
        self.margin = margin_px
        self.height = surface.get_height()

    def to_px(self, x: float, y: float) -> tuple[int, int]:
        """Pixel of map point (x, y) [m]."""
        return (int(round(self.margin + x * self.scale)), int(round(self.height - self.margin - y * self.scale)))

    def polygon(self, xy: np.ndarray, colour: tuple[int, int, int], width: int = 0) -> None:
        """A filled (width 0) or outlined polygon of (N, 2) map points [m]."""
        self.pygame.draw.polygon(self.surface, colour, [self.to_px(x, y) for x, y in np.asarray(xy)], width)

    def rect(self, x_min: float, y_min: float, x_max: float, y_max: float, colour, width: int = 0) -> None:
        """An axis-aligned rectangle [m]."""
        self.polygon(np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]]), colour, width)

    def polyline(self, xy: np.ndarray, colour, width: int = 2) -> None:
        """An open polyline of (N, 2) map points [m]."""
        pts = [self.to_px(x, y) for x, y in np.asarray(xy).reshape(-1, 2)]
        if len(pts) >= 2:
            self.pygame.draw.lines(self.surface, colour, False, pts, width)

    def points(self, xy: np.ndarray, colour, radius_px: int = 2) -> None:
        """Dots at (N, 2) map points [m]."""
        for x, y in np.asarray(xy).reshape(-1, 2):
            self.pygame.draw.circle(self.surface, colour, self.to_px(x, y), radius_px)

    def line(self, a: tuple[float, float], b: tuple[float, float], colour, width: int = 1) -> None:
        """A segment between two map points [m]."""
        self.pygame.draw.line(self.surface, colour, self.to_px(*a), self.to_px(*b), width)

    def box(self, x: float, y: float, yaw: float, length: float, width: float, colour, outline: int = 0) -> None:
        """A rotated rectangle centred at (x, y) [m], long side along ``yaw`` [rad]."""
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = 0.5 * length, 0.5 * width
        corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
        pts = np.column_stack((x + c * corners[:, 0] - s * corners[:, 1], y + s * corners[:, 0] + c * corners[:, 1]))
        self.polygon(pts, colour, outline)


class Overlay(Protocol):
    """Something drawn over the table (belief, plans, annotations)."""

    def draw(self, canvas: Canvas) -> None: ...


class TableRenderer:
    """Draws the world's state: table, zones, crates by colour, robots with heading, LiDAR rays.

    px_per_m: resolution [pixel/m] (300 gives a 912 x 612 frame with the
    default 6 px margin).
    """

    def __init__(self, px_per_m: float = 300.0, margin_px: int = 6) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self._pg = pygame
        self.px_per_m = px_per_m
        self.margin = margin_px
        self.size = (
            int(round(rules.TABLE_LENGTH * px_per_m)) + 2 * margin_px,
            int(round(rules.TABLE_WIDTH * px_per_m)) + 2 * margin_px,
        )
        self._surface = pygame.Surface(self.size)
        self._background = pygame.Surface(self.size)
        self._draw_static(Canvas(pygame, self._background, px_per_m, margin_px))
        self._window = None
        self._clock = None

    def _draw_static(self, cv: Canvas) -> None:
        cv.surface.fill(_BORDER)
        cv.rect(0, 0, rules.TABLE_LENGTH, rules.TABLE_WIDTH, _MAT)
        for team, nest in rules.NESTS.items():
            light = tuple(int(0.45 * c + 0.55 * m) for c, m in zip(TEAM_RGB[team], _MAT))
            cv.rect(nest.x_min, nest.y_min, nest.x_max, nest.y_max, light)
        g = rules.GRANARY
        cv.rect(g.x_min, g.y_min, g.x_max, g.y_max, _GRANARY)
        for pantry in rules.PANTRIES:
            r = pantry.rect
            cv.rect(r.x_min, r.y_min, r.x_max, r.y_max, _PANTRY, 2)
        for x, y in rules.ARUCO_TAGS.values():
            cv.rect(x - 0.05, y - 0.05, x + 0.05, y + 0.05, (255, 255, 255))
            cv.rect(x - 0.035, y - 0.035, x + 0.035, y + 0.035, (0, 0, 0))

    def render(
        self,
        world: Any,
        scans: dict[Team, LaserScan] | None = None,
        overlays: Iterable[Overlay] = (),
    ) -> np.ndarray:
        """An (H, W, 3) uint8 frame of ``world`` (a TableWorld), with LiDAR rays and overlays."""
        pg = self._pg
        self._surface.blit(self._background, (0, 0))
        cv = Canvas(pg, self._surface, self.px_per_m, self.margin)
        for crate in world.crates():
            if crate.holder is None:
                cv.box(crate.x, crate.y, crate.yaw, rules.CRATE_LENGTH, rules.CRATE_WIDTH, TEAM_RGB[crate.colour])
                cv.box(crate.x, crate.y, crate.yaw, rules.CRATE_LENGTH, rules.CRATE_WIDTH, (0, 0, 0), 1)
        for team, scan in (scans or {}).items():
            pose = world.robot_pose(team)
            pts = scan.points_map(pose)
            for x, y in pts[:: max(1, len(pts) // 120)]:
                cv.line((pose.x, pose.y), (x, y), _LIDAR, 1)
            cv.points(pts, _LIDAR, 2)
        for team in (Team.BLUE, Team.YELLOW):
            self._draw_robot(cv, world, team)
        for overlay in overlays:
            overlay.draw(cv)
        return np.ascontiguousarray(pg.surfarray.pixels3d(self._surface).transpose(1, 0, 2))

    def _draw_robot(self, cv: Canvas, world: Any, team: Team) -> None:
        corners = world.robot_footprint(team)
        cv.polygon(corners, TEAM_RGB[team])
        cv.polygon(corners, (0, 0, 0), 2)
        pose: Pose2D = world.robot_pose(team)
        tip = (pose.x + 0.15 * math.cos(pose.theta), pose.y + 0.15 * math.sin(pose.theta))
        cv.line((pose.x, pose.y), tip, (0, 0, 0), 3)
        for k, _ in enumerate(world.carried(team)):
            cv.points(np.array([[pose.x - 0.09 + 0.06 * k, pose.y]]), (255, 255, 255), 4)

    def show(self, frame: np.ndarray, fps: float = 30.0) -> None:
        """Show a frame in a pygame window (the 'human' render mode)."""
        pg = self._pg
        if self._window is None:
            pg.display.init()
            self._window = pg.display.set_mode(self.size)
            pg.display.set_caption("eurobot-gym")
            self._clock = pg.time.Clock()
        pg.event.pump()
        surf = pg.surfarray.make_surface(frame.transpose(1, 0, 2))
        self._window.blit(surf, (0, 0))
        pg.display.flip()
        self._clock.tick(fps)

    def close(self) -> None:
        """Close the window, if any."""
        if self._window is not None:
            self._pg.display.quit()
            self._window = None
