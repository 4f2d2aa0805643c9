"""multion train's wall-time line, from hand-made timings."""

from multion.cli.train_command import wall_time_text
from multion.experiments.sweep_progress import format_duration


def test_format_duration():
    assert format_duration(None) == "?"
    assert format_duration(59.6) == "0:01:00" and format_duration(3725) == "1:02:05"
    assert format_duration(2 * 86400 + 61) == "2d 0:01:01"


def test_the_wall_time_line_splits_a_run_by_hand():
    """1000 s in all, started at t = 100: the first update at t = 145 (setup 45 s), 761 s of training
    over 401,408 env steps (527 env-steps/s), a 60 s evaluation, 40 s of the random agent: 94 s left."""
    result = {"parts": [{"from_step": 0, "to_step": 401_408, "wall_s": 761.0}], "eval_wall_s": 60.0}
    line = wall_time_text(1000.0, (0, 145.0), 100.0, result, 40.0)
    assert line == (
        "wall time 0:16:40: setup 0:00:45 (scenes, episodes, agent), training 0:12:41 (401,408 env steps, "
        "527 env-steps/s), final evaluation 0:01:00, random agent 0:00:40, the rest 0:01:34 (tracking, report)"
    )
    # no random agent, a resumed run's earlier parts ignored: this process's stretch only
    result = {
        "parts": [{"from_step": 0, "to_step": 100, "wall_s": 5.0}, {"from_step": 100, "to_step": 300, "wall_s": 10.0}]
    }
    assert wall_time_text(20.0, (100, 3.0), 1.0, result, None) == (
        "wall time 0:00:20: setup 0:00:02 (scenes, episodes, agent), training 0:00:10 (200 env steps, 20 env-steps/s), "
        "final evaluation 0:00:00, the rest 0:00:08 (tracking, report)"
    )
