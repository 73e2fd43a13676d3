"""The Eurobot table in pymunk: borders, granary, pushable crates, two differential-drive robots.

The ground truth that the navigation stack senses and acts on. A world is
built fresh for every match and is deterministic: the same seed, config and
command sequence give the same state, bit for bit. A copy (``copy.deepcopy``,
pickle) is exact too: pymunk's copy of a space keeps the bodies, shapes,
joints and contacts but not the rest of Chipmunk's solver state (the joints'
accumulated impulses that warm-start the next step, which bodies sleep, the
order of the solver's arrays), so a copy made that way drifts from the
original from its first step. A world therefore pickles as its config, its
random Generator as it was built, and the inputs given to it since
(``set_command``, ``step``, ``manipulate``, ``teleport``), and a copy is
built afresh and replays them: the physics of the match so far again, about
0.6 ms per second of match time played (some 60 ms at a match's end).

Modelling choices:

* Top-down 2D, no gravity. Floor friction of crates and the robots' wheels
  are velocity constraints to a reference body (pymunk's top-down friction
  idiom): crates are held by the static body with a force limit
  mu m g, so a robot pushes them and they stop when released; each robot
  follows a kinematic "wheel" body carrying the commanded velocity, with the
  motors' force and torque as limits, so it stops at a wall and pushes
  what it can. The wheel constraint has no lateral freedom: no side slip.
* Commands (v, omega) are clamped by the base's speed and acceleration
  limits at every physics step.
* A PICK removes the crate from the table at once (it rides with the robot);
  a PLACE puts it down in front of the robot. Both keep the robot's base
  still for the manipulation's duration.
"""

from __future__ import annotations

import copy
import enum
import math
import warnings
import weakref
from dataclasses import dataclass
from typing import Any, Callable

import numba
import numpy as np
import pymunk

try:  # reads every body's position in one call (experimental in pymunk 7: a fallback stands by)
    from pymunk import batch as _batch
except ImportError:  # pragma: no cover
    _batch = None

from nav_core.geometry import Pose2D, Twist2D, wrap_angle

from .. import rules
from ..messages import CrateManipulation, ManipulationCommand
from ..rules import Team
from ..scoring import CrateOnTable, ScoreBreakdown, score_table
from .config import WorldConfig

__all__ = ["ContactKind", "CrateState", "RobotState", "ManipulationResult", "TableWorld", "start_pose"]

_WALL, _CRATE, _ROBOT = 1, 2, 3
_BLUE, _YELLOW = Team.BLUE, Team.YELLOW
_SCORING_ZONES = tuple(p.rect for p in rules.PANTRIES) + tuple(rules.NESTS.values())
_SCORING_BOUNDS = tuple((z.x_min, z.y_min, z.x_max, z.y_max) for z in _SCORING_ZONES)


def _in_scoring_zone(x: float, y: float) -> bool:
    """Whether (x, y) [m] lies in a pantry or a nest (edges included, Rect.contains written out)."""
    for x0, y0, x1, y1 in _SCORING_BOUNDS:
        if x0 <= x <= x1 and y0 <= y <= y1:
            return True
    return False


