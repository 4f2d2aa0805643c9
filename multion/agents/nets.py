"""Shared building blocks of the learned agents (Marza et al. 2022, Sec. III and IV-B).

* ``RgbdEncoder`` (f_o): the habitat "SimpleCNN" on RGB-D, Conv(4->32, k8 s4) + ReLU ->
  Conv(32->64, k4 s2) + ReLU -> Conv(64->32, k3 s1) [+ ReLU] -> flatten -> Linear(->512) + ReLU,
  sized for any input resolution. It also returns the 32 x h x w conv feature map, which
  ProjNeuralMap projects to the ground plane. The ReLU after the last conv is the agent
  config's ``visual_relu_last``, as in the reference: its ProjNeuralMap CNN (RGBCNNNonOracle)
  has it (it keeps the features non-negative, so a map that starts at zero and is merged by max
  is well defined), its CNN of NoMap and the oracle agents (RGBCNNOracle) has none.
* ``MapEncoder`` (f_m): the same pattern on a top-down map crop; ``MapEncoder.oracle`` has
  the oracle agents' kernels (k4 s2, k3 s1, k2 s1 on 50 x 50), ``MapEncoder.neural`` the
  ProjNeuralMap ones (k6 s3, k4 s2, k2 s1 on 51 x 51). As in habitat's SimpleCNN the last
  conv has no ReLU before the linear layer.
* ``RecurrentActorCritic``: the base of all learned agents: target-class and previous-action
  embeddings (32 each), a one-layer GRU, a linear actor (4 actions) and critic. Subclasses add
  their inputs through the ``embed`` hook.
* ``check_sensors``: the sensor check made when an experiment is built (docs/architecture.md, rule 7).

Observations are the env's numpy dtypes converted to tensors as they are (uint8 rgb and maps,
float32 depth / gps / compass, int64 ids); the agents convert inside (rgb / 255, maps and ids
to long for the embeddings), so the rollout storage can keep the compact dtypes.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
from numba import njit
from torch import nn

from multion.agents.gru import resolve_gru_impl, unrolled_gru
from multion.agents.policy import Policy, PolicyOutput, State, StateSpec
from multion.core.build import check_required_sensors
from multion.core.precision import FP32, Precision
from multion.core.types import CameraSpec

#: Number of goal classes (target-class embedding size) and of previous-action ids (0 = none).
NUM_CLASSES = 8
NUM_PREV_ACTIONS = 5
NUM_ACTIONS = 4

#: Default observation shapes (one env, no batch dim) when the builder passes none.
DEFAULT_OBS_SHAPES: Dict[str, Tuple[int, ...]] = {
    "rgb": (64, 64, 3),
    "depth": (64, 64, 1),
    "oracle_map": (50, 50, 2),
    "oracle_ego_map": (50, 50, 1),
}

ConvSpec = Sequence[Tuple[int, int, int]]  # (out_channels, kernel, stride) per layer


def conv_output_size(size: int, spec: ConvSpec) -> int:
    """Spatial size after the (unpadded) convs of ``spec``; <= 0 if too small."""
    for _, k, s in spec:
        size = (size - k) // s + 1 if size >= k else 0
    return size


def min_input_size(spec: ConvSpec) -> int:
    """The smallest input edge for which every conv of ``spec`` outputs at least one cell."""
    size = 1
    for _, k, s in reversed(spec):
        size = (size - 1) * s + k
    return size


def layer_init(layer: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights with ``gain``, zero bias (cleanrl / habitat)."""
    nn.init.orthogonal_(layer.weight, gain)
    if getattr(layer, "bias", None) is not None:
        nn.init.zeros_(layer.bias)
    return layer


