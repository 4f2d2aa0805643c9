"""A simulator that is not the built-in one: a grid world with its own motion and its own renderer.

The agents live on the houses' navigation grids. FORWARD moves ``navigation.forward_step`` only
when the destination cell is navigable (no sliding along walls); LEFT and RIGHT turn. The
renderer casts one ray per image column through the grid, Wolfenstein-style: grey walls whose
height follows their distance, a floor, a sky, and the goal cylinders in their colours. The
Multi-ON task, its oracle maps, the sensors and every agent play it unchanged.

    PYTHONPATH=examples MULTION_PLUGINS=grid_world_simulator multion train simulator=grid_world
"""

from dataclasses import dataclass

import numpy as np

from multion.core.types import CameraSpec
from multion.sim.navigation import NavGrid, NavigationConfig, forward_vectors, turn
from multion.sim.render import RenderOutput
from multion.sim.scene import GOAL_COLORS_U8, GOAL_HEIGHT, GOAL_RADIUS
from multion.sim.sensors import SensorContext, SensorInput, build_sensors
from multion.sim.simulator import SIMULATORS, Action, SimulatorBase


@dataclass
class GridWorldConfig:
    name: str = "grid_world"
    width: int = 64
    """Image width in pixels."""
    height: int = 64
    """Image height in pixels."""
    hfov: float = 79.0
    """Horizontal field of view in degrees."""
    camera_height: float = 0.88
    """Camera height above the floor in metres."""
    wall_height: float = 2.5
    """Height of the walls drawn in metres."""
    ray_step: float = 0.05
    """Length of one step of a ray through the grid in metres."""
    max_distance: float = 10.0
    """How far a ray goes in metres."""
    max_objects: int = 8
    """Goal-object slots per env."""


