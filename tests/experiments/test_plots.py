"""Learning-curve statistics worked by hand, and the PNG written."""

import numpy as np
import pytest

from multion.experiments.plots import mean_std_on_grid, plot_learning_curves, smooth


def test_smooth_is_a_trailing_mean():
    assert smooth(np.array([1.0, 3.0, 5.0, 7.0]), 2).tolist() == [1.0, 2.0, 4.0, 6.0]
    assert smooth(np.array([1.0, 3.0]), 1).tolist() == [1.0, 3.0]


def test_mean_std_on_common_grid():
    a = [(0, 0.0), (10, 1.0), (20, 2.0)]
    b = [(5, 1.0), (15, 3.0)]  # starts later, stops earlier
    steps, mean, std = mean_std_on_grid([a, b], num_points=3)
    assert steps.tolist() == [5.0, 10.0, 15.0]
    # a at 5, 10, 15: 0.5, 1.0, 1.5; b: 1.0, 2.0, 3.0
    assert np.allclose(mean, [0.75, 1.5, 2.25]) and np.allclose(std, [0.25, 0.5, 0.75])
    with pytest.raises(ValueError, match="no curve"):
        mean_std_on_grid([[]])


def test_plot_writes_png(tmp_path):
    out = tmp_path / "c.png"
    plot_learning_curves(
        {"x": [[(0, 0.0), (1, 1.0)], [(0, 0.2), (1, 0.8)]]}, "train/success", str(out), references={"random": 0.0}
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
