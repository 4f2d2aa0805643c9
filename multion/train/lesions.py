"""Lesions: what an agent's map and memory are worth, measured by taking them away at evaluation.

A lesion changes how a trained agent acts, never its weights; it is applied to one step at a
time (``multion eval lesion=...``, ``multion video lesion=...``, ``multion lesion records=...``).

==========================  ================================================================
lesion                      what the agent acts with
==========================  ================================================================
``intact``                  nothing taken away (the reference every lesion is paired with)
``map_off``                 ProjNeuralMap: no point is ever written, f_m reads an all-zero map at
                            every step. OracleMap / OracleEgoMap: the map input holds code 0
                            ("outside" / "no object", "never seen") in every cell. The rest of
                            the agent (f_o, the GRU, its memory) is untouched.
``map_memoryless``          ProjNeuralMap: the map is cleared before each step's write, so f_m
                            reads only what the current frame writes. OracleEgoMap: the env's
                            seen mask holds only the cells in view at this step
                            (``OracleMaps.seen_memory``), so the map shows what the current frame
                            reveals.
``memory_window:K``         every recurrent agent: at each step the GRU state is rebuilt from zero
                            over the last K steps' GRU inputs only (within the episode; the map,
                            an input, is left as it is), so the agent remembers K steps and no
                            more. ``K = 1`` is a GRU that sees one step; a long K approaches the
                            intact agent.
==========================  ================================================================

Why a window and not a reset: a GRU state zeroed before every step reads as the first step of
an episode, at every step, which is not a memory lesion but a different input (a NoMap + aux
scored 0.0 that way, every episode at the time limit, where it scores 73.5 intact). The window
keeps what a state of K steps holds and takes away what lies further back.

A window costs one batched GRU step of K x B states per step (``MemoryWindowPolicy``), not K
replays of the encoders and the GRU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import torch

from multion.agents.policy import Policy, PolicyOutput, State, StateSpec

INTACT = "intact"
MAP_LESIONS = ("map_off", "map_memoryless")
WINDOW = "memory_window"
#: The window keys this module adds to an agent's recurrent state.
WINDOW_KEYS = ("window_states", "window_length")


class LesionError(ValueError):
    """A lesion that is not one, or that does not apply to the agent; names what would."""

    def __init__(self, message: str, lesion: str = "", valid: tuple = ()):
        super().__init__(message)
        self.lesion = lesion
        self.valid = valid


@dataclass(frozen=True)
class Lesion:
    """One lesion, parsed: ``kind`` is ``intact``, a map lesion's name, or ``memory_window``
    with its ``window`` K."""

    kind: str
    window: Optional[int] = None

    @property
    def name(self) -> str:
        """The lesion's canonical spelling (``map_off``, ``memory_window:16``): its key in files."""
        return f"{WINDOW}:{self.window}" if self.kind == WINDOW else self.kind

    @property
    def is_intact(self) -> bool:
        return self.kind == INTACT


def parse_lesion(spec: Any) -> Lesion:
    """``intact`` (or None / ``none``), ``map_off``, ``map_memoryless`` or ``memory_window:K`` (K >= 1)."""
    text = INTACT if spec is None else str(spec).strip()
    if text in ("", "none", "null", INTACT):
        return Lesion(INTACT)
    if text in MAP_LESIONS:
        return Lesion(text)
    if text.startswith(WINDOW):
        rest = text[len(WINDOW) :]
        k = rest[1:] if rest[:1] in (":", "=", "_") else None
        if k is not None and k.isdigit() and int(k) >= 1:
            return Lesion(WINDOW, int(k))
        raise LesionError(
            f"lesion={text}: memory_window takes a window of K >= 1 steps, written memory_window:K "
            "(e.g. memory_window:16)",
            text,
        )
    raise LesionError(f"lesion={text} is unknown; valid: {', '.join(known_lesions())}", text, known_lesions())


def known_lesions() -> tuple:
    """Every lesion's spelling (``memory_window:K`` for the windows)."""
    return (INTACT, *MAP_LESIONS, f"{WINDOW}:K")


def agent_lesions(policy: Any) -> tuple:
    """The lesions ``policy`` takes: ``intact``, its map lesions, and the window if it is recurrent."""
    out = [INTACT, *getattr(policy, "map_lesions", ())]
    if _is_windowable(policy):
        out.append(f"{WINDOW}:K")
    return tuple(out)


def _is_windowable(policy: Any) -> bool:
    gru = getattr(policy, "gru", None)
    return (
        callable(getattr(policy, "gru_inputs", None))
        and callable(getattr(policy, "heads", None))
        and isinstance(gru, torch.nn.GRU)
        and gru.num_layers == 1
        and not gru.bidirectional
        and gru.bias
    )


def check_lesion(lesion: Lesion, policy: Any, agent_name: str = "") -> None:
    """Raise ``LesionError`` in one line if ``lesion`` does not apply to ``policy``, naming the
    lesions it takes."""
    if lesion.is_intact:
        return
    applies = (
        lesion.kind in getattr(policy, "map_lesions", ()) if lesion.kind in MAP_LESIONS else _is_windowable(policy)
    )
    if not applies:
        name = agent_name or getattr(type(policy), "registry_name", type(policy).__name__)
        takes = agent_lesions(policy)
        raise LesionError(
            f"lesion={lesion.name} does not apply to agent {name}; it takes: {', '.join(takes)}", lesion.name, takes
        )


