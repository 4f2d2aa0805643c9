"""Episode videos (the paper's Fig. 3): ``multion video checkpoint=<ckpt> episode=<i>``.

Each frame shows, side by side: the agent's RGB and depth, the top-down map of the house with
the trajectory so far, the goals (a ring once found) and the agent, and the oracle egocentric map
(50 x 50 cells, heading up: unseen black, seen free grey, seen obstacles dark, objects in their
colours) with the target's true position (the mean of its seen cells, green ring, when observed)
and the position that the direction and distance heads predict from the GRU state (red cross),
when the checkpoint was trained with those auxiliary losses.  A caption gives the step, the
action, the goals found and the observed head's probability.

The video is a GIF (always available) or an MP4 (needs ``pip install imageio-ffmpeg``); a PNG
strip of chosen steps goes beside it.
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from PIL import Image, ImageDraw

from multion.sim.scene import GOAL_COLORS_U8

ACTION_NAMES = ("FOUND", "FORWARD", "LEFT", "RIGHT")
PANEL = 256


def bins_to_crop_point(
    direction_bin: int, distance_bin: int, num_direction_bins: int, crop_size: int, centered: bool = False
) -> Tuple[float, float]:
    """Crop (row, col) of the centre of a (direction, distance) bin pair: the inverse of the
    labels' binning (direction: ``K`` bins, ``oracle.direction_bins_centered`` or not, see
    ``multion.sim.task.labels.direction_bin_angle``; distance: cells)."""
    # lazy: sim.task.labels pulls in numba; video stays light (replay, report import it)
    from multion.sim.task.labels import direction_bin_angle

    c = crop_size // 2
    angle = direction_bin_angle(direction_bin, num_direction_bins, centered)
    r = distance_bin + 0.5
    x, y = -r * math.sin(angle), r * math.cos(angle)  # right, ahead (cells)
    return c - y, c + x


def resize_to_height(img: np.ndarray, height: int) -> np.ndarray:
    """``img`` scaled (nearest neighbour) to ``height`` pixels, its aspect kept."""
    h, w = img.shape[:2]
    width = max(1, int(round(w * height / h)))
    return np.asarray(Image.fromarray(img).resize((width, height), Image.NEAREST))


def depth_image(depth: np.ndarray) -> np.ndarray:
    """A depth sensor reading ((H, W) or (H, W, 1), normalised to [0, 1]) as a viridis RGB image."""
    # lazy: matplotlib is heavy, for the colour map only
    import matplotlib

    d = np.clip(depth.reshape(depth.shape[:2]), 0.0, 1.0)
    return (matplotlib.colormaps["viridis"](d)[..., :3] * 255).astype(np.uint8)


def _topdown(grid, trajectory: Sequence[np.ndarray], goals, found: int, heading: float) -> np.ndarray:
    # lazy: sim.viz pulls in the navigation grid (scipy); video stays light
    from multion.sim.viz import topdown_image

    img = Image.fromarray(topdown_image(grid))
    h, w = grid.navigable.shape
    scale = PANEL / h
    img = img.resize((max(1, int(w * scale)), PANEL), Image.NEAREST)
    draw = ImageDraw.Draw(img)

    def px(p):
        r, c = grid.world_to_cell(np.asarray(p, float)[None])
        return float(c[0]) * scale, float(r[0]) * scale

    pts = [px(p) for p in trajectory]
    if len(pts) > 1:
        draw.line(pts, fill=(40, 110, 220), width=2)
    for j, g in enumerate(goals):
        x, y = px(g.position)
        col = tuple(int(v) for v in GOAL_COLORS_U8[g.class_id])
        draw.ellipse([x - 5, y - 5, x + 5, y + 5], fill=col, outline=(0, 0, 0))
        if j < found:
            draw.ellipse([x - 8, y - 8, x + 8, y + 8], outline=(0, 160, 0), width=2)
    x, y = pts[-1]
    fx, fz = -math.sin(heading), -math.cos(heading)  # forward in (x, z) for heading (left positive)
    draw.polygon(
        [
            (x + 9 * fx, y + 9 * fz),
            (x - 4 * fz - 3 * fx, y + 4 * fx - 3 * fz),
            (x + 4 * fz - 3 * fx, y - 4 * fx - 3 * fz),
        ],
        fill=(40, 110, 220),
    )
    return np.asarray(img)


def _egomap(
    crop: Dict[str, np.ndarray], true_point: Optional[Tuple[float, float]], pred_point: Optional[Tuple[float, float]]
) -> np.ndarray:
    occ, obj, seen = crop["occupancy"], crop["objects"], crop["seen"]
    s = occ.shape[0]
    img = np.zeros((s, s, 3), np.uint8)
    img[seen & (occ == 1)] = (170, 170, 170)
    img[seen & (occ == 2)] = (80, 80, 80)
    for k in range(len(GOAL_COLORS_U8)):
        img[seen & (obj == k + 1)] = GOAL_COLORS_U8[k]
    scale = PANEL / s
    im = Image.fromarray(img).resize((PANEL, PANEL), Image.NEAREST)
    draw = ImageDraw.Draw(im)
    c = (s // 2 + 0.5) * scale
    draw.polygon([(c, c - 7), (c - 5, c + 5), (c + 5, c + 5)], fill=(255, 255, 255))
    if true_point is not None:
        y, x = (true_point[0] + 0.5) * scale, (true_point[1] + 0.5) * scale
        draw.ellipse([x - 7, y - 7, x + 7, y + 7], outline=(0, 230, 0), width=2)
    if pred_point is not None:
        y, x = (pred_point[0] + 0.5) * scale, (pred_point[1] + 0.5) * scale
        draw.line([(x - 6, y - 6), (x + 6, y + 6)], fill=(255, 40, 40), width=3)
        draw.line([(x - 6, y + 6), (x + 6, y - 6)], fill=(255, 40, 40), width=3)
    return np.asarray(im)


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    bar = Image.new("RGB", (frame.shape[1], 22), (255, 255, 255))
    ImageDraw.Draw(bar).text((6, 5), text, fill=(0, 0, 0))
    return np.concatenate([frame, np.asarray(bar)], axis=0)


def compose(panels: Sequence[np.ndarray], text: str) -> np.ndarray:
    """Panels side by side (each PANEL px high, 4 px white gaps) over a caption."""
    gap = np.full((PANEL, 4, 3), 255, np.uint8)
    row: List[np.ndarray] = []
    for p in panels:
        row += [resize_to_height(p, PANEL) if p.shape[0] != PANEL else p, gap]
    return _caption(np.concatenate(row[:-1], axis=1), text)


def record(checkpoint: str, cfg: Any) -> Dict[str, Any]:
    """Play episode ``cfg.episode`` of ``cfg.split`` with the checkpoint; return frames and stats."""
    # lazy: torch and the env / checkpoint modules, for recording only; video stays light
    import torch

    from multion.sim.envs.env import make_vector_env
    from multion.train.acting import resolve_device
    from multion.train.checkpoint import (
        checkpoint_env_config,
        load_aux_heads,
        load_checkpoint_file,
        load_policy,
        to_torch,
    )

    ckpt = load_checkpoint_file(checkpoint)
    train_cfg = ckpt["config"]
    # The episodes of a split are the checkpoint's runs' (dataset.num_episodes of them, or the
    # episode file's): an index past them is refused before any episode is generated.
    data = dict(train_cfg.get("dataset") or {})
    available = int(data.get("num_episodes") or 0)
    if int(cfg.episode) < 0 or (not data.get("path") and int(cfg.episode) >= available):
        raise ValueError(
            f"episode={cfg.episode} is out of range: the checkpoint's runs have {available} episodes "
            f"per split (its dataset.num_episodes); valid: 0..{available - 1}"
        )
    env_cfg = checkpoint_env_config(ckpt, {"split": cfg.split, "num_episodes": int(cfg.episode) + 1})
    env = make_vector_env(env_cfg, num_envs=1, progress=False)
    if not 0 <= cfg.episode < len(env.episodes):
        raise ValueError(f"episode={cfg.episode} is out of range: split {cfg.split!r} has {len(env.episodes)} episodes")
    env.episodes = [env.episodes[int(cfg.episode)]]
    device = resolve_device(cfg.device)
    # lazy: train.lesions imports torch; video stays light
    from multion.train.lesions import apply_lesion, parse_lesion

    policy = apply_lesion(
        parse_lesion(cfg.get("lesion")), load_policy(ckpt, env, device, cfg.precision), env, ckpt["agent_name"]
    )
    heads = load_aux_heads(ckpt, policy.feature_size, device)
    oracle = env.task.oracle
    k_dir = oracle.cfg.num_direction_bins if oracle is not None else 12
    crop_size = oracle.cfg.crop_size if oracle is not None else 50

    obs, _ = env.reset(seed=int(cfg.seed))
    episode = env.task.episodes[0]
    grid = env.sim.navgrids[env.sim.scene_index[0]]
    state = policy.initial_state(1, device)
    start = torch.ones(1, 1, dtype=torch.bool, device=device)
    sampler = torch.Generator(device=device).manual_seed(int(cfg.seed))  # sampled actions: from seed
    frames, trajectory = [], [env.sim.positions[0].copy()]
    found, total_reward, info = 0, 0.0, {}
    max_steps = int(cfg.max_steps) if cfg.max_steps else 10**9
    with torch.no_grad():
        for t in range(max_steps):
            pos, head = env.sim.positions[0].copy(), float(env.sim.headings[0])
            out = policy({k: v.unsqueeze(0) for k, v in to_torch(obs, device).items()}, state, start)
            state, start = out.state, torch.zeros_like(start)
            logits = out.logits[0, 0]
            action = (
                int(logits.argmax())
                if cfg.deterministic
                else int(torch.multinomial(torch.softmax(logits.float(), -1), 1, generator=sampler))
            )
            feats = out.features[0]
            pred = p_obs = None
            if "direction" in heads and "distance" in heads:
                pred = bins_to_crop_point(
                    int(heads["direction"].head(feats).argmax()),
                    int(heads["distance"].head(feats).argmax()),
                    k_dir,
                    crop_size,
                    oracle is not None and bool(oracle.cfg.direction_bins_centered),
                )
            if "observed" in heads:
                p_obs = float(torch.softmax(heads["observed"].head(feats), -1)[0, 1])
            true_pt, panels = None, [obs["rgb"][0], depth_image(obs["depth"][0])]
            panels.append(_topdown(grid, trajectory, episode.goals, found, head))
            if oracle is not None:
                target = env.task.target_class[:1]
                lab = oracle.labels(pos[None], np.array([head]), target, envs=[0])
                if lab["observed"][0]:
                    vis = lab["seen"][0] & (lab["objects"][0] == target[0] + 1)
                    ii, jj = np.nonzero(vis)
                    true_pt = (float(ii.mean()), float(jj.mean()))
                panels.append(_egomap({k: lab[k][0] for k in ("occupancy", "objects", "seen")}, true_pt, pred))
            text = (
                f"step {t}  action {ACTION_NAMES[action]}  goals {found}/{episode.num_goals}  "
                f"reward {total_reward:+.2f}" + (f"  p(observed) {p_obs:.2f}" if p_obs is not None else "")
            )
            frames.append(compose(panels, text))
            obs, reward, term, trunc, infos = env.step(np.array([action]))
            total_reward += float(reward[0])
            if term[0] or trunc[0]:
                fin = infos.get("final_info", {})
                info = {k: float(fin[k][0]) for k in env.metrics if k in fin}
                break
            found = int(env.task.stats.goals_found[0])
            trajectory.append(env.sim.positions[0].copy())
    return {"frames": frames, "metrics": info, "episode_id": episode.episode_id, "reward": total_reward}


def write_video(path: str, frames: Sequence[np.ndarray], fps: int) -> None:
    # lazy: imageio is heavy, for writing a video only
    import imageio.v2 as imageio

    ext = os.path.splitext(path)[1].lower()
    if ext == ".gif":
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    elif ext == ".mp4":
        try:
            # lazy: optional: imageio-ffmpeg is not an install requirement
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ValueError(
                f"out={path}: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); or use a .gif"
            ) from None
        h, w = frames[0].shape[:2]
        pad = [np.pad(f, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255) for f in frames]
        imageio.mimsave(path, pad, fps=fps, macro_block_size=1)
    else:
        raise ValueError(f"out={path}: the video must end in .gif or .mp4")


def write_strip(path: str, frames: Sequence[np.ndarray], steps: Sequence[int]) -> List[int]:
    """A PNG of the frames at ``steps`` (clipped to the episode), stacked vertically."""
    chosen = sorted({min(max(int(s), 0), len(frames) - 1) for s in steps})
    Image.fromarray(np.concatenate([frames[s] for s in chosen], axis=0)).save(path)
    return chosen
