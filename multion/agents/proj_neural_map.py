"""ProjNeuralMap: a learned allocentric feature map written by projecting f_o's features to the
ground plane (Marza et al. 2022, Sec. IV-B; after Beeching et al.'s EgoMap / Henriques &
Vedaldi's MapNet).

Per step, for B envs at once (no Python loop over envs or pixels):

1. **Points.** f_o's post-ReLU conv feature map is 32 x h x w (28 x 28 at 256 x 256, 12 x 12
   at 128, only 4 x 4 at 64 x 64). It is projected on a *projection grid* of G x G points,
   ``projection_grid`` (default 32): the features upsampled bilinearly to G x G, each grid
   cell taking the depth of the image pixel under its centre, ``(floor((i + 0.5) H / G),
   floor((j + 0.5) W / G))``, back-projected along that pixel's ray (pixel centre, pinhole
   fx = fy = (W / 2) / tan(HFOV / 2), as the renderer): one 3-D point per grid cell.
   ``projection_grid=0`` projects f_o's own grid (the reference's rule; it samples the pixel at
   the cell's top-left corner, here the centre). Points per frame, before and after the depth
   and height filters (mean over 240 frames of random walks in the default train houses,
   ``benchmarks/train_throughput.py`` reports the cost):

   =========  ===============  ===============  ===============
   grid       64 x 64          128 x 128        256 x 256
   =========  ===============  ===============  ===============
   f_o (0)    16 -> 7          144 -> 63        784 -> 345
   G = 32     1,024 -> 450     1,024 -> 450     1,024 -> 451
   G = 64     4,096 -> 1,804   4,096 -> 1,802   4,096 -> 1,803
   =========  ===============  ===============  ===============

   Depth is un-normalised with the env's own ``sensors.depth`` range and the rays use the
   renderer's HFOV (``env.camera``: one source of truth; the agent's ``min_depth`` /
   ``max_depth`` / ``hfov`` may only repeat them). Readings at the range limits (normalised 0
   or 1: too near / nothing hit within range) carry no position and are dropped, and so are
   points outside ``[min_height, max_height]`` relative to the camera (0.5 m below to 1.0 m
   above: floor and ceiling are not mapped), and, with ``projection_range_cells=13``, points
   outside the reference's 13 x 13-cell egocentric patch (5.2 m at 0.8 m cells).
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
configurable and defaults to 64 cells (51 m, a procedural house).

**Acting** (no gradient, ``map_update="fused"`` on a CPU): one parallel numba pass per call,
``map_crop.write_crop_steps``, copies the incoming map once, writes the step's points and samples
the crop from it; the state's map is channels-last in memory ((B, C, M, M) with (B, M, M, C)
strides), so neither the kernels nor f_m copy it to change its layout. ``"fast"`` and
``"reference"`` act step by step with ``scatter_reduce`` and ``grid_sample``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from multion.agents.base import AGENTS
from multion.agents.map_crop import fused_write_crop
from multion.agents.map_write import cumulative_max_write
from multion.agents.nets import NUM_CLASSES, MapEncoder, RecurrentActorCritic, flat_ids
from multion.agents.policy import StateSpec
from multion.core.types import CameraSpec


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
    projection_grid: int = 32
    """Points projected per frame: f_o's features upsampled (bilinear) to this N x N grid, one
    depth pixel per point; 0 = f_o's own feature grid (the reference: 28 x 28 at 256 x 256,
    only 4 x 4 at 64 x 64)."""
    projection_range_cells: Optional[int] = None
    """Drop points outside the S x S-cell egocentric square centred on the agent (the
    reference's 13: its egocentric patch, |ahead|, |right| <= 6 cells); None: no limit."""
    min_depth: Optional[float] = None
    """Depth (m) of the normalised depth 0; None = the env's ``sensors.depth.min_depth``.
    Set it only to assert a value: a value that differs from the env's is refused."""
    max_depth: Optional[float] = None
    """Depth (m) of the normalised depth 1; None = the env's ``sensors.depth.max_depth``
    (the reference's ProjNeuralMap used 0-10 m: ``sensors.depth.min_depth=0 sensors.depth.max_depth=10``)."""
    hfov: Optional[float] = None
    """Horizontal field of view in degrees; None = the env's ``renderer.hfov`` (a differing value is refused)."""
    min_height: float = -0.5
    """Lowest mapped point, metres relative to the camera (0.5 m below it)."""
    max_height: float = 1.0
    """Highest mapped point, metres relative to the camera (1.0 m above it)."""
    crop_mode: str = "bilinear"
    """grid_sample interpolation of the crop: bilinear or nearest."""
    double_rotation_bug: bool = False
    """Reproduce the reference code's bug: rotate the patch by the heading twice on write."""
    map_update: str = "fused"
    """How the PPO update replays a sequence's map writes and crops: "fused" (writes and crops of all
    steps in one autograd node that never holds more than one map per env, ``multion.agents.map_crop``;
    CPU only, "fast" on other devices), "fast" (the writes in one autograd node,
    ``multion.agents.map_write``, then ``grid_sample`` on the T maps) or "reference" (step by step);
    the same values and gradients, each tested against the next."""
    visual_relu_last: bool = True
    """ReLU after f_o's last conv: the reference's ProjNeuralMap CNN has it, and the max-merge
    into a zero-initialised map needs non-negative features."""
    projection_layer: Optional[int] = None
    """f_o's conv (1, 2 or 3) whose post-ReLU features are projected into the map; None: the last
    (the reference's). At 64 x 64 conv 1 gives a 15 x 15 grid of 32 channels, conv 3 only 4 x 4."""
    map_encoder_spec: Optional[List[List[int]]] = None
    """f_m's convs as ``[[out_channels, kernel, stride], ...]``; None: the reference's k6 s3, k4 s2,
    k2 s1 (32, 64, 32 channels), which leave 32 x 1 x 1 of a 25-cell crop."""
    target_gate: bool = False
    """f_m reads the crop scaled channel by channel by a gate of the current target class,
    ``crop * 2 sigmoid(g[target])`` (g: a learned (classes, channels) table, zero at the start, so
    the gate starts at 1, the plain agent). The map holds every goal it has seen, the ones already
    found too; the gate lets f_m weigh the features of the goal sought over the others before its
    convolutions mix them. False: the reference's f_m, which does not see the target."""


def map_encoder_spec(cfg: ProjNeuralMapAgentConfig) -> Optional[Tuple[Tuple[int, int, int], ...]]:
    """``agent.map_encoder_spec`` as f_m's conv spec (None: the reference's), refused unless it is
    a list of ``[out_channels, kernel, stride]`` triples of positive integers."""
    spec = cfg.map_encoder_spec
    if spec is None:
        return None

    def triple(row) -> bool:
        return len(row) == 3 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in row)

    try:
        rows = [list(r) for r in spec]
    except TypeError:
        rows = []
    if not rows or not all(triple(r) for r in rows):
        raise ValueError(
            f"agent.map_encoder_spec must be null or a list of [out_channels, kernel, stride] triples of "
            f"positive integers (e.g. [[32, 4, 2], [64, 3, 2], [32, 2, 1]]), got {spec!r}"
        )
    return tuple((int(a), int(b), int(c)) for a, b, c in rows)