class ConvEncoder(nn.Module):
    """Unpadded convs -> flatten -> Linear + ReLU, sized from the input resolution.

    Args:
        in_channels: input channels.
        size: input (height, width).
        spec: (out_channels, kernel, stride) per conv; ReLU between convs.
        out_dim: output features.
        relu_last: ReLU after the last conv too (and on the returned feature map).
        what: name used in the error for a too-small input.
    """

    def __init__(
        self,
        in_channels: int,
        size: Tuple[int, int],
        spec: ConvSpec,
        out_dim: int,
        relu_last: bool,
        what: str = "input",
    ):
        super().__init__()
        h, w = int(size[0]), int(size[1])
        oh, ow = conv_output_size(h, spec), conv_output_size(w, spec)
        if oh < 1 or ow < 1:
            m = min_input_size(spec)
            raise ValueError(
                f"{what} resolution {h}x{w} is too small for the convs "
                f"{[(k, s) for _, k, s in spec]} (kernel, stride): the minimum is {m}x{m}"
            )
        layers = []
        c = in_channels
        for n, (out_c, k, s) in enumerate(spec):
            layers.append(layer_init(nn.Conv2d(c, out_c, k, s)))
            if n < len(spec) - 1 or relu_last:
                layers.append(nn.ReLU(inplace=True))
            c = out_c
        self.convs = nn.Sequential(*layers)
        self.spec = tuple(tuple(int(v) for v in layer) for layer in spec)
        self.input_size = (h, w)
        self.feature_shape = (c, oh, ow)
        """(channels, h, w) of the conv feature map."""
        self.feature_layer: Optional[int] = None
        """The conv (1-based) whose output ``forward_features`` returns as the feature map; None:
        the last (``set_feature_layer``)."""
        self.fc = layer_init(nn.Linear(c * oh * ow, out_dim))
        self.out_dim = out_dim
        self.precision: Precision = FP32
        """What the convs and the linear layer compute in (``set_precision``)."""

    def set_precision(self, precision: Precision) -> None:
        """Compute in ``precision`` (bf16: under ``torch.autocast``; the outputs stay float32)."""
        self.precision = precision

    def layer_shape(self, layer: int) -> Tuple[int, int, int]:
        """(channels, h, w) of conv ``layer``'s output (1-based)."""
        if not 1 <= layer <= len(self.spec):
            raise ValueError(f"conv layer {layer} is invalid: this encoder has convs 1 to {len(self.spec)}")
        h0, w0 = self.input_size
        sub = self.spec[:layer]
        return (sub[-1][0], conv_output_size(h0, sub), conv_output_size(w0, sub))

    def set_feature_layer(self, layer: Optional[int]) -> None:
        """Return conv ``layer``'s output (after its ReLU, 1-based; None: the last conv's) as
        ``forward_features``' feature map; the embedding is unchanged."""
        if layer is not None:
            self.layer_shape(layer)  # validates
        self.feature_layer = None if layer is None or layer == len(self.spec) else int(layer)

    def forward_features(
        self, x: torch.Tensor, first_weight: Optional[torch.Tensor] = None
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """(embedding (N, out_dim), conv feature map (N, C, h, w)), both float32.

        The inputs arrive channels-last (``RgbdEncoder.prepare`` permutes an (N, H, W, C) tensor,
        the map agents their (N, S, S, C) crops), the layout oneDNN's convolutions prefer.
        ``first_weight``, if given, replaces the first conv's weight (its bias is kept): the
        folded weight of ``MapEncoder.forward_codes``."""
        dtype = self.precision.dtype
        if dtype is None:
            f, tapped = self._convs(x, first_weight)
            return torch.relu(self.fc(f.flatten(1))), tapped
        with torch.autocast(self.precision.device_type, dtype=dtype):
            f, tapped = self._convs(x, first_weight)
            e = self.fc(f.flatten(1))
        return torch.relu(e.float()), tapped.float()

    def _convs(self, x: torch.Tensor, first_weight: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        """(the last conv's output, the feature map: ``feature_layer``'s output, else the same)."""
        tap = None if self.feature_layer is None else 2 * self.feature_layer - 1  # conv k's ReLU
        tapped = None
        for i, layer in enumerate(self.convs):  # conv, ReLU, conv, ReLU, ...
            if i == 0 and first_weight is not None:
                x = nn.functional.conv2d(x, first_weight, layer.bias, layer.stride)
            else:
                x = layer(x)
            if i == tap:
                tapped = x
        return x, x if tapped is None else tapped

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_features(x)[0]


RGB_SCALE = 1.0 / 255.0
"""uint8 rgb -> [0, 1] (a float32 multiplication, on the CPU kernel and the torch path alike)."""


@njit(cache=True)
def _rgbd_kernel(rgb, depth, out):  # pragma: no cover - jitted
    """``out[i] = (rgb[i] * RGB_SCALE, depth[i])`` over the (P, 3) / (P,) / (P, 4) pixel rows."""
    s = np.float32(RGB_SCALE)
    for i in range(rgb.shape[0]):
        out[i, 0] = rgb[i, 0] * s
        out[i, 1] = rgb[i, 1] * s
        out[i, 2] = rgb[i, 2] * s
        out[i, 3] = depth[i]


RGBD_SPEC: ConvSpec = ((32, 8, 4), (64, 4, 2), (32, 3, 1))
ORACLE_MAP_SPEC: ConvSpec = ((32, 4, 2), (64, 3, 1), (32, 2, 1))
NEURAL_MAP_SPEC: ConvSpec = ((32, 6, 3), (64, 4, 2), (32, 2, 1))


class RgbdEncoder(ConvEncoder):
    """f_o: RGB-D (rgb / 255 and depth as 4 channels) -> 512, plus the 32 x h x w feature map."""

    def __init__(self, size: Tuple[int, int] = (64, 64), out_dim: int = 512, relu_last: bool = True):
        super().__init__(4, size, RGBD_SPEC, out_dim, relu_last=relu_last, what="rgb/depth")

    @staticmethod
    def prepare(rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """(N, H, W, 3) uint8 rgb and (N, H, W, 1) float depth -> (N, 4, H, W) float32 (rgb / 255,
        depth), channels-last in memory (a permuted (N, H, W, 4) tensor).

        On the CPU one numba pass writes the interleaved tensor (torch's cast, divide and
        concatenate take three passes, the last with a strided write)."""
        if rgb.device.type == "cpu" and rgb.dtype == torch.uint8 and depth.dtype == torch.float32:
            out = torch.empty(*rgb.shape[:-1], 4)
            _rgbd_kernel(
                rgb.contiguous().numpy().reshape(-1, 3),
                depth.contiguous().numpy().reshape(-1),
                out.numpy().reshape(-1, 4),
            )
        else:
            out = torch.cat([rgb.float() * RGB_SCALE, depth.float()], dim=-1)
        return out.permute(0, 3, 1, 2)


class MapEncoder(ConvEncoder):
    """f_m: a (N, C, S, S) top-down map crop -> 256."""

    @classmethod
    def oracle(cls, in_channels: int, crop_size: int = 50, out_dim: int = 256) -> "MapEncoder":
        """The oracle agents' f_m (k4 s2, k3 s1, k2 s1)."""
        return cls(in_channels, (crop_size, crop_size), ORACLE_MAP_SPEC, out_dim, relu_last=False, what="map crop")

    @classmethod
    def neural(
        cls, in_channels: int, crop_size: int = 51, out_dim: int = 256, spec: Optional[ConvSpec] = None
    ) -> "MapEncoder":
        """ProjNeuralMap's f_m (k6 s3, k4 s2, k2 s1, or ``spec``)."""
        spec = NEURAL_MAP_SPEC if spec is None else spec
        return cls(in_channels, (crop_size, crop_size), spec, out_dim, relu_last=False, what="map crop")

    def forward_codes(self, codes: torch.Tensor, embeddings: Sequence[nn.Embedding]) -> torch.Tensor:
        """f_m of a crop of integer codes, channel i through ``embeddings[i]``: (N, S, S, C) -> (N, out_dim).

        The same function as ``self(embed_codes(codes, embeddings))``,
        with the same parameters and gradients, computed faster: a conv of embedded codes is a
        conv of the codes' one-hot vectors with the weight ``W'[o, k] = sum_c W[o, c] T[k, c]``
        (W the first conv's weight, T the block-diagonal of the embedding tables), so the first
        conv reads sum(num_embeddings) one-hot channels in place of the embedded ones (OracleMap:
        12 in place of 32), needs no gradient of its input, and no embedding backward (a scatter
        over every cell) is run. The gradients reach W and the tables through ``W'``.

        In bf16 (``set_precision``) the crop is embedded cell by cell instead: there the gradient of
        ``W'`` would come back rounded to bf16 once, after its sum over every cell, and the tables'
        gradient, a contraction of it with W that cancels most of its magnitude, would lose its
        digits (cosine 0.91 with fp32's for OracleMap's occupancy table, against >= 0.99 cell by
        cell, which rounds each cell's gradient and sums in fp32).

        Raises ValueError naming the channel if a code is outside ``[0, num_embeddings)``.
        """
        sizes = [int(e.num_embeddings) for e in embeddings]
        if codes.dim() != 4 or codes.shape[-1] != len(sizes):
            raise ValueError(
                f"forward_codes takes (N, S, S, {len(sizes)}) codes, one channel per embedding; "
                f"got shape {tuple(codes.shape)}"
            )
        if codes.numel():  # one transfer of the per-channel (min, max): a single sync on a GPU
            low, high = torch.stack([codes.amin(dim=(0, 1, 2)), codes.amax(dim=(0, 1, 2))]).tolist()
            for i, (lo, hi, k) in enumerate(zip(low, high, sizes)):
                if lo < 0 or hi >= k:
                    raise ValueError(
                        f"map crop channel {i} holds codes in [{lo}, {hi}]; its embedding takes [0, {k - 1}]"
                    )
        first = self.convs[0]
        channels = sum(int(e.embedding_dim) for e in embeddings)
        if channels != first.in_channels:
            raise ValueError(f"the embeddings give {channels} channels; the first conv takes {first.in_channels}")
        if self.precision.dtype is not None:
            return self(embed_codes(codes, embeddings))
        table = torch.block_diag(*[e.weight for e in embeddings])  # (sum K, sum E)
        offsets = torch.tensor([0] + sizes[:-1], device=codes.device).cumsum(0)
        onehot = torch.zeros(*codes.shape[:3], sum(sizes), dtype=table.dtype, device=codes.device)
        onehot.scatter_(-1, codes.long() + offsets, 1.0)
        weight = torch.einsum("ocij,kc->okij", first.weight, table)
        return self.forward_features(onehot.permute(0, 3, 1, 2), first_weight=weight)[0]


def embed_codes(codes: torch.Tensor, embeddings: Sequence[nn.Embedding]) -> torch.Tensor:
    """(N, S, S, C) integer codes -> (N, sum(embedding_dim), S, S) float, channel i through
    ``embeddings[i]``, cell by cell (channels-last in memory): the literal input of f_m that
    ``MapEncoder.forward_codes`` folds away in fp32."""
    m = codes.long()
    return torch.cat([e(m[..., i]) for i, e in enumerate(embeddings)], dim=-1).permute(0, 3, 1, 2)


def obs_shape(obs_shapes: Optional[Mapping[str, Any]], key: str) -> Tuple[int, ...]:
    """One env's shape of observation ``key`` (a tuple or a gymnasium space), or the default.

    ``obs_shapes`` is a mapping or a gymnasium ``Dict`` space (whose ``in`` tests membership of a
    sample, not of a key: its ``spaces`` mapping is what is looked up)."""
    table = getattr(obs_shapes, "spaces", obs_shapes)
    if table is not None and key in table:
        v = table[key]
        return tuple(int(s) for s in getattr(v, "shape", v))
    return DEFAULT_OBS_SHAPES[key]


def flat_ids(x: torch.Tensor, n: int) -> torch.Tensor:
    """(T, B[, 1]) integer ids -> (T * B,) long."""
    return x.reshape(n, -1)[:, 0].long()


class RecurrentActorCritic(Policy):
    """Base of the learned agents: f_o + target + previous action (+ ``embed``) -> GRU -> actor, critic.

    ``forward`` batches every CNN over the T * B steps, then runs the GRU once over all episode
    segments as a packed sequence (each segment starts from a zero state, or from the incoming
    state if it continues an episode); this equals stepping one step at a time.

    Args:
        cfg: the agent's config dataclass (needs ``hidden_size``).
        obs_shapes: one env's observation shapes by key (tuples or gymnasium spaces), e.g.
            ``{k: s.shape for k, s in env.single_observation_space.items()}``; missing keys take
            ``DEFAULT_OBS_SHAPES`` (64 x 64 images, 50 x 50 oracle maps).
        seed: if given, the parameters are initialised from this seed (the global RNG is left
            untouched).
        camera: the env's ``CameraSpec`` (renderer intrinsics and depth range), for agents that
            place what they see (``env.camera``; ``multion.agents.build.build_agent`` passes it).
    """

    required_sensors = ("rgb", "depth", "target_class", "previous_action")
    map_lesions: Tuple[str, ...] = ()
    """The map lesions this agent takes (``multion.train.lesions``; its ``embed`` honours
    ``map_lesion``): none for an agent without a map."""

    def __init__(
        self,
        cfg: Any,
        obs_shapes: Optional[Mapping[str, Any]] = None,
        seed: Optional[int] = None,
        camera: Optional[CameraSpec] = None,
    ):
        super().__init__()
        self.cfg = cfg
        self.camera = camera
        self.gru_impl = "auto"
        """How the PPO update runs the GRU over a sequence (``multion.agents.gru.GRU_IMPLS``)."""
        self.map_lesion: Optional[str] = None
        """The map lesion in force (one of ``map_lesions``; ``set_map_lesion``), None: intact."""
        self.hidden_size = int(cfg.hidden_size)
        if self.hidden_size < 1:
            raise ValueError(f"hidden_size must be >= 1, got {cfg.hidden_size}")
        self.feature_size = self.hidden_size  # the auxiliary heads read the GRU's outputs
        if seed is None:
            self._build(obs_shapes)
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(seed))
                self._build(obs_shapes)

    def _build(self, obs_shapes: Optional[Mapping[str, Any]]) -> None:
        h, w = obs_shape(obs_shapes, "rgb")[:2]
        dh, dw = obs_shape(obs_shapes, "depth")[:2]
        if (h, w) != (dh, dw):
            raise ValueError(f"rgb ({h}x{w}) and depth ({dh}x{dw}) need the same resolution")
        self.image_size = (h, w)
        self.visual = RgbdEncoder((h, w), relu_last=bool(getattr(self.cfg, "visual_relu_last", True)))
        self.target_embedding = nn.Embedding(NUM_CLASSES, 32)
        self.action_embedding = nn.Embedding(NUM_PREV_ACTIONS, 32)
        extra = self.build_inputs(obs_shapes)
        self.gru = nn.GRU(self.visual.out_dim + 64 + extra, self.hidden_size)
        for name, p in self.gru.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        self.actor = layer_init(nn.Linear(self.hidden_size, NUM_ACTIONS), 0.01)
        self.critic = layer_init(nn.Linear(self.hidden_size, 1), 1.0)

    supported_precisions = ("fp32", "bf16")

    def set_gru_impl(self, impl: str) -> None:
        self.gru_impl = impl

    def set_precision(self, precision: Precision) -> "RecurrentActorCritic":
        """Run every conv encoder (f_o, f_m) in ``precision`` (``multion.core.precision``); the GRU,
        the heads and the parameters stay float32."""
        for m in self.modules():
            if isinstance(m, ConvEncoder):
                m.set_precision(precision)
        return self

    def set_map_lesion(self, name: Optional[str]) -> "RecurrentActorCritic":
        """Act with the map lesion ``name`` (one of ``map_lesions``; None: intact). A lesion is an
        evaluation of one step at a time: ``forward`` refuses a longer sequence while one is set."""
        if name is not None and name not in self.map_lesions:
            takes = ", ".join(self.map_lesions) or "none"
            raise ValueError(f"agent {type(self).__name__} takes no map lesion {name!r}; its map lesions: {takes}")
        self.map_lesion = name
        return self

    def _check_lesion_steps(self, episode_start: torch.Tensor) -> None:
        if self.map_lesion is not None and episode_start.shape[0] != 1:
            raise ValueError(
                f"map lesion {self.map_lesion!r} acts one step at a time; got a sequence of {episode_start.shape[0]} "
                "steps (lesions are for evaluation, not training)"
            )

    # -- hooks for subclasses ------------------------------------------------------------------
    def build_inputs(self, obs_shapes: Optional[Mapping[str, Any]]) -> int:
        """Create the subclass's extra input modules; return their embedding size (0: none)."""
        return 0

    def embed(
        self,
        obs: Dict[str, torch.Tensor],
        visual_features: torch.Tensor,
        state: State,
        episode_start: torch.Tensor,
    ) -> Tuple[Optional[torch.Tensor], State]:
        """Extra GRU inputs (T * B, D) and the updated non-GRU state entries.

        ``obs`` holds (T * B, ...) tensors, ``visual_features`` is f_o's (T * B, 32, h, w) feature
        map, ``state`` the incoming state, ``episode_start`` the (T, B) resets.
        """
        return None, {}

    def extra_state(self, batch_size: int, device: torch.device) -> State:
        """Zero non-GRU recurrent state (e.g. ProjNeuralMap's map)."""
        return {}

    def extra_state_spec(self) -> Dict[str, StateSpec]:
        """The layout of ``extra_state``'s tensors (every key it returns)."""
        return {}

    # -- Policy ---------------------------------------------------------------------------------
    def initial_state(self, batch_size: int, device: torch.device = torch.device("cpu")) -> State:
        state = {"hidden": torch.zeros(1, batch_size, self.hidden_size, device=device)}
        state.update(self.extra_state(batch_size, device))
        return state

    def state_spec(self) -> Dict[str, StateSpec]:
        return {"hidden": StateSpec(batch_dim=1), **self.extra_state_spec()}  # (layers, B, H)

    def forward(self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor) -> PolicyOutput:
        starts = episode_start.bool()
        x, new_state = self.gru_inputs(obs, state, starts)
        out, hidden = self._run_gru(x, state["hidden"], starts)
        return self.heads(out, {**new_state, "hidden": hidden})

    def heads(self, out: torch.Tensor, state: State) -> PolicyOutput:
        """The actor and the critic on the GRU outputs ``out`` (T, B, H); ``state`` is passed on."""
        return PolicyOutput(logits=self.actor(out), value=self.critic(out).squeeze(-1), features=out, state=state)

    def gru_inputs(
        self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor
    ) -> Tuple[torch.Tensor, State]:
        """What the GRU reads at each of the T x B steps, (T, B, D) (f_o, the target and previous
        action embeddings, the ``embed`` hook's inputs), and the updated non-GRU state entries
        (a map); the memory lesion ``memory_window`` replays the GRU over a window of these."""
        T, B = episode_start.shape[:2]
        n = T * B
        starts = episode_start.bool()
        flat = {k: v.reshape(n, *v.shape[2:]) for k, v in obs.items() if k in self.required_sensors}
        vis, vis_features = self.visual.forward_features(RgbdEncoder.prepare(flat["rgb"], flat["depth"]))
        parts = [
            vis,
            self.target_embedding(flat_ids(flat["target_class"], n)),
            self.action_embedding(flat_ids(flat["previous_action"], n)),
        ]
        extra, new_state = self.embed(flat, vis_features, state, starts)
        if extra is not None:
            parts.append(extra)
        return torch.cat(parts, dim=1).view(T, B, -1), new_state

    def _run_gru(self, x: torch.Tensor, h: torch.Tensor, starts: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """GRU over (T, B, D) with the hidden state zeroed where ``starts`` (T, B).

        One step (acting): a plain GRU call.  A sequence (the PPO update), by ``gru_impl``:
        ``unrolled`` (``multion.agents.gru.unrolled_gru``: one autograd node with a hand-written
        backward, the resets as a mask), or ``packed``: every episode segment of every env becomes
        its own row of ONE packed-sequence GRU call, so the GRU runs as many sequential steps as
        the longest segment (not T) on a batch of all segments.  Both give the same result as
        stepping (tested).
        """
        T, B = x.shape[:2]
        if T == 1:
            h = h * (~starts[0]).to(h.dtype).view(1, -1, 1)
            return self.gru(x, h)
        if resolve_gru_impl(self.gru_impl, x.device.type) == "unrolled":
            return unrolled_gru(self.gru, x, h, starts)
        if not bool(starts[1:].any()):  # no reset inside: one call over the whole sequence
            return self.gru(x, h * (~starts[0]).to(h.dtype).view(1, -1, 1))
        dev = x.device
        seg = starts.clone()
        seg[0] = True
        seg_flat = seg.t().reshape(-1)  # env-major: entry b * T + t
        seg_id = torch.cumsum(seg_flat.long(), 0) - 1  # segment of each entry
        t_flat = torch.arange(T, device=dev).repeat(B)
        seg_t0 = t_flat[seg_flat]  # (S,) first time step of each segment
        seg_env = torch.arange(B, device=dev).repeat_interleave(T)[seg_flat]  # (S,) its env
        pos = t_flat - seg_t0[seg_id]  # position of each entry within its segment
        lengths = torch.bincount(seg_id)
        S, L = int(lengths.shape[0]), int(lengths.max())
        padded = x.new_zeros(S, L, x.shape[2])
        padded = padded.index_put((seg_id, pos), x.transpose(0, 1).reshape(B * T, -1))
        # Only a segment that continues the previous rollout's episode starts from ``h``.
        keep = ((seg_t0 == 0) & ~starts[0, seg_env]).to(h.dtype).view(1, -1, 1)
        packed = nn.utils.rnn.pack_padded_sequence(padded, lengths.cpu(), batch_first=True, enforce_sorted=False)
        out, hn = self.gru(packed, h[:, seg_env] * keep)
        out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=L)
        y = out[seg_id, pos].view(B, T, -1).transpose(0, 1)
        last = seg_id[torch.arange(B, device=dev) * T + (T - 1)]  # each env's last segment
        return y, hn[:, last]


def gru_spans(gru: nn.GRU, x: torch.Tensor, h: torch.Tensor, starts: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Reference implementation of ``RecurrentActorCritic._run_gru``: one GRU call per span
    between the time steps where some env resets (slower when episodes are short; kept for the
    tests and for ``benchmarks/train_throughput.py --gru spans``)."""
    T = x.shape[0]
    cut = [0] + (torch.nonzero(starts[1:].any(dim=1)).flatten() + 1).tolist() + [T]
    outs = []
    for t0, t1 in zip(cut[:-1], cut[1:]):
        h = h * (~starts[t0]).to(h.dtype).view(1, -1, 1)
        o, h = gru(x[t0:t1], h)
        outs.append(o)
    return (outs[0] if len(outs) == 1 else torch.cat(outs, 0)), h


def check_sensors(agent_cls: Any, available: Iterable[str]) -> None:
    """Raise ``ValueError`` naming the agent and the sensors it needs that ``available`` lacks
    (``agent_cls``: an agent class or instance); the check ``multion train`` makes."""
    cls = agent_cls if isinstance(agent_cls, type) else type(agent_cls)
    check_required_sensors(
        "agent", getattr(cls, "registry_name", cls.__name__), getattr(cls, "required_sensors", ()), available
    )
