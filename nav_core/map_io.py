"""Saving and loading occupancy grids in the ROS map_server format (PGM image + YAML).

The YAML holds ``image``, ``resolution``, ``origin: [x, y, yaw]``, ``negate``,
``occupied_thresh``, ``free_thresh`` and ``mode``; the image is a binary PGM
(P5) whose top row is the grid's highest y. With ``mode: trinary`` (what we
write) occupied cells are black (0), free cells 254 and unknown cells 205, so
the files open unchanged in map_server, slam_toolbox and RViz.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path

import numpy as np

from .geometry import Pose2D
from .grid import FREE, OCCUPIED, UNKNOWN, MapMetaData, OccupancyGrid

__all__ = ["MapFormatError", "save_map", "load_map", "read_pgm", "write_pgm"]

_FREE_PIXEL = 254
_OCCUPIED_PIXEL = 0
_UNKNOWN_PIXEL = 205


class MapFormatError(ValueError):
    """A map file is missing, truncated or not in the map_server format; names the file.

    The messages name the file and the field at fault but never quote the
    file's bytes beyond a number the parser understood (a map pointed at some
    other file must not print what that file holds).
    """


MAX_MAP_CELLS = 100_000_000
"""Most cells (width x height) a map image may have [-] (a 10 x 10 km map at 1 m, 1 km at 0.1 m)."""

MIN_RESOLUTION = 1e-4
MAX_RESOLUTION = 100.0
"""Bounds of a map's resolution [m per cell] (0.1 mm to 100 m)."""

MAX_YAML_BYTES = 1 << 20
"""Largest map YAML read [bytes] (1 MiB; a map_server YAML is a few hundred bytes)."""

MAX_HEADER_BYTES = 1 << 16
"""Longest PGM header (magic, size, maxval and comments) read before its raster [bytes] (64 KiB)."""

MAX_ASCII_BYTES_PER_PIXEL = 16
"""Largest ASCII (P2) raster per pixel [bytes] (a value and its separator take 2 to 4; the rest is slack)."""

_TOKEN_RE = re.compile(rb"\s*(?:#[^\n]*\n\s*)*(\S+)")
_SAFE_NUMBER_RE = re.compile(rb"[+-]?[0-9]{1,12}(?:\.[0-9]{0,6})?")
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[list(b" \t\n\v\f\r")] = True
_DIGIT = np.zeros(256, dtype=bool)
_DIGIT[list(b"0123456789")] = True
_SIGN = np.zeros(256, dtype=bool)
_SIGN[list(b"+-")] = True
_O_NONBLOCK = getattr(os, "O_NONBLOCK", 0)  # a FIFO replacing the file after the stat cannot block the open
_O_NOCTTY = getattr(os, "O_NOCTTY", 0)
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _name(path: Path) -> str:
    return repr(str(path))


def _safe_number(token: bytes) -> str | None:
    """``token`` as text if it is a plain number (safe to show), else None."""
    return token.decode("ascii") if _SAFE_NUMBER_RE.fullmatch(token) else None


def _open_regular(path: Path, what: str) -> tuple[int, int]:
    """An open descriptor and the size [bytes] of the regular file ``path``.

    Anything else (a FIFO, a device such as /dev/zero, a directory) is a
    MapFormatError, decided from a stat before opening (opening a FIFO for
    reading blocks until a writer comes) and checked again on the open file.
    """
    try:
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode):
            fd = os.open(path, os.O_RDONLY | _O_NONBLOCK | _O_NOCTTY | _O_CLOEXEC)
            st = os.fstat(fd)
            if stat.S_ISREG(st.st_mode):
                return fd, st.st_size
            os.close(fd)  # replaced by something else since the stat
    except OSError as err:
        raise MapFormatError(f"cannot read {what} {_name(path)}: {err.strerror}") from None
    kind = next((k for test, k in _KINDS if test(st.st_mode)), "a special file")
    raise MapFormatError(f"{what} {_name(path)} is {kind}, not a regular file")


