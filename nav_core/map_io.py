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
from pathlib import Path

import numpy as np

from .geometry import Pose2D
from .grid import FREE, OCCUPIED, UNKNOWN, MapMetaData, OccupancyGrid

__all__ = ["MapFormatError", "save_map", "load_map", "read_pgm", "write_pgm"]

_FREE_PIXEL = 254
_OCCUPIED_PIXEL = 0
_UNKNOWN_PIXEL = 205


class MapFormatError(ValueError):
    """A map file is missing, truncated or not in the map_server format; names the file."""


def write_pgm(path: str | Path, image: np.ndarray) -> None:
    """Write a uint8 (rows, cols) image as a binary PGM (P5), atomically."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    rows, cols = image.shape
    header = f"P5\n# eurobot-gym map\n{cols} {rows}\n255\n".encode("ascii")
    _atomic_write(Path(path), header + image.tobytes())


def read_pgm(path: str | Path) -> np.ndarray:
    """Read a binary (P5) or ASCII (P2) PGM into a uint8 (rows, cols) array."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise MapFormatError(f"cannot read map image {str(path)!r}: {err.strerror}") from None
    # header: magic, width, height, maxval, separated by whitespace, with # comments
    tokens: list[bytes] = []
    pos = 0
    token_re = re.compile(rb"\s*(?:#[^\n]*\n\s*)*(\S+)")
    while len(tokens) < 4:
        m = token_re.match(raw, pos)
        if m is None:
            raise MapFormatError(f"map image {str(path)!r} has a truncated PGM header")
        tokens.append(m.group(1))
        pos = m.end()
        if len(tokens) == 1 and tokens[0] not in (b"P5", b"P2"):
            raise MapFormatError(f"map image {str(path)!r} is not a PGM file (magic {tokens[0][:8]!r})")
    magic = tokens[0]
    try:
        cols, rows, maxval = (int(t) for t in tokens[1:4])
    except ValueError:
        raise MapFormatError(f"map image {str(path)!r} has a malformed PGM header") from None
    if cols <= 0 or rows <= 0 or not 0 < maxval < 256:
        raise MapFormatError(
            f"map image {str(path)!r}: unsupported size {cols}x{rows} or maxval {maxval}"
        )
    if magic == b"P5":
        body = raw[pos + 1 :]
        if len(body) < rows * cols:
            raise MapFormatError(
                f"map image {str(path)!r} is truncated: {len(body)} of {rows * cols} pixel bytes"
            )
        img = np.frombuffer(body[: rows * cols], dtype=np.uint8).reshape(rows, cols)
    else:
        values = raw[pos:].split()
        if len(values) < rows * cols:
            raise MapFormatError(f"map image {str(path)!r} is truncated")
        img = np.array([int(v) for v in values[: rows * cols]], dtype=np.uint8).reshape(rows, cols)
    if maxval != 255:
        img = np.round(img.astype(np.float64) * (255.0 / maxval)).astype(np.uint8)
    return img.copy()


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


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Load a map_server map (YAML + PGM); errors name the file and the problem."""
    import yaml

    yaml_path = Path(yaml_path)
    try:
        meta = yaml.safe_load(yaml_path.read_text(encoding="utf-8"))
    except OSError as err:
        raise MapFormatError(f"cannot read map file {str(yaml_path)!r}: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise MapFormatError(f"map file {str(yaml_path)!r} is not valid YAML: {err}") from None
    if not isinstance(meta, dict):
        raise MapFormatError(f"map file {str(yaml_path)!r} must hold a YAML mapping")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapFormatError(f"map file {str(yaml_path)!r} lacks the key {key!r}")
    try:
        resolution = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"]]
        negate = int(meta.get("negate", 0))
        occ_t = float(meta.get("occupied_thresh", 0.65))
        free_t = float(meta.get("free_thresh", 0.196))
    except (TypeError, ValueError) as err:
        raise MapFormatError(f"map file {str(yaml_path)!r} has a malformed value: {err}") from None
    mode = str(meta.get("mode", "trinary"))
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise MapFormatError(f"map file {str(yaml_path)!r}: origin must be [x, y, yaw]")
    if not (math.isfinite(resolution) and resolution > 0):
        raise MapFormatError(f"map file {str(yaml_path)!r}: resolution must be > 0")
    if mode not in ("trinary", "scale"):
        raise MapFormatError(
            f"map file {str(yaml_path)!r}: mode {mode!r} is not supported (trinary, scale)"
        )
    image_path = Path(meta["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    pixels = read_pgm(image_path)[::-1].astype(np.float64)
    p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    data = np.full(pixels.shape, UNKNOWN, dtype=np.int8)
    data[p > occ_t] = OCCUPIED
    data[p < free_t] = FREE
    if mode == "scale":
        mid = (p >= free_t) & (p <= occ_t)
        data[mid] = np.round(99.0 * (p[mid] - free_t) / (occ_t - free_t)).astype(np.int8)
    rows, cols = data.shape
    try:
        info = MapMetaData(resolution, cols, rows, Pose2D(origin[0], origin[1], origin[2]))
    except ValueError as err:
        raise MapFormatError(f"map file {str(yaml_path)!r}: {err}") from None
    return OccupancyGrid(info, data)


def _atomic_write(path: Path, payload: bytes) -> None:
    """Write via a temporary file and rename, so an interrupted save never leaves half a file."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
