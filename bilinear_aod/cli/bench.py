"""``bilinear-aod bench``: the benchmarks of ``bench/``, ours beside a peer, into a table.

The benchmarks live in the source checkout (``bench/``, with the ``[bench]`` extra:
stable-baselines3, cpprb, onnxruntime), not in the installed package; this verb finds them
next to the package it runs from.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import add_json_arg, emit_json

__all__ = ['BENCH_NAMES', 'load_suite', 'register']

BENCH_NAMES: tuple[str, ...] = (
    'decision',
    'training',
    'replay',
    'graph',
    'recorder',
    'scaling',
    'replay_eval',
)
"""The benchmarks, in running order (``bench.suite.BENCHMARKS`` has the same keys)."""

_REPO = Path(__file__).resolve().parents[2]


def load_suite() -> Any:
    """Import ``bench.suite`` from the source checkout this package belongs to.

    :return: the module.
    :raises CliError: when the package is not run from a checkout with ``bench/``.
    """
    if not (_REPO / 'bench' / 'suite.py').is_file():
        raise CliError(
            f'no bench/ folder beside the package ({_REPO}): the benchmarks are part of the '
            'source checkout; run them from a clone (make bench)'
        )
    if str(_REPO) not in sys.path:
        sys.path.insert(0, str(_REPO))
    import bench.suite

    return bench.suite


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'bench',
        help='benchmarks against a peer (SB3, cpprb, raw DDS, mcap), side by side',
        description='Run the benchmarks of bench/ (source checkout, pip install -e .[bench]): '
        'each measures ours and a peer alternately on this machine and prints a table of '
        'both figures, their ratio, the goal and the command. A full run of every benchmark '
        'writes bench/results.md. Benchmarks report; they check nothing.',
    )
    p.add_argument(
        '--only',
        nargs='+',
        metavar='NAME',
        choices=BENCH_NAMES,
        default=None,
        help=f'run these benchmarks only: {", ".join(BENCH_NAMES)} (default: all)',
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        '--quick', action='store_true', help='fewer repetitions: minutes, noisier figures'
    )
    size.add_argument(
        '--scale',
        choices=('tiny', 'quick', 'full'),
        default='full',
        help='tiny: seconds, to check that the benchmarks run; quick; full (default)',
    )
    p.add_argument(
        '--out',
        type=Path,
        default=None,
        help='markdown file to write (default: bench/results.md for a full run of every '
        'benchmark, none otherwise)',
    )
    p.add_argument(
        '--cache',
        type=Path,
        default=None,
        help='folder of the generated benchmark datasets (default: $BILINEAR_AOD_BENCH_CACHE '
        'or <tmp>/bilinear_aod_bench)',
    )
    p.add_argument(
        '--threads', type=int, default=1, help='torch threads while measuring (default 1)'
    )
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import os

    suite = load_suite()
    from bench._data import default_cache
    from bench._harness import machine_info, markdown_table

    if args.threads < 1:
        raise CliError(f'--threads must be at least 1, got {args.threads}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    scale = 'quick' if args.quick else args.scale
    names = list(args.only or BENCH_NAMES)
    cache = args.cache or default_cache()
    out = args.out
    if out is None and scale == 'full' and args.only is None:
        out = suite.RESULTS
    info = machine_info()
    t0 = time.perf_counter()

    def progress(name: str, rows: list[Any], seconds: float) -> None:
        if not args.json:
            print(f'\n{name} ({seconds:.0f} s)\n{markdown_table(rows)}', flush=True)

    rows = suite.run_suite(names, scale, cache, threads=args.threads, on_rows=progress)
    seconds = time.perf_counter() - t0
    if out is not None:
        text = suite.results_markdown(rows, scale, info, seconds, args.threads)
        suite.write_results(text, out)
    if args.json:
        emit_json({'scale': scale, 'machine': info, 'rows': [r.as_dict() for r in rows]})
        return 0
    print(f'\nall ({seconds / 60:.1f} min, scale {scale})\n{markdown_table(rows)}')
    if out is not None:
        print(f'\nwrote {out}')
    return 0
