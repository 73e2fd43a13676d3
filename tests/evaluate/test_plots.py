"""evaluate.plots writes valid, non-trivial PNGs; the step-curve and histogram helpers are exact."""

import numpy as np
import pytest
from PIL import Image

from evaluate.plots import (
    plot_position_heatmaps,
    plot_score_distributions,
    plot_score_over_time,
    position_histogram,
    step_curve_on_grid,
)
from evaluate.stats import summarize

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path, min_size=(300, 200)):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000  # more than an empty canvas
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
        pixels = np.asarray(im.convert("L"))
    assert pixels.std() > 5  # something is drawn


def test_score_distributions(tmp_path):
    rng = np.random.default_rng(0)
    scores = {"greedy": rng.normal(60, 10, 20), "random": rng.normal(20, 15, 20), "empty": []}
    summaries = {"greedy": summarize(scores["greedy"], rng, 500)}
    out = plot_score_distributions(scores, tmp_path / "plots" / "scores.png", summaries=summaries, n_resamples=200)
    assert out == tmp_path / "plots" / "scores.png"
    assert_png(out)


def test_score_over_time(tmp_path):
    curves = {
        "greedy": [([5.0, 20.0, 60.0], [4.0, 12.0, 30.0]), ([10.0, 90.0], [8.0, 20.0])],
        "random": [([], []), ([50.0], [3.0])],
    }
    out = plot_score_over_time(curves, tmp_path / "time.png")
    assert_png(out)


def test_position_heatmaps(tmp_path):
    rng = np.random.default_rng(1)
    positions = {
        "greedy": rng.uniform([0.2, 0.2], [2.8, 1.8], size=(2000, 2)),
        "random": rng.normal([1.5, 1.0], 0.3, size=(500, 2)),
        "still": np.tile([0.5, 0.5], (10, 1)),
    }
    out = plot_position_heatmaps(positions, tmp_path / "heat.png")
    assert_png(out, min_size=(600, 400))


def test_nothing_to_plot_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no scores"):
        plot_score_distributions({"a": []}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="no positions"):
        plot_position_heatmaps({}, tmp_path / "x.png")


def test_step_curve_holds_each_score_until_the_next_change():
    grid = np.array([0.0, 4.9, 5.0, 7.0, 20.0, 99.0])
    got = step_curve_on_grid([5.0, 20.0], [4.0, 12.0], grid)
    assert got.tolist() == [0.0, 0.0, 4.0, 4.0, 12.0, 12.0]
    assert step_curve_on_grid([], [], grid).tolist() == [0.0] * 6
    with pytest.raises(ValueError, match="non-decreasing"):
        step_curve_on_grid([5.0, 1.0], [1.0, 2.0], grid)


def test_position_histogram_shares():
    share, xe, ye = position_histogram(np.array([[0.01, 0.01], [0.02, 0.04], [2.99, 1.99], [5.0, 5.0]]), 0.05)
    assert share.shape == (40, 60) and len(xe) == 61 and len(ye) == 41
    assert share[0, 0] == pytest.approx(2 / 3) and share[-1, -1] == pytest.approx(1 / 3)
    assert share.sum() == pytest.approx(1.0)
