"""``bilinear-aod replay``: evaluate a policy through the four nodes on a recorded scene bag."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import (
    SIGTERM_STATUS,
    add_compose_arg,
    add_json_arg,
    add_namespace_arg,
    emit_json,
    until_sigterm,
)

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``replay`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'replay',
        help='evaluate a policy through the four nodes on a scene bag (no BOP folder)',
        description='Start the viewpoint server, detector stub, policy and episode recorder '
        'as separate processes over Cyclone DDS, all reading a scene bag (source=bag: every '
        'view and its ground truth, made by `bilinear-aod scenes to-bag`), run one episode '
        'from every start view of its scenes, record an episode bag and print SR and APL '
        'from it. Unless --no-compare, the same policy is also evaluated in-process on the '
        "scene bag's scenes and the episodes are compared one by one.",
    )
    p.add_argument('--bag', type=Path, required=True, help='the scene bag')
    p.add_argument(
        '--behaviour',
        choices=('checkpoint', 'oracle', 'random'),
        default='checkpoint',
        help='what drives the camera (default: a checkpoint)',
    )
    p.add_argument(
        '--checkpoint',
        type=Path,
        default=None,
        help='run folder of a trained policy (default: the shipped bilinear MAP checkpoint)',
    )
    p.add_argument(
        '--epsilon',
        type=float,
        default=0.0,
        help='probability of a random action instead of the behaviour (no comparison then)',
    )
    p.add_argument('--seed', type=int, default=0, help='seeds random and epsilon choices (0)')
    p.add_argument(
        '--split',
        choices=('seen', 'unseen', 'all'),
        default='all',
        help="which of the bag's scenes (default: all of them)",
    )
    p.add_argument('--scenes', nargs='+', default=(), help='only these scene ids')
    p.add_argument(
        '--episodes', type=int, default=0, help='only the first N episodes (default: all)'
    )
    p.add_argument(
        '--out',
        type=Path,
        default=None,
        help='the episode bag to record (default: bags/replay-<time>)',
    )
    p.add_argument('--no-compare', action='store_true', help='skip the in-process evaluation')
    add_namespace_arg(p)
    add_compose_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run)


def _fmt(value: Any, spec: str) -> str:
    return 'n/a' if value is None or value != value else format(value, spec)


def _print(result: dict[str, Any]) -> None:
    print()
    print('| policy | where | episodes | SR | APL | APL (all) |')
    print('|---|---|---:|---:|---:|---:|')
    rows = list(result['graph'])
    if 'in_process' in result:
        rows += [result['in_process'], *result['baselines']]
    for row in rows:
        count = row.get('counted', row.get('episodes'))
        print(
            f'| {row["policy"]} | {row["where"]} | {count} | {_fmt(row["sr"], ".1%")} | '
            f'{_fmt(row["apl"], ".2f")} | {_fmt(row["apl_all"], ".2f")} |'
        )
    print(
        f'\nbag: {result["bag"]} ({"intact" if result["bag_ok"] else "DAMAGED"}); '
        f'{result["seconds"]:.1f} s on domain {result["domain"]}'
    )
    if 'agree' in result:
        if result['agree']:
            print('graph and in-process episodes agree one by one')
        else:
            print(f'{len(result["mismatches"])} episodes differ from in-process evaluation')


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.runs.graph_runs import replay

    if args.episodes < 0:
        raise CliError('--episodes must be >= 0')
    if not 0.0 <= args.epsilon <= 1.0:
        raise CliError(f'--epsilon must be in [0, 1], got {args.epsilon}')
    if not args.bag.exists():
        raise CliError(f'no scene bag at {args.bag}; make one with `bilinear-aod scenes to-bag`')
    if args.checkpoint is not None and args.behaviour != 'checkpoint':
        raise CliError(f'--checkpoint is for --behaviour checkpoint, not {args.behaviour}')

    result = until_sigterm(
        lambda: replay(
            args.bag,
            behaviour=args.behaviour,
            checkpoint=args.checkpoint,
            epsilon=args.epsilon,
            seed=args.seed,
            split=args.split,
            scenes=tuple(args.scenes),
            episodes=args.episodes,
            out=args.out,
            compare=not args.no_compare,
            quiet=args.json,
            namespace=args.namespace,
            compose=args.compose,
        )
    )
    if result is None:
        return SIGTERM_STATUS
    if args.json:
        emit_json(result)
    else:
        _print(result)
    return 0 if result.get('agree', True) else 1
