import numpy as np
import pytest

from nav_core.geometry import Pose2D
from nav_core.grid import OCCUPIED, UNKNOWN, MapMetaData, OccupancyGrid
from nav_core.map_io import MapFormatError, load_map, read_pgm, save_map


def test_world_grid_round_trip_and_edges():
    info = MapMetaData(0.1, 10, 5, Pose2D(-0.5, 1.0, 0.0))
    assert info.world_to_grid(-0.5, 1.0) == (0, 0)
    assert info.world_to_grid(-0.41, 1.09) == (0, 0)
    assert info.world_to_grid(-0.39, 1.11) == (1, 1)
    assert info.world_to_grid(-0.51, 0.99) == (-1, -1)
    assert info.grid_to_world(0, 0) == pytest.approx((-0.45, 1.05))
    cells = np.array([[3, 4], [9, 0]])
    back = info.world_to_grid_array(info.grid_to_world_array(cells))
    assert np.array_equal(back, cells)
    assert info.in_bounds(9, 4) and not info.in_bounds(10, 4) and not info.in_bounds(0, -1)


def test_metadata_rejects_bad_values():
    with pytest.raises(ValueError, match="resolution"):
        MapMetaData(0.0, 10, 10)
    with pytest.raises(ValueError, match="size"):
        MapMetaData(0.1, 0, 10)
    with pytest.raises(ValueError, match="yaw"):
        MapMetaData(0.1, 10, 10, Pose2D(0, 0, 0.3))


def test_fill_rectangle_uses_cell_centres():
    grid = OccupancyGrid.from_extent(0.0, 0.0, 1.0, 0.5, 0.1)
    assert grid.shape == (5, 10)
    grid.fill_rectangle(0.2, 0.1, 0.4, 0.3)  # centres 0.25, 0.35 in x; 0.15, 0.25 in y
    expected = np.zeros((5, 10), dtype=bool)
    expected[1:3, 2:4] = True
    assert np.array_equal(grid.data == OCCUPIED, expected)


def test_fill_polygon_triangle():
    grid = OccupancyGrid.from_extent(0.0, 0.0, 1.0, 1.0, 0.25)
    grid.fill_polygon(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    # centres at 0.125 + 0.25 k: inside iff x + y < 1
    expected = np.array([[x + y < 1.0 for x in (0.125, 0.375, 0.625, 0.875)] for y in (0.125, 0.375, 0.625, 0.875)])
    assert np.array_equal(grid.data == OCCUPIED, expected)


def test_fill_polygon_concave():
    grid = OccupancyGrid.from_extent(0.0, 0.0, 3.0, 3.0, 1.0)
    # a U shape: the middle-top cell (1, 2) is outside
    u = np.array([[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    grid.fill_polygon(u)
    occ = grid.data == OCCUPIED
    assert occ[0].all() and occ[2, 0] and occ[2, 2] and not occ[2, 1] and not occ[1, 1]


def test_fill_border():
    grid = OccupancyGrid.from_extent(0, 0, 0.5, 0.4, 0.1)
    grid.fill_border(1)
    assert grid.data[0].tolist() == [OCCUPIED] * 5
    assert grid.data[1].tolist() == [OCCUPIED, 0, 0, 0, OCCUPIED]


def test_map_round_trip(tmp_path):
    grid = OccupancyGrid.from_extent(-0.2, 0.4, 0.6, 1.0, 0.05)
    grid.data[2, 3] = OCCUPIED
    grid.data[5, 1] = UNKNOWN
    grid.data[0, 0] = 10  # low occupancy: free
    path = save_map(grid, tmp_path / "table.yaml")
    assert path.read_text().startswith("image: table.pgm")
    img = read_pgm(tmp_path / "table.pgm")
    assert img.shape == grid.shape
    assert img[-1 - 2, 3] == 0 and img[-1 - 5, 1] == 205  # image rows run from the top
    back = load_map(path)
    assert back.info == grid.info
    expected = grid.data.copy()
    expected[0, 0] = 0
    assert np.array_equal(back.data, expected)


def test_load_map_errors_name_the_file(tmp_path):
    with pytest.raises(MapFormatError, match="missing.yaml"):
        load_map(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("image: x.pgm\n")
    with pytest.raises(MapFormatError, match="resolution"):
        load_map(tmp_path / "bad.yaml")
    grid = OccupancyGrid.from_extent(0, 0, 1, 1, 0.1)
    save_map(grid, tmp_path / "m.yaml")
    raw = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(raw[:-10])
    with pytest.raises(MapFormatError, match="truncated"):
        load_map(tmp_path / "m.yaml")
    (tmp_path / "m.pgm").write_bytes(b"GIF89a....")
    with pytest.raises(MapFormatError, match="not a PGM"):
        load_map(tmp_path / "m.yaml")


def test_polygon_cells_match_points_in_polygon_on_the_cell_centres():
    """The rasteriser decides exactly as points_in_polygon on the window's cell centres."""
    from nav_core.geometry import points_in_polygon

    rng = np.random.default_rng(7)
    for t in range(500):
        grid = OccupancyGrid.from_extent(-0.3, -0.2, 3.0, 2.0, (0.02, 0.05, 0.013)[t % 3])
        info = grid.info
        poly = rng.uniform(-0.5, 3.5, (int(rng.integers(3, 8)), 2))
        if t % 2:  # vertices on cell edges and centres: the ties
            poly = np.round(poly / 0.01) * 0.01
        window = info.polygon_cells(poly)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        ix0, iy0 = (max(0, v) for v in info.world_to_grid(*lo))
        ix1, iy1 = info.world_to_grid(*hi)
        ix1, iy1 = min(info.width - 1, ix1), min(info.height - 1, iy1)
        if ix0 > ix1 or iy0 > iy1:
            assert window is None
            continue
        xs = info.origin.x + (np.arange(ix0, ix1 + 1) + 0.5) * info.resolution
        ys = info.origin.y + (np.arange(iy0, iy1 + 1) + 0.5) * info.resolution
        px, py = np.meshgrid(xs, ys)
        expected = points_in_polygon(np.column_stack((px.ravel(), py.ravel())), poly).reshape(px.shape)
        rows, cols, inside = window
        assert (rows, cols) == (slice(iy0, iy1 + 1), slice(ix0, ix1 + 1))
        assert np.array_equal(inside, expected)
