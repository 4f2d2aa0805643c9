"""Gymnasium environments for Multi-ON: a vectorised env over N episodes and a single env.

``MultiONVectorEnv`` follows gymnasium's vector API with ``autoreset_mode = SAME_STEP``: when
an episode ends, ``step`` returns the first observation of the env's next episode, and
``infos["final_info"]`` (masked by ``infos["_final_info"]``) carries the finished episode's
metrics.  ``infos["final_obs"]`` (the last observation before the reset) costs a second render
of every env, so it is only filled when ``final_obs=True``.  All envs are stepped together and
rendered in one batched ray cast.

``MultiONEnv`` (``gymnasium.make("multion/MultiON-v0", ...)``) is one env: its ``info`` carries
the metrics at episode end, and it is reset by the caller, as any gymnasium env.

Episode schedule: env ``i`` plays episodes ``i, i + N, i + 2N, ...`` of the dataset (after a
seeded shuffle when ``shuffle=True``), so an evaluation is deterministic whatever the episode
lengths.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from multion.core.plugins import load_all
from multion.core.sharding import shard as shard_indices
from multion.metrics import build_metrics, compute_metrics
from multion.sim.envs.config import EnvConfig, with_split
from multion.sim.episodes.dataset import load_dataset
from multion.sim.episodes.episode import Episode
from multion.sim.scene import Scene
from multion.sim.simulator import SIMULATORS
from multion.sim.task.multi_on import MultiONTask


class MultiONVectorEnv(VectorEnv):
    """N Multi-ON episodes stepped together.

    Args:
        episodes: the episodes to play (their scenes must be in ``scenes``).
        scenes: the scenes, loaded.
        num_envs: N.
        renderer, sensors, navigation, task, oracle, metrics: configs (mappings or dataclasses)
            as composed by Hydra; sensors and metrics are mappings name -> config.
        shuffle: shuffle the episode order (seeded by ``reset(seed=...)``).
        final_obs: fill ``infos["final_obs"]`` (one extra render of all envs at episode ends).
        autoreset: reset finished episodes inside ``step`` (False: the caller resets).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        episodes: Sequence[Episode],
        scenes: Sequence[Scene],
        cfg: EnvConfig,
        shuffle: bool = False,
        final_obs: bool = False,
        autoreset: bool = True,
        navgrids: Any = None,
    ):
        if not episodes:
            raise ValueError("MultiONVectorEnv needs at least one episode")
        if not isinstance(cfg, EnvConfig):
            raise TypeError(
                f"MultiONVectorEnv takes an EnvConfig (EnvConfig.from_config(...)), got {type(cfg).__name__}"
            )
        self.cfg = cfg
        self.episodes = list(episodes)
        self.num_envs = int(cfg.num_envs)
        self.oracle_cfg = cfg.oracle
        self.sim = SIMULATORS.get(cfg.simulator.name).build(
            scenes,
            self.num_envs,
            navigation=cfg.navigation,
            renderer=cfg.renderer,
            sensors=cfg.sensors,
            navgrids=navgrids,
            oracle=self.oracle_cfg,
            cfg=cfg.simulator,
        )
        self.task = MultiONTask(cfg.task, self.sim, self.oracle_cfg)
        self.metrics = build_metrics(cfg.metrics)
        self.shuffle = shuffle
        self.final_obs = final_obs
        self.autoreset = autoreset
        self._order = np.arange(len(self.episodes))
        self._played = np.zeros(self.num_envs, np.int64)

        self.single_observation_space = spaces.Dict(self.sim.observation_spaces())
        self.camera = self.sim.camera
        """The renderer's camera and the depth range (``CameraSpec``): what agents build from."""
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.single_action_space = spaces.Discrete(4)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    # -- schedule -----------------------------------------------------------------------------
    def episode_for(self, env: int, j: int) -> Episode:
        """The ``j``-th episode env ``env`` plays."""
        return self.episodes[self._order[(env + j * self.num_envs) % len(self.episodes)]]

    def _start_next(self, env: int) -> None:
        self.task.reset_env(env, self.episode_for(env, int(self._played[env])))
        self._played[env] += 1

    @property
    def current_episodes(self) -> List[Episode]:
        return list(self.task.episodes)  # type: ignore[arg-type]

    # -- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Reset every env (or those in ``options["reset_mask"]``) to its next episode."""
        if seed is not None:
            self._np_random_seed = seed
            self._order = (
                np.random.default_rng(seed).permutation(len(self.episodes))
                if self.shuffle
                else np.arange(len(self.episodes))
            )
            self._played[:] = 0
        mask = (
            np.ones(self.num_envs, bool)
            if not options or "reset_mask" not in options
            else np.asarray(options["reset_mask"], bool)
        )
        for env in np.flatnonzero(mask):
            self._start_next(int(env))
        return self.task.observe(), {"episode_id": np.array([e.episode_id for e in self.task.episodes], dtype=object)}

    def step(self, actions):
        reward, done = self.task.step(actions)
        st = self.task.stats
        truncated = st.timed_out.copy()
        terminated = done & ~truncated
        infos: Dict[str, Any] = {}
        if done.any():
            values = compute_metrics(self.metrics, st)
            infos["final_info"] = {
                **values,
                "episode_id": np.array([e.episode_id for e in self.task.episodes], dtype=object),
                "scene_id": np.array([e.scene_id for e in self.task.episodes], dtype=object),
                "found_log": found_log(st),
            }
            infos["_final_info"] = done.copy()
            if self.autoreset:
                if self.final_obs:
                    infos["final_obs"] = self.task.observe()
                    infos["_final_obs"] = done.copy()
                for env in np.flatnonzero(done):
                    self._start_next(int(env))
        return self.task.observe(), reward.astype(np.float32), terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:  # nothing to release: open3d frees its scene
        pass

    # -- exact resume -------------------------------------------------------------------------
    def get_state(self) -> Dict[str, Any]:
        """Everything needed to continue these episodes exactly (arrays only, picklable)."""
        sim, task = self.sim, self.task
        state = {
            "order": self._order.copy(),
            "played": self._played.copy(),
            "positions": sim.positions.copy(),
            "headings": sim.headings.copy(),
            "stats": {f: getattr(task.stats, f).copy() for f in task.stats.__dataclass_fields__},
            "previous_action": task.previous_action.copy(),
        }
        if task.oracle is not None:
            state["seen"] = task.oracle.seen.copy()
        return state

    def set_state(self, state: Dict[str, Any]) -> None:
        """Restore ``get_state()``: the same episodes at the same step, bit for bit."""
        if len(state["played"]) != self.num_envs:
            raise ValueError(f"saved env state has {len(state['played'])} envs, this env has {self.num_envs}")
        if len(state["order"]) != len(self.episodes):
            raise ValueError(
                f"saved env state covers {len(state['order'])} episodes, this dataset has {len(self.episodes)}"
            )
        self._order = np.asarray(state["order"]).copy()
        self._played = np.asarray(state["played"]).copy()
        for env in range(self.num_envs):
            self.task.reset_env(env, self.episode_for(env, int(self._played[env]) - 1))
        self.sim.positions[:] = state["positions"]
        self.sim.headings[:] = state["headings"]
        for f, v in state["stats"].items():
            getattr(self.task.stats, f)[...] = v
        self.task.previous_action[:] = state["previous_action"]
        if "seen" in state and self.task.oracle is not None:
            self.task.oracle.seen[...] = state["seen"]


