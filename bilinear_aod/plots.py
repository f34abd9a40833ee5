"""Pictures people would rather look at than read: trajectories on the view grid, curves.

Every function writes a PNG with matplotlib's Agg backend and returns its path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bilinear_aod.outcome import EpisodeOutcome  # noqa: E402
from bilinear_aod.scenes.grid import GRID, ViewGrid  # noqa: E402

__all__ = ['plot_trajectories']


def _unwrap_cols(cols: Sequence[int], n_cols: int) -> list[float]:
    """Column positions with wrap-around jumps unwrapped, so a path crossing 0 stays short."""
    out = [float(cols[0])]
    for c in cols[1:]:
        d = (c - out[-1]) % n_cols
        if d > n_cols / 2:
            d -= n_cols
        out.append(out[-1] + d)
    return out


def plot_trajectories(
    episodes: Sequence[EpisodeOutcome],
    identifiable: dict[str, np.ndarray],
    out: str | Path,
    title: str = '',
    max_panels: int = 6,
    per_panel: int = 4,
    grid: ViewGrid = GRID,
) -> Path:
    """Draw sample episodes as paths on the 7 x 18 view grid, one panel per scene.

    The background marks the views where the first target is identified (green) and, for
    several targets, where another one is (amber). Each path starts at a circle and ends at
    a star (success) or a cross (failure).

    :param episodes: evaluation episodes.
    :param identifiable: scene id -> ``(n_targets, n_views)`` bool identifiability.
    :param out: PNG path.
    :param title: figure title.
    :param max_panels: most scenes drawn.
    :param per_panel: episodes drawn per scene (spread over its start views).
    :param grid: the grid.
    :return: the path written.
    """
    scene_ids = sorted({e.scene_id for e in episodes})[:max_panels]
    n = max(len(scene_ids), 1)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 3.4 * rows), squeeze=False)
    colors = plt.get_cmap('tab10')
    for ax, sid in zip(axes.ravel(), scene_ids):
        ident = identifiable[sid]
        bg = np.ones((grid.n_rows, grid.n_cols, 3))
        other = ident[1:].any(axis=0) if ident.shape[0] > 1 else np.zeros(grid.n_views, bool)
        bg[other.reshape(grid.n_rows, grid.n_cols)] = (0.99, 0.85, 0.55)
        bg[ident[0].reshape(grid.n_rows, grid.n_cols)] = (0.62, 0.87, 0.62)
        ax.imshow(bg, origin='lower', extent=(-0.5, grid.n_cols - 0.5, -0.5, grid.n_rows - 0.5))
        eps = [e for e in episodes if e.scene_id == sid]
        pick = [eps[i] for i in np.linspace(0, len(eps) - 1, min(per_panel, len(eps))).astype(int)]
        for k, ep in enumerate(pick):
            rc = [grid.cell(v) for v in ep.views]
            ys = [r for r, _ in rc]
            xs = _unwrap_cols([c for _, c in rc], grid.n_cols)
            color = colors(k % 10)
            for dx in (-grid.n_cols, 0, grid.n_cols):  # draw wrapped copies at the edges
                ax.plot(np.array(xs) + dx, ys, '-', color=color, lw=1.8, alpha=0.9)
            ax.plot(xs[0], ys[0], 'o', color=color, ms=7, mec='black')
            ax.plot(
                xs[-1] % grid.n_cols,
                ys[-1],
                '*' if ep.success else 'X',
                color=color,
                ms=12 if ep.success else 9,
                mec='black',
            )
        ax.set_xlim(-0.5, grid.n_cols - 0.5)
        ax.set_ylim(-0.5, grid.n_rows - 0.5)
        ax.set_xticks(range(0, grid.n_cols, 3))
        ax.set_xticklabels([f'{c * 360 // grid.n_cols}' for c in range(0, grid.n_cols, 3)])
        ax.set_yticks(range(grid.n_rows))
        ax.set_yticklabels([f'{15 + 10 * r}' for r in range(grid.n_rows)])
        sr = np.mean([e.success for e in eps]) if eps else float('nan')
        ax.set_title(f'scene {sid}: SR {sr:.0%} over {len(eps)} starts', fontsize=10)
        ax.set_xlabel('azimuth (deg)')
        ax.set_ylabel('elevation (deg)')
    for ax in axes.ravel()[len(scene_ids) :]:
        ax.axis('off')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
