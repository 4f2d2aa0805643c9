"""An agent on bare ``Policy``, with its own memory: the embeddings of its last K frames, stacked.

No GRU and nothing of the built-in agents: an RGB-D encoder, a target embedding, a window of the
last ``frames`` frame embeddings (its recurrent state ``"history"``, (B, K, E), envs on dim 0,
cleared at an episode start), an MLP, an actor and a critic.

    PYTHONPATH=examples MULTION_PLUGINS=frame_stack_agent multion train agent=frame_stack
"""

from dataclasses import dataclass

import torch
from torch import nn

from multion.agents.base import AGENTS
from multion.agents.policy import Policy, PolicyOutput, StateSpec


@dataclass
class FrameStackConfig:
    name: str = "frame_stack"
    frames: int = 4
    """Frames in the window (K)."""
    embedding: int = 64
    """Size of one frame's embedding (E)."""
    hidden_size: int = 128
    """Size of the MLP's output: the features the auxiliary heads read."""


@AGENTS.register("frame_stack", FrameStackConfig)
class FrameStackAgent(Policy):
    """[f(rgb, depth) of the last K frames, target] -> MLP -> actor, critic."""

    required_sensors = ("rgb", "depth", "target_class")

    def __init__(self, cfg, observation_space, seed=None, camera=None):
        super().__init__()
        self.cfg = cfg
        self.feature_size = cfg.hidden_size
        h, w = observation_space["rgb"].shape[:2]
        self.encoder = nn.Sequential(
            nn.Conv2d(4, 16, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, 4, stride=2),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.encoder(torch.zeros(1, 4, h, w)).shape[1]
        self.frame = nn.Sequential(nn.Linear(flat, cfg.embedding), nn.ReLU())
        self.target = nn.Embedding(8, 16)
        self.mlp = nn.Sequential(nn.Linear(cfg.frames * cfg.embedding + 16, cfg.hidden_size), nn.ReLU())
        self.actor = nn.Linear(cfg.hidden_size, 4)
        self.critic = nn.Linear(cfg.hidden_size, 1)

    def initial_state(self, batch_size, device=torch.device("cpu")):
        return {"history": torch.zeros(batch_size, self.cfg.frames, self.cfg.embedding, device=device)}

    def state_spec(self):
        return {"history": StateSpec(batch_dim=0, reset="zeros")}

    def forward(self, obs, state, episode_start):  # obs: {key: (T, B, ...)}, episode_start: (T, B)
        T, B = episode_start.shape
        rgb = obs["rgb"].reshape(T * B, *obs["rgb"].shape[2:]).float() / 255.0
        depth = obs["depth"].reshape(T * B, *obs["depth"].shape[2:]).float()
        frames = self.frame(self.encoder(torch.cat([rgb, depth], -1).permute(0, 3, 1, 2))).view(T, B, -1)
        target = self.target(obs["target_class"].reshape(T, B).long().clamp(0, 7))
        history, features = state["history"], []
        for t in range(T):  # slide the window; an episode start clears it first
            history = torch.where(episode_start[t].view(B, 1, 1), torch.zeros_like(history), history)
            history = torch.cat([history[:, 1:], frames[t].unsqueeze(1)], 1)
            features.append(self.mlp(torch.cat([history.flatten(1), target[t]], -1)))
        f = torch.stack(features)  # (T, B, hidden_size)
        return PolicyOutput(
            logits=self.actor(f), value=self.critic(f).squeeze(-1), features=f, state={"history": history}
        )
