"""map_io's input checks: only regular files, sizes checked before reading, values validated,
and no error message quoting the bytes of the file it refused."""

import contextlib
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from nav_core.map_io import MAX_MAP_CELLS, MapFormatError, load_map, read_pgm, save_map, write_pgm

SECRET = b"root:x:0:0:hunter2:/root:/bin/bash\n"


@contextlib.contextmanager
def deadline(seconds=5.0):
    """Fail (instead of hanging the suite) when the block takes longer than ``seconds``."""

    def expire(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def write_yaml(tmp_path, image="m.pgm", **overrides):
    keys = {"image": image, "resolution": 0.05, "origin": "[0.0, 0.0, 0.0]", "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
    keys.update(overrides)
    text = "".join(f"{k}: {v}\n" for k, v in keys.items() if v is not None)
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


def small_map(tmp_path):
    grid = OccupancyGrid.from_extent(0, 0, 0.5, 0.3, 0.1)
    grid.data[1, 2] = OCCUPIED
    return save_map(grid, tmp_path / "m.yaml")


def refused(path, *words):
    """The MapFormatError load_map raises for ``path``, checked to contain ``words`` and no secret."""
    with deadline(), pytest.raises(MapFormatError) as err:
        load_map(path)
    msg = str(err.value)
    for w in words:
        assert w in msg, msg
    for leaked in (b"root:x", b"hunter2", b"SECRET"):
        assert leaked.decode() not in msg, msg
    return msg


def test_map_format_error_is_a_value_error():
    assert issubclass(MapFormatError, ValueError)


# --- only regular files ----------------------------------------------------------


def test_a_fifo_image_is_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "m.pgm")
    refused(write_yaml(tmp_path), "m.pgm", "FIFO")


def test_a_fifo_yaml_is_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "m.yaml")
    refused(tmp_path / "m.yaml", "m.yaml", "FIFO")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_the_zero_device_is_refused_without_reading(tmp_path):
    t0 = time.perf_counter()
    refused(write_yaml(tmp_path, image="/dev/zero"), "/dev/zero", "character device")
    with deadline(), pytest.raises(MapFormatError, match="character device"):
        read_pgm("/dev/zero")
    with deadline(), pytest.raises(MapFormatError, match="character device"):
        load_map("/dev/zero")
    assert time.perf_counter() - t0 < 2.0


def test_a_directory_is_refused(tmp_path):
    (tmp_path / "m.pgm").mkdir()
    refused(write_yaml(tmp_path), "directory")


def test_a_missing_image_names_it(tmp_path):
    refused(write_yaml(tmp_path, image="nope.pgm"), "nope.pgm", "No such file")


# --- messages never quote the refused file -----------------------------------------


def test_a_text_file_as_image_is_not_echoed(tmp_path):
    (tmp_path / "passwd").write_bytes(SECRET * 3)
    msg = refused(write_yaml(tmp_path, image="passwd"), "passwd", "not a PGM file (no P5/P2 magic)")
    assert "root:" not in msg and "/bin/bash" not in msg


@pytest.mark.skipif(not os.path.isfile("/etc/passwd"), reason="no /etc/passwd")
def test_the_system_password_file_as_image_is_not_echoed(tmp_path):
    msg = refused(write_yaml(tmp_path, image="/etc/passwd"), "not a PGM file")
    assert ":x:" not in msg and "root:" not in msg


def test_a_secret_file_as_yaml_is_not_echoed(tmp_path):
    p = tmp_path / "secret.yaml"
    p.write_bytes(SECRET)
    refused(p, "secret.yaml", "mapping")
    p.write_bytes(b"SECRET_KEY: [abc\n")  # invalid YAML: PyYAML's own message prints the line
    refused(p, "not valid YAML", "line 2")
    p.write_bytes(b"a: *SECRETALIAS\n")
    refused(p, "not valid YAML")


