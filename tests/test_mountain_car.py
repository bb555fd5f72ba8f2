"""MountainCar-v0 with tile coding as Sutton and Barto run it (experiments/mountain_car.yaml:
8 tilings of 8 x 8, step 0.5/8, Q = 0, greedy): the median over 3 seeds of the final mean
evaluation return reaches -160 after 100,000 experiences (their chapter 10 figures are in
this range). About 30 s a run, so behind the slow marker."""

from __future__ import annotations

import statistics

import pytest

from mpq_cli.runner import run


@pytest.mark.slow
def test_tile_coding_drives_the_car_up_the_hill(compose_run, tmp_path):
    finals = []
    for seed in range(3):
        cfg = compose_run("experiment=mountain_car", "approx=tiles", f"seed={seed}",
                          "logger=off", "logger.progress=off")
        summary = run(cfg, tmp_path / f"s{seed}")
        assert summary["experiences"] == 100_000 and summary["tuples_max"] <= 4097
        finals.append(summary["eval"]["return"])
    assert statistics.median(finals) >= -160, finals
