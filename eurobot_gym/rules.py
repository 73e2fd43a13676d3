"""The Eurobot 2026 table ("Winter is coming") as data: zones, crates, pantries, points.

This is the one module that holds the game's numbers, so a corrected rules
file changes one place. Frame: the table frame = the map frame, origin at the
front-left corner seen from the audience, x from 0 to 3.0 m left to right,
y from 0 to 2.0 m front (audience) to rear (granary, nests). Metres, radians.

Sources: the public table models of several teams agree on these figures
(see shared design notes); the rules PDF itself could not be read.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "Team",
    "Rect",
    "CollectionArea",
    "Pantry",
    "TABLE_LENGTH",
    "TABLE_WIDTH",
    "BORDER_THICKNESS",
    "BORDER_HEIGHT",
    "GRANARY",
    "GRANARY_HEIGHT",
    "NESTS",
    "COLLECTION_AREAS",
    "PANTRIES",
    "ARUCO_TAGS",
    "CRATE_LENGTH",
    "CRATE_WIDTH",
    "CRATE_HEIGHT",
    "CRATE_MASS",
    "CRATE_PITCH",
    "MATCH_DURATION",
    "Points",
    "POINTS",
]


class Team(enum.Enum):
    """A team's colour; a crate's colour is the face that is up."""

    BLUE = "blue"
    YELLOW = "yellow"

    @property
    def opponent(self) -> "Team":
        """The other team."""
        return Team.YELLOW if self is Team.BLUE else Team.BLUE


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle of the table [m]."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float

    @property
    def centre(self) -> tuple[float, float]:
        """Centre point [m]."""
        return 0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max)

    @property
    def size(self) -> tuple[float, float]:
        """Extent along x and y [m]."""
        return self.x_max - self.x_min, self.y_max - self.y_min

    def contains(self, x: float, y: float) -> bool:
        """Whether point (x, y) [m] lies inside or on the edge."""
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max


# --- table ---
TABLE_LENGTH = 3.0  # along x [m]
TABLE_WIDTH = 2.0  # along y [m]
BORDER_THICKNESS = 0.022  # [m]
BORDER_HEIGHT = 0.070  # [m]
PLAYING_AREA = Rect(0.0, 0.0, TABLE_LENGTH, TABLE_WIDTH)

# The granary is forbidden to main robots: a static obstacle for them.
GRANARY = Rect(0.6, 1.55, 2.4, 2.0)
GRANARY_HEIGHT = 0.055  # [m]

# Start and end zones of the main robots.
NESTS: dict[Team, Rect] = {
    Team.YELLOW: Rect(0.0, 1.55, 0.6, 2.0),
    Team.BLUE: Rect(2.4, 1.55, 3.0, 2.0),
}

# Fixed ArUco landmarks flat on the mat (not LiDAR obstacles): id -> (x, y) [m].
ARUCO_TAGS: dict[int, tuple[float, float]] = {
    20: (0.6, 1.4),
    21: (2.4, 1.4),
    22: (0.6, 0.6),
    23: (2.4, 0.6),
}

# --- crates ---
CRATE_LENGTH = 0.150  # [m]
CRATE_WIDTH = 0.050  # [m]
CRATE_HEIGHT = 0.030  # [m]
CRATE_MASS = 0.17  # [kg]
CRATE_PITCH = 0.050  # centre spacing of the crates of a collection area [m]


@dataclass(frozen=True)
class CollectionArea:
    """Four crates side by side at CRATE_PITCH, faces up alternating yellow, blue.

    centre: centre of the 4-crate block [m]; long_axis: "x" or "y", the
    direction of each crate's long side (the crates are stacked across it).
    """

    centre: tuple[float, float]
    long_axis: str

    def crate_poses(self) -> list[tuple[float, float, float]]:
        """(x, y, yaw) of the four crates [m, rad], yaw along the crate's long side."""
        cx, cy = self.centre
        offsets = [(-1.5 + i) * CRATE_PITCH for i in range(4)]
        if self.long_axis == "x":
            return [(cx, cy + o, 0.0) for o in offsets]
        return [(cx + o, cy, 1.5707963267948966) for o in offsets]

    def crate_colours(self) -> list[Team]:
        """Colour face up of each crate, in crate_poses order."""
        return [Team.YELLOW, Team.BLUE, Team.YELLOW, Team.BLUE]


COLLECTION_AREAS: tuple[CollectionArea, ...] = (
    CollectionArea((0.175, 0.400), "x"),
    CollectionArea((0.175, 1.200), "x"),
    CollectionArea((1.100, 0.175), "y"),
    CollectionArea((1.150, 0.800), "y"),
    CollectionArea((1.850, 0.800), "y"),
    CollectionArea((1.900, 0.175), "y"),
    CollectionArea((2.825, 0.400), "x"),
    CollectionArea((2.825, 1.200), "x"),
)

# --- pantries ---
PANTRY_SIZE = 0.200  # edge of a square pantry zone [m]


@dataclass(frozen=True)
class Pantry:
    """A shared 0.2 x 0.2 m pantry zone; ``id`` is its index in PANTRIES."""

    id: int
    centre: tuple[float, float]

    @property
    def rect(self) -> Rect:
        """The zone's rectangle [m]."""
        h = 0.5 * PANTRY_SIZE
        return Rect(self.centre[0] - h, self.centre[1] - h, self.centre[0] + h, self.centre[1] + h)


PANTRIES: tuple[Pantry, ...] = tuple(
    Pantry(i, c)
    for i, c in enumerate(
        [
            (0.100, 0.800),
            (0.700, 0.100),
            (0.800, 0.800),
            (1.250, 1.450),
            (1.500, 0.100),
            (1.500, 0.800),
            (1.750, 1.450),
            (2.200, 0.800),
            (2.300, 0.100),
            (2.900, 0.800),
        ]
    )
)

# --- match and scoring ---
MATCH_DURATION = 100.0  # [s]


@dataclass(frozen=True)
class Points:
    """Points of the end-state scoring (evaluated at t = MATCH_DURATION)."""

    crate_in_pantry: int = 3  # per crate in a pantry with the team's colour up
    pantry_majority: int = 5  # per pantry where the team's colour has the strict majority
    crate_in_nest: int = 2  # per crate in the team's own nest ...
    max_nest_crates: int = 6  # ... at most this many counted
    robot_partly_in_nest: int = 5
    robot_fully_in_nest: int = 10


POINTS = Points()
