"""bench_slam's held-out tours: any seeds, with the published ones' draws unchanged."""

import argparse

import pytest

from benchmarks import bench_slam
from benchmarks.support.cli import seed_list


def test_seed_lists_parse_ranges_and_single_seeds():
    assert seed_list("100-102,7") == [100, 101, 102, 7]
    assert seed_list("11") == [11]


@pytest.mark.parametrize("text", ["5-3", "x", "", "3-", "-1"])
def test_bad_seed_lists_are_refused_with_the_text_named(text):
    with pytest.raises(argparse.ArgumentTypeError, match="expected seeds"):
        seed_list(text)


def test_the_published_held_out_tours_keep_their_draws():
    # the draws before any seed could be given: HELD_OUT_SEED + 100 * (position in HELD_OUT_SEEDS) + noise index
    for position, seed in enumerate(bench_slam.HELD_OUT_SEEDS):
        for noise_index in range(len(bench_slam.NOISE_MODELS)):
            assert bench_slam.held_out_draw(seed, noise_index) == bench_slam.HELD_OUT_SEED + 100 * position + noise_index


def test_held_out_tours_alone_are_measured_under_every_noise_model():
    m = bench_slam.measure(duration=1.0, held_out=(40,), fixed=False)
    assert m.cases == [] and m.numba_short is None and m.numpy_short is None
    assert [c.tour for c in m.held_out] == ["random-40"] * len(bench_slam.NOISE_MODELS)
    assert [c.noise for c in m.held_out] == list(bench_slam.NOISE_MODELS)
    assert all(c.n_scans >= 9 and 0.0 <= c.slam.iou <= 1.0 for c in m.held_out)


def test_negative_seeds_are_refused():
    with pytest.raises(ValueError, match="held-out tour seeds"):
        bench_slam.measure(duration=1.0, held_out=(-1,), fixed=False)
