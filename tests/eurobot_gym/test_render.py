import io

import numpy as np
import pytest

from eurobot_gym.render import TEAM_RGB, TableRenderer
from eurobot_gym.rules import Team
from eurobot_gym.world import Lidar, LidarConfig, TableWorld


class Dots:
    def __init__(self, xy):
        self.xy = xy

    def draw(self, canvas):
        canvas.points(self.xy, (255, 0, 255), 4)


def test_rgb_frame_shows_the_table_robots_and_overlays():
    w = TableWorld()
    r = TableRenderer(px_per_m=100)
    scan = Lidar(LidarConfig(), np.random.default_rng(0)).scan(w, Team.BLUE)
    frame = r.render(w, scans={Team.BLUE: scan}, overlays=[Dots(np.array([[1.5, 1.0]]))])
    assert frame.shape == (212, 312, 3) and frame.dtype == np.uint8
    px = r.size[1] - 6 - int(1.775 * 100), 6 + int(2.7 * 100)  # blue robot centre (row, col)
    assert tuple(frame[px[0] + 10, px[1] + 5]) == TEAM_RGB[Team.BLUE]
    cy, cx = r.size[1] - 6 - 100, 6 + 150
    assert tuple(frame[cy, cx]) == (255, 0, 255)
    again = r.render(w)
    assert not np.array_equal(frame, again)  # the overlay and the rays are gone


def test_frame_encodes_as_png():
    from PIL import Image

    frame = TableRenderer(px_per_m=50).render(TableWorld())
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"
