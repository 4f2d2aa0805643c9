"""Episode videos: the head-prediction geometry worked by hand, and a GIF + strip of a tiny
trained checkpoint through the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from multion.experiments.video import bins_to_crop_point
from tests.run_multion import run_multion


def test_bin_centres_by_hand_and_round_trip_through_the_label_binning():
    row, col = bins_to_crop_point(0, 4, 12, 50)  # ahead, slightly left; 4.5 cells away
    assert row == pytest.approx(25 - 4.5 * math.cos(math.radians(15)))
    assert col == pytest.approx(25 - 4.5 * math.sin(math.radians(15)))
    row, col = bins_to_crop_point(3, 9, 12, 50)  # bin 3: 90..120 degrees left
    assert row == pytest.approx(25 + 9.5 * math.sin(math.radians(15)))
    assert col == pytest.approx(25 - 9.5 * math.cos(math.radians(15)))
    for k in range(12):
        for d in range(0, 36, 5):
            r, c = bins_to_crop_point(k, d, 12, 50)
            x, y = c - 25, 25 - r  # the labels' (right, ahead)
            assert int(np.floor(np.mod(-np.arctan2(x, y), 2 * np.pi) / (2 * np.pi / 12))) == k
            assert int(np.floor(np.hypot(x, y))) == d


def test_bin_centres_round_trip_through_the_centred_binning():
    """With oracle.direction_bins_centered (preset=paper) the drawn point falls in the same bin."""
    from multion.sim.task.labels import direction_labels

    for k in range(12):
        r, c = bins_to_crop_point(k, 10, 12, 50, centered=True)
        assert int(direction_labels(np.array([r]), np.array([c]), 25, 12, True)[0]) == k
        r, c = bins_to_crop_point(k, 10, 12, 50, centered=False)
        assert int(direction_labels(np.array([r]), np.array([c]), 25, 12, False)[0]) == k


def test_video_of_a_trained_checkpoint(tmp_path):
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    res = Trainer(tiny_cfg(tmp_path, total_steps=12)).train()
    out, strip = tmp_path / "ep.gif", tmp_path / "strip.png"
    p = run_multion(
        [
            "video",
            f"checkpoint={res['checkpoint']}",
            "episode=0",
            f"out={out}",
            f"strip={strip}",
            "strip_steps=[0,2,100]",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    import imageio.v2 as imageio
    from PIL import Image

    frames = imageio.mimread(out)
    n = int(p.stdout.split(" steps, ")[0].rsplit(" ", 1)[1])
    assert len(frames) == n >= 1
    assert frames[0].shape[0] == 256 + 22 and frames[0].shape[1] > 3 * 256
    w, h = Image.open(strip).size
    assert w == frames[0].shape[1] and h == (256 + 22) * len({0, min(2, n - 1), n - 1})
    bad = run_multion(
        [
            "video",
            f"checkpoint={res['checkpoint']}",
            "out=x.avi",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=300,
    )
    assert bad.returncode != 0 and ".gif or .mp4" in bad.stderr
