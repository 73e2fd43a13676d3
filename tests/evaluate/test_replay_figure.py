"""python -m evaluate.replay_figure: a PNG of a replayed map, cropped to its observed cells."""

from pathlib import Path

from evaluate.replay_figure import main
from nav_core.replay import main as replay

INTEL = Path(__file__).parents[1] / "nav_core" / "data" / "intel-lab-corrected-flaser.log.gz"


def test_a_replay_folder_draws_to_a_png(tmp_path):
    import matplotlib.image as mpimg

    folder = tmp_path / "replay"
    assert replay([str(INTEL), "--slam", "--max-scans", "20", "--out", str(folder)]) == 0
    png = tmp_path / "map.png"
    assert main([str(folder), "--out", str(png)]) == 0
    img = mpimg.imread(png)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert main([str(tmp_path), "--out", str(png)]) == 2  # no map.yaml there
