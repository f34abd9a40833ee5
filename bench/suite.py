"""The benchmark suite: which benchmarks exist, running them, and ``bench/results.md``.

``bilinear-aod bench`` and ``make bench`` call :func:`run_suite` and :func:`write_results`.
Benchmarks run one after the other in this process (the graph and the async envs start their
own processes), with one torch thread unless ``threads`` says otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import importlib
from pathlib import Path
import time
from typing import Any

from bench._harness import Row, Scale, load_average, markdown_table

__all__ = ['BENCHMARKS', 'RESULTS', 'results_markdown', 'run_suite', 'write_results']

BENCHMARKS: dict[str, tuple[str, str]] = {
    'decision': ('bench.decision', 'batch-1 decision latency: ONNX Runtime vs eager PyTorch'),
    'training': ('bench.training', 'DQN updates/s at batch 64 vs Stable-Baselines3, FLOP rate'),
    'replay': ('bench.replay_per', 'prioritized replay sample + update per item vs cpprb'),
    'graph': ('bench.graph_rtt', 'graph step round trip vs a raw Cyclone DDS ping-pong'),
    'recorder': ('bench.recorder', 'BagWriter throughput vs the plain mcap writer'),
    'scaling': ('bench.scaling', 'vector env steps/s (1, 2, 4 envs); evaluation vs scenes'),
    'replay_eval': (
        'bench.replay_eval',
        'replay evaluation episodes/s through the four nodes vs in-process',
    ),
}
"""Name -> (module, what it measures), in running order."""

RESULTS = Path(__file__).resolve().parent / 'results.md'
"""Where the full run writes its table."""


def run_suite(
    names: Sequence[str],
    scale: Scale,
    cache: Path,
    threads: int = 1,
    on_rows: Callable[[str, list[Row], float], None] | None = None,
) -> list[Row]:
    """Run benchmarks in order.

    :param names: benchmark names (keys of :data:`BENCHMARKS`).
    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :param threads: torch threads during the run (restored afterwards).
    :param on_rows: called with each benchmark's name, rows and seconds when it is done.
    :return: every row, in order.
    :raises ValueError: for an unknown name.
    """
    import torch

    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f'unknown benchmarks {unknown}; known: {", ".join(BENCHMARKS)}')
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    rows: list[Row] = []
    try:
        for name in names:
            module: Any = importlib.import_module(BENCHMARKS[name][0])
            t0 = time.perf_counter()
            got = module.run(scale, cache)
            rows += got
            if on_rows is not None:
                on_rows(name, got, time.perf_counter() - t0)
    finally:
        torch.set_num_threads(before)
    return rows


def results_markdown(
    rows: list[Row], scale: Scale, info: dict[str, str], seconds: float, threads: int = 1
) -> str:
    """The text of ``bench/results.md``.

    :param rows: every row.
    :param scale: the scale they were measured at.
    :param info: :func:`~bench._harness.machine_info` of the run.
    :param seconds: how long the run took.
    :param threads: torch threads while measuring.
    :return: markdown.
    """
    info = {
        **info,
        'load average at end (1, 5, 15 min)': load_average(),
        'torch threads while measuring': str(threads),
    }
    met = [r for r in rows if r.met is True]
    missed = [r for r in rows if r.met is False]
    lines = [
        '# Benchmark results',
        '',
        f'Written by `bilinear-aod bench` (scale `{scale}`, {seconds / 60:.0f} min). Every '
        'figure is a median (or the percentile named) of repetitions in which ours and the '
        'peer alternate on the same machine in the same run. The ratio is ours relative to '
        'the peer, above 1 when ours is better; a goal is a minimum ratio. Rows without a goal '
        'are for information. Benchmarks are not tests: nothing here is checked in CI. The '
        'machine is shared (see the load averages): absolute figures move with the load of '
        'the other jobs, the side-by-side ratios much less.',
        '',
        '## Machine',
        '',
        *[f'- {k}: {v}' for k, v in info.items()],
        '',
        f'## Results ({len(met)} goals met, {len(missed)} not met)',
        '',
        markdown_table(rows),
        '',
        '## What each benchmark measures',
        '',
    ]
    for name in dict.fromkeys(r.bench for r in rows):
        module = importlib.import_module(BENCHMARKS[name][0])
        doc = ' '.join((module.__doc__ or '').split('\n\n')[0].split())
        lines += [f'- `{name}`: {doc} (source: `{module.__name__.replace(".", "/")}.py`)']
    lines.append('')
    return '\n'.join(lines)


def write_results(text: str, path: Path = RESULTS) -> Path:
    """Write the results file.

    :param text: from :func:`results_markdown`.
    :param path: where (default ``bench/results.md``).
    :return: the path.
    """
    path.write_text(text, encoding='utf-8')
    return path