def _build_compiled_drive():
    """The physics loop of :meth:`TableWorld.step` compiled with numba, calling Chipmunk's C
    functions as pymunk 7 binds them; None when this pymunk or platform does not allow it.

    pymunk objects route every call through Python-level wrappers, most of
    the loop's time at 5 physics steps per control period; the compiled loop
    does what :func:`_drive_python` does over pymunk's public API, with the
    same numbers (checked here on a small space, and by the tests on the
    table). Pointers are passed as machine words, and a cpVect argument as
    two doubles, which is how the x86-64 and AArch64 C calling conventions
    pass a struct of two doubles; the check catches a platform where not.
    """
    try:
        import ctypes

        from pymunk._chipmunk_cffi import ffi, lib

        def c_function(name, restype, *argtypes):
            address = int(ffi.cast("uintptr_t", ffi.addressof(lib, name)))
            return ctypes.CFUNCTYPE(restype, *argtypes)(address)

        word, double = ctypes.c_size_t, ctypes.c_double
        space_step = c_function("cpSpaceStep", None, word, double)
        get_angle = c_function("cpBodyGetAngle", double, word)
        set_velocity = c_function("cpBodySetVelocity", None, word, double, double)
        set_angular_velocity = c_function("cpBodySetAngularVelocity", None, word, double)
        is_sleeping = c_function("cpBodyIsSleeping", ctypes.c_ubyte, word)

        @numba.njit
        def drive(pointers, n, dt, steps, dv, dw, base, clock):
            robots = base.shape[0]
            crates = pointers.shape[0] - 1 - 2 * robots
            for _ in range(n):
                if clock[1] == 0:  # only a body awake at the start of a step moves in it
                    for c in range(crates):
                        if is_sleeping(pointers[1 + 2 * robots + c]) == 0:
                            clock[1] = 1
                            break
                now = steps * dt
                for k in range(robots):
                    cv, cw = base[k, 0], base[k, 1]
                    if now < base[k, 2] - 1e-9:  # the gripper works: the base stands still
                        cv = cw = 0.0
                    v, w = base[k, 3], base[k, 4]
                    if v != cv:
                        v = cv if abs(cv - v) <= dv else v + math.copysign(dv, cv - v)
                        base[k, 3] = v
                    if w != cw:
                        w = cw if abs(cw - w) <= dw else w + math.copysign(dw, cw - w)
                        base[k, 4] = w
                    if v != 0.0:
                        angle = get_angle(pointers[1 + k])
                        set_velocity(pointers[1 + robots + k], v * math.cos(angle), v * math.sin(angle))
                        base[k, 5] = 1.0
                    elif base[k, 5] != 0.0:
                        set_velocity(pointers[1 + robots + k], 0.0, 0.0)
                        base[k, 5] = 0.0
                    if w != base[k, 6]:
                        set_angular_velocity(pointers[1 + robots + k], w)
                        base[k, 6] = w
                clock[0] = steps
                space_step(pointers[0], dt)
                steps += 1
            return steps

        def address(cdata) -> int:
            return int(ffi.cast("uintptr_t", cdata))

        results, awake = [], []
        for compiled in (True, False):  # the same small robot (and a crate) both ways: the same numbers?
            space = pymunk.Space()
            body = pymunk.Body(6.0, 0.1)
            wheels = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            space.add(body, pymunk.Poly.create_box(body, (0.3, 0.3)), wheels,
                      pymunk.PivotJoint(wheels, body, (0.0, 0.0), (0.0, 0.0)), pymunk.GearJoint(wheels, body, 0.0, 1.0))
            crate = pymunk.Body(0.2, 0.01)
            crate.position = (0.5, 0.0)
            space.add(crate, pymunk.Poly.create_box(crate, (0.1, 0.1)))
            space.sleep_time_threshold = 0.05
            base = np.array([[0.5, 1.5, 0.03, 0.0, 0.0, 0.0, 0.0]])
            clock = np.zeros(2, dtype=np.int64)
            for n in (6, 6):
                clock[1] = 0
                if compiled:
                    pointers = np.array([address(space._space), address(body._body), address(wheels._body),
                                         address(crate._body)], dtype=np.uintp)
                    drive(pointers, n, 0.01, int(clock[0]), 0.02, 0.1, base, clock)
                    awake.append(int(clock[1]))
                else:
                    _drive_python(space, [body], [wheels], n, 0.01, int(clock[0]), 0.02, 0.1, base, clock)
                results.append((tuple(body.position), body.angle, tuple(wheels.velocity), wheels.angular_velocity,
                                base.tobytes(), int(clock[0]), crate.is_sleeping))
                clock[0] += 1
        # the same numbers both ways, and the new crate was awake in the first steps, asleep in the next
        if results[:2] != results[2:] or awake != [1, 0] or not results[0][-1]:
            return None
        return drive, address
    except Exception:  # pragma: no cover - another pymunk, or no way to call it
        return None


def _drive_python(space, bodies, wheels, n, dt, steps, dv, dw, base, clock):
    """The physics loop over pymunk's public API: ``n`` steps of ``dt`` from step number ``steps``.

    Robot k (pymunk bodies ``bodies[k]`` and ``wheels[k]``) has the row
    base[k] = (commanded v, commanded omega, busy until, applied v, applied
    omega, wheels moving, wheels' yaw rate): the command (zero while the
    gripper is busy), limited by the accelerations dv and dw per step,
    drives its kinematic wheels body. clock[0] is the step number during a
    step (for the collision callbacks); the compiled loop also sets clock[1]
    to 1 when a crate was awake at the start of a step (the others did not
    move). Returns the step number after the last step.
    """
    copysign, cos, sin = math.copysign, math.cos, math.sin
    for _ in range(n):
        now = steps * dt
        for k in range(len(bodies)):
            cv, cw, busy_until, v, w, moving, wheels_omega = base[k].tolist()
            if now < busy_until - 1e-9:
                cv = cw = 0.0
            if v != cv:
                v = base[k, 3] = cv if abs(cv - v) <= dv else v + copysign(dv, cv - v)
            if w != cw:
                w = base[k, 4] = cw if abs(cw - w) <= dw else w + copysign(dw, cw - w)
            if v != 0.0:
                angle = bodies[k].angle
                wheels[k].velocity = (v * cos(angle), v * sin(angle))
                base[k, 5] = 1.0
            elif moving != 0.0:  # setting pymunk properties is not free: only on change
                wheels[k].velocity = (0.0, 0.0)
                base[k, 5] = 0.0
            if w != wheels_omega:
                wheels[k].angular_velocity = w
                base[k, 6] = w
        clock[0] = steps
        space.step(dt)
        steps += 1
    return steps


_COMPILED_DRIVE: tuple | None | bool = False  # built on first use (numba compiles it: about 0.3 s)
USE_COMPILED_DRIVE = True  # False: always the public-API loop (the tests compare the two)


def _compiled_drive():
    global _COMPILED_DRIVE
    if _COMPILED_DRIVE is False:
        _COMPILED_DRIVE = _build_compiled_drive()
    return _COMPILED_DRIVE if USE_COMPILED_DRIVE else None


