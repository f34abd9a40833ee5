"""``bilinear-aod reproduce table1|fig5``: the paper's comparison, with seeds and intervals."""

from __future__ import annotations

import argparse
from pathlib import Path
import shlex
import sys

from bilinear_aod.cli._common import add_data_arg, add_json_arg, emit_json

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` verb.

    :param sub: the top-level subparsers.
    """
    from bilinear_aod.names import BUDGET_NAMES

    p = sub.add_parser(
        'reproduce',
        help="reproduce the paper's Table 1 (AOD) or Fig. 5 (Grid World)",
        description='Train every method with several seeds and report mean and 95% '
        'bootstrap intervals as a markdown report with PNG plots. Budgets: tiny (CI, '
        'minutes), small (two CPU cores, 2-4 hours for table1), paper (needs a GPU). '
        'Runs are cached in OUT/runs/: rerunning continues an interrupted reproduction.',
    )
    p.add_argument('what', choices=('table1', 'fig5'))
    p.add_argument('--budget', choices=BUDGET_NAMES, default='tiny')
    p.add_argument('--out', type=Path, required=True, help='output folder')
    add_data_arg(p)
    p.add_argument('--seeds', type=int, nargs='+', default=None, help='seeds (budget default)')
    p.add_argument(
        '--variants', nargs='+', default=['map', 'mop1', 'mop2'], choices=['map', 'mop1', 'mop2']
    )
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import torch

    from bilinear_aod.experiments import BUDGETS
    from bilinear_aod.reproduce import reproduce_fig5, reproduce_table1

    if args.threads:
        torch.set_num_threads(args.threads)
    budget = BUDGETS[args.budget]
    command = 'bilinear-aod ' + ' '.join(shlex.quote(a) for a in sys.argv[1:])
    if args.what == 'table1':
        result = reproduce_table1(
            budget,
            args.out,
            data=args.data,
            variants=args.variants,
            seeds=args.seeds,
            progress=not args.json,
            command=command,
        )
    else:
        result = reproduce_fig5(
            budget, args.out, seeds=args.seeds, progress=not args.json, command=command
        )
    if args.json:
        emit_json(result)
    else:
        print((args.out / 'report.md').read_text())
    return 0
