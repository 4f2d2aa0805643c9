"""Standard metrics on hand-built EpisodeStats: worked trajectories, batching, guards, registry.

Every expected value is worked out by hand in the comment next to it, so that a broken formula
(wrong prefix, counting wandering, counting padding, missing cap) fails a specific test.
"""

import dataclasses

import numpy as np
import pytest
from omegaconf import OmegaConf

from multion.core.registry import RegistryError
from multion.metrics import METRICS, EpisodeStats, Metric, build_metrics, compute_metrics, summarize
from multion.metrics.standard import efficiency_ratio

ALL = ["collisions", "distance_to_goal", "episode_length", "ppl", "progress", "spl", "success"]
LEGS_3ON = [4.0, 3.0, 5.0]  # start->g1 4 m, g1->g2 3 m, g2->g3 5 m: L* = 12


def make_stats(episodes, max_goals=3):
    """EpisodeStats for a list of episodes, each a dict with ``legs`` (reference lengths, one per
    goal), ``found_at`` (path length at each correct FOUND) and ``path`` (path length at end)."""
    stats = EpisodeStats.empty(len(episodes), max_goals)
    for i, ep in enumerate(episodes):
        stats.reset_env(i, len(ep["legs"]), ep["legs"], ep.get("dist", 0.0))
        found = ep["found_at"]
        stats.goals_found[i] = len(found)
        stats.path_length_at_found[i, : len(found)] = found
        stats.path_length[i] = ep["path"]
        stats.steps[i] = ep.get("steps", 0)
        stats.collisions[i] = ep.get("collisions", 0)
        stats.done[i] = True
        stats.wrong_found[i] = ep.get("wrong", False)
        stats.timed_out[i] = ep.get("timeout", False)
    return stats


def values(episodes, **kw):
    return compute_metrics(ALL, make_stats(episodes, **kw))


# -- worked 3-ON trajectories -----------------------------------------------------------------
PERFECT = dict(legs=LEGS_3ON, found_at=[4, 7, 12], path=12)
DOUBLE = dict(legs=LEGS_3ON, found_at=[8, 14, 24], path=24)
WRONG_FOUND = dict(legs=LEGS_3ON, found_at=[5], path=6, wrong=True)
TIMEOUT = dict(legs=LEGS_3ON, found_at=[5, 9], path=40, timeout=True)
SHORTCUT = dict(legs=LEGS_3ON, found_at=[3, 6, 10], path=10)
NONE_FOUND = dict(legs=LEGS_3ON, found_at=[], path=30, timeout=True)


def test_perfect_run():
    # path = L* = 12, goals at 4, 7 = 4+3, 12 = 4+3+5: every ratio is 1.
    v = values([PERFECT])
    assert v["success"] == pytest.approx([1.0])
    assert v["progress"] == pytest.approx([1.0])
    assert v["spl"] == pytest.approx([1.0])
    assert v["ppl"] == pytest.approx([1.0])


def test_path_twice_optimal():
    # SPL = 1 · 12/max(12, 24) = 0.5; PPL = 3/3 · 12/max(24, 12) = 0.5.
    v = values([DOUBLE])
    assert v["success"] == pytest.approx([1.0])
    assert v["spl"] == pytest.approx([0.5])
    assert v["ppl"] == pytest.approx([0.5])


def test_wrong_found_after_first_goal():
    # k = 1: progress 1/3; L*_1 = 4, L_1 = 5 (path at the FOUND, not the 6 at the end):
    # PPL = 1/3 · 4/5 = 0.2667.  Not all found: success 0, SPL 0.
    v = values([WRONG_FOUND])
    assert v["success"] == pytest.approx([0.0])
    assert v["progress"] == pytest.approx([1 / 3])
    assert v["spl"] == pytest.approx([0.0])
    assert v["ppl"] == pytest.approx([1 / 3 * 4 / 5])


def test_timeout_after_two_goals_ignores_wandering():
    # k = 2: L*_2 = 4+3 = 7, L_2 = 9 (the 40 m walked by the timeout does not count):
    # PPL = 2/3 · 7/9 = 0.5185 (with L = 40 it would be 2/3 · 7/40 = 0.117).
    v = values([TIMEOUT])
    assert v["progress"] == pytest.approx([2 / 3])
    assert v["ppl"] == pytest.approx([2 / 3 * 7 / 9])
    assert v["success"] == pytest.approx([0.0])
    assert v["spl"] == pytest.approx([0.0])