def found_log(stats: Any) -> np.ndarray:
    """(N,) object array: how each env's episode went at its FOUND calls, as a dict per env:
    ``end`` (``success``, ``wrong_found`` or ``time_limit``; ``running`` before the end),
    ``found_steps`` (the step of each correct FOUND, in order) and ``wrong_found_goal`` (at a
    wrong FOUND, the goal it was called within the success distance of: its index in the
    episode, -1 for none; null without a wrong FOUND)."""
    out = np.empty(len(stats.steps), dtype=object)
    for e in range(len(out)):
        found = int(stats.goals_found[e])
        if stats.wrong_found[e]:
            end = "wrong_found"
        elif stats.timed_out[e]:
            end = "time_limit"
        elif found >= int(stats.num_goals[e]) > 0:
            end = "success"
        else:
            end = "running"
        out[e] = {
            "end": end,
            "found_steps": [int(v) for v in stats.steps_at_found[e, :found]],
            "wrong_found_goal": int(stats.wrong_found_goal[e]) if stats.wrong_found[e] else None,
        }
    return out


class MultiONEnv(gymnasium.Env):
    """One Multi-ON env (``gymnasium.make("multion/MultiON-v0", config=...)``).

    ``config`` is the mapping a Hydra env config gives (scene, dataset, renderer, sensors,
    navigation, task, oracle, metrics keys; missing keys take the defaults).  ``info`` carries
    the episode's metrics (``info["metrics"]``) when it ends.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, config: Any = None, split: Optional[str] = None, render_mode: Optional[str] = None):
        self.vec = make_vector_env(config, num_envs=1, split=split, autoreset=False)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = render_mode

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        return {k: v[0] for k, v in obs.items()}, {"episode_id": info["episode_id"][0]}

    def step(self, action):
        obs, reward, term, trunc, infos = self.vec.step(np.asarray([action]))
        info: Dict[str, Any] = {}
        if "final_info" in infos:
            info["metrics"] = {k: float(v[0]) for k, v in infos["final_info"].items() if k in self.vec.metrics}
            info["episode_id"] = infos["final_info"]["episode_id"][0]
        return {k: v[0] for k, v in obs.items()}, float(reward[0]), bool(term[0]), bool(trunc[0]), info

    def render(self):
        rgb = self.vec.sim.last_rgb()
        return None if rgb is None else rgb[0]


def make_vector_env(
    config: Any = None,
    num_envs: Optional[int] = None,
    split: Optional[str] = None,
    autoreset: bool = True,
    progress: bool = False,
    shard: Optional[Tuple[int, int]] = None,
    **kwargs: Any,
) -> MultiONVectorEnv:
    """Build a vectorised env from a config mapping (as composed by Hydra).

    Reads ``scene`` (scene source), ``dataset`` (episodes: generated or from a json.gz file),
    ``renderer``, ``sensors``, ``navigation``, ``task``, ``oracle`` and ``metrics``; ``num_envs``
    and ``split`` override the config's.  ``shard=(rank, world_size)`` keeps that rank's share
    of the scenes (``multion.core.sharding.shard``).
    """
    load_all()
    cfg = EnvConfig.from_config(config)  # the one coercion of the world's config
    if num_envs is not None:
        cfg = cfg.replace(num_envs=int(num_envs))
    cfg = with_split(cfg, split)
    episodes, scenes, grids = load_dataset(cfg.dataset, cfg.scene, cfg.navigation, progress=progress)
    if shard is not None:  # rank r of a data-parallel job: its own subset of the scenes
        rank, world = shard
        keep = shard_indices(episodes, [e.scene_id for e in episodes], rank, world)
        episodes = [episodes[i] for i in keep]
        used = {e.scene_id for e in episodes}
        pairs = [(s, g) for s, g in zip(scenes, grids) if s.scene_id in used]
        scenes, grids = [p[0] for p in pairs], [p[1] for p in pairs]
    return MultiONVectorEnv(episodes, scenes, cfg, autoreset=autoreset, navgrids=grids, **kwargs)