def _body_readers():
    """(position, velocity, angle, angular velocity) readers of a pymunk Body, straight from
    Chipmunk's functions when pymunk 7's bindings are there (a pymunk property builds a Vec2d
    around the same two numbers), else pymunk's properties."""
    try:
        from pymunk._chipmunk_cffi import lib

        body = pymunk.Body(1.0, 1.0)
        body.position, body.velocity, body.angle, body.angular_velocity = (0.25, -1.5), (2.0, 0.5), 0.75, -3.0

        def position(b):
            v = lib.cpBodyGetPosition(b._body)
            return v.x, v.y

        def velocity(b):
            v = lib.cpBodyGetVelocity(b._body)
            return v.x, v.y

        def angle(b):
            return lib.cpBodyGetAngle(b._body)

        def angular_velocity(b):
            return lib.cpBodyGetAngularVelocity(b._body)

        if (position(body), velocity(body), angle(body), angular_velocity(body)) == ((0.25, -1.5), (2.0, 0.5), 0.75, -3.0):
            return position, velocity, angle, angular_velocity
    except Exception:  # pragma: no cover - another pymunk
        pass
    return (lambda b: tuple(b.position)), (lambda b: tuple(b.velocity)), pymunk.Body.angle.fget, \
        pymunk.Body.angular_velocity.fget


_POSITION, _VELOCITY, _ANGLE, _ANGULAR_VELOCITY = _body_readers()


def _build_position_reader():
    """A compiled reader of many bodies' positions straight from Chipmunk's memory: (kernel,
    address of a pymunk Body's cpBody) where kernel(addresses, out) fills out[k] with the position
    of the body at addresses[k]; None when this Chipmunk's cpBody does not hold its position where
    Chipmunk 7's does (after two function pointers, mass, moment and their inverses, and the centre
    of gravity: 64 bytes in), checked here against cpBodyGetPosition on bodies that moved."""
    try:
        from llvmlite import ir
        from numba.core import types
        from numba.extending import intrinsic
        from pymunk._chipmunk_cffi import ffi, lib

        @intrinsic
        def load_f64(typingctx, address):
            def codegen(context, builder, signature, args):
                return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
            return types.float64(types.uintp), codegen

        @numba.njit
        def read(addresses, out):
            for k in range(addresses.shape[0]):
                out[k, 0] = load_f64(addresses[k] + 64)
                out[k, 1] = load_f64(addresses[k] + 72)

        def address(body) -> int:
            return int(ffi.cast("uintptr_t", body._body))

        space = pymunk.Space()
        bodies = []
        for k in range(3):
            b = pymunk.Body(1.0 + k, 0.5)
            b.position = (0.125 + k, -4.5 * k)
            b.velocity = (1.0 - k, 0.25)
            b.angular_velocity = 0.5
            space.add(b, pymunk.Circle(b, 0.1))
            bodies.append(b)
        space.step(0.01)
        out = np.empty((3, 2))
        read(np.array([address(b) for b in bodies], dtype=np.uintp), out)
        expected = [(lib.cpBodyGetPosition(b._body).x, lib.cpBodyGetPosition(b._body).y) for b in bodies]
        if [tuple(row) for row in out.tolist()] != expected:
            return None
        return read, address
    except Exception:  # pragma: no cover - another pymunk or numba
        return None


_POSITION_READER: tuple | None | bool = False  # built on first use
USE_POSITION_READER = True  # False: pymunk's batch API (the tests compare the two)


def _position_reader():
    global _POSITION_READER
    if _POSITION_READER is False:
        _POSITION_READER = _build_position_reader()
    return _POSITION_READER if USE_POSITION_READER else None
_BODY_ID_POSITION = _batch.BodyFields.BODY_ID | _batch.BodyFields.POSITION if _batch is not None else None


class ContactKind(enum.Enum):
    """Kinds of recorded contacts."""

    ROBOT_ROBOT = "robot_robot"
    ROBOT_WALL = "robot_wall"
    ROBOT_CRATE = "robot_crate"


@dataclass(frozen=True)
class CrateState:
    """A crate's ground truth: world id, pose [m, rad], colour of the face up, holder (None on the table)."""

    id: int
    x: float
    y: float
    yaw: float
    colour: Team
    holder: Team | None = None


@dataclass(frozen=True)
class RobotState:
    """A robot's ground truth: pose [m, rad], body twist [m/s, rad/s], crates carried, gripper busy."""

    team: Team
    pose: Pose2D
    twist: Twist2D
    carried: tuple[int, ...]
    busy: bool


@dataclass(frozen=True)
class ManipulationResult:
    """Outcome of a manipulation request: accepted or not, why, and when it completes [s]."""

    accepted: bool
    reason: str
    crate_id: int
    completes_at: float


def start_pose(team: Team) -> Pose2D:
    """Default start: the centre of the team's nest, facing the audience (-y), towards the table."""
    cx, cy = rules.NESTS[team].centre
    return Pose2D(cx, cy, -math.pi / 2)


class _Robot:
    """A robot's pymunk parts and state."""

    def __init__(self, team: Team, row: int, body: pymunk.Body, shape: pymunk.Poly, wheels: pymunk.Body) -> None:
        self.team = team
        self.body = body
        self.shape = shape
        self.wheels = wheels
        self.row = row  # its row of the world's base state (see _drive_python)
        self.command = (0.0, 0.0)  # the velocity command in that row, as given to set_command
        self.carried: list[int] = []
        self.pose: Pose2D | None = None  # true pose, cached until the next physics step
        self.footprint: np.ndarray | None = None  # corners, likewise
        self.twist: Twist2D | None = None  # true body-frame velocity, likewise


