"""CUDA paths (marked ``gpu``: skipped with the reason on a machine without a CUDA device); the
helper they share is checked on the CPU."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.gpu
def test_device_auto_picks_cuda():
    from multion.train.acting import resolve_device

    assert resolve_device("auto").type == "cuda"


@pytest.mark.gpu
def test_training_on_cuda_matches_the_cpu_shapes(tmp_path):
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    t = Trainer(tiny_cfg(tmp_path, total_steps=12, device="cuda"))
    assert next(t.agent.parameters()).is_cuda
    res = t.train()
    assert res["status"] == "FINISHED" and np.isfinite(res["history"][-1]["loss/policy_loss"])


def render_depth(device: str) -> np.ndarray:
    """Depth of one view from the middle of a small generated house, on an open3d device."""
    from multion.sim.procedural import ProceduralSceneConfig, ProceduralSceneSource
    from multion.sim.render import RENDERERS

    src = ProceduralSceneSource(ProceduralSceneConfig(min_rooms=2, max_rooms=2))
    scene = src.load(src.scene_ids("val")[0])
    r = RENDERERS.get("open3d")(RENDERERS.make_config("open3d", {"width": 64, "height": 64, "device": device}), [scene])
    pos = (0.5 * (scene.bounds[0] + scene.bounds[1]))[None]
    pos[:, 1] = scene.bounds[0, 1]
    return r.render(np.array([0]), pos, np.array([0.3])).depth


@pytest.mark.gpu
def test_renderer_on_cuda_equals_cpu():
    import open3d as o3d

    if not o3d.core.cuda.is_available():
        pytest.skip("this open3d build has no CUDA (open3d-cpu); install the open3d wheel for a CUDA RaycastingScene")
    np.testing.assert_allclose(render_depth("CUDA:0"), render_depth("CPU:0"), atol=1e-3)


def test_the_cuda_comparison_helper_runs_on_the_cpu():
    d = render_depth("CPU:0")
    assert d.shape == (1, 64, 64) and np.isfinite(d).all() and (d > 0).any()


@pytest.mark.gpu
@pytest.mark.skipif(
    not __import__("torch").cuda.is_available() or __import__("torch").cuda.device_count() < 2,
    reason="needs 2 CUDA devices (nccl puts one rank on each)",
)
def test_two_ranks_on_two_gpus_pick_nccl_and_stay_identical(tmp_path):
    import torch

    from tests.train.test_distributed import BASE, WORKER, finish, torchrun, write_cfg

    cfg = write_cfg(
        tmp_path / "cfg.json",
        [*BASE, "num_envs=2", "total_steps=64", "device=auto", f"checkpoint_dir={tmp_path / 'ckpt'}"],
    )
    out = finish(torchrun([str(WORKER), "train", str(cfg), str(tmp_path)]))
    assert "2 ranks (torchrun, nccl)" in out
    ranks = [torch.load(tmp_path / f"train_rank{r}.pt", weights_only=False, map_location="cpu") for r in range(2)]
    for k, v in ranks[0]["after"].items():
        assert torch.equal(v, ranks[1]["after"][k]), k