def test_shortcut_is_capped():
    # Goals count within 1.5 m, so the path (10) can be shorter than L* (12):
    # SPL = 1 · 12/max(12, 10) = 1 (not 1.2); PPL = 1 · 12/max(10, 12) = 1.
    v = values([SHORTCUT])
    assert v["spl"] == pytest.approx([1.0])
    assert v["ppl"] == pytest.approx([1.0])


def test_none_found():
    # k = 0: progress 0, PPL 0 by definition (path_length_at_found is all NaN: must not leak).
    v = values([NONE_FOUND])
    assert v["progress"] == pytest.approx([0.0])
    assert v["ppl"] == pytest.approx([0.0])
    assert v["success"] == pytest.approx([0.0]) and v["spl"] == pytest.approx([0.0])
    assert all(np.isfinite(a).all() for a in v.values())


# -- batching 1-ON, 2-ON and 3-ON in the same arrays ------------------------------------------
def test_mixed_goal_counts_in_one_batch():
    episodes = [
        PERFECT,
        # 1-ON, legs [6] padded to [6, 0, 0]; found at 8, path 8:
        # success 1, progress 1, SPL = 6/8 = 0.75, PPL = 6/8 = 0.75.
        dict(legs=[6.0], found_at=[8], path=8),
        # 2-ON, legs [2, 3] (L* 5), both found at 2.5 and 10, path 10:
        # success 1, progress 1, SPL = 5/10 = 0.5, PPL = 5/10 = 0.5.
        dict(legs=[2.0, 3.0], found_at=[2.5, 10], path=10),
        # 2-ON, one of two found at 4 (leg 2), timeout at 20:
        # success 0, progress 1/2, SPL 0, PPL = 1/2 · 2/4 = 0.25.
        dict(legs=[2.0, 3.0], found_at=[4], path=20),
        TIMEOUT,
    ]
    stats = make_stats(episodes)
    # Padding slots must not count: put garbage there to be sure.
    stats.reference_lengths[1, 1:] = 100.0
    stats.reference_lengths[2:4, 2] = 100.0
    v = compute_metrics(ALL, stats)
    np.testing.assert_allclose(v["success"], [1, 1, 1, 0, 0])
    np.testing.assert_allclose(v["progress"], [1, 1, 1, 0.5, 2 / 3])
    np.testing.assert_allclose(v["spl"], [1, 0.75, 0.5, 0, 0])
    np.testing.assert_allclose(v["ppl"], [1, 0.75, 0.5, 0.25, 2 / 3 * 7 / 9])
    # The same values as computing each episode alone (no cross-env leakage).
    for i in range(len(episodes)):
        alone = compute_metrics(ALL, stats.select([i]))
        for name in ALL:
            assert alone[name] == pytest.approx(v[name][i])


def test_counters_pass_through():
    v = values(
        [
            dict(PERFECT, dist=0.4, steps=120, collisions=3),
            dict(TIMEOUT, dist=7.5, steps=2500, collisions=41),
        ]
    )
    np.testing.assert_allclose(v["distance_to_goal"], [0.4, 7.5])
    np.testing.assert_allclose(v["episode_length"], [120, 2500])
    np.testing.assert_allclose(v["collisions"], [3, 41])
    assert all(a.dtype == np.float64 and a.shape == (2,) for a in v.values())


# -- division guards --------------------------------------------------------------------------
def test_efficiency_ratio_guard():
    # Rule: optimal/max(optimal, actual), and 1 where both are 0 (nothing to walk, none walked).
    np.testing.assert_allclose(efficiency_ratio([0, 0, 4, 4], [0, 2, 2, 8]), [1, 0, 1, 0.5])


def test_zero_length_episode_guards():
    # All legs 0 (goals at the start) and nothing walked: SPL = PPL = 1, not NaN.
    # All legs 0 but walked 3 m: ratio 0/max(0, 3) = 0.
    # num_goals 0 (an unused env slot): every goal metric 0, no division by zero.
    stats = make_stats(
        [
            dict(legs=[0.0, 0.0], found_at=[0, 0], path=0),
            dict(legs=[0.0], found_at=[3], path=3),
            dict(legs=[], found_at=[], path=0),
        ]
    )
    with np.errstate(all="raise"):
        v = compute_metrics(["success", "progress", "spl", "ppl"], stats)
    np.testing.assert_allclose(v["success"], [1, 1, 0])
    np.testing.assert_allclose(v["progress"], [1, 1, 0])
    np.testing.assert_allclose(v["spl"], [1, 0, 0])
    np.testing.assert_allclose(v["ppl"], [1, 0, 0])


