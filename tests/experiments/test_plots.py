"""Learning-curve statistics worked by hand, and the PNG written."""

import numpy as np
import pytest

from multion.experiments.plots import (
    curve_summary,
    curve_summary_markdown,
    mean_std_on_grid,
    plot_learning_curves,
    smooth,
)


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


def test_curve_summary_reads_crossings_and_the_last_tenths_off_the_mean_curve():
    rising = [(s, s / 100) for s in range(0, 101, 10)]
    flat = [(s, 0.0) for s in range(0, 101, 10)]  # the mean is s / 200
    got = curve_summary([rising, flat], levels=[0.2, 0.6])
    assert got["crossings"] == {0.2: 40.0, 0.6: None}  # 0.5 at the end: 0.6 never
    assert got["last_tenth"] == pytest.approx((0.45 + 0.5) / 2)  # steps 90, 100
    assert got["tenth_before"] == pytest.approx(0.4)  # step 80
    assert got["n"] == 2 and got["stop"] == 100.0
    # smoothed first: a trailing mean of 2 points delays the crossing by one logged step
    assert curve_summary([rising, flat], levels=[0.2], window=2)["crossings"] == {0.2: 50.0}


def test_curve_summary_interpolates_curves_logged_at_other_steps_over_their_common_span():
    a = [(0, 0.0), (100, 1.0)]
    b = [(50, 0.5), (100, 0.5)]  # starts later: the span is 50..100
    got = curve_summary([a, b], levels=[0.5, 0.75])
    assert got["crossings"] == {0.5: 50.0, 0.75: 100.0}  # a is 0.5 at 50 by interpolation
    assert got["last_tenth"] == pytest.approx(0.75) and got["tenth_before"] is None
    with pytest.raises(ValueError, match="no curve"):
        curve_summary([[]], levels=[0.1])


def test_curve_summary_markdown_has_a_row_per_group_in_millions():
    groups = {
        "no_map": [[(0, 0.0), (1_000_000, 0.5), (2_000_000, 1.0)]],
        "pnm": [[(0, 0.0), (1_000_000, 0.1), (2_000_000, 0.2)]],
    }
    text = curve_summary_markdown(groups, "train/success", [0.4], window=1)
    lines = text.splitlines()
    assert lines[0].startswith("| train/success (mean of runs, smoothed over 1 points) | runs | reaches 0.4 at")
    # three logged points: the last tenth holds the last one, the tenth before none
    assert lines[2] == "| no_map | 1 | 1.00 | 1.00 | – | 2.00 |"
    assert lines[3] == "| pnm | 1 | never | 0.20 | – | 2.00 |"