def apply_lesion(lesion: Lesion, policy: Any, env: Any = None, agent_name: str = "") -> Any:
    """``policy`` acting under ``lesion`` (checked first): the same module with its map lesion set,
    or wrapped in a ``MemoryWindowPolicy``. ``env`` is the env it will play: a lesion that lives in
    the env (OracleEgoMap's ``map_memoryless``) is set there, before the env's first reset."""
    check_lesion(lesion, policy, agent_name)
    if lesion.is_intact:
        return policy
    if lesion.kind in MAP_LESIONS:
        policy.set_map_lesion(lesion.kind)
        if lesion.kind == "map_memoryless" and "oracle_ego_map" in getattr(policy, "required_sensors", ()):
            oracle = getattr(getattr(env, "task", None), "oracle", None)
            if oracle is None:
                raise LesionError(
                    "lesion=map_memoryless for an OracleEgoMap lives in the env's seen mask: give apply_lesion the env "
                    "it will play (one with an oracle)",
                    lesion.name,
                )
            oracle.seen_memory = False
        return policy
    return MemoryWindowPolicy(policy, int(lesion.window))


class MemoryWindowPolicy(Policy):
    """``inner`` (a ``RecurrentActorCritic``) with a memory of ``window`` steps: at each step the GRU
    state is the one a zero state reaches over the last ``window`` GRU inputs of the episode (fewer
    at its start).

    Computed without replaying K steps per step: the state keeps ``window_states`` (K, B, H), where
    entry j is a GRU state started from zero j steps ago; each step shifts them by one (a new zero
    state enters, the oldest leaves), advances all K x B of them with this step's input in one
    batched GRU step, and reads entry ``min(steps of the episode, K) - 1``: the state started at the
    window's first step (at the episode's first step when the episode is shorter than K). Entries
    that started before the episode are never read. The inner agent's own state (its map) goes on
    as usual. Acting only: a sequence of more than one step is refused."""

    def __init__(self, inner: Any, window: int):
        super().__init__()
        if int(window) < 1:
            raise LesionError(f"memory_window:{window}: the window needs K >= 1 steps", f"{WINDOW}:{window}")
        self.inner = inner
        self.window = int(window)
        self.required_sensors = tuple(inner.required_sensors)
        self.hidden_size = int(inner.hidden_size)
        self.feature_size = int(inner.feature_size)
        self.precision_in_use = inner.precision_in_use

    def state_spec(self) -> Dict[str, StateSpec]:
        # the K window states (K, B, H); the steps since the episode began, counted by forward
        return {
            **self.inner.state_spec(),
            "window_states": StateSpec(batch_dim=1),
            "window_length": StateSpec(batch_dim=0, reset="none"),
        }

    def initial_state(self, batch_size: int, device: torch.device = torch.device("cpu")) -> State:
        state = dict(self.inner.initial_state(batch_size, device))
        state["window_states"] = torch.zeros(self.window, batch_size, self.inner.gru.hidden_size, device=device)
        state["window_length"] = torch.zeros(batch_size, dtype=torch.long, device=device)
        return state

    def forward(self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor) -> PolicyOutput:
        if episode_start.shape[0] != 1:
            raise ValueError(
                f"memory_window acts one step at a time; got a sequence of {episode_start.shape[0]} steps "
                "(lesions are for evaluation, not training)"
            )
        starts = episode_start.bool()[0]
        inner_state = {k: v for k, v in state.items() if k not in WINDOW_KEYS}
        x, new_state = self.inner.gru_inputs(obs, inner_state, episode_start.bool())
        K, B, H = state["window_states"].shape
        old = state["window_states"]
        h = torch.cat([old.new_zeros(1, B, H), old[:-1]], 0)  # entry j started j steps ago
        h = gru_step(self.inner.gru, x[0], h.reshape(K * B, H)).view(K, B, H)
        length = torch.where(starts, torch.ones_like(state["window_length"]), state["window_length"] + 1)
        length = length.clamp(max=K)
        out_h = h[length - 1, torch.arange(B, device=h.device)]  # (B, H)
        out = self.inner.heads(out_h.unsqueeze(0), {**new_state, "hidden": out_h.unsqueeze(0)})
        out.state.update(window_states=h, window_length=length)
        return out


def gru_step(gru: torch.nn.GRU, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """One step of the one-layer ``gru`` for the states ``h`` (K * B, H) on the inputs ``x`` (B, I)
    shared by each group of B (``torch.nn.GRU``'s equations, gate order r, z, n): (K * B, H)."""
    B, H = x.shape[0], gru.hidden_size
    gi = torch.addmm(gru.bias_ih_l0, x, gru.weight_ih_l0.t())  # (B, 3H), once for all K states
    gh = torch.addmm(gru.bias_hh_l0, h, gru.weight_hh_l0.t()).view(-1, B, 3 * H)
    r = torch.sigmoid(gi[:, :H] + gh[..., :H])
    z = torch.sigmoid(gi[:, H : 2 * H] + gh[..., H : 2 * H])
    n = torch.tanh(gi[:, 2 * H :] + r * gh[..., 2 * H :])
    return ((1 - z) * n + z * h.view(-1, B, H)).reshape(-1, H)


def lesion_names(specs: Any) -> List[Lesion]:
    """A list of lesion specs, parsed; a duplicate is refused."""
    out: List[Lesion] = []
    for s in list(specs or []):
        lesion = parse_lesion(s)
        if lesion in out:
            raise LesionError(f"lesions: {lesion.name} is listed twice", lesion.name)
        out.append(lesion)
    return out