MAP_UPDATES = ("fused", "fast", "reference")
"""Valid ``agent.map_update`` values (``ProjNeuralMapAgentConfig.map_update``)."""

#: Camera and depth range when an agent is built without an env (tests, shapes): the defaults
#: of the renderer (HFOV 79) and of ``sensors.depth`` (0.5-5 m).
DEFAULT_CAMERA = CameraSpec(width=64, height=64, hfov=79.0, camera_height=0.88, min_depth=0.5, max_depth=5.0)


def resolve_camera(cfg: ProjNeuralMapAgentConfig, camera: Optional[CameraSpec]) -> Tuple[float, float, float]:
    """(min_depth, max_depth, hfov) from the env's camera, refusing agent values that disagree."""
    env = camera if camera is not None else DEFAULT_CAMERA
    if env.min_depth is None or env.max_depth is None:
        raise ValueError("agent proj_neural_map needs the env's depth sensor (sensors.depth) to place what it sees")
    if not env.depth_normalized:
        raise ValueError("agent proj_neural_map reads normalised depth: set sensors.depth.normalize=true")
    out = []
    for key, env_key, value in (
        ("min_depth", "sensors.depth.min_depth", env.min_depth),
        ("max_depth", "sensors.depth.max_depth", env.max_depth),
        ("hfov", "renderer.hfov", env.hfov),
    ):
        mine = getattr(cfg, key)
        if (
            mine is not None
            and camera is not None
            and not math.isclose(float(mine), float(value), rel_tol=1e-9, abs_tol=1e-9)
        ):
            raise ValueError(
                f"agent.{key}={mine} disagrees with the env's {env_key}={value}: the agent takes it from the env, "
                f"so leave agent.{key} unset (null) or set {env_key}={mine}"
            )
        out.append(float(value if mine is None or camera is not None else mine))
    return out[0], out[1], out[2]


