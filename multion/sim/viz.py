"""Pictures of the world: RGB, depth and a top-down map of the navigable grid (matplotlib, Agg)."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from multion.sim.navigation import NavGrid, forward_vectors
from multion.sim.scene import GOAL_COLORS_U8, GoalObject


def topdown_image(grid: NavGrid) -> np.ndarray:
    """(H, W, 3) uint8 map of the grid: navigable light, blocked dark (row = +z, col = +x)."""
    img = np.full(grid.navigable.shape + (3,), 60, dtype=np.uint8)
    img[grid.navigable] = (235, 235, 235)
    return img


def save_overview(
    path: str,
    rgb: np.ndarray,
    depth: np.ndarray,
    grid: NavGrid,
    position: np.ndarray,
    heading: float,
    objects: Sequence[GoalObject] = (),
    title: Optional[str] = None,
    max_depth: float = 10.0,
) -> None:
    """Write a PNG with the agent's RGB and depth views beside the top-down map."""
    # lazy: matplotlib is heavy, and its Agg backend is set before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    # lazy: pyplot only after matplotlib.use("Agg") above
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    axes[0].imshow(rgb)
    axes[0].set_title("RGB")
    im = axes[1].imshow(np.where(depth > 0, depth, np.nan), cmap="viridis", vmin=0, vmax=max_depth)
    axes[1].set_title("depth (m, z-distance)")
    fig.colorbar(im, ax=axes[1], fraction=0.046, pad=0.04)
    ax = axes[2]
    h, w = grid.navigable.shape
    cs = grid.cell_size
    x0, z0 = grid.origin
    extent = (x0 - cs / 2, x0 + (w - 0.5) * cs, z0 + (h - 0.5) * cs, z0 - cs / 2)
    ax.imshow(topdown_image(grid), extent=extent)
    for obj in objects:
        c = GOAL_COLORS_U8[obj.class_id] / 255.0
        ax.add_patch(plt.Circle((obj.position[0], obj.position[2]), 0.2, color=c, ec="k", lw=1))
    f = forward_vectors(np.array([heading]))[0]
    ax.arrow(position[0], position[2], 0.6 * f[0], 0.6 * f[2], width=0.08, color="tab:blue", length_includes_head=True)
    ax.plot(position[0], position[2], "o", color="tab:blue", ms=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("navigable grid (top-down), agent and goals")
    for a in axes[:2]:
        a.set_xticks([])
        a.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
