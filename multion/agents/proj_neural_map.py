"""ProjNeuralMap: a learned allocentric feature map written by projecting f_o's features to the
ground plane (Marza et al. 2022, Sec. IV-B; after Beeching et al.'s EgoMap / Henriques &
Vedaldi's MapNet).

Per step, for B envs at once (no Python loop over envs or pixels):

1. **Points.** f_o's post-ReLU conv feature map is 32 x h x w (28 x 28 at 256 x 256, 4 x 4
   at 64 x 64). Depth is at full resolution H x W, so it is *subsampled to the feature grid*:
   feature cell (i, j) takes the depth of the image pixel under its centre,
   ``(floor((i + 0.5) H / h), floor((j + 0.5) W / w))``, and is back-projected along that
   pixel's ray (pixel centre, pinhole fx = fy = (W / 2) / tan(HFOV / 2), as the renderer):
   one 3-D point per feature cell. Depth is un-normalised with ``min_depth`` / ``max_depth``
   (0 and 10 m for this agent: the depth sensor must use the same range). Readings at the
   range limits (normalised 0 or 1: no hit / saturated) carry no position and are dropped,
   and so are points outside ``[min_height, max_height]`` relative to the camera (0.5 m below
   to 1.0 m above: floor and ceiling are not mapped).
2. **Registration.** Egocentric (ahead a, right b) -> episode frame with gps ``[forward,
   right]`` and compass theta (left positive): ``F = f + a cos(theta) + b sin(theta)``,
   ``R = r - a sin(theta) + b cos(theta)``; global cell ``(row, col) = (c - round(F / cs),
   c + round(R / cs))`` with c = M // 2 (the episode start; "forward at start" is up). Each
   feature is written once, straight into its global cell: there is no intermediate
   egocentric patch, so no resampling of a rotated patch either.
3. **Write.** One ``scatter_reduce(..., reduce="amax", include_self=True)`` over the flattened
   cell index for the whole batch: the new map is the element-wise max of the old map and
   every feature landing in a cell. Dropped points go to a dummy cell past the map's end.
4. **Read.** A heading-up egocentric crop of S x S cells (S = 51) centred on the agent, with
   the oracle crops' convention (crop cell (i, j) samples the world point ``agent + (c_S - i)
   cs forward + (j - c_S) cs right``), by one ``F.affine_grid`` + ``F.grid_sample`` call; it goes
   through f_m (k6 s3, k4 s2, k2 s1 -> 256) into the GRU (hidden 512).

``double_rotation_bug=True`` reproduces the reference code, which rotates the egocentric
patch by the heading before registering it with the pose, i.e. by 2 theta in all: the same
world point lands in a different cell depending on the heading. Off by default.

**The map in the PPO update.** The map is part of the recurrent state (``state["map"]``,
(B, C, M, M), zeroed at episode start like the GRU hidden state). The rollout stores only the
state at the start of the rollout; the update recomputes the map by replaying each whole env
sequence (recurrent minibatches keep whole sequences) from that stored state, so gradients
flow through the map crops into f_o. Autograd keeps one map per replayed step: the memory
cost is **B x C x M x M x 4 bytes per step** (float32), i.e. for the defaults (C = 32,
M = 64) 16 x 32 x 64 x 64 x 4 B = 8.4 MB per step for 16 envs, **1.07 GB for a 128-step
sequence of all 16 envs** (268 MB per minibatch of 4 envs, the reference's 4 minibatches).
The reference's 275 x 275 map would need 19.8 GB for the same sequence, which is why M is
configurable and defaults to 64 cells (51 m, a procedural house). When gradients are off
(acting), the map is updated in place on one copy per call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import torch
import torch.nn.functional as F
from torch import nn

from multion.agents.base import AGENTS
from multion.agents.nets import MapEncoder, RecurrentActorCritic


@dataclass
class ProjNeuralMapAgentConfig:
    name: str = "proj_neural_map"
    hidden_size: int = 512
    """Hidden size of the one-layer GRU (the reference's 512)."""
    map_channels: int = 32
    """Feature channels of the global map (f_o's 32; other values add a 1x1 conv + ReLU)."""
    map_size: int = 64
    """Edge of the global map in cells, centred on the episode start (reference: 275)."""
    map_cell_size: float = 0.8
    """Edge of one map cell in metres (the reference's 0.8 m)."""
    crop_size: int = 51
    """Edge of the heading-up egocentric crop read by f_m, in cells (the reference's 51)."""
    min_depth: float = 0.0
    """Depth (m) that the normalised depth 0 stands for (must match sensors.depth)."""
    max_depth: float = 10.0
    """Depth (m) that the normalised depth 1 stands for (must match sensors.depth)."""
    hfov: float = 79.0
    """Horizontal field of view of the camera in degrees (must match the renderer)."""
    min_height: float = -0.5
    """Lowest mapped point, metres relative to the camera (0.5 m below it)."""
    max_height: float = 1.0
    """Highest mapped point, metres relative to the camera (1.0 m above it)."""
    crop_mode: str = "bilinear"
    """grid_sample interpolation of the crop: bilinear or nearest."""
    double_rotation_bug: bool = False
    """Reproduce the reference code's bug: rotate the patch by the heading twice on write."""


@AGENTS.register("proj_neural_map", ProjNeuralMapAgentConfig)
class ProjNeuralMapAgent(RecurrentActorCritic):
    """f_o + f_m(egocentric crop of the projected feature map) + target + previous action -> GRU."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action", "gps", "compass")

    def build_inputs(self, obs_shapes) -> int:
        cfg = self.cfg
        if not (isinstance(cfg.map_size, int) and cfg.map_size >= 1):
            raise ValueError(f"map_size must be an integer >= 1 (cells), got {cfg.map_size!r}")
        if not cfg.map_cell_size > 0:
            raise ValueError(f"map_cell_size must be > 0 (metres), got {cfg.map_cell_size}")
        if not 0 <= cfg.min_depth < cfg.max_depth:
            raise ValueError(f"need 0 <= min_depth < max_depth, got {cfg.min_depth}, {cfg.max_depth}")
        if not 0 < cfg.hfov < 180:
            raise ValueError(f"hfov must be in (0, 180) degrees, got {cfg.hfov}")
        if not cfg.min_height < cfg.max_height:
            raise ValueError(f"need min_height < max_height, got {cfg.min_height}, {cfg.max_height}")
        if cfg.crop_mode not in ("bilinear", "nearest"):
            raise ValueError(f"crop_mode must be 'bilinear' or 'nearest', got {cfg.crop_mode!r}")
        c, h, w = self.visual.feature_shape
        self.map_channels = int(cfg.map_channels)
        self.map_size = int(cfg.map_size)
        self.crop_size = int(cfg.crop_size)
        self.feature_proj = (
            nn.Identity() if self.map_channels == c else nn.Sequential(nn.Conv2d(c, self.map_channels, 1), nn.ReLU())
        )
        # Depth pixel under each feature cell's centre, and its ray (per metre of depth).
        H, W = self.image_size
        py = torch.floor((torch.arange(h, dtype=torch.float64) + 0.5) * H / h).long()
        px = torch.floor((torch.arange(w, dtype=torch.float64) + 0.5) * W / w).long()
        fx = (W / 2.0) / math.tan(math.radians(cfg.hfov) / 2.0)
        right = (px.double() + 0.5 - W / 2.0) / fx
        up = -(py.double() + 0.5 - H / 2.0) / fx
        self.register_buffer("pixel_index", (py[:, None] * W + px[None, :]).flatten(), persistent=False)
        self.register_buffer("ray_right", right[None, :].expand(h, w).flatten().float(), persistent=False)
        self.register_buffer("ray_up", up[:, None].expand(h, w).flatten().float(), persistent=False)
        self.map_encoder = MapEncoder.neural(self.map_channels, self.crop_size)
        return self.map_encoder.out_dim

    def extra_state(self, batch_size, device):
        m = self.map_size
        return {"map": torch.zeros(batch_size, self.map_channels, m, m, device=device)}

    # -- geometry (public so that it can be tested by hand) --------------------------------------
    def project(self, depth: torch.Tensor, gps: torch.Tensor, compass: torch.Tensor) -> torch.Tensor:
        """Global cell of each feature cell's 3-D point, (N, h * w) long; M * M where dropped.

        ``depth`` (N, H, W, 1) normalised, ``gps`` (N, 2) ``[forward, right]`` m, ``compass`` (N, 1)
        or (N,) radians.
        """
        cfg = self.cfg
        n = depth.shape[0]
        d = depth.reshape(n, -1).float()[:, self.pixel_index]  # (N, P)
        z = cfg.min_depth + d * (cfg.max_depth - cfg.min_depth)
        b = self.ray_right * z  # right of the camera
        up = self.ray_up * z
        valid = (d > 0) & (d < 1) & (up >= cfg.min_height) & (up <= cfg.max_height)
        theta = compass.reshape(n, 1).float()
        if cfg.double_rotation_bug:
            theta = 2 * theta
        cos, sin = torch.cos(theta), torch.sin(theta)
        gps = gps.reshape(n, 2).float()
        fwd = gps[:, :1] + z * cos + b * sin
        rgt = gps[:, 1:] - z * sin + b * cos
        m, cs, c = self.map_size, float(cfg.map_cell_size), self.map_size // 2
        row = c - torch.floor(fwd / cs + 0.5).long()
        col = c + torch.floor(rgt / cs + 0.5).long()
        valid &= (row >= 0) & (row < m) & (col >= 0) & (col < m)
        return torch.where(valid, row * m + col, torch.full_like(row, m * m))

    @staticmethod
    def write(map_flat: torch.Tensor, features: torch.Tensor, cells: torch.Tensor, inplace: bool = False) -> torch.Tensor:
        """Max-merge ``features`` (B, C, P) into ``map_flat`` (B, C, M * M + 1) at ``cells`` (B, P)."""
        index = cells.unsqueeze(1).expand(-1, features.shape[1], -1)
        if inplace:
            return map_flat.scatter_reduce_(2, index, features, reduce="amax", include_self=True)
        return map_flat.scatter_reduce(2, index, features, reduce="amax", include_self=True)

    def crop_grid(self, gps: torch.Tensor, compass: torch.Tensor) -> torch.Tensor:
        """``grid_sample`` grid (N, S, S, 2) of the heading-up crop centred on the agent."""
        n = gps.shape[0]
        m, s, cs = self.map_size, self.crop_size, float(self.cfg.map_cell_size)
        theta = compass.reshape(n).float()
        gps = gps.reshape(n, 2).float()
        cos, sin = torch.cos(theta), torch.sin(theta)
        k = s / m
        # Normalised map coordinates (align_corners=False) of the cell-centre point (F, R):
        # x = (2 (c + R / cs) + 1) / M - 1, y = (2 (c - F / cs) + 1) / M - 1.
        k0 = (2 * (m // 2) + 1) / m - 1
        mat = torch.stack(
            [
                torch.stack([k * cos, k * sin, k0 + 2 * gps[:, 1] / (cs * m)], -1),
                torch.stack([-k * sin, k * cos, k0 - 2 * gps[:, 0] / (cs * m)], -1),
            ],
            1,
        )
        return F.affine_grid(mat, [n, 1, s, s], align_corners=False)

    def read(self, map_: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        """The (B, C, S, S) crops of ``map_`` (B, C, M, M) at ``grid`` (B, S, S, 2)."""
        return F.grid_sample(map_, grid, mode=self.cfg.crop_mode, padding_mode="zeros", align_corners=False)

    # -- hook -------------------------------------------------------------------------------------
    def embed(self, obs, visual_features, state, episode_start):
        T, B = episode_start.shape
        m, c = self.map_size, self.map_channels
        feats = self.feature_proj(visual_features).flatten(2)  # (T * B, C, P)
        cells = self.project(obs["depth"], obs["gps"], obs["compass"])  # (T * B, P)
        grids = self.crop_grid(obs["gps"], obs["compass"])  # (T * B, S, S, 2)
        feats = feats.view(T, B, c, -1)
        cells = cells.view(T, B, -1)
        grids = grids.view(T, B, *grids.shape[1:])
        inplace = not torch.is_grad_enabled()
        # Our own copy of the map plus one dummy cell for the dropped points.
        map_flat = torch.cat([state["map"].flatten(2), state["map"].new_zeros(B, c, 1)], 2)
        resets = set((torch.nonzero(episode_start.any(dim=1)).flatten()).tolist())
        crops = []
        for t in range(T):
            if t in resets:
                keep = (~episode_start[t]).to(map_flat.dtype).view(B, 1, 1)
                map_flat = map_flat.mul_(keep) if inplace else map_flat * keep
            map_flat = self.write(map_flat, feats[t].to(map_flat.dtype), cells[t], inplace=inplace)
            crops.append(self.read(map_flat[..., : m * m].view(B, c, m, m), grids[t]))
        emb = self.map_encoder(torch.stack(crops, 0).flatten(0, 1))
        return emb, {"map": map_flat[..., : m * m].reshape(B, c, m, m)}