@AGENTS.register("proj_neural_map", ProjNeuralMapAgentConfig)
class ProjNeuralMapAgent(RecurrentActorCritic):
    """f_o + f_m(egocentric crop of the projected feature map) + target + previous action -> GRU."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action", "gps", "compass")
    map_lesions = ("map_off", "map_memoryless")
    """``map_off``: no point is ever written, f_m reads an all-zero map; ``map_memoryless``: the
    map is cleared before each step's write, f_m reads what the current frame writes."""

    def build_inputs(self, obs_shapes) -> int:
        cfg = self.cfg
        if not (isinstance(cfg.map_size, int) and cfg.map_size >= 1):
            raise ValueError(f"agent.map_size must be an integer >= 1 (cells), got {cfg.map_size!r}")
        if not cfg.map_cell_size > 0:
            raise ValueError(f"agent.map_cell_size must be > 0 (metres), got {cfg.map_cell_size}")
        if not (
            isinstance(cfg.projection_grid, int)
            and not isinstance(cfg.projection_grid, bool)
            and cfg.projection_grid >= 0
        ):
            raise ValueError(
                f"agent.projection_grid must be an integer >= 0 (0: f_o's feature grid), got {cfg.projection_grid!r}"
            )
        if cfg.projection_range_cells is not None and not (
            isinstance(cfg.projection_range_cells, int) and cfg.projection_range_cells >= 1
        ):
            raise ValueError(
                f"agent.projection_range_cells must be null or an integer >= 1 (the reference: 13), "
                f"got {cfg.projection_range_cells!r}"
            )
        self.min_depth, self.max_depth, self.hfov = resolve_camera(cfg, self.camera)
        if not 0 <= self.min_depth < self.max_depth:
            raise ValueError(f"need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if not 0 < self.hfov < 180:
            raise ValueError(f"hfov must be in (0, 180) degrees, got {self.hfov}")
        if not cfg.min_height < cfg.max_height:
            raise ValueError(f"need agent.min_height < agent.max_height, got {cfg.min_height}, {cfg.max_height}")
        if cfg.map_update not in MAP_UPDATES:
            raise ValueError(f"agent.map_update must be one of {', '.join(MAP_UPDATES)}, got {cfg.map_update!r}")
        if cfg.crop_mode not in ("bilinear", "nearest"):
            raise ValueError(f"agent.crop_mode must be 'bilinear' or 'nearest', got {cfg.crop_mode!r}")
        if not cfg.visual_relu_last:
            raise ValueError(
                "agent.visual_relu_last must be true for proj_neural_map: the map is a max over "
                "features merged into zeros, which needs non-negative features"
            )
        if cfg.projection_layer is not None:
            n = len(self.visual.spec)
            if not (isinstance(cfg.projection_layer, int) and 1 <= cfg.projection_layer <= n):
                raise ValueError(
                    f"agent.projection_layer must be null or an integer in 1..{n} (f_o's convs), "
                    f"got {cfg.projection_layer!r}"
                )
        self.visual.set_feature_layer(cfg.projection_layer)
        c, h, w = self.visual.layer_shape(cfg.projection_layer or len(self.visual.spec))
        self.map_channels = int(cfg.map_channels)
        self.map_size = int(cfg.map_size)
        self.crop_size = int(cfg.crop_size)
        self.feature_proj = (
            nn.Identity() if self.map_channels == c else nn.Sequential(nn.Conv2d(c, self.map_channels, 1), nn.ReLU())
        )
        # The projection grid: f_o's (h, w), or features upsampled to (G, G).
        g = int(cfg.projection_grid)
        self.grid_shape = (h, w) if g == 0 else (g, g)
        h, w = self.grid_shape
        # Depth pixel under each grid cell's centre, and its ray (per metre of depth).
        H, W = self.image_size
        py = torch.floor((torch.arange(h, dtype=torch.float64) + 0.5) * H / h).long()
        px = torch.floor((torch.arange(w, dtype=torch.float64) + 0.5) * W / w).long()
        fx = (W / 2.0) / math.tan(math.radians(self.hfov) / 2.0)
        right = (px.double() + 0.5 - W / 2.0) / fx
        up = -(py.double() + 0.5 - H / 2.0) / fx
        self.register_buffer("pixel_index", (py[:, None] * W + px[None, :]).flatten(), persistent=False)
        self.register_buffer("ray_right", right[None, :].expand(h, w).flatten().float(), persistent=False)
        self.register_buffer("ray_up", up[:, None].expand(h, w).flatten().float(), persistent=False)
        self.map_encoder = MapEncoder.neural(self.map_channels, self.crop_size, spec=map_encoder_spec(cfg))
        if not isinstance(cfg.target_gate, bool):
            raise ValueError(f"agent.target_gate must be true or false, got {cfg.target_gate!r}")
        self.map_gate = nn.Embedding(NUM_CLASSES, self.map_channels) if cfg.target_gate else None
        if self.map_gate is not None:
            nn.init.zeros_(self.map_gate.weight)  # 2 sigmoid(0) = 1: f_m starts as the ungated one's
        return self.map_encoder.out_dim

    def encode_map(self, crops: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """f_m of the (N, C, S, S) crops, each first scaled by its target's gate (``target_gate``);
        ``target`` the N steps' target classes."""
        if self.map_gate is not None:
            gate = 2.0 * torch.sigmoid(self.map_gate(flat_ids(target, crops.shape[0])))
            crops = crops * gate.to(crops.dtype)[:, :, None, None]
        return self.map_encoder(crops)

    @property
    def points_per_frame(self) -> int:
        """Points projected per frame (before the depth, height and range filters)."""
        return self.grid_shape[0] * self.grid_shape[1]

    def grid_features(self, visual_features: torch.Tensor) -> torch.Tensor:
        """f_o's (N, C, h, w) features on the projection grid, (N, C, P) (upsampled if needed);
        channels-last in memory (a transposed view of (N, P, C)), the layout the map kernels read."""
        f = self.feature_proj(visual_features)
        if tuple(f.shape[-2:]) != self.grid_shape:
            f = F.interpolate(f, size=self.grid_shape, mode="bilinear", align_corners=False)
        n, c = f.shape[:2]
        return f.permute(0, 2, 3, 1).reshape(n, -1, c).transpose(1, 2)

    def extra_state(self, batch_size, device):
        m = self.map_size
        # channels-last in memory: the map kernels read and write (B, M * M, C) without a copy
        shape = (batch_size, self.map_channels, m, m)
        return {"map": torch.zeros(shape, device=device).contiguous(memory_format=torch.channels_last)}

    def extra_state_spec(self):
        return {"map": StateSpec(batch_dim=0)}  # (B, C, M, M), cleared at an episode start

    # -- geometry (public so that it can be tested by hand) --------------------------------------
    def project(self, depth: torch.Tensor, gps: torch.Tensor, compass: torch.Tensor) -> torch.Tensor:
        """Global cell of each feature cell's 3-D point, (N, h * w) long; M * M where dropped.

        ``depth`` (N, H, W, 1) normalised, ``gps`` (N, 2) ``[forward, right]`` m, ``compass`` (N, 1)
        or (N,) radians.
        """
        cfg = self.cfg
        n = depth.shape[0]
        d = depth.reshape(n, -1).float()[:, self.pixel_index]  # (N, P)
        z = self.min_depth + d * (self.max_depth - self.min_depth)
        b = self.ray_right * z  # right of the camera
        up = self.ray_up * z
        valid = (d > 0) & (d < 1) & (up >= cfg.min_height) & (up <= cfg.max_height)
        if cfg.projection_range_cells is not None:  # the reference's egocentric patch
            half = int(cfg.projection_range_cells) // 2
            cs_ = float(cfg.map_cell_size)
            valid &= (torch.floor(z / cs_ + 0.5) <= half) & (torch.floor(b.abs() / cs_ + 0.5) <= half)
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
    def write(
        map_flat: torch.Tensor, features: torch.Tensor, cells: torch.Tensor, inplace: bool = False
    ) -> torch.Tensor:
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
        feats = self.grid_features(visual_features)  # (T * B, C, P)
        cells = self.project(obs["depth"], obs["gps"], obs["compass"])  # (T * B, P)
        grids = self.crop_grid(obs["gps"], obs["compass"])  # (T * B, S, S, 2)
        if self.map_lesion is not None:  # an evaluation lesion (T = 1): the map before the write is empty
            self._check_lesion_steps(episode_start)
            state = {**state, "map": torch.zeros_like(state["map"])}
            if self.map_lesion == "map_off":  # and every point goes to the dummy cell: nothing is written
                cells = torch.full_like(cells, m * m)
        feats = feats.view(T, B, c, -1)
        cells = cells.view(T, B, -1)
        grids = grids.view(T, B, *grids.shape[1:])
        update = self.cfg.map_update
        if update == "fused" and feats.device.type == "cpu":
            # acting (no gradient): one parallel pass, write_crop_steps; the update: the fused node
            s = self.crop_size
            # f_m computes in bf16 under precision=bf16: the kernel writes the crops in it directly
            dtype = self.map_encoder.precision.dtype or torch.float32
            init = state["map"].permute(0, 2, 3, 1).reshape(B, m * m, c)  # a view if channels-last
            crops, last = fused_write_crop(
                feats, cells, episode_start, init.transpose(1, 2), grids, m, self.cfg.crop_mode, dtype
            )
            crops = crops.view(T * B, s, s, c).permute(0, 3, 1, 2)  # channels-last (N, C, S, S)
            last = last.transpose(1, 2).reshape(B, m, m, c).permute(0, 3, 1, 2)  # channels-last (B, C, M, M)
            return self.encode_map(crops, obs["target_class"]), {"map": last}
        if torch.is_grad_enabled() and update in ("fused", "fast"):
            maps, last = cumulative_max_write(feats, cells, episode_start, state["map"].flatten(2))
            crops = self.read(maps.view(T * B, c, m, m), grids.flatten(0, 1))
            return self.encode_map(crops, obs["target_class"]), {"map": last.view(B, c, m, m)}
        return self._embed_steps(feats, cells, grids, state, episode_start, obs["target_class"])

    def _embed_steps(self, feats, cells, grids, state, episode_start, target):
        """The step-by-step replay (acting, and the tested reference of the fast update)."""
        T, B = episode_start.shape
        m, c = self.map_size, self.map_channels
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
        emb = self.encode_map(torch.stack(crops, 0).flatten(0, 1), target)
        return emb, {"map": map_flat[..., : m * m].reshape(B, c, m, m)}
