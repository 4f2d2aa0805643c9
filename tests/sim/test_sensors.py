"""Sensors: spaces, depth normalisation, GPS / compass in the episode frame (worked by hand)."""

from types import SimpleNamespace

import numpy as np
import pytest

from multion.sim.sensors import (
    SENSORS,
    DepthSensor,
    DepthSensorConfig,
    SensorContext,
    SensorInput,
    build_sensors,
)

CTX = SensorContext(width=4, height=3)


def inp(positions, headings, start_positions, start_headings, depth=None, class_id=None):
    n = len(positions)
    render = SimpleNamespace(
        rgb=np.zeros((n, 3, 4, 3), np.uint8),
        depth=np.zeros((n, 3, 4), np.float32) if depth is None else depth,
        class_id=np.full((n, 3, 4), -1, np.int16) if class_id is None else class_id,
    )
    return SensorInput(
        render,
        np.asarray(positions, float),
        np.asarray(headings, float),
        np.asarray(start_positions, float),
        np.asarray(start_headings, float),
    )


def test_registered_and_spaces():
    sensors = build_sensors({k: {"name": k} for k in ["rgb", "depth", "semantic", "gps", "compass"]}, CTX)
    assert set(SENSORS.names()) >= set(sensors)
    assert sensors["rgb"].observation_space().shape == (3, 4, 3)
    assert sensors["depth"].observation_space().shape == (3, 4, 1)
    assert sensors["semantic"].observation_space().high.max() == 8
    assert sensors["gps"].observation_space().shape == (2,)
    assert sensors["compass"].observation_space().shape == (1,)
    x = inp([[0, 0, 0]], [0], [[0, 0, 0]], [0])
    for s in sensors.values():
        obs = s.get(x)
        assert obs.shape == (1,) + s.observation_space().shape
        assert s.observation_space().contains(obs[0])


def test_depth_normalisation_and_clipping():
    d = np.array([[[0.0, 0.25, 0.5, 2.75], [5.0, 7.0, 1.0, 3.0], [0.5, 0.5, 0.5, 0.5]]], np.float32)
    s = DepthSensor(DepthSensorConfig(min_depth=0.5, max_depth=5.0), CTX)
    out = s.get(inp([[0, 0, 0]], [0], [[0, 0, 0]], [0], depth=d))[0, ..., 0]
    # no hit -> max; below min -> 0; linear in between
    np.testing.assert_allclose(out[0], [1.0, 0.0, 0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(out[1], [1.0, 1.0, 0.5 / 4.5, 2.5 / 4.5], atol=1e-6)
    raw = DepthSensor(DepthSensorConfig(min_depth=0.0, max_depth=10.0, normalize=False), CTX)
    np.testing.assert_allclose(raw.get(inp([[0, 0, 0]], [0], [[0, 0, 0]], [0], depth=d))[0, 1, :, 0], [5, 7, 1, 3])
    with pytest.raises(ValueError, match="min_depth"):
        DepthSensor(DepthSensorConfig(min_depth=3, max_depth=2), CTX)


def test_semantic_offsets_class_ids():
    c = np.full((1, 3, 4), -1, np.int16)
    c[0, 1, 2] = 7
    s = build_sensors({"semantic": {"name": "semantic"}}, CTX)["semantic"]
    out = s.get(inp([[0, 0, 0]], [0], [[0, 0, 0]], [0], class_id=c))
    assert out[0, 1, 2, 0] == 8 and out.sum() == 8


def test_gps_compass_episode_frame():
    s = build_sensors({"gps": {"name": "gps"}, "compass": {"name": "compass"}}, CTX)
    # Env 0: starts at origin facing -z; walked 2 m forward (-z) and 1 m right (+x).
    # Env 1: starts at (1,0,1) facing +x (heading -90 deg: forward = (1,0,0)); now at (4,0,1),
    #        i.e. 3 m ahead; turned left by 120 deg.
    # Env 2: starts facing -x (heading +90 deg); at (0,0,-2) relative: forward is -x, right is -z
    #        -> 2 m right.
    x = inp(
        [[1, 0, -2], [4, 0, 1], [5, 0, 3]],
        [0.3, -np.pi / 2 + 2 * np.pi / 3, np.pi / 2 + np.pi],
        [[0, 0, 0], [1, 0, 1], [5, 0, 5]],
        [0, -np.pi / 2, np.pi / 2],
    )
    gps = s["gps"].get(x)
    np.testing.assert_allclose(gps, [[2, 1], [3, 0], [0, 2]], atol=1e-9)
    comp = s["compass"].get(x)[:, 0]
    np.testing.assert_allclose(comp, [0.3, 2 * np.pi / 3, -np.pi], atol=1e-6)


def test_depth_kernel_equals_the_numpy_reference():
    from multion.sim.sensors import _depth_kernel, depth_reference

    rng = np.random.default_rng(3)
    d = rng.uniform(-1.0, 12.0, size=(3, 40, 50)).astype(np.float32)
    d[d < 0.5] = 0.0  # no hits
    for lo, hi, norm in [(0.0, 10.0, True), (0.5, 5.0, True), (0.5, 5.0, False)]:
        fast = _depth_kernel(d.reshape(-1), np.float32(lo), np.float32(hi), norm).reshape(d.shape)
        ref = depth_reference(d, lo, hi, norm)
        assert fast.dtype == np.float32
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-7)
        assert (fast[d == 0] == (1.0 if norm else hi)).all()
