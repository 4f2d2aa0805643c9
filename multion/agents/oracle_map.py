"""OracleMap and OracleEgoMap: agents reading an oracle egocentric top-down map (Marza et al.
2022, Sec. IV-B).

Both read the task's heading-up crop (``oracle_map`` / ``oracle_ego_map`` sensors, S x S cells
of 0.8 m, agent at cell S // 2; 50 x 50 by default), embed each cell's codes, and pass the
result through f_m (k4 s2, k3 s1, k2 s1 -> Linear 256) into a GRU of hidden 768.

* OracleMap: occupancy (0 outside, 1 free, 2 obstacle) through Embedding(3, e) and objects
  (0 none, 1 + class id) through Embedding(9, e), concatenated: 2e = 32 channels.
* OracleEgoMap: the objects channel only, masked by the cells seen this episode, with the
  reference's three states (0 never seen, 1 seen and no object, 2 + class id) through
  Embedding(10, e).

``agent.input_crop`` (the ``*_small`` configs: 25) has f_m read only the centred s x s cells of the
task's crop, the agent's cell at its centre: the task, its crop and the auxiliary labels computed
from it stay the reference's, and f_m costs what a crop sized for small houses costs.

The crop arrives as uint8 (T, B, S, S, C). ``MapEncoder.forward_codes`` embeds it and runs f_m with the
embeddings folded into f_m's first conv in fp32 (the same function, faster: docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import nn

from multion.agents.base import AGENTS
from multion.agents.nets import NUM_CLASSES, MapEncoder, RecurrentActorCritic, obs_shape


@dataclass
class OracleMapAgentConfig:
    name: str = "oracle_map"
    hidden_size: int = 768
    """Hidden size of the one-layer GRU (the reference's 768 for the oracle agents)."""
    visual_relu_last: bool = False
    """ReLU after f_o's last conv (the reference's oracle-agent CNN, RGBCNNOracle, has none)."""
    map_embedding: int = 16
    """Embedding size of each map channel's codes (occupancy and objects: 2 x 16 = 32 channels)."""
    input_crop: Optional[int] = None
    """Edge in cells of the centred part of the task's crop that f_m reads (the agent's cell stays
    at its centre); None: the whole crop (the reference's 50). ``oracle_*_small``: 25, the crop of
    ProjNeuralMap-small, which sees 10 m around the agent in every direction."""


@dataclass
class OracleEgoMapAgentConfig:
    name: str = "oracle_ego_map"
    hidden_size: int = 768
    """Hidden size of the one-layer GRU (the reference's 768 for the oracle agents)."""
    visual_relu_last: bool = False
    """ReLU after f_o's last conv (the reference's oracle-agent CNN, RGBCNNOracle, has none)."""
    map_embedding: int = 16
    """Embedding size of the 10 seen-object codes (the f_m input channels)."""
    input_crop: Optional[int] = None
    """Edge in cells of the centred part of the task's crop that f_m reads (the agent's cell stays
    at its centre); None: the whole crop (the reference's 50). ``oracle_*_small``: 25, the crop of
    ProjNeuralMap-small, which sees 10 m around the agent in every direction."""


def _square_crop(shape, key: str) -> int:
    if len(shape) < 2 or shape[0] != shape[1]:
        raise ValueError(f"{key} must be a square (S, S, C) crop, got shape {tuple(shape)}")
    return int(shape[0])


def input_window(input_crop, size: int, key: str) -> Optional[slice]:
    """The rows (and columns) of the task's ``size``-cell crop that f_m reads: the centred
    ``input_crop`` cells, so that the agent's cell (``size // 2``) is the window's ``input_crop // 2``;
    None for the whole crop."""
    if input_crop is None:
        return None
    if isinstance(input_crop, bool) or not isinstance(input_crop, int) or not 1 <= input_crop <= size:
        raise ValueError(
            f"agent.input_crop={input_crop!r} is invalid: an integer number of cells from 1 to the task's "
            f"{key} crop ({size}, oracle.crop_size), or null for all of it"
        )
    start = size // 2 - input_crop // 2
    return slice(start, start + input_crop)


class _OracleCropAgent(RecurrentActorCritic):
    """What both oracle agents share: f_m reads the task's crop, or its centred ``input_crop`` window."""

    map_key = ""

    def _crop_size(self, obs_shapes) -> int:
        size = _square_crop(obs_shape(obs_shapes, self.map_key), self.map_key)
        self._window = input_window(self.cfg.input_crop, size, self.map_key)
        return size if self._window is None else int(self.cfg.input_crop)

    def _codes(self, obs) -> torch.Tensor:
        codes = obs[self.map_key]  # (N, S, S, C) uint8
        w = self._window
        return codes if w is None else codes[:, w, w].contiguous()


@AGENTS.register("oracle_map", OracleMapAgentConfig)
class OracleMapAgent(_OracleCropAgent):
    """f_o + f_m(occupancy, objects of the oracle crop or its input_crop window) + target + previous action -> GRU."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action", "oracle_map")
    map_key = "oracle_map"
    map_lesions = ("map_off",)
    """``map_off``: f_m reads code 0 (outside the map / no object) in every cell."""

    def build_inputs(self, obs_shapes) -> int:
        e = int(self.cfg.map_embedding)
        size = self._crop_size(obs_shapes)
        self.occupancy_embedding = nn.Embedding(3, e)
        self.object_embedding = nn.Embedding(NUM_CLASSES + 1, e)
        self.map_encoder = MapEncoder.oracle(2 * e, size)
        return self.map_encoder.out_dim

    def embed(self, obs, visual_features, state, episode_start):
        codes = self._codes(obs)  # (N, s, s, 2) uint8: occupancy, objects
        if self.map_lesion == "map_off":
            self._check_lesion_steps(episode_start)
            codes = torch.zeros_like(codes)
        return self.map_encoder.forward_codes(codes, (self.occupancy_embedding, self.object_embedding)), {}


@AGENTS.register("oracle_ego_map", OracleEgoMapAgentConfig)
class OracleEgoMapAgent(_OracleCropAgent):
    """f_o + f_m(objects seen so far: 0 unseen, 1 seen and empty, 2 + class id) + target + previous action -> GRU."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action", "oracle_ego_map")
    map_key = "oracle_ego_map"
    map_lesions = ("map_off", "map_memoryless")
    """``map_off``: f_m reads code 0 (never seen) in every cell; ``map_memoryless``: the env's seen
    mask holds only the cells in view at this step (``OracleMaps.seen_memory``, set by the lesion)."""

    def build_inputs(self, obs_shapes) -> int:
        e = int(self.cfg.map_embedding)
        size = self._crop_size(obs_shapes)
        self.object_embedding = nn.Embedding(NUM_CLASSES + 2, e)  # unseen, seen and empty, 8 classes
        self.map_encoder = MapEncoder.oracle(e, size)
        return self.map_encoder.out_dim

    def embed(self, obs, visual_features, state, episode_start):
        codes = self._codes(obs)  # (N, s, s, 1)
        if self.map_lesion is not None:
            self._check_lesion_steps(episode_start)
            if self.map_lesion == "map_off":
                codes = torch.zeros_like(codes)
        return self.map_encoder.forward_codes(codes, (self.object_embedding,)), {}
