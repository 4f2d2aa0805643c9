"""The update's logs: means over minibatches, accuracies weighted by their counts, a key some
minibatches lack averaged over those that log it, and the ranks' sums averaged first."""

from __future__ import annotations

import math

from multion.train.update_logs import UpdateLogs


class TwoRanks:
    """``reduce_means`` as two ranks give it: the mean of this rank's sums and the other's."""

    def __init__(self, other):
        self.other = other

    def reduce_means(self, sums):
        return {k: (v + self.other[k]) / 2 for k, v in sums.items()}


def test_means_weight_accuracy_by_count_and_skip_missing_keys():
    logs = UpdateLogs()
    logs.add({"loss/ppo": 1.0, "aux/o/accuracy": 0.5, "aux/o/count": 2.0, "diag/grad_norm/ppo": 4.0})
    logs.add({"loss/ppo": 3.0, "aux/o/accuracy": 1.0, "aux/o/count": 6.0})
    logs.add({"loss/ppo": 5.0, "aux/o/accuracy": 0.9, "aux/o/count": 0.0})  # no labelled step
    out = logs.means()
    assert out["loss/ppo"] == 3.0
    assert out["aux/o/accuracy"] == (0.5 * 2 + 1.0 * 6) / 8  # 7 of 8 steps, not the mean of ratios
    assert out["aux/o/count"] == 8 / 3
    assert out["diag/grad_norm/ppo"] == 4.0  # logged by one minibatch: its value


def test_an_update_without_labelled_steps_has_no_accuracy_and_ranks_are_averaged_first():
    logs = UpdateLogs()
    logs.add({"aux/o/accuracy": 0.7, "aux/o/count": 0.0})
    assert math.isnan(logs.means()["aux/o/accuracy"])
    logs = UpdateLogs()
    logs.add({"loss/ppo": 2.0, "aux/o/accuracy": 1.0, "aux/o/count": 2.0})
    other = {"loss/ppo": 4.0, "aux/o/accuracy": 0.0, "aux/o/count": 2.0}  # the other rank's sums
    out = logs.means(TwoRanks(other))
    assert out["loss/ppo"] == 3.0 and out["aux/o/accuracy"] == 0.5 and out["aux/o/count"] == 2.0


def test_an_iterations_logs_and_its_progress_bar_by_hand():
    from multion.train.update_logs import iteration_logs, progress_postfix

    rollout = {"rollout_time": 2.0, "train/reward": 1.234, "diag/wrong_found": 0.5}
    update = {"update_time": 6.0, "loss/policy_loss": -0.0125, "loss/value_loss": 0.5, "diag/clip_factor": 0.25}
    logs = iteration_logs(rollout, update, 2048, (8.0, 2.0, 6.0), 2.5e-4, 0.1, 7, stage=1)
    assert logs == {
        "train/reward": 1.234,
        "diag/wrong_found": 0.5,
        "loss/policy_loss": -0.0125,
        "loss/value_loss": 0.5,
        "diag/clip_factor": 0.25,
        "train/fps": 256.0,  # 2048 steps in 8 s; the times without a "/" are not logged
        "train/rollout_fps": 1024.0,
        "train/update_fps": 2048 / 6.0,
        "train/lr": 2.5e-4,
        "train/clip": 0.1,
        "train/update": 7,
        "train/stage": 1,
    }
    assert "train/stage" not in iteration_logs(rollout, update, 2048, (8.0, 2.0, 6.0), 2.5e-4, 0.1, 7)
    assert progress_postfix(logs) == {
        "fps": "256",
        "R": "1.23",
        "succ": "nan",  # no episode ended: no success logged yet
        "pi": "-0.013",
        "v": "0.500",
        "ev": "nan",
        "clipx": "0.25",
        "wrongF": "0.50",
    }
