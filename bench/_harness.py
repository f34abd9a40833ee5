"""What every benchmark shares: the result row, side-by-side timing, the machine, the table.

Timing rule: every figure is a median (or percentile) of repetitions in which ours and the peer
alternate (A B A B ..., the order rotated each repetition), so that a machine that slows down
in the middle of a run slows both alike.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
import datetime as dt
from importlib import metadata
import math
import os
from pathlib import Path
import platform
import time
from typing import Any, Literal

import numpy as np

__all__ = [
    'SCALES',
    'Row',
    'Scale',
    'interleaved',
    'load_average',
    'machine_info',
    'markdown_table',
    'percentile_ms',
    'pick',
]

Scale = Literal['tiny', 'quick', 'full']
"""``tiny``: seconds, to check a benchmark still runs (tests); ``quick``: a minute or two per
benchmark, noisy; ``full``: the figures of ``bench/results.md``."""

SCALES: tuple[str, ...] = ('tiny', 'quick', 'full')


@dataclass
class Row:
    """One line of the results table: our figure, the peer's, their ratio and the goal."""

    bench: str
    """Benchmark name (``--only`` takes it)."""
    what: str
    """What is measured, e.g. ``decision latency p50, bilinear, batch 1``."""
    ours: float
    """Our figure, in :attr:`unit`."""
    peer_name: str
    """What we are compared with."""
    peer: float
    """The peer's figure, in :attr:`unit`."""
    unit: str
    """Unit of both figures, e.g. ``ms`` or ``updates/s``."""
    higher_is_better: bool
    """Whether a larger figure is better (rates) or worse (times)."""
    command: str
    """The command that measures this row."""
    goal: float | None = None
    """The goal as a minimum of :attr:`ratio` (``None``: no goal, for information)."""
    note: str = ''
    """What the figures need to be read right (sizes, settings, checks)."""

    @property
    def ratio(self) -> float:
        """Ours relative to the peer, above 1 when ours is better (speed-up)."""
        if self.peer <= 0 or self.ours <= 0 or not (math.isfinite(self.ours + self.peer)):
            return math.nan
        return self.ours / self.peer if self.higher_is_better else self.peer / self.ours

    @property
    def met(self) -> bool | None:
        """Whether the goal is met (``None`` without a goal)."""
        if self.goal is None:
            return None
        return bool(self.ratio >= self.goal)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, with ratio and verdict."""
        return {**asdict(self), 'ratio': self.ratio, 'met': self.met}


def interleaved(
    cases: Mapping[str, Callable[[], object]],
    repetitions: int,
    calls: int = 1,
    warmup: int = 1,
) -> dict[str, np.ndarray]:
    """Time callables side by side: each repetition runs every case ``calls`` times in turn.

    :param cases: name -> a callable that does one unit of work.
    :param repetitions: rounds; the order of the cases rotates by one each round.
    :param calls: consecutive calls per case per round (each call is timed).
    :param warmup: untimed calls of each case first.
    :return: name -> seconds of every timed call (``repetitions * calls`` values).
    """
    names = list(cases)
    for name in names:
        for _ in range(warmup):
            cases[name]()
    samples: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    for rep in range(repetitions):
        shift = rep % len(names)
        for name in names[shift:] + names[:shift]:
            fn = cases[name]
            out = samples[name]
            for _ in range(calls):
                t0 = clock()
                fn()
                out.append(clock() - t0)
    return {name: np.asarray(times) for name, times in samples.items()}


def percentile_ms(times: np.ndarray, q: float) -> float:
    """A percentile of call times, in milliseconds.

    :param times: seconds.
    :param q: percentile in ``[0, 100]``.
    :return: milliseconds.
    """
    return float(np.percentile(times, q) * 1e3)


def pick(scale: Scale, tiny: Any, quick: Any, full: Any) -> Any:
    """The setting for a scale.

    :param scale: the scale.
    :param tiny: value at ``tiny``.
    :param quick: value at ``quick``.
    :param full: value at ``full``.
    :return: the one that applies.
    """
    return {'tiny': tiny, 'quick': quick, 'full': full}[scale]


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return 'not installed'


def _cpu_model() -> str:
    fields: dict[str, str] = {}
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            key, _, value = line.partition(':')
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        return platform.processor() or platform.machine()
    flags = set(fields.get('flags', '').split())
    simd = [f for f in ('avx512f', 'avx2', 'fma') if f in flags]
    parts = [
        f'family {fields.get("cpu family", "?")} model {fields.get("model", "?")}',
        f'{float(fields.get("cpu MHz", "nan")):.0f} MHz',
        '/'.join(simd) or 'no AVX2',
    ]
    if 'hypervisor' in flags:
        parts.append('virtual machine')
    return f'{fields.get("model name", platform.machine())} ({", ".join(parts)})'


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as text."""
    try:
        return ', '.join(f'{x:.2f}' for x in os.getloadavg())
    except OSError:
        return 'unknown'


def machine_info() -> dict[str, str]:
    """The machine and software the figures come from.

    :return: name -> value, in display order.
    """
    import torch

    usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()
    return {
        'date': dt.datetime.now(dt.UTC).strftime('%Y-%m-%d %H:%M UTC'),
        'cpu': _cpu_model(),
        'cores': f'{os.cpu_count()} logical, {usable} usable by this process',
        'load average at start (1, 5, 15 min)': load_average(),
        'python': platform.python_version(),
        'torch': f'{torch.__version__} ({torch.get_num_threads()} threads by default)',
        'numpy': np.__version__,
        'onnxruntime': _version('onnxruntime'),
        'stable-baselines3': _version('stable-baselines3'),
        'cpprb': _version('cpprb'),
        'cyclonedds (python)': _version('cyclonedds'),
        'mcap': _version('mcap'),
        'gymnasium': _version('gymnasium'),
        'os': f'{platform.system()} {platform.release()}',
    }


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return 'n/a'
    if value == 0:
        return '0'
    digits = max(0, 2 - int(math.floor(math.log10(abs(value)))))
    return f'{value:,.{min(digits, 4)}f}'


def markdown_table(rows: list[Row]) -> str:
    """The results as a markdown table, one line per row.

    :param rows: the rows.
    :return: the table (header included).
    """
    lines = [
        '| benchmark | measured | ours | peer | peer figure | ratio (ours vs peer) | goal | '
        'met | command |',
        '|---|---|---:|---|---:|---:|---:|:---:|---|',
    ]
    for r in rows:
        better = 'higher' if r.higher_is_better else 'lower'
        goal = '' if r.goal is None else f'>= {_fmt(r.goal)}x'
        met = {None: '', True: 'yes', False: '**no**'}[r.met]
        what = f'{r.what} ({r.unit}, {better} is better)'
        if r.note:
            what += f'<br>{r.note}'
        lines.append(
            f'| {r.bench} | {what} | {_fmt(r.ours)} | {r.peer_name} | {_fmt(r.peer)} | '
            f'{_fmt(r.ratio)}x | {goal} | {met} | `{r.command}` |'
        )
    return '\n'.join(lines)
