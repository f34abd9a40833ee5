"""``bilinear-aod reproduce table1|fig5``: the paper's comparison, with seeds and intervals."""

from __future__ import annotations

import argparse
from pathlib import Path
import shlex
import sys

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import add_compute_args, add_data_arg, add_json_arg, emit_json
from bilinear_aod.executor import EXECUTORS

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` verb.

    :param sub: the top-level subparsers.
    """
    from bilinear_aod.catalog import BUDGET_NAMES, GRIDWORLD_TASKS, NETWORKS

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
    p.add_argument(
        '--tasks',
        nargs='+',
        default=list(GRIDWORLD_TASKS),
        choices=GRIDWORLD_TASKS,
        help='fig5: the Grid Worlds to train (both); runs of others already in OUT are reported '
        'too',
    )
    p.add_argument(
        '--networks',
        nargs='+',
        default=list(NETWORKS),
        choices=NETWORKS,
        help='fig5: the networks to train (both); finished runs of others already in OUT are '
        'reported too',
    )
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    add_compute_args(p)
    p.add_argument(
        '--executor',
        choices=EXECUTORS,
        default='local',
        help='local: every run here, one after another (the default); ray: every run a Ray '
        'task (see docs/scale-out.md)',
    )
    p.add_argument(
        '--address',
        default=None,
        help='Ray cluster to join (HOST:PORT, or auto); default: start a Ray on this machine',
    )
    p.add_argument(
        '--cpus-per-run',
        type=float,
        default=1.0,
        help='CPUs each Ray task reserves, also its torch threads (1)',
    )
    p.add_argument(
        '--gpus-per-run', type=float, default=0.0, help='GPUs each Ray task reserves (0)'
    )
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import torch

    from bilinear_aod.compute import resolve_compute
    from bilinear_aod.executor import ExecutorConfig
    from bilinear_aod.experiments import BUDGETS
    from bilinear_aod.reproduce import reproduce_fig5, reproduce_table1

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        executor = ExecutorConfig(
            args.executor, args.address, args.cpus_per_run, args.gpus_per_run
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.executor == 'local' or args.address is None:
        # checked here, where the runs will be; a cluster's workers check their own
        compute = resolve_compute(args.device, args.precision)
        if not args.json:
            print(compute.describe(), file=sys.stderr)
    runs_on = {'executor': executor, 'device': args.device, 'precision': args.precision}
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
            **runs_on,
        )
    else:
        result = reproduce_fig5(
            budget,
            args.out,
            tasks=args.tasks,
            policies=args.networks,
            seeds=args.seeds,
            progress=not args.json,
            command=command,
            **runs_on,
        )
    if args.json:
        emit_json(result)
    else:
        print((args.out / 'report.md').read_text())
    if result.get('failed'):
        names = ', '.join(f['run'] for f in result['failed'])
        print(f'reproduce: {len(result["failed"])} run(s) failed: {names}', file=sys.stderr)
        return 1
    return 0
