"""A trained policy acting in the envs, outside training: the torch device it runs on
(``resolve_device``) and ``PolicyActor``, which the evaluation loop drives (the trainer's final
evaluation, ``multion eval checkpoint=``, ``video``, ``probe``).
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional

import numpy as np
import torch

from multion.train.checkpoint import to_torch


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when there is one."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise ValueError(f"device={name!r} is not a torch device (valid: auto, cpu, cuda, cuda:0, ...)") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} but CUDA is not available here; use device=cpu or device=auto")
    return dev


class PolicyActor:
    """Adapts a learned ``Policy`` to the evaluation loop's ``act(obs, task)`` interface.

    ``deterministic``: argmax actions (the paper's evaluation); otherwise actions are sampled from
    the policy with the actor's own generator, seeded by ``seed``, so a sampled evaluation is the
    same for the same seed (and leaves torch's global RNG alone).

    ``observer``: None (the default), or a callable given each step's observations (torch, no T
    dim) and the policy's ``PolicyOutput`` (T = 1) before the action is taken (``multion report``
    keeps the auxiliary heads' predictions and the map read from it). With one, the step runs
    ``forward`` and takes its argmax (what ``Policy.act`` does) so that the output can be seen;
    without one, nothing is kept or computed beyond the action."""

    learned = True

    def __init__(self, policy, num_envs: int, device: torch.device, deterministic: bool = True, seed: int = 0):
        self.policy = policy.eval()
        self.device = device
        self.deterministic = deterministic
        self.generator = torch.Generator(device=device).manual_seed(int(seed))
        self.state = policy.initial_state(num_envs, device)
        self.start = torch.ones(num_envs, dtype=torch.bool, device=device)
        self.observer: Optional[Callable[[Dict[str, torch.Tensor], Any], None]] = None

    def reset(self, done: Optional[np.ndarray] = None) -> None:
        if done is None:
            self.start[:] = True
        else:
            self.start |= torch.as_tensor(np.asarray(done), device=self.device)

    def act(self, observations, task) -> np.ndarray:
        obs = to_torch(observations, self.device)
        if self.deterministic and self.observer is None:
            actions, _, _, self.state = self.policy.act(obs, self.state, self.start, deterministic=True)
        else:
            with torch.inference_mode():
                out = self.policy({k: v.unsqueeze(0) for k, v in obs.items()}, self.state, self.start.unsqueeze(0))
            self.state = out.state
            if self.observer is not None:
                self.observer(obs, out)
            if self.deterministic:  # Policy.act's argmax
                actions = out.logits[0].argmax(-1)
            else:
                probs = torch.softmax(out.logits[0].float(), -1)
                actions = torch.multinomial(probs, 1, generator=self.generator)[:, 0]
        self.start[:] = False
        return actions.cpu().numpy()