@SIMULATORS.register("grid_world", GridWorldConfig)
class GridWorldSimulator(SimulatorBase):
    """N agents on the scenes' navigation grids; one column ray per pixel column."""

    def __init__(self, scenes, num_envs, *, navigation, renderer, sensors, navgrids, oracle, cfg):
        self.cfg = cfg  # renderer: the env's renderer config, not used (this world draws itself)
        self.scenes = list(scenes)
        self.navigation = navigation if navigation is not None else NavigationConfig()
        self.navgrids = (
            list(navgrids) if navgrids is not None else [NavGrid.from_scene(s, self.navigation) for s in self.scenes]
        )
        self.sensors = build_sensors(sensors, SensorContext(cfg.width, cfg.height, oracle))
        n = self.num_envs = int(num_envs)
        self.scene_index = np.zeros(n, np.int64)
        self.positions, self.headings = np.zeros((n, 3)), np.zeros(n)
        self.start_positions, self.start_headings = np.zeros((n, 3)), np.zeros(n)
        self.object_positions = np.zeros((n, cfg.max_objects, 3))
        self.object_classes = np.full((n, cfg.max_objects), -1, np.int64)
        self._rgb = None

    @property
    def camera(self):
        d = getattr(self.sensors.get("depth"), "cfg", None)
        return CameraSpec(
            width=self.cfg.width,
            height=self.cfg.height,
            hfov=self.cfg.hfov,
            camera_height=self.cfg.camera_height,
            min_depth=float(d.min_depth) if d is not None else None,
            max_depth=float(d.max_depth) if d is not None else None,
            depth_normalized=bool(d.normalize) if d is not None else True,
        )

    def set_agent(self, env, scene_index, position, heading):
        self.navgrids[scene_index].check_start(position)
        self.scene_index[env] = scene_index
        self.positions[env] = self.start_positions[env] = np.asarray(position, float).reshape(3)
        self.headings[env] = self.start_headings[env] = float(heading)

    def set_objects(self, env, objects):
        self.object_classes[env] = -1
        for i, obj in enumerate(objects):
            self.object_classes[env, i], self.object_positions[env, i] = obj.class_id, obj.position

    def step(self, actions):
        a = np.asarray(actions).reshape(self.num_envs)
        collided = np.zeros(self.num_envs, bool)
        for e in np.flatnonzero(a == Action.FORWARD):
            target = self.positions[e] + self.navigation.forward_step * forward_vectors(self.headings[e])[0]
            if self.navgrids[self.scene_index[e]].is_navigable(target[None])[0]:
                self.positions[e] = target
            else:
                collided[e] = True
        turning = (a == Action.LEFT) | (a == Action.RIGHT)
        sign = np.where(a == Action.LEFT, 1.0, -1.0)
        self.headings[turning] = turn(self.headings[turning], sign[turning], self.navigation.turn_angle)
        return collided

    def render(self) -> RenderOutput:
        c, n = self.cfg, self.num_envs
        f = (c.width / 2) / np.tan(np.radians(c.hfov) / 2)
        offsets = np.arctan(((c.width - 1) / 2 - np.arange(c.width)) / f)  # (W,), left positive
        dirs = forward_vectors((self.headings[:, None] + offsets[None]).reshape(-1)).reshape(n, c.width, 3)
        ts = np.arange(1, int(c.max_distance / c.ray_step) + 1) * c.ray_step  # (K,)
        wall = np.full((n, c.width), c.max_distance)  # distance along each column's ray to the first blocked cell
        for e in range(n):
            pts = self.positions[e][None, None] + dirs[e][:, None] * ts[None, :, None]  # (W, K, 3)
            free = self.navgrids[self.scene_index[e]].is_navigable(pts.reshape(-1, 3)).reshape(c.width, -1)
            hit = ~free
            wall[e] = np.where(hit.any(1), ts[hit.argmax(1)], c.max_distance)
        # goal cylinders: the nearest ray-circle intersection in the ground plane, per column and slot
        rel = self.object_positions[:, None, :, [0, 2]] - self.positions[:, None, None, [0, 2]]  # (N, 1, K, 2)
        d2 = dirs[..., [0, 2]][:, :, None]  # (N, W, 1, 2)
        along = (rel * d2).sum(-1)
        miss2 = (rel**2).sum(-1) - along**2
        t_obj = np.where(
            (miss2 <= GOAL_RADIUS**2) & (along > 0) & (self.object_classes[:, None] >= 0),
            along - np.sqrt(np.maximum(GOAL_RADIUS**2 - miss2, 0)),
            np.inf,
        )
        slot = t_obj.argmin(-1)  # (N, W)
        t_near = np.take_along_axis(t_obj, slot[..., None], -1)[..., 0]
        tan_e = ((c.height - 1) / 2 - np.arange(c.height)) / f  # (H,) row elevation, up positive
        cos = np.cos(offsets)[None, None]  # (1, 1, W): depth is along the optical axis
        z_wall, z_obj = wall[:, None] * cos, np.where(np.isfinite(t_near), t_near, 0.0)[:, None] * cos  # (N, 1, W)
        up = tan_e[None, :, None]  # a pixel's ray rises up * z over a depth z: (N, H, W) heights above the camera
        is_obj = (np.isfinite(t_near) & (t_near < wall))[:, None] & (up * z_obj >= -c.camera_height)
        is_obj &= up * z_obj <= GOAL_HEIGHT - c.camera_height
        is_wall = ~is_obj & (up * z_wall >= -c.camera_height) & (up * z_wall <= c.wall_height - c.camera_height)
        is_floor = ~is_obj & ~is_wall & (up < 0)
        depth = np.where(is_obj, z_obj, np.where(is_wall, z_wall, 0.0))
        floor_t = np.where(tan_e < 0, c.camera_height / np.maximum(-tan_e, 1e-6), 0.0)  # floor depth by row
        depth = np.where(is_floor, floor_t[None, :, None], depth).astype(np.float32)
        shade = np.clip(1.0 - wall / c.max_distance, 0.2, 1.0)[:, None, :, None]
        rgb = np.empty((n, c.height, c.width, 3), np.uint8)
        rgb[:] = (170, 200, 230)  # sky
        rgb[is_floor] = (120, 100, 80)
        rgb[is_wall] = (np.broadcast_to(shade, is_wall.shape + (1,))[is_wall] * 200).astype(np.uint8)
        cls = np.take_along_axis(self.object_classes, slot, 1)  # (N, W) class of each column's nearest goal
        cls_img = np.broadcast_to(cls[:, None], is_obj.shape)
        rgb[is_obj] = GOAL_COLORS_U8[cls_img[is_obj]]
        class_id = np.where(is_obj, cls_img, -1).astype(np.int16)
        object_index = np.where(is_obj, np.broadcast_to(slot[:, None], is_obj.shape), -1).astype(np.int16)
        self._rgb = rgb
        return RenderOutput(rgb=rgb, depth=depth, class_id=class_id, object_index=object_index)

    def last_rgb(self):
        return self._rgb

    def observe(self, task=None):
        inp = SensorInput(self.render(), self.positions, self.headings, self.start_positions, self.start_headings, task)
        return {name: s.get(inp) for name, s in self.sensors.items()}

    def observation_spaces(self):
        return {name: s.observation_space() for name, s in self.sensors.items()}
