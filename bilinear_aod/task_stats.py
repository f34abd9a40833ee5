"""How hard the task is on a set of scenes, measured before anyone trains on it.

It scores scenes with :class:`~bilinear_aod.task.SceneTask`, so it sits above the task layer
and outside :mod:`bilinear_aod.scenes`.

For every scene and task variant: from how many views the targets are identified, how many
start views leave work to do, the oracle's shortest paths (in the variant's actions and in
single-cell grid moves), and the exact success rate and path length of the uniform random
policy. ``bilinear-aod scenes info`` prints these and draws a contact sheet of each scene.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bilinear_aod.scenes.bop import Scene
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.task import SceneTask, TaskConfig

__all__ = ['TaskStats', 'contact_sheet', 'dataset_stats', 'scene_stats', 'summarize']


@dataclass(frozen=True)
class TaskStats:
    """Statistics of one variant of the task on one scene (or pooled over scenes)."""

    variant: str
    """``map``, ``mop1`` or ``mop2``."""
    targets: tuple[int, ...]
    """Target object ids of the episodes."""
    n_views: int
    """Grid views."""
    identifiable_fraction: tuple[float, ...]
    """Per target, the fraction of views where the detector identifies it."""
    n_start_views: int
    """Views where not every target is identified: where episodes start."""
    unidentified_start_fraction: float
    """``n_start_views / n_views``."""
    oracle_success: float
    """Fraction of start views from which the oracle succeeds within the action limit."""
    oracle_actions: float
    """Oracle's mean number of actions (this variant's action space) from the start views."""
    oracle_moves: float
    """Oracle's mean number of single-cell grid moves from the start views."""
    oracle_moves_max: int
    """Longest oracle path in single-cell moves."""
    random_sr: float
    """Exact success rate of the uniform random policy over the start views."""
    random_apl: float
    """Random policy's mean path length over its successful episodes."""

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return asdict(self)


def _one(scene: Scene, targets: Sequence[int], cfg: TaskConfig) -> TaskStats:
    task = SceneTask(scene, targets, cfg)
    starts = task.start_views()
    single = SceneTask(scene, targets, TaskConfig(**{**asdict_shallow(cfg), 'max_step': 1}))
    lengths = np.array([task.oracle_length(int(v)) for v in starts])
    moves = np.array([single.oracle_length(int(v)) for v in starts])
    ok = (lengths >= 0) & (lengths <= cfg.max_actions)
    p_rand, len_rand = task.random_success()
    weights = p_rand / p_rand.sum() if p_rand.sum() > 0 else None
    return TaskStats(
        variant=cfg.variant,
        targets=task.targets,
        n_views=task.n_views,
        identifiable_fraction=tuple(float(f) for f in task.identifiable.mean(axis=1)),
        n_start_views=int(starts.size),
        unidentified_start_fraction=float(starts.size / task.n_views),
        oracle_success=float(ok.mean()) if starts.size else 1.0,
        oracle_actions=float(lengths[ok].mean()) if ok.any() else float('nan'),
        oracle_moves=float(moves[moves >= 0].mean()) if (moves >= 0).any() else float('nan'),
        oracle_moves_max=int(moves.max()) if moves.size else 0,
        random_sr=float(p_rand.mean()) if starts.size else 1.0,
        random_apl=float(np.nansum(len_rand * weights)) if weights is not None else float('nan'),
    )


def asdict_shallow(cfg: TaskConfig) -> dict[str, object]:
    """The fields of a task config, not recursing into nested dataclasses.

    :param cfg: the config.
    :return: field name -> value.
    """
    return {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}


def scene_stats(
    scene: Scene, targets: Sequence[int], variants: Iterable[str] = ('map', 'mop1')
) -> dict[str, TaskStats]:
    """Statistics of each variant on one scene.

    ``mop2`` has the statistics of ``mop1`` (the boxes change the input, not the task).

    :param scene: the scene.
    :param targets: the scene's target list (MAP target first).
    :param variants: variants to measure.
    :return: variant -> statistics.
    """
    out = {}
    for variant in variants:
        cfg = TaskConfig(variant=variant)
        out[variant] = _one(scene, cfg.episode_targets(targets), cfg)
    return out