def _read_at(fd: int, offset: int, size: int) -> bytes:
    """Up to ``size`` bytes from ``offset`` (fewer only at the end of the file)."""
    os.lseek(fd, offset, os.SEEK_SET)
    parts = []
    while size > 0:
        chunk = os.read(fd, min(size, 1 << 24))
        if not chunk:
            break
        parts.append(chunk)
        size -= len(chunk)
    return b"".join(parts)


def write_pgm(path: str | Path, image: np.ndarray) -> None:
    """Write a uint8 (rows, cols) image as a binary PGM (P5), atomically."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    rows, cols = image.shape
    header = f"P5\n# eurobot-gym map\n{cols} {rows}\n255\n".encode("ascii")
    _atomic_write(Path(path), header + image.tobytes())


def read_pgm(path: str | Path) -> np.ndarray:
    """Read a binary (P5) or ASCII (P2) PGM into a uint8 (rows, cols) array.

    Only a regular file is read; its header (at most 64 KiB with comments) is
    parsed first, and the raster is read only once the file's size can hold
    the width x height pixels the header announces (at most
    :data:`MAX_MAP_CELLS`). Pixel values are scaled from ``maxval`` to 255.
    """
    path = Path(path)
    where = f"map image {_name(path)}"
    fd, size = _open_regular(path, "map image")
    try:
        try:
            return _read_pgm(fd, size, where)
        except OSError as err:
            raise MapFormatError(f"cannot read {where}: {err.strerror}") from None
    finally:
        os.close(fd)


def _read_pgm(fd: int, size: int, where: str) -> np.ndarray:
    head = _read_at(fd, 0, min(size, MAX_HEADER_BYTES))
    # header: magic, width, height, maxval, separated by whitespace, with # comments
    tokens: list[bytes] = []
    pos = 0
    for field in ("magic", "width", "height", "maxval"):
        m = _TOKEN_RE.match(head, pos)
        if field == "magic" and (m is None or m.group(1) not in (b"P5", b"P2")):
            if m is not None and re.fullmatch(rb"P[1-7]", m.group(1)):
                raise MapFormatError(f"{where} is a Netpbm {m.group(1).decode()} file, "
                                     f"not a greyscale PGM (P5/P2)")
            raise MapFormatError(f"{where} is not a PGM file (no P5/P2 magic)")
        if m is None or m.end() >= len(head):  # a token must be followed by its separator
            if len(head) < size:
                raise MapFormatError(f"{where}: the PGM header is longer than {MAX_HEADER_BYTES} bytes")
            detail = f"no {field}" if m is None else f"nothing after the {field}"
            raise MapFormatError(f"{where} has a truncated PGM header ({detail})")
        tokens.append(m.group(1))
        pos = m.end()
    magic = tokens[0]
    values = {}
    for field, token in zip(("width", "height", "maxval"), tokens[1:]):
        if not token.isdigit():
            shown = _safe_number(token)
            if shown is None:
                raise MapFormatError(f"{where}: {field} is not an integer")
            raise MapFormatError(f"{where}: {field} {shown} is not a positive integer")
        if len(token.lstrip(b"0")) > 12:
            raise MapFormatError(f"{where}: {field} has more than 12 digits")
        values[field] = int(token)
    cols, rows, maxval = values["width"], values["height"], values["maxval"]
    for field in ("width", "height"):
        if not 0 < values[field] <= MAX_MAP_CELLS:
            raise MapFormatError(f"{where}: {field} {values[field]} must be in [1, {MAX_MAP_CELLS}]")
    if not 0 < maxval < 256:
        raise MapFormatError(f"{where}: maxval {maxval} is not supported (1 to 255: 8-bit PGM only)")
    n = rows * cols
    if n > MAX_MAP_CELLS:
        raise MapFormatError(f"{where}: {cols} x {rows} = {n} pixels, more than the {MAX_MAP_CELLS} a map may have")
    if magic == b"P5":
        available = size - (pos + 1)  # the raster starts after one whitespace byte
        if available < n:
            raise MapFormatError(f"{where} is truncated: {max(available, 0)} of {n} pixel bytes")
        body = _read_at(fd, pos + 1, n)
        if len(body) < n:
            raise MapFormatError(f"{where} is truncated: {len(body)} of {n} pixel bytes")
        img = np.frombuffer(body, dtype=np.uint8).reshape(rows, cols)
        if maxval < 255 and int(img.max()) > maxval:
            k = int(np.argmax(img.reshape(-1) > maxval))
            raise MapFormatError(f"{where}: pixel {k} (row {k // cols}, column {k % cols}) has the value "
                                 f"{int(img.reshape(-1)[k])}, above maxval {maxval}")
    else:
        available = size - pos
        if available < 2 * n - 1 + 1:  # the separator after maxval, n values and n - 1 separators
            raise MapFormatError(f"{where} is truncated: {max(available, 0)} bytes cannot hold {n} ASCII pixel values")
        if available > MAX_ASCII_BYTES_PER_PIXEL * n + MAX_HEADER_BYTES:
            raise MapFormatError(f"{where}: the ASCII raster of {available} bytes is more than "
                                 f"{MAX_ASCII_BYTES_PER_PIXEL} bytes per pixel for {cols} x {rows} pixels")
        img = _ascii_pixels(_read_at(fd, pos, available), rows, cols, maxval, where)
    if maxval != 255:  # the same arithmetic per value as scaling the image, once per value
        scale = np.round(np.arange(maxval + 1, dtype=np.float64) * (255.0 / maxval)).astype(np.uint8)
        return scale[img]
    return img.copy()


def _ascii_pixels(body: bytes, rows: int, cols: int, maxval: int, where: str) -> np.ndarray:
    """The first rows x cols whitespace-separated integers of an ASCII (P2) raster, checked.

    A token that is not an integer is named by its pixel index (0-based,
    row-major from the top left), never by its text; a number outside
    [0, maxval] is shown, being a number.
    """
    n = rows * cols
    a = np.frombuffer(body, dtype=np.uint8)
    ws = _WHITESPACE[a]
    start = ~ws
    start[1:] &= ws[:-1]
    starts = np.flatnonzero(start)
    if len(starts) < n:
        raise MapFormatError(f"{where} is truncated: {len(starts)} of {n} pixel values")
    end = int(starts[n]) if len(starts) > n else len(a)  # values past the n-th are ignored
    a, ws, start, starts = a[:end], ws[:end], start[:end], starts[:n]
    stop = ~ws
    stop[:-1] &= ws[1:]  # the last character of each token
    stops = np.flatnonzero(stop)

    def at(k: int) -> str:
        return f"pixel {k} (row {k // cols}, column {k % cols})"

    sign = _SIGN[a]
    bad = ~(ws | _DIGIT[a] | (sign & start)) | (sign & stop)  # a sign opens a number and is not one
    if bad.any():
        k = int(np.searchsorted(starts, int(np.argmax(bad)), side="right")) - 1
        raise MapFormatError(f"{where}: a non-integer token at {at(k)}")
    too_long = stops - starts >= 18  # int64 holds every 18-character number
    if too_long.any():
        raise MapFormatError(f"{where}: a number of more than 18 characters at {at(int(np.argmax(too_long)))}")
    values = np.fromstring(body[:end].decode("ascii"), dtype=np.int64, sep=" ")
    if len(values) != n:  # pragma: no cover - the checks above leave only integers
        raise MapFormatError(f"{where}: malformed ASCII raster ({len(values)} of {n} values read)")
    out = (values < 0) | (values > maxval)
    if out.any():
        k = int(np.argmax(out))
        raise MapFormatError(f"{where}: {at(k)} has the value {int(values[k])}, outside [0, {maxval}]")
    return values.astype(np.uint8).reshape(rows, cols)


def save_map(
    grid: OccupancyGrid,
    yaml_path: str | Path,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> Path:
    """Save ``grid`` as ``<name>.yaml`` + ``<name>.pgm`` (trinary mode); returns the YAML path.

    Cells with occupancy >= ``occupied_thresh`` * 100 are written occupied,
    those below ``free_thresh`` * 100 free, the rest and unknown cells unknown.
    The default free_thresh of 0.196 makes the unknown grey (205, p = 0.196)
    load back as unknown, in map_server as here.
    """
    yaml_path = Path(yaml_path)
    if yaml_path.suffix not in (".yaml", ".yml"):
        yaml_path = yaml_path.with_suffix(".yaml")
    image_path = yaml_path.with_suffix(".pgm")
    data = grid.data.astype(np.int16)
    pixels = np.full(data.shape, _UNKNOWN_PIXEL, dtype=np.uint8)
    known = data >= 0
    pixels[known & (data >= occupied_thresh * 100.0)] = _OCCUPIED_PIXEL
    pixels[known & (data < free_thresh * 100.0)] = _FREE_PIXEL
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    write_pgm(image_path, pixels[::-1])  # image row 0 is the top (highest y)
    o = grid.info.origin
    text = (
        f"image: {image_path.name}\n"
        f"mode: trinary\n"
        f"resolution: {grid.info.resolution!r}\n"
        f"origin: [{o.x!r}, {o.y!r}, {o.theta!r}]\n"
        f"negate: 0\n"
        f"occupied_thresh: {occupied_thresh!r}\n"
        f"free_thresh: {free_thresh!r}\n"
    )
    _atomic_write(yaml_path, text.encode("utf-8"))
    return yaml_path


def _describe(value: object) -> str:
    """A YAML value for an error message: numbers as they are, other values by their kind only."""
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, int):
        return repr(value) if abs(value) < 10**15 else "an integer of more than 15 digits"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str) and _SAFE_NUMBER_RE.fullmatch(value.encode("utf-8", "replace")):
        return repr(value)
    if isinstance(value, str):
        return f"a string of {len(value)} characters"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} items"
    if isinstance(value, dict):
        return "a mapping"
    return f"a {type(value).__name__}"


def _yaml_number(meta: dict, key: str, where: str, default: float | None = None) -> float:
    """meta[key] (or ``default``) as a finite float; MapFormatError naming the key otherwise."""
    value = meta.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise MapFormatError(f"{where}: {key} must be a number (got {_describe(value)})")
    try:
        number = float(value)  # a quoted number too, as map_server reads it
    except OverflowError:
        number = math.inf
    except ValueError:
        raise MapFormatError(f"{where}: {key} must be a number (got {_describe(value)})") from None
    if not math.isfinite(number):
        raise MapFormatError(f"{where}: {key} must be a finite number (got {_describe(value)})")
    return number


def _read_yaml(yaml_path: Path) -> dict:
    import yaml

    from .config import yaml_problem

    where = f"map file {_name(yaml_path)}"
    fd, size = _open_regular(yaml_path, "map file")
    try:
        if size > MAX_YAML_BYTES:
            raise MapFormatError(f"{where} is {size} bytes, more than the {MAX_YAML_BYTES} a map YAML may have")
        try:
            raw = _read_at(fd, 0, MAX_YAML_BYTES + 1)
        except OSError as err:
            raise MapFormatError(f"cannot read {where}: {err.strerror}") from None
    finally:
        os.close(fd)
    if len(raw) > MAX_YAML_BYTES:  # grew since the stat
        raise MapFormatError(f"{where} is more than the {MAX_YAML_BYTES} bytes a map YAML may have")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MapFormatError(f"{where} is not UTF-8 text (byte {err.start} is not)") from None
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MapFormatError(f"{where} is not valid YAML ({yaml_problem(err)})") from None
    except RecursionError:
        raise MapFormatError(f"{where} nests too deeply to be read") from None
    if not isinstance(meta, dict):
        raise MapFormatError(f"{where} must hold a YAML mapping (got {_describe(meta)})")
    return meta


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Load a map_server map (YAML + PGM); errors name the file and the key or field at fault.

    Checked: the YAML is a regular UTF-8 file of at most 1 MiB holding a
    mapping with ``image`` (a file name), ``resolution`` (finite, in
    [1e-4, 100] m), ``origin`` (3 finite numbers) and optionally ``negate``
    (0 or 1), ``occupied_thresh`` and ``free_thresh`` (finite,
    0 <= free < occupied <= 1) and ``mode`` (trinary or scale); the image as
    :func:`read_pgm` checks it.
    """
    yaml_path = Path(yaml_path)
    where = f"map file {_name(yaml_path)}"
    meta = _read_yaml(yaml_path)
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapFormatError(f"{where} lacks the key {key!r}")
    image = meta["image"]
    if not isinstance(image, str) or not image or "\0" in image:
        raise MapFormatError(f"{where}: image must be the image's file name (got {_describe(image)})")
    resolution = _yaml_number(meta, "resolution", where)
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise MapFormatError(f"{where}: resolution must be in [{MIN_RESOLUTION}, {MAX_RESOLUTION}] m per cell "
                             f"(got {resolution!r})")
    origin = meta["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapFormatError(f"{where}: origin must be [x, y, yaw], 3 numbers (got {_describe(origin)})")
    origin = [_yaml_number({"origin": v}, "origin", where) for v in origin]
    negate = meta.get("negate", 0)
    if not isinstance(negate, (int, float)) or negate not in (0, 1):  # bools too
        raise MapFormatError(f"{where}: negate must be 0 or 1 (got {_describe(negate)})")
    occ_t = _yaml_number(meta, "occupied_thresh", where, 0.65)
    free_t = _yaml_number(meta, "free_thresh", where, 0.196)
    if not 0.0 <= free_t <= 1.0:
        raise MapFormatError(f"{where}: free_thresh must be in [0, 1] (got {free_t!r})")
    if not 0.0 <= occ_t <= 1.0:
        raise MapFormatError(f"{where}: occupied_thresh must be in [0, 1] (got {occ_t!r})")
    if not free_t < occ_t:
        raise MapFormatError(f"{where}: free_thresh ({free_t!r}) must be below occupied_thresh ({occ_t!r})")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        shown = repr(mode) if isinstance(mode, str) and re.fullmatch(r"[A-Za-z_]{1,16}", mode) else _describe(mode)
        raise MapFormatError(f"{where}: mode must be 'trinary' or 'scale' (got {shown})")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    pixels = read_pgm(image_path)[::-1]
    # occupancy per pixel value, computed once per value with the arithmetic of map_server
    p = np.arange(256, dtype=np.float64)
    p = p / 255.0 if negate else (255.0 - p) / 255.0
    lut = np.full(256, UNKNOWN, dtype=np.int8)
    lut[p > occ_t] = OCCUPIED
    lut[p < free_t] = FREE
    if mode == "scale":
        mid = (p >= free_t) & (p <= occ_t)
        lut[mid] = np.round(99.0 * (p[mid] - free_t) / (occ_t - free_t)).astype(np.int8)
    data = lut[pixels]
    rows, cols = data.shape
    try:
        info = MapMetaData(resolution, cols, rows, Pose2D(origin[0], origin[1], origin[2]))
    except ValueError as err:
        raise MapFormatError(f"{where}: {err}") from None
    return OccupancyGrid(info, data)


def _atomic_write(path: Path, payload: bytes) -> None:
    """Write via a temporary file and rename, so an interrupted save never leaves half a file."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