def test_other_netpbm_formats_are_named(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P6\n2 2\n255\n" + bytes(12))
    refused(write_yaml(tmp_path), "Netpbm P6", "not a greyscale PGM")


# --- the PGM header, checked before the raster is read --------------------------------


@pytest.mark.parametrize("header, words", [
    (b"P5\nx 2\n255\n\0\0\0\0", ("width is not an integer",)),
    (b"P5\nSECRET 2\n255\n\0\0\0\0", ("width is not an integer",)),
    (b"P5\n-3 2\n255\n\0\0\0\0", ("width -3 is not a positive integer",)),
    (b"P5\n2 2.5\n255\n\0\0\0\0", ("height 2.5 is not a positive integer",)),
    (b"P5\n0 2\n255\n\0\0\0\0", ("width 0 must be in [1,",)),
    (b"P5\n2 2\n65535\n\0\0\0\0", ("maxval 65535", "8-bit")),
    (b"P5\n2 2\n0\n\0\0\0\0", ("maxval 0",)),
    (b"P5\n2 2\nSECRET\n\0\0\0\0", ("maxval is not an integer",)),
    (b"P5\n2 1234567890123\n255\n\0\0\0\0", ("height has more than 12 digits",)),
    (b"P5\n20000 20000\n255\n\0\0\0\0", ("400000000 pixels", str(MAX_MAP_CELLS))),
    (b"P5\n2 2\n", ("truncated PGM header", "no maxval")),
    (b"P5\n2 2\n255", ("truncated PGM header", "nothing after the maxval")),
    (b"", ("not a PGM file",)),
])
def test_header_errors_name_the_field(tmp_path, header, words):
    (tmp_path / "m.pgm").write_bytes(header)
    refused(write_yaml(tmp_path), "m.pgm", *words)


def test_a_huge_announced_raster_is_refused_from_the_file_size(tmp_path):
    # 10000 x 10000 announced, 10 bytes there: refused without allocating or reading 100 MB
    (tmp_path / "m.pgm").write_bytes(b"P5\n10000 10000\n255\n" + bytes(10))
    refused(write_yaml(tmp_path), "truncated: 10 of 100000000 pixel bytes")
    (tmp_path / "m.pgm").write_bytes(b"P2\n10000 10000\n255\n" + b"0 " * 10)
    refused(write_yaml(tmp_path), "truncated", "100000000 ASCII pixel values")


def test_a_header_beyond_its_cap_is_refused(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5\n" + b"# " + b"c" * 70_000 + b"\n2 2\n255\n" + bytes(4))
    refused(write_yaml(tmp_path), "header is longer than")


def test_a_p5_pixel_above_maxval_is_refused(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5\n2 2\n100\n" + bytes([0, 10, 200, 0]))
    refused(write_yaml(tmp_path), "pixel 2 (row 1, column 0)", "200", "maxval 100")


# --- ASCII (P2) rasters --------------------------------------------------------------


@pytest.mark.parametrize("body, words", [
    (b"0 1 2 x 4 5", ("a non-integer token at pixel 3 (row 1, column 0)",)),
    (b"0 1 2 3 4 SECRET", ("a non-integer token at pixel 5 (row 1, column 2)",)),
    (b"0 1 2 3 4-1 5", ("a non-integer token at pixel 4",)),
    (b"0 1 2 3 - 5", ("a non-integer token at pixel 4",)),
    (b"0 1 300 3 4 5", ("pixel 2 (row 0, column 2) has the value 300, outside [0, 255]",)),
    (b"0 1 2 -3 4 5", ("pixel 3", "value -3", "outside [0, 255]")),
    (b"0 1 2 3 4 " + b"1" * 19, ("more than 18 characters at pixel 5",)),
    (b"0 1 2 3 4", ("truncated",)),
])
def test_ascii_raster_errors_name_the_pixel_not_the_token(tmp_path, body, words):
    (tmp_path / "m.pgm").write_bytes(b"P2\n3 2\n255\n" + body + b"\n")
    refused(write_yaml(tmp_path), *words)


def test_an_ascii_raster_is_read_like_the_binary_one(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 101, size=(7, 5)).astype(np.uint8)
    text = "\n".join("  ".join(f"{v:03d}" if i % 2 else str(v) for i, v in enumerate(row)) for row in img)
    (tmp_path / "a.pgm").write_bytes(b"P2\n# a comment\n5 7\n100\n" + text.encode() + b"\n+5 junk after\n")
    (tmp_path / "b.pgm").write_bytes(b"P5\n5 7\n100\n" + img.tobytes())
    a, b = read_pgm(tmp_path / "a.pgm"), read_pgm(tmp_path / "b.pgm")
    assert a.dtype == np.uint8 and np.array_equal(a, b)
    assert np.array_equal(a, np.round(img * (255.0 / 100)).astype(np.uint8))


# --- the YAML ----------------------------------------------------------------------


def test_yaml_errors_name_the_file(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_bytes(b"image: m.pgm\nresolution: 0.05\xff\xfe\n")
    refused(p, "m.yaml", "not UTF-8", "byte 29")
    p.write_bytes(b"- 1\n- 2\n")
    refused(p, "m.yaml", "must hold a YAML mapping", "a list of 2 items")
    p.write_bytes(b"# padding\n" * 110_000)
    refused(p, "m.yaml", "more than the 1048576")
    p.write_bytes(b"[" * 50_000)
    refused(p, "m.yaml", "nests too deeply")


@pytest.mark.parametrize("key, value, words", [
    ("negate", 2, ("negate must be 0 or 1", "got 2")),
    ("negate", "yes_please", ("negate must be 0 or 1", "a string")),
    ("negate", -1, ("negate must be 0 or 1",)),
    ("occupied_thresh", ".nan", ("occupied_thresh must be a finite number",)),
    ("occupied_thresh", 1.5, ("occupied_thresh must be in [0, 1]",)),
    ("free_thresh", -0.1, ("free_thresh must be in [0, 1]",)),
    ("free_thresh", 0.7, ("free_thresh (0.7) must be below occupied_thresh (0.65)",)),
    ("free_thresh", 0.65, ("must be below occupied_thresh",)),
    ("free_thresh", "[0.1]", ("free_thresh must be a number", "a list")),
    ("resolution", 0, ("resolution must be in [0.0001, 100.0] m",)),
    ("resolution", 1e-5, ("resolution must be in",)),
    ("resolution", 1000, ("resolution must be in",)),
    ("resolution", ".inf", ("resolution must be a finite number",)),
    ("resolution", "abc", ("resolution must be a number", "a string of 3 characters")),
    ("resolution", "1" * 400, ("resolution must be a finite number",)),
    ("origin", "[0.0, 0.0]", ("origin must be [x, y, yaw]", "a list of 2 items")),
    ("origin", "[0.0, .inf, 0.0]", ("origin must be a finite number",)),
    ("origin", "[0.0, SECRET, 0.0]", ("origin must be a number", "a string of 6 characters")),
    ("origin", "5", ("origin must be [x, y, yaw]",)),
    ("mode", "raw", ("mode must be 'trinary' or 'scale'", "'raw'")),
    ("mode", "'SECRET: root:x'", ("mode must be", "a string of 14 characters")),
    ("image", "[1, 2]", ("image must be the image's file name",)),
])
def test_yaml_values_are_validated_by_key(tmp_path, key, value, words):
    small_map(tmp_path)
    refused(write_yaml(tmp_path, **{key: value}), "m.yaml", *words)


@pytest.mark.parametrize("key, value", [
    ("negate", "true"), ("negate", "false"), ("negate", 1), ("resolution", "'0.1'"),
    ("free_thresh", 0.0), ("occupied_thresh", 1.0), ("mode", "scale"),
])
def test_valid_yaml_values_load(tmp_path, key, value):
    small_map(tmp_path)
    assert load_map(write_yaml(tmp_path, **{"resolution": 0.1, key: value})).shape == (3, 5)


# --- loading gives what it gave before the checks ---------------------------------------


def reference_load(pixels, negate, occ_t, free_t, mode):
    """The seed's per-pixel float arithmetic (before the per-value look-up table)."""
    p = pixels[::-1].astype(np.float64)
    p = p / 255.0 if negate else (255.0 - p) / 255.0
    data = np.full(p.shape, UNKNOWN, dtype=np.int8)
    data[p > occ_t] = OCCUPIED
    data[p < free_t] = FREE
    if mode == "scale":
        mid = (p >= free_t) & (p <= occ_t)
        data[mid] = np.round(99.0 * (p[mid] - free_t) / (occ_t - free_t)).astype(np.int8)
    return data


@settings(max_examples=40, deadline=None)
@given(
    pixels=st.lists(st.integers(0, 255), min_size=12, max_size=12),
    negate=st.booleans(),
    free_t=st.floats(0.0, 0.99),
    gap=st.floats(0.001, 1.0),
    mode=st.sampled_from(["trinary", "scale"]),
)
def test_loaded_cells_match_the_per_pixel_arithmetic(tmp_path_factory, pixels, negate, free_t, gap, mode):
    occ_t = min(1.0, free_t + gap)
    tmp = tmp_path_factory.mktemp("m")
    img = np.array(pixels, dtype=np.uint8).reshape(3, 4)
    write_pgm(tmp / "m.pgm", img)
    grid = load_map(write_yaml(tmp, negate=int(negate), occupied_thresh=repr(occ_t), free_thresh=repr(free_t),
                               mode=mode))
    assert np.array_equal(grid.data, reference_load(img, negate, occ_t, free_t, mode))


def test_round_trip_unchanged(tmp_path):
    grid = OccupancyGrid.from_extent(-0.2, 0.4, 0.6, 1.0, 0.05)
    grid.data[2, 3] = OCCUPIED
    grid.data[5, 1] = UNKNOWN
    back = load_map(save_map(grid, tmp_path / "t.yaml"))
    assert back.info == grid.info and np.array_equal(back.data, grid.data)
    assert math.isclose(back.info.resolution, 0.05)
    assert isinstance(Path(tmp_path / "t.pgm").read_bytes(), bytes)
