"""The fused map write + crop (``map_crop.fused_write_crop``) against ``cumulative_max_write`` +
``F.grid_sample`` (itself tested against the step-by-step scatter): the same crops, last map and
gradients, in float32 and bfloat16."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from multion.agents.map_crop import crop_taps, fused_write_crop, write_crop_steps
from multion.agents.map_write import cumulative_max_write


def sequence(seed: int, T=9, B=3, C=5, P=30, M=10, S=7):
    """Distinct positive features (no ties) on few cells (points collide and overwrite), resets,
    an incoming map, and rotated, shifted crops that reach past the map's edge."""
    g = torch.Generator().manual_seed(seed)
    feats = (torch.randperm(T * B * C * P, generator=g).float() / (T * B * C * P) + 0.01).view(T, B, C, P)
    feats.requires_grad_(True)
    cells = torch.randint(0, M * M + 1, (T, B, P), generator=g)  # M * M = dropped
    starts = torch.rand(T, B, generator=g) < 0.2
    starts[0, 0] = True
    init = (torch.rand(B, C, M * M, generator=g) * 0.5).requires_grad_(True)
    theta = torch.rand(T * B, generator=g) * 2 * math.pi
    k = S / M
    shift = torch.rand(T * B, 2, generator=g) - 0.5
    mat = torch.stack(
        [
            torch.stack([k * theta.cos(), k * theta.sin(), shift[:, 0]], -1),
            torch.stack([-k * theta.sin(), k * theta.cos(), shift[:, 1]], -1),
        ],
        1,
    )
    grids = F.affine_grid(mat, [T * B, 1, S, S], align_corners=False)
    return feats, cells, starts, init, grids, (T, B, C, P, M, S)


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("seed", [0, 1])
def test_fused_crops_last_map_and_gradients_equal_write_then_grid_sample(seed, mode):
    feats, cells, starts, init, grids, (T, B, C, P, M, S) = sequence(seed)
    g = torch.Generator().manual_seed(seed + 100)
    w_crop, w_last = torch.randn(T * B, C, S, S, generator=g), torch.randn(B, C, M * M, generator=g)

    maps, last = cumulative_max_write(feats, cells, starts, init)
    ref = F.grid_sample(maps.reshape(T * B, C, M, M), grids, mode=mode, padding_mode="zeros", align_corners=False)
    g_ref = torch.autograd.grad((ref * w_crop).sum() + (last * w_last).sum(), [feats, init])

    crops, last2 = fused_write_crop(feats, cells, starts, init, grids.view(T, B, S, S, 2), M, mode)
    assert crops.shape == (T, B, S * S, C)
    crops = crops.view(T * B, S, S, C).permute(0, 3, 1, 2)
    torch.testing.assert_close(crops, ref, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(last2, last)
    g_fused = torch.autograd.grad((crops * w_crop).sum() + (last2 * w_last).sum(), [feats, init])
    for a, b, what in zip(g_fused, g_ref, ("features", "incoming map")):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=lambda m: f"{what}: {m}")
        assert b.abs().sum() > 0


