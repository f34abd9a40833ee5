"""Synthetic datasets the benchmarks run on, generated once into a cache folder."""

from __future__ import annotations

import os
from pathlib import Path
import tempfile

__all__ = ['default_cache', 'synth_dataset']


def default_cache() -> Path:
    """``$BILINEAR_AOD_BENCH_CACHE``, else ``<tmp>/bilinear_aod_bench``."""
    env = os.environ.get('BILINEAR_AOD_BENCH_CACHE', '').strip()
    return Path(env) if env else Path(tempfile.gettempdir()) / 'bilinear_aod_bench'


def synth_dataset(
    cache: Path, n_scenes: int, image_size: int = 64, image_height: int | None = None
) -> Path:
    """A synthetic dataset of ``n_scenes`` scenes, all in the unseen split (made if missing).

    The 126 grid views only (``azimuth_step_deg=20``).

    :param cache: folder of the cached datasets.
    :param n_scenes: number of scenes.
    :param image_size: image width (and height, unless ``image_height``), pixels.
    :param image_height: image height, pixels (``None``: square).
    :return: the dataset root.
    """
    from bilinear_aod.scenes.synth import SynthConfig, generate_dataset

    shape = f'{image_size}' if image_height is None else f'{image_size}x{image_height}'
    root = cache / f'synth-{n_scenes}x{shape}'
    if not (root / 'splits.json').is_file():
        print(f'generating {n_scenes} synthetic {shape} px scenes in {root} ...', flush=True)
        cfg = SynthConfig(
            n_scenes=n_scenes,
            n_seen=0,
            image_size=image_size,
            image_height=image_height,
            azimuth_step_deg=20.0,
        )
        generate_dataset(root, cfg, jobs=1, progress=False)
    return root
