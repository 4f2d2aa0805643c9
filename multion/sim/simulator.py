"""The batched world: N agents in one or more scenes, their motion and their sensors.

One ``Simulator`` holds every env's pose and goal objects as arrays and steps them together:
motion is vectorised per scene (``NavGrid.try_forward``), and all envs are rendered with one
``cast_rays`` call (``Renderer.render``).  It knows nothing of the Multi-ON rules: action 0
(FOUND) does not move the agent here; the task decides what it means.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from multion.core.registry import Registry
from multion.core.types import CameraSpec
from multion.sim.navigation import NavGrid, NavigationConfig, turn
from multion.sim.render import RENDERERS, RenderOutput
from multion.sim.scene import GOAL_CLASSES, GoalObject, Scene
from multion.sim.sensors import SensorContext, SensorInput, TaskObservations, build_sensors


class Action(IntEnum):
    """Multi-ON's discrete actions (the challenge's ids)."""

    FOUND = 0
    FORWARD = 1
    LEFT = 2
    RIGHT = 3


class SimulatorBase(abc.ABC):
    """The contract of the simulator plugins (``SIMULATORS``): N agents in scenes, their motion,
    their sensors and their observations.  The env, the task (``multion.sim.task.multi_on``), the
    reference agents and the tools drive a simulator through these methods and attributes only;
    another backend (a habitat-sim adapter, a grid world: ``examples/grid_world_simulator.py``) is
    one module that implements them, with one ``@SIMULATORS.register(name, Config)``, picked by
    ``simulator=<name>``.  A class that leaves an abstract method out is refused when registered.

    Built by the env with ``build`` (by default ``cls(scenes, num_envs, navigation=..., renderer=...,
    sensors=..., navgrids=..., oracle=..., cfg=...)``; override ``build`` for another constructor).

    Attributes a simulator holds (read by the task and the tools; the arrays are updated in place):
        scenes: the scenes the envs may live in (``Scene``).
        navgrids: one ``NavGrid`` per scene (the task's geodesic distances and episode checks).
        navigation: the ``NavigationConfig`` (forward step, turn angle, agent radius).
        num_envs: N.
        scene_index: (N,) int64, the scene each env is in (an index into ``scenes``).
        positions: (N, 3) float64 agent positions (y: the floor).
        headings: (N,) float64 yaw in radians.
        sensors: the configured sensors by name (``Sensor``).
    """

    scenes: List[Scene]
    navgrids: List[NavGrid]
    navigation: NavigationConfig
    num_envs: int
    scene_index: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    sensors: Dict[str, Any]

    @classmethod
    def build(
        cls,
        scenes: Sequence[Scene],
        num_envs: int,
        *,
        navigation: NavigationConfig,
        renderer: Any,
        sensors: Any,
        navgrids: Optional[Sequence[NavGrid]],
        oracle: Any,
        cfg: Any,
    ) -> "SimulatorBase":
        """The simulator of an env: ``scenes``, N envs, the env's typed ``navigation``, ``renderer``
        and ``sensors`` configs (``SENSORS.typed_set``: build them with ``build_sensors``), prebuilt
        ``navgrids`` (one per scene, or None), the ``OracleMapConfig`` the oracle sensors need (or
        None) and the simulator's own registered config ``cfg``."""
        return cls(
            scenes,
            num_envs,
            navigation=navigation,
            renderer=renderer,
            sensors=sensors,
            navgrids=navgrids,
            oracle=oracle,
            cfg=cfg,
        )

    def last_rgb(self) -> Optional[np.ndarray]:
        """The (N, H, W, 3) uint8 colour images of the last ``observe`` (``None``: none rendered yet,
        or a simulator without colour images); the single-env wrapper's ``render()``."""
        return None

    @property
    @abc.abstractmethod
    def camera(self) -> CameraSpec:
        """The camera the agents see through (the map agents' projection needs it)."""

    @abc.abstractmethod
    def set_agent(self, env: int, scene_index: int, position: Sequence[float], heading: float) -> None:
        """Place env ``env``'s agent in scene ``scene_index`` (also its episode origin)."""

    @abc.abstractmethod
    def set_objects(self, env: int, objects: Sequence[GoalObject]) -> None:
        """Put the goal ``objects`` into env ``env`` (replacing its previous ones)."""

    @abc.abstractmethod
    def step(self, actions: Sequence[int]) -> np.ndarray:
        """Apply one ``Action`` per env; returns the (N,) collision flags of this step."""

    @abc.abstractmethod
    def observe(self, task: Optional[TaskObservations] = None) -> Dict[str, np.ndarray]:
        """Every sensor's (N, ...) observation of the current poses; ``task`` is what the task
        gives its sensors (``TaskObservations``)."""

    @abc.abstractmethod
    def observation_spaces(self) -> Dict[str, Any]:
        """The Gymnasium space of each sensor (one env)."""


#: The simulator plugins, picked by ``simulator=<name>`` (``batched``: this module's Simulator).
SIMULATORS: Registry = Registry("simulator", group="simulator", base=SimulatorBase)


@dataclass
class BatchedSimulatorConfig:
    """The built-in simulator: scene meshes, a navigation grid and a batched renderer."""

    name: str = "batched"
    """Registered simulator name."""
    max_objects: int = len(GOAL_CLASSES)
    """Goal-object slots per env (the task's k goals must fit)."""


@SIMULATORS.register("batched", BatchedSimulatorConfig)
class Simulator(SimulatorBase):
    """N agents, each in one of ``scenes``; batched motion, collision and rendering.

    Args:
        scenes: the scenes the envs may live in.
        num_envs: N.
        navigation: a ``NavigationConfig``.
        renderer: the renderer's typed config (``RENDERERS.typed(...)``; None: ``auto``'s defaults).
        sensors: mapping sensor name -> typed sensor config (``SENSORS.typed_set(...)``).
        max_objects: object slots per env (K).
        navgrids: prebuilt grids, one per scene (else built here).
        oracle: ``OracleMapConfig`` when the task provides oracle maps (for the oracle sensors).
        cfg: the simulator's own ``BatchedSimulatorConfig`` (its ``max_objects`` wins when given).
    """

    def __init__(
        self,
        scenes: Sequence[Scene],
        num_envs: int,
        navigation: Optional[NavigationConfig] = None,
        renderer: Any = None,
        sensors: Any = None,
        max_objects: int = len(GOAL_CLASSES),
        navgrids: Optional[Sequence[NavGrid]] = None,
        oracle: Any = None,
        cfg: Optional[BatchedSimulatorConfig] = None,
    ):
        self.cfg = cfg if cfg is not None else BatchedSimulatorConfig(max_objects=max_objects)
        max_objects = int(self.cfg.max_objects)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not scenes:
            raise ValueError("Simulator needs at least one scene")
        self.scenes = list(scenes)
        self.navigation = navigation if navigation is not None else NavigationConfig()
        self.navgrids = (
            list(navgrids) if navgrids is not None else [NavGrid.from_scene(s, self.navigation) for s in self.scenes]
        )
        # no renderer config: "auto" (the heightmap renderer for scenes of boxes, open3d otherwise)
        rcfg = renderer if renderer is not None else RENDERERS.make_config("auto")
        if not hasattr(rcfg, "name") or isinstance(rcfg, dict):
            raise TypeError(
                f"Simulator takes a typed renderer config (RENDERERS.typed(...)), got {type(rcfg).__name__}"
            )
        self.renderer = RENDERERS.get(rcfg.name)(rcfg, self.scenes)
        self.sensors = build_sensors(sensors, SensorContext(self.renderer.width, self.renderer.height, oracle))
        n = self.num_envs = int(num_envs)
        self.scene_index = np.zeros(n, dtype=np.int64)
        self.positions = np.zeros((n, 3), dtype=np.float64)
        self.headings = np.zeros(n, dtype=np.float64)
        self.start_positions = np.zeros((n, 3), dtype=np.float64)
        self.start_headings = np.zeros(n, dtype=np.float64)
        self.object_positions = np.zeros((n, max_objects, 3), dtype=np.float64)
        self.object_classes = np.full((n, max_objects), -1, dtype=np.int64)
        self.collided = np.zeros(n, dtype=bool)
        self.last_render: Optional[RenderOutput] = None

    @property
    def camera(self) -> CameraSpec:
        """The camera the agents see through: the renderer's and the depth sensor's settings."""
        r = self.renderer
        depth = self.sensors.get("depth")
        d = depth.cfg if depth is not None else None
        return CameraSpec(
            width=r.width,
            height=r.height,
            hfov=r.hfov,
            camera_height=float(r.cfg.camera_height),
            min_depth=float(d.min_depth) if d is not None else None,
            max_depth=float(d.max_depth) if d is not None else None,
            depth_normalized=bool(d.normalize) if d is not None else True,
        )

    # -- episode setup ------------------------------------------------------------------------
    def set_agent(self, env: int, scene_index: int, position: Sequence[float], heading: float) -> None:
        """Place env ``env``'s agent (also its episode origin for GPS / compass)."""
        if not 0 <= scene_index < len(self.scenes):
            raise ValueError(f"scene_index {scene_index} out of range 0..{len(self.scenes) - 1}")
        pos = np.asarray(position, dtype=np.float64).reshape(3)
        self.navgrids[scene_index].check_start(pos)
        self.scene_index[env] = scene_index
        self.positions[env] = pos
        self.headings[env] = float(heading)
        self.start_positions[env] = pos
        self.start_headings[env] = float(heading)
        self.collided[env] = False

    def set_objects(self, env: int, objects: Sequence[GoalObject]) -> None:
        """Put ``objects`` into env ``env`` (replacing its previous ones; no mesh is rebuilt)."""
        k = self.object_classes.shape[1]
        if len(objects) > k:
            raise ValueError(f"{len(objects)} objects given, env has {k} object slots")
        grid = self.navgrids[self.scene_index[env]]
        for obj in objects:
            if not grid.is_navigable(obj.position[None])[0]:
                raise ValueError(
                    f"cannot place {obj.name} at {np.round(obj.position, 3).tolist()}: "
                    f"not a navigable point of scene {self.scenes[self.scene_index[env]].scene_id}"
                )
        self.object_classes[env] = -1
        for i, obj in enumerate(objects):
            self.object_classes[env, i] = obj.class_id
            self.object_positions[env, i] = obj.position
            self.object_positions[env, i, 1] = grid.floor_height

    def clear_objects(self, env: int) -> None:
        """Remove env ``env``'s objects."""
        self.object_classes[env] = -1

    # -- stepping -----------------------------------------------------------------------------
    def step(self, actions: Sequence[int]) -> np.ndarray:
        """Apply one action per env; returns the (N,) collision flags of this step."""
        a = np.asarray(actions).reshape(self.num_envs)
        bad = (a < 0) | (a > int(Action.RIGHT))
        if bad.any():
            raise ValueError(f"actions must be in 0..3 (FOUND, FORWARD, LEFT, RIGHT), got {a[bad].tolist()}")
        self.collided[:] = False
        fwd = a == Action.FORWARD
        if fwd.any():
            for s in np.unique(self.scene_index[fwd]):
                idx = np.flatnonzero(fwd & (self.scene_index == s))
                new, hit = self.navgrids[s].try_forward(
                    self.positions[idx], self.headings[idx], self.navigation.forward_step
                )
                self.positions[idx] = new
                self.collided[idx] = hit
        turning = (a == Action.LEFT) | (a == Action.RIGHT)
        if turning.any():
            direction = np.where(a == Action.LEFT, 1.0, -1.0)
            self.headings[turning] = turn(self.headings[turning], direction[turning], self.navigation.turn_angle)
        return self.collided.copy()

    def last_rgb(self) -> Optional[np.ndarray]:
        return None if self.last_render is None else self.last_render.rgb

    def render(self) -> RenderOutput:
        """Render all envs in one batched call."""
        self.last_render = self.renderer.render(
            self.scene_index, self.positions, self.headings, self.object_positions, self.object_classes
        )
        return self.last_render

    def observe(self, task: Optional[TaskObservations] = None) -> Dict[str, np.ndarray]:
        """Render and read every sensor: a dict name -> (N, ...) array."""
        inp = SensorInput(
            render=self.render(),
            positions=self.positions,
            headings=self.headings,
            start_positions=self.start_positions,
            start_headings=self.start_headings,
            task=task,
        )
        return {name: s.get(inp) for name, s in self.sensors.items()}

    def observation_spaces(self) -> Dict[str, Any]:
        """Gymnasium space of each sensor (one env)."""
        return {name: s.observation_space() for name, s in self.sensors.items()}