def summarize(stats: Sequence[TaskStats]) -> dict[str, float]:
    """Pool the statistics of several scenes, weighting by start views.

    :param stats: one variant's statistics of several scenes.
    :return: pooled figures.
    """
    w = np.array([s.n_start_views for s in stats], dtype=float)
    total = w.sum()

    def avg(name: str) -> float:
        vals = np.array([getattr(s, name) for s in stats], dtype=float)
        keep = np.isfinite(vals)
        return float((vals[keep] * w[keep]).sum() / w[keep].sum()) if keep.any() else float('nan')

    n_views = sum(s.n_views for s in stats)
    return {
        'scenes': len(stats),
        'views': n_views,
        'start_views': int(total),
        'unidentified_start_fraction': float(total / n_views) if n_views else float('nan'),
        'identifiable_fraction': float(np.mean([np.mean(s.identifiable_fraction) for s in stats])),
        'oracle_success': avg('oracle_success'),
        'oracle_actions': avg('oracle_actions'),
        'oracle_moves': avg('oracle_moves'),
        'oracle_moves_max': max((s.oracle_moves_max for s in stats), default=0),
        'random_sr': avg('random_sr'),
        'random_apl': avg('random_apl'),
    }


def dataset_stats(
    dataset: Dataset, variants: Sequence[str] = ('map', 'mop1'), progress: bool = False
) -> dict[str, object]:
    """Statistics of every scene of a dataset, pooled per split.

    :param dataset: the dataset.
    :param variants: variants to measure.
    :param progress: show a progress bar.
    :return: ``{'scenes': {id: {...}}, 'splits': {split: {variant: pooled}}}``.
    """
    from tqdm import tqdm

    per_scene: dict[str, dict[str, TaskStats]] = {}
    for sid in tqdm(dataset.scene_ids, desc='scene stats', disable=not progress):
        per_scene[sid] = scene_stats(dataset.scene(sid), dataset.targets(sid), variants)
    splits: dict[str, dict[str, dict[str, float]]] = {}
    for split, ids in (*dataset.splits.items(), ('all', dataset.scene_ids)):
        if ids:
            splits[split] = {v: summarize([per_scene[s][v] for s in ids]) for v in variants}
    return {
        'scenes': {
            sid: {
                'views': len(dataset.scene(sid).views),
                'objects': list(dataset.scene(sid).object_ids),
                'targets': list(dataset.targets(sid)),
                'split': next((k for k, v in dataset.splits.items() if sid in v), None),
                **{v: st.as_dict() for v, st in per_scene[sid].items()},
            }
            for sid in dataset.scene_ids
        },
        'splits': splits,
    }


def contact_sheet(
    scene: Scene,
    targets: Sequence[int],
    out: str | Path,
    task: TaskConfig | None = None,
    thumb: int = 64,
) -> Path:
    """Draw the 126 views of a scene on the grid, framed by whether the targets are identified.

    Rows are elevations (75 degrees at the top), columns azimuths. A green frame: the MAP
    target (the first) is identified there; amber: another target is; no frame: none.

    :param scene: the scene.
    :param targets: its targets, MAP target first.
    :param out: PNG path.
    :param task: task settings (detector threshold).
    :param thumb: thumbnail side, pixels.
    :return: the path written.
    """
    import cv2
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    cfg = task or TaskConfig()
    st = SceneTask(scene, targets, cfg)
    grid = scene.grid
    pad = 3
    cell = thumb + 2 * pad
    sheet = np.full((grid.n_rows * cell, grid.n_cols * cell, 3), 255, dtype=np.uint8)
    for view in scene.views:
        img = cv2.resize(scene.image(view.index), (thumb, thumb), interpolation=cv2.INTER_AREA)
        r = grid.n_rows - 1 - view.row
        y, x = r * cell, view.col * cell
        if st.identifiable[0, view.index]:
            color = (40, 170, 60)
        elif st.identifiable[1:, view.index].any():
            color = (235, 160, 30)
        else:
            color = (255, 255, 255)
        sheet[y : y + cell, x : x + cell] = color
        sheet[y + pad : y + pad + thumb, x + pad : x + pad + thumb] = img
    fig_w = sheet.shape[1] / 100 + 1.2
    fig_h = sheet.shape[0] / 100 + 1.0
    fig, ax = plt.subplots(figsize=(fig_w, fig_h), dpi=100)
    ax.imshow(sheet, interpolation='nearest')
    ax.set_xticks([c * cell + cell / 2 for c in range(grid.n_cols)])
    ax.set_xticklabels(
        [f'{scene.views[c].azimuth_deg:.0f}' for c in range(grid.n_cols)], fontsize=7
    )
    ax.set_yticks([r * cell + cell / 2 for r in range(grid.n_rows)])
    ax.set_yticklabels(
        [
            f'{scene.views[(grid.n_rows - 1 - r) * grid.n_cols].elevation_deg:.0f}'
            for r in range(grid.n_rows)
        ],
        fontsize=7,
    )
    ax.set_xlabel('azimuth (deg)')
    ax.set_ylabel('elevation (deg)')
    frac = st.identifiable.mean(axis=1)
    names = ', '.join(f'obj {t}: {f:.0%}' for t, f in zip(st.targets, frac))
    ax.set_title(
        f'scene {scene.scene_id}: green = MAP target (obj {st.targets[0]}) identified, '
        f'amber = another target; identifiable {names}',
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