# -- read-only --------------------------------------------------------------------------------
def test_metrics_do_not_write_stats():
    stats = make_stats([PERFECT, WRONG_FOUND, TIMEOUT, NONE_FOUND, dict(legs=[6.0], found_at=[8], path=8)])
    before = {f: np.array(getattr(stats, f), copy=True) for f in stats.__dataclass_fields__}
    values_ = compute_metrics(build_metrics({n: {"name": n} for n in METRICS.names()}), stats)
    for f, old in before.items():
        np.testing.assert_array_equal(getattr(stats, f), old, err_msg=f"metric wrote stats.{f}")
    # Results are fresh arrays, not views into stats (a caller mutating them must not write back).
    for name, arr in values_.items():
        for f in stats.__dataclass_fields__:
            assert not np.shares_memory(arr, getattr(stats, f)), (name, f)


# -- helpers ----------------------------------------------------------------------------------
def test_compute_metrics_accepts_names_objects_and_mapping():
    stats = make_stats([DOUBLE])
    by_name = compute_metrics(["spl", "ppl"], stats)
    by_obj = compute_metrics([METRICS.build("spl"), METRICS.build("ppl")], stats)
    by_map = compute_metrics(build_metrics({"spl": {"name": "spl"}, "ppl": {"name": "ppl"}}), stats)
    assert list(by_name) == ["spl", "ppl"]
    for d in (by_obj, by_map):
        assert set(d) == {"spl", "ppl"}
        np.testing.assert_allclose(d["spl"], by_name["spl"])


def test_build_metrics_from_hydra_style_mapping():
    cfg = OmegaConf.create({n: {"name": n} for n in ALL})
    metrics = build_metrics(cfg)
    assert sorted(metrics) == ALL
    for name, m in metrics.items():
        assert isinstance(m, METRICS.get(name)) and m.uuid == name
        assert m.cfg == METRICS.config_class(name)()
    with pytest.raises(ValueError, match="must match"):
        build_metrics({"spl": {"name": "ppl"}})
    with pytest.raises(RegistryError, match="Valid keys"):
        build_metrics({"spl": {"name": "spl", "typo": 1}})
    with pytest.raises(TypeError, match=r"metrics: a mapping of metric key -> config .* got ListConfig"):
        build_metrics(OmegaConf.create(["spl", "ppl"]))


def test_summarize_means_over_episodes():
    # Per-episode final values from the worked cases: mean SPL over (1, 0.5, 0, 0) = 0.375.
    per_episode = [{k: float(a[0]) for k, a in values([ep]).items()} for ep in (PERFECT, DOUBLE, WRONG_FOUND, TIMEOUT)]
    table = summarize(per_episode)
    assert table["spl"] == pytest.approx(0.375)
    assert table["success"] == pytest.approx(0.5)
    assert table["ppl"] == pytest.approx((1 + 0.5 + 4 / 15 + 14 / 27) / 4)
    # Batched arrays count one episode per element: mean of (1, 0.5) and (0,) is 0.5.
    assert summarize([{"spl": np.array([1.0, 0.5])}, {"spl": np.array([0.0])}]) == {"spl": pytest.approx(0.5)}
    assert summarize([]) == {}
    with pytest.raises(ValueError, match="same metrics"):
        summarize([{"spl": 1.0}, {"ppl": 1.0}])


# -- registry ---------------------------------------------------------------------------------
def test_all_standard_metrics_registered():
    assert set(ALL) <= set(METRICS.names())
    for name in ALL:
        assert issubclass(METRICS.get(name), Metric)


def test_every_registered_config_matches_its_constructor():
    # docs/architecture.md, rule 4: config dataclass and constructor cannot drift; build each through the
    # Hydra-style path and check the first field is the registered name.
    metrics = build_metrics({n: {"name": n} for n in METRICS.names()})
    stats = make_stats([PERFECT, TIMEOUT])
    for name in METRICS.names():
        cfg_cls = METRICS.config_class(name)
        assert dataclasses.is_dataclass(cfg_cls)
        first = dataclasses.fields(cfg_cls)[0]
        assert first.name == "name" and first.default == name
        assert metrics[name].cfg == cfg_cls()
        out = metrics[name].compute(stats)
        assert out.shape == (2,) and np.issubdtype(out.dtype, np.floating)


def test_unknown_metric_lists_known_names():
    with pytest.raises(RegistryError) as err:
        build_metrics({"spll": {"name": "spll"}})
    msg = str(err.value)
    assert "did you mean 'spl'" in msg
    for name in ALL:
        assert name in msg
    with pytest.raises(RegistryError, match="Known metric names"):
        compute_metrics(["sucess"], make_stats([PERFECT]))