def test_bf16_crops_are_the_float32_crops_rounded_and_take_a_bf16_gradient():
    feats, cells, starts, init, grids, (T, B, C, P, M, S) = sequence(2)
    grids = grids.view(T, B, S, S, 2)
    c32, _ = fused_write_crop(feats, cells, starts, init, grids, M)
    c16, _ = fused_write_crop(feats, cells, starts, init, grids, M, dtype=torch.bfloat16)
    assert c16.dtype == torch.bfloat16 and torch.equal(c16, c32.bfloat16())
    w = torch.randn(c32.shape, generator=torch.Generator().manual_seed(3)).bfloat16()
    g16 = torch.autograd.grad((c16 * w).float().sum(), feats)[0]  # the crops' gradient arrives as bf16
    g32 = torch.autograd.grad((c32 * w.float()).sum(), feats)[0]
    torch.testing.assert_close(g16, g32, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="dtype torch.float16 is invalid"):
        fused_write_crop(feats, cells, starts, init, grids, M, dtype=torch.float16)


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_crop_taps_reproduce_grid_sample(mode):
    feats, cells, starts, init, grids, (T, B, C, P, M, S) = sequence(4)
    maps = torch.rand(T * B, C, M, M)
    taps, weights = crop_taps(grids, M, mode)
    assert taps.shape == weights.shape == (T * B, S * S, 4 if mode == "bilinear" else 1)
    flat = maps.flatten(2)  # (N, C, M * M)
    mine = (
        flat.gather(2, taps.flatten(1).unsqueeze(1).expand(-1, C, -1)).view(T * B, C, S * S, -1) * weights.unsqueeze(1)
    ).sum(-1)
    ref = F.grid_sample(maps, grids, mode=mode, padding_mode="zeros", align_corners=False).flatten(2)
    torch.testing.assert_close(mine, ref, atol=1e-6, rtol=1e-5)
    assert (weights == 0).any()  # some taps fell off the map
    with pytest.raises(ValueError, match="crop mode 'bicubic' is invalid"):
        crop_taps(grids, M, "bicubic")


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_acting_pass_equals_the_fused_forward_and_leaves_the_incoming_map_alone(mode):
    """``write_crop_steps`` (no gradient: acting) gives the fused node's crops and last map, for
    resets at t = 0 and later, from channels-last views and from ordinary tensors alike."""
    feats, cells, starts, init, grids, (T, B, C, P, M, S) = sequence(5)
    grids = grids.view(T, B, S, S, 2)
    starts[0, 1] = True
    starts[0, 2] = False
    ref_crops, ref_last = fused_write_crop(feats, cells, starts, init, grids, M, mode)
    before = init.detach().clone()
    crops, last = write_crop_steps(feats.detach(), cells, starts, init.detach(), grids, M, mode)
    torch.testing.assert_close(crops, ref_crops.detach(), atol=0, rtol=0)
    torch.testing.assert_close(last, ref_last.detach(), atol=0, rtol=0)
    assert torch.equal(init.detach(), before)
    # channels-last views in, the same values out, and fused_write_crop takes this pass without gradients
    feats_cl = feats.detach().transpose(2, 3).contiguous().transpose(2, 3)
    init_cl = init.detach().transpose(1, 2).contiguous().transpose(1, 2)
    with torch.no_grad():
        crops2, last2 = fused_write_crop(feats_cl, cells, starts, init_cl, grids, M, mode)
    assert torch.equal(crops2, crops) and torch.equal(last2, last)
    c16, _ = write_crop_steps(feats.detach(), cells, starts, init.detach(), grids, M, mode, torch.bfloat16)
    assert c16.dtype == torch.bfloat16 and torch.equal(c16, crops.bfloat16())


def test_acting_pass_equals_grid_sample_on_the_step_by_step_map():
    """One step at a time, carrying the map: the crops of ``F.grid_sample`` on the scatter-max map."""
    feats, cells, starts, init, grids, (T, B, C, P, M, S) = sequence(6)
    feats, init = feats.detach(), init.detach()
    grids = grids.view(T, B, S, S, 2)
    run = init.clone()
    state = init
    for t in range(T):
        run = run * (~starts[t]).float().view(B, 1, 1)
        padded = torch.cat([run, run.new_zeros(B, C, 1)], 2)
        padded = padded.scatter_reduce(2, cells[t].unsqueeze(1).expand(-1, C, -1), feats[t], "amax")
        run = padded[..., : M * M]
        ref = F.grid_sample(run.view(B, C, M, M), grids[t], align_corners=False).flatten(2).transpose(1, 2)
        step = slice(t, t + 1)
        crops, state = write_crop_steps(feats[step], cells[step], starts[step], state, grids[step], M)
        torch.testing.assert_close(crops[0], ref, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(state, run)
