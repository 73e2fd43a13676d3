"""Shared fixtures: the Eurobot table's grid and costmap."""

import pytest

from eurobot_gym.table_map import table_occupancy_grid
from nav_core.costmap import Costmap


@pytest.fixture(scope="session")
def table_grid():
    return table_occupancy_grid(0.02)


@pytest.fixture()
def table_costmap(table_grid):
    return Costmap(table_grid)