def _weakly(world: "TableWorld", method: str) -> Callable[[pymunk.Arbiter, pymunk.Space, Any], None]:
    """A collision handler that calls ``world.<method>`` while the world lives (nothing after)."""
    ref = weakref.ref(world)

    def handler(arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        w = ref()
        if w is not None:
            getattr(w, method)(arbiter, space, data)

    return handler


class TableWorld:
    """The table's physics: ``step(duration)`` advances the match clock at the physics rate.

    rng: the world's random Generator (used for the optional jitter at build).

    A copy or an unpickled world is rebuilt and replays the inputs the
    original was given through its methods (see the module's docstring): it
    is then the original's state bit for bit. A change made behind them, to
    the pymunk bodies directly, is not in the copy (a warning says so when
    the replayed bodies do not match the original's).
    """

    def __init__(self, config: WorldConfig | None = None, rng: np.random.Generator | None = None) -> None:
        self.config = config or WorldConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._built_with = copy.deepcopy(self.rng)  # the Generator before the build's draws, for a copy
        # every call that changed the world since it was built, (method name, arguments): a copy replays them
        self._inputs: list[tuple] = []
        self.time = 0.0
        self._steps = 0
        self.contacts = {kind: 0 for kind in ContactKind}
        self.contact_log: list[tuple[float, ContactKind]] = []
        # ROBOT_WALL contacts of each robot (``contacts`` counts both robots' together)
        self.wall_contacts = {team: 0 for team in Team}
        self._space = pymunk.Space()
        self._space.iterations = 10
        self._space.collision_slop = self.config.contact_slop
        self._space.idle_speed_threshold = self.config.rest_speed
        self._space.sleep_time_threshold = self.config.rest_time
        # the robots' bases, a row per robot: commanded and applied velocities, and when the gripper's
        # manipulation ends (see _drive_python)
        self._base = np.zeros((2, 7))
        self._base[:, 2] = -1.0
        self._speed_limits = (self.config.robot.max_linear_vel, self.config.robot.max_angular_vel)
        self._clock = np.zeros(2, dtype=np.int64)  # the step number during a physics step; crates awake?
        self._pointers: tuple | None = None  # the space's, robots' and crates' Chipmunk addresses (see step)
        self._crate_version = 0  # counts the crates' additions and removals
        self._build_static()
        self._crate_bodies: dict[int, pymunk.Body] = {}
        self._crate_parts: dict[int, tuple] = {}
        self._crate_colour: dict[int, Team] = {}
        self._crate_holder: dict[int, Team | None] = {}
        self._crate_cache: tuple[np.ndarray, np.ndarray, list[Team]] | None = None
        self._crate_index: tuple[np.ndarray, np.ndarray] | None = None  # see _crate_xy
        self._crate_list: tuple[list[int], np.ndarray, list[Team]] | None = None  # ids and colours on the table
        self._batch_buffer = None
        self._crate_addresses: tuple | None = None  # (space, crate version, addresses in id order): see _crate_xy
        self._build_crates()
        self._robots: dict[Team, _Robot] = {}
        hl, hw = 0.5 * self.config.robot.length, 0.5 * self.config.robot.width
        self._footprint_local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        jitter = self.config.randomisation
        for team in (Team.BLUE, Team.YELLOW):
            p = start_pose(team)
            if jitter.start_position_jitter > 0 or jitter.start_yaw_jitter > 0:
                dx, dy = self.rng.uniform(-jitter.start_position_jitter, jitter.start_position_jitter, 2)
                dth = self.rng.uniform(-jitter.start_yaw_jitter, jitter.start_yaw_jitter)
                p = Pose2D(p.x + dx, p.y + dy, wrap_angle(p.theta + dth))
            self._robots[team] = self._build_robot(team, len(self._robots), p)
        self._robot_list = tuple(self._robots.values())
        self._blue, self._yellow = self._robots[Team.BLUE], self._robots[Team.YELLOW]
        # the handlers reach the world through a weak reference: pymunk's own objects refer to each
        # other in cycles that only the garbage collector frees, and a bound method in them would keep
        # the world (and all it holds) alive until then
        self._space.on_collision(_ROBOT, _ROBOT, begin=_weakly(self, "_on_contact"), data=ContactKind.ROBOT_ROBOT)
        self._space.on_collision(_ROBOT, _WALL, begin=_weakly(self, "_on_wall_contact"), data=ContactKind.ROBOT_WALL)
        self._space.on_collision(_ROBOT, _CRATE, begin=_weakly(self, "_on_contact"), data=ContactKind.ROBOT_CRATE)

    # --- building ---
    def _build_static(self) -> None:
        sb = self._space.static_body
        t = rules.BORDER_THICKNESS
        L, W = rules.TABLE_LENGTH, rules.TABLE_WIDTH
        boxes = [
            (-t, -t, L + t, 0.0),
            (-t, W, L + t, W + t),
            (-t, 0.0, 0.0, W),
            (L, 0.0, L + t, W),
        ]
        g = rules.GRANARY
        boxes.append((g.x_min, g.y_min, g.x_max, g.y_max))
        for x0, y0, x1, y1 in boxes:
            shape = pymunk.Poly(sb, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            shape.friction = 0.3
            shape.collision_type = _WALL
            self._space.add(shape)

    def _build_crates(self) -> None:
        jitter = self.config.randomisation
        crate_id = 0
        for area in rules.COLLECTION_AREAS:
            for (x, y, yaw), colour in zip(area.crate_poses(), area.crate_colours()):
                if jitter.crate_position_jitter > 0:
                    x += self.rng.uniform(-jitter.crate_position_jitter, jitter.crate_position_jitter)
                    y += self.rng.uniform(-jitter.crate_position_jitter, jitter.crate_position_jitter)
                if jitter.crate_yaw_jitter > 0:
                    yaw += self.rng.uniform(-jitter.crate_yaw_jitter, jitter.crate_yaw_jitter)
                self._crate_colour[crate_id] = colour
                self._crate_holder[crate_id] = None
                self._add_crate_body(crate_id, x, y, yaw)
                crate_id += 1

    def _add_crate_body(self, crate_id: int, x: float, y: float, yaw: float) -> None:
        mass = rules.CRATE_MASS
        size = (rules.CRATE_LENGTH, rules.CRATE_WIDTH)
        body = pymunk.Body(mass, pymunk.moment_for_box(mass, size))
        body.position = (x, y)
        body.angle = yaw
        shape = pymunk.Poly.create_box(body, size)
        shape.friction = 0.4
        shape.collision_type = _CRATE
        normal = mass * 9.81 * self.config.crate_friction
        slide = pymunk.PivotJoint(self._space.static_body, body, (0.0, 0.0), (0.0, 0.0))
        slide.max_bias = 0.0
        slide.max_force = normal
        spin = pymunk.GearJoint(self._space.static_body, body, 0.0, 1.0)
        spin.max_bias = 0.0
        spin.max_force = normal * 0.25 * rules.CRATE_LENGTH
        self._space.add(body, shape, slide, spin)
        self._crate_bodies[crate_id] = body
        self._crate_parts[crate_id] = (body, shape, slide, spin)
        self._crate_version += 1
        self._crate_cache = None
        self._crate_index = None
        self._crate_list = None

    def _remove_crate_body(self, crate_id: int) -> None:
        parts = self._crate_parts.pop(crate_id)
        del self._crate_bodies[crate_id]
        self._space.remove(*parts)
        self._crate_version += 1
        self._crate_cache = None
        self._crate_index = None
        self._crate_list = None

    def _build_robot(self, team: Team, row: int, pose: Pose2D) -> _Robot:
        rc = self.config.robot
        size = (rc.length, rc.width)
        body = pymunk.Body(rc.mass, pymunk.moment_for_box(rc.mass, size))
        body.position = (pose.x, pose.y)
        body.angle = pose.theta
        shape = pymunk.Poly.create_box(body, size)
        shape.friction = 0.3
        shape.collision_type = _ROBOT
        wheels = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        wheels.position = (pose.x, pose.y)
        drive = pymunk.PivotJoint(wheels, body, (0.0, 0.0), (0.0, 0.0))
        drive.max_bias = 0.0
        drive.max_force = rc.motor_force
        turn = pymunk.GearJoint(wheels, body, 0.0, 1.0)
        turn.max_bias = 0.0
        turn.max_force = rc.motor_torque
        self._space.add(body, shape, wheels, drive, turn)
        return _Robot(team, row, body, shape, wheels)

    def _free_place_spot(self, pose: Pose2D) -> tuple[float, float] | None:
        """The first of the gripper's side-by-side slots ahead of the robot not taken by a crate.

        Crates go down with their long side along the robot's heading, in
        four lateral slots at CRATE_PITCH, so four placements fill a pantry
        the way the rules' 4-crate rows do.
        """
        g = self.config.gripper
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        fx, fy = pose.x + g.place_offset * c, pose.y + g.place_offset * s
        taken = [tuple(b.position) for b in self._crate_bodies.values()]
        for k in (1, 2, 0, 3):
            lateral = (k - 1.5) * rules.CRATE_PITCH
            x, y = fx - s * lateral, fy + c * lateral
            if all(math.hypot(x - tx, y - ty) > 0.8 * rules.CRATE_PITCH for tx, ty in taken):
                return x, y
        return None

    def score(self) -> "dict[Team, ScoreBreakdown]":
        """Both teams' scores if the match ended now (see eurobot_gym.scoring)."""
        # only crates on the table inside a pantry or a nest can score: the others are left out
        _, xy, colours = self.crate_positions()
        crates = [CrateOnTable(x, y, colour) for (x, y), colour in zip(xy.tolist(), colours)
                  if _in_scoring_zone(x, y)]
        return score_table(crates, {t: self.robot_footprint(t) for t in (Team.BLUE, Team.YELLOW)})

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, kind: ContactKind) -> None:
        self.contacts[kind] += 1
        self.contact_log.append((int(self._clock[0]) * self.physics_dt, kind))  # the time before this step

    def _on_wall_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, kind: ContactKind) -> None:
        self._on_contact(arbiter, space, kind)
        robot = arbiter.shapes[0]  # the handler's first collision type, _ROBOT
        self.wall_contacts[Team.BLUE if robot is self._blue.shape else Team.YELLOW] += 1

    # --- commands and time ---
    @property
    def steps(self) -> int:
        """Physics steps taken since the start of the match."""
        return self._steps

    @property
    def physics_dt(self) -> float:
        """The physics step [s]."""
        return self.config.physics_dt

    def set_command(self, team: Team, cmd: Twist2D) -> None:
        """The velocity command (v [m/s], omega [rad/s]) the robot's base follows from now on,
        within the base's speed limits."""
        r = self._robot(team)
        if cmd == r.command:  # the base row holds it already
            return
        v, w = cmd
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"velocity command for {team.value} must be finite (got {tuple(cmd)})")
        # recorded with the team's name and a plain tuple: a record of atoms only, which the garbage
        # collector stops tracking (a match records thousands, kept until the next reset)
        self._inputs.append(("set_command", team.value, (v, w)))
        v_max, w_max = self._speed_limits
        base = self._base
        base[r.row, 0] = min(max(v, -v_max), v_max)
        base[r.row, 1] = min(max(w, -w_max), w_max)
        r.command = (v, w)

    def step(self, duration: float) -> None:
        """Advance the match by ``duration`` [s], rounded to whole physics steps."""
        dt = self.physics_dt
        n = total = int(round(duration / dt))
        if n <= 0:
            return
        self._inputs.append(("step", duration))
        base = self._base
        rc = self.config.robot
        dv, dw = rc.max_linear_accel * dt, rc.max_angular_accel * dt
        space = self._space
        steps = self._steps
        clock = self._clock
        clock[1] = 0
        crates_moved = True
        compiled = None if space.threaded else _compiled_drive()
        if compiled is not None and (space._add_later or space._remove_later or space._post_step_callbacks
                                     or space._bodies_to_check or space._removed_shapes):
            # pymunk has work around its next step (after an addition or a removal): that one step through it
            steps = _drive_python(space, [r.body for r in self._robot_list], [r.wheels for r in self._robot_list],
                                  1, dt, steps, dv, dw, base, clock)
            n -= 1
        if compiled is None:
            steps = _drive_python(space, [r.body for r in self._robot_list], [r.wheels for r in self._robot_list],
                                  n, dt, steps, dv, dw, base, clock)
        elif n > 0:
            drive, address = compiled
            pointers = self._pointers
            if pointers is None or pointers[0] is not space._space or pointers[1] != self._crate_version:
                # new in a copy of the world, or crates picked or placed
                bodies = [space._space] + [r.body._body for r in self._robot_list] + \
                    [r.wheels._body for r in self._robot_list] + [b._body for b in self._crate_bodies.values()]
                pointers = self._pointers = (space._space, self._crate_version,
                                             np.array([address(a) for a in bodies], dtype=np.uintp))
            space._locked = True  # as Space.step: additions and removals in callbacks wait for its end
            try:
                steps = drive(pointers[2], n, dt, steps, dv, dw, base, clock)
            finally:
                space._locked = False
            crates_moved = n < total or clock[1] != 0
            if space._add_later or space._remove_later or space._post_step_callbacks:
                # Chipmunk does nothing for dt = 0; pymunk then handles what callbacks queued. That is
                # after all n steps, where Space.step would after each: the world's only callbacks
                # (_on_contact, _on_wall_contact) count and log and queue nothing, and one that added
                # or removed bodies would have to step through _drive_python instead.
                space.step(0.0)
                crates_moved = True
        self._steps = steps
        self.time = steps * dt
        if crates_moved:  # else every crate slept through the steps: the positions read before still hold
            self._crate_cache = None
        for r in self._robot_list:
            r.pose = r.footprint = r.twist = None

    # --- ground truth ---
    def _robot(self, team: Team) -> _Robot:
        """The robot of ``team`` (``self._robots[team]`` without hashing the enum, on the hot path)."""
        if team is _BLUE:
            return self._blue
        if team is _YELLOW:
            return self._yellow
        return self._robots[team]

    def robot_pose(self, team: Team) -> Pose2D:
        """The robot's true pose in the map frame [m, rad] (cached until the next physics step)."""
        r = self._robot(team)
        pose = r.pose
        if pose is None:
            b = r.body
            x, y = _POSITION(b)
            pose = r.pose = Pose2D(x, y, wrap_angle(_ANGLE(b)))
        return pose

    def robot_twist(self, team: Team) -> Twist2D:
        """The robot's true body-frame velocity (forward [m/s], yaw rate [rad/s]; cached until the
        next physics step)."""
        r = self._robot(team)
        twist = r.twist
        if twist is None:
            b = r.body
            angle = _ANGLE(b)
            vx, vy = _VELOCITY(b)
            twist = r.twist = Twist2D(vx * math.cos(angle) + vy * math.sin(angle), _ANGULAR_VELOCITY(b))
        return twist

    def robot_footprint(self, team: Team) -> np.ndarray:
        """The robot's footprint corners in the map frame, (4, 2) [m] (do not modify)."""
        r = self._robot(team)
        corners = r.footprint
        if corners is None:
            pose = self.robot_pose(team)
            c, s = math.cos(pose.theta), math.sin(pose.theta)
            x, y = pose.x, pose.y
            corners = _place_corners(self._footprint_local, x, y, c, s)
            corners.flags.writeable = False
            r.footprint = corners
        return corners

    def robot_state(self, team: Team) -> RobotState:
        """Snapshot of one robot."""
        r = self._robots[team]
        return RobotState(team, self.robot_pose(team), self.robot_twist(team), tuple(r.carried),
                          self.is_busy(team))

    def teleport(self, team: Team, pose: Pose2D) -> None:
        """Move a robot instantly (a kidnapping); it keeps its command but loses its speed."""
        r = self._robots[team]
        self._inputs.append(("teleport", team, pose))
        r.body.position = (pose.x, pose.y)
        r.body.angle = pose.theta
        r.body.velocity = (0.0, 0.0)
        r.body.angular_velocity = 0.0
        self._base[r.row, 3:5] = 0.0
        self._space.reindex_shapes_for_body(r.body)
        for robot in self._robot_list:
            robot.pose = robot.footprint = robot.twist = None

    def is_busy(self, team: Team) -> bool:
        """Whether the robot's gripper is in the middle of a manipulation."""
        return self.time < self._busy_until(self._robot(team)) - 1e-9

    def _busy_until(self, r: _Robot) -> float:
        """When the robot's current manipulation ends [s] (its base's row holds it)."""
        return float(self._base[r.row, 2])

    def carried(self, team: Team) -> tuple[int, ...]:
        """World ids of the crates the robot holds, in pick order."""
        return tuple(self._robots[team].carried)

    def crates(self) -> list[CrateState]:
        """Every crate's ground truth, on the table or held, by id."""
        out = []
        for cid in sorted(self._crate_colour):
            holder = self._crate_holder[cid]
            if holder is None:
                b = self._crate_bodies[cid]
                out.append(CrateState(cid, b.position.x, b.position.y, wrap_angle(b.angle), self._crate_colour[cid]))
            else:
                p = self.robot_pose(holder)
                out.append(CrateState(cid, p.x, p.y, p.theta, self._crate_colour[cid], holder))
        return out

    def crate_positions(self) -> tuple[np.ndarray, np.ndarray, list[Team]]:
        """Crates on the table: ids (K,), positions (K, 2) [m], colours face up (K,).

        Cached until a physics step in which a crate was awake, or a pick or
        a place (the camera, the LiDAR and the renderer all ask at the same
        instant, and sleeping crates do not move); the arrays are read-only.
        """
        if self._crate_cache is None:
            if self._crate_list is None:  # the crates on the table changed (a pick or a place)
                ids = sorted(self._crate_bodies)
                id_array = np.array(ids, dtype=np.int64)
                id_array.flags.writeable = False
                self._crate_list = (ids, id_array, [self._crate_colour[i] for i in ids])
            ids, id_array, colours = self._crate_list
            xy = self._crate_xy(ids)
            xy.flags.writeable = False  # kept while the crates sleep: read, never written
            self._crate_cache = (id_array, xy, list(colours))
        return self._crate_cache

    def _crate_xy(self, ids: list[int]) -> np.ndarray:
        """Positions (K, 2) [m] of the crates ``ids`` (sorted), all in one read of the space when
        pymunk's batch API is there, else body by body (the same numbers either way)."""
        bodies = self._crate_bodies
        reader = _position_reader()
        if reader is not None and ids:
            read, address = reader
            cached = self._crate_addresses
            if cached is None or cached[0] is not self._space._space or cached[1] != self._crate_version:
                cached = self._crate_addresses = (self._space._space, self._crate_version,
                                                  np.array([address(bodies[i]) for i in ids], dtype=np.uintp))
            if len(cached[2]) == len(ids):
                xy = np.empty((len(ids), 2), dtype=np.float64)
                read(cached[2], xy)
                return xy
        if _batch is not None and ids:
            for _ in range(2):
                if self._crate_index is None:  # body ids sorted, with the row of each in ``ids``
                    bids = np.array([bodies[i].id for i in ids], dtype=np.uintp)
                    order = np.argsort(bids)
                    self._crate_index = (bids[order], order)
                if self._batch_buffer is None:
                    self._batch_buffer = _batch.Buffer()
                buf = self._batch_buffer
                buf.clear()
                _batch.get_space_bodies(self._space, _BODY_ID_POSITION, buf)
                got = np.frombuffer(buf.int_buf(), dtype=np.uintp)
                pos = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 2)
                sorted_ids, rows = self._crate_index
                xy = np.empty((len(ids), 2), dtype=np.float64)
                if _scatter_positions(got, pos, sorted_ids, rows, xy) == len(ids):
                    return xy
                self._crate_index = None  # body ids change when a world is copied: index them again
        return np.array([tuple(bodies[i].position) for i in ids], dtype=np.float64).reshape(-1, 2)

    # --- copies ---
    def __getstate__(self) -> dict:
        """What a copy rebuilds the world from: the config, the Generator at the build, the inputs
        since, and a fingerprint of the bodies to check the replay against."""
        return {"config": self.config, "rng": self._built_with, "inputs": list(self._inputs),
                "fingerprint": self._fingerprint()}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["config"], copy.deepcopy(state["rng"]))
        for name, *args in state["inputs"]:
            if name == "set_command" and isinstance(args[0], str):  # as set_command records it
                args = (Team(args[0]), Twist2D(*args[1]))
            getattr(self, name)(*args)
        if self._fingerprint() != state["fingerprint"]:
            warnings.warn("this copy of a TableWorld differs from the original: the world was changed other "
                          "than through set_command, step, manipulate and teleport, and the copy replays only "
                          "those", RuntimeWarning, stacklevel=2)

    def _fingerprint(self) -> bytes:
        """The clock, the base rows and every body's position, angle and velocities, as bytes."""
        bodies = [b for r in self._robot_list for b in (r.body, r.wheels)]
        bodies += [self._crate_bodies[i] for i in sorted(self._crate_bodies)]
        values = [float(self._steps)] + [float(i) for i in sorted(self._crate_bodies)]
        for b in bodies:
            values.extend((*_POSITION(b), _ANGLE(b), *_VELOCITY(b), _ANGULAR_VELOCITY(b)))
        return np.array(values).tobytes() + self._base.tobytes()

    # --- the gripper ---
    def manipulate(self, team: Team, request: CrateManipulation) -> ManipulationResult:
        """Start a PICK or PLACE (the seed's trigger_manipulation); refused requests change nothing.

        PICK: the crate must lie on the table within ``reach`` of the robot's
        centre and the robot must have room. PLACE: ``crate_id`` must be
        carried (or -1 for the first carried crate); it is put down
        ``place_offset`` ahead of the robot, team colour up if the gripper
        can flip, and must land on the playing area outside the granary.
        """
        r = self._robots[team]
        self._inputs.append(("manipulate", team, request))  # a refused one changes nothing: replayed alike
        g = self.config.gripper
        cid = int(request.crate_id)
        if self.is_busy(team):
            return ManipulationResult(False, "gripper busy", cid, self._busy_until(r))
        if request.command is ManipulationCommand.PICK:
            if cid not in self._crate_colour:
                return ManipulationResult(False, f"no crate with id {cid}", cid, self.time)
            if self._crate_holder[cid] is not None:
                return ManipulationResult(False, f"crate {cid} is held by {self._crate_holder[cid].value}", cid, self.time)
            if len(r.carried) >= g.carry_capacity:
                return ManipulationResult(False, f"carrying {len(r.carried)} crates: capacity {g.carry_capacity}", cid, self.time)
            b = self._crate_bodies[cid]
            d = math.hypot(b.position.x - r.body.position.x, b.position.y - r.body.position.y)
            if d > g.reach:
                return ManipulationResult(False, f"crate {cid} is {d:.3f} m away: reach {g.reach} m", cid, self.time)
            self._remove_crate_body(cid)
            self._crate_holder[cid] = team
            r.carried.append(cid)
            self._base[r.row, 2] = self.time + g.pick_duration
            return ManipulationResult(True, "picked", cid, self._busy_until(r))
        # PLACE
        if not r.carried:
            return ManipulationResult(False, "carrying no crate", cid, self.time)
        if cid == -1:
            cid = r.carried[0]
        if cid not in r.carried:
            return ManipulationResult(False, f"crate {cid} is not carried", cid, self.time)
        pose = self.robot_pose(team)
        spot = self._free_place_spot(pose)
        if spot is None:
            return ManipulationResult(False, "no free spot in front of the robot", cid, self.time)
        x, y = spot
        if not (0.0 < x < rules.TABLE_LENGTH and 0.0 < y < rules.TABLE_WIDTH) or rules.GRANARY.contains(x, y):
            return ManipulationResult(False, f"place point ({x:.3f}, {y:.3f}) is off the playing area", cid, self.time)
        r.carried.remove(cid)
        self._crate_holder[cid] = None
        if g.can_flip:
            self._crate_colour[cid] = team
        self._add_crate_body(cid, x, y, pose.theta)
        self._base[r.row, 2] = self.time + g.place_duration
        return ManipulationResult(True, "placed", cid, self._busy_until(r))


@numba.njit(cache=True)
def _place_corners(local, x, y, c, s):
    """The corners ``local`` ((N, 2), body frame) of a body at (x, y) with heading cos c, sin s."""
    out = np.empty_like(local)
    for k in range(local.shape[0]):
        lx = local[k, 0]
        ly = local[k, 1]
        out[k, 0] = x + c * lx - s * ly
        out[k, 1] = y + s * lx + c * ly
    return out


@numba.njit(cache=True)
def _scatter_positions(body_ids, positions, sorted_ids, rows, out):
    """out[rows[k]] = the position of the body with id sorted_ids[k], from a batched read of
    (body_ids, positions); returns how many of sorted_ids were found."""
    found = 0
    n = sorted_ids.shape[0]
    for i in range(body_ids.shape[0]):
        k = np.searchsorted(sorted_ids, body_ids[i])
        if k < n and sorted_ids[k] == body_ids[i]:
            out[rows[k], 0] = positions[i, 0]
            out[rows[k], 1] = positions[i, 1]
            found += 1
    return found
