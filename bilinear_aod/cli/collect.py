"""``bilinear-aod collect``: record behaviour episodes through the four nodes for training."""

from __future__ import annotations

import argparse
from pathlib import Path

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import (
    SIGTERM_STATUS,
    add_compose_arg,
    add_json_arg,
    add_namespace_arg,
    emit_json,
    until_sigterm,
)
from bilinear_aod.paths import DEFAULT_DATA_HELP, default_data_dir

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``collect`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'collect',
        help='record behaviour episodes (random, oracle, a checkpoint) through the four nodes',
        description='Start the four nodes as separate processes over Cyclone DDS and let the '
        'policy run N seeded random (scene, start view) draws of a split with the behaviour '
        'asked for (optionally epsilon-noisy), recording every topic into an episode bag for '
        '`bilinear-aod train-offline`.',
    )
    p.add_argument(
        '--behaviour',
        choices=('random', 'oracle', 'checkpoint'),
        required=True,
        help='the behaviour policy',
    )
    p.add_argument(
        '--epsilon',
        type=float,
        default=0.0,
        help='probability of a uniformly random action instead of the behaviour (default 0)',
    )
    p.add_argument(
        '--checkpoint', type=Path, default=None, help='run folder for --behaviour checkpoint'
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        '--data', type=Path, default=None, help=f'dataset root (default: {DEFAULT_DATA_HELP})'
    )
    where.add_argument('--scene-bag', type=Path, default=None, help='a scene bag instead')
    p.add_argument('--split', choices=('seen', 'unseen', 'all'), default='seen')
    p.add_argument('--scenes', nargs='+', default=(), help='only these scene ids of the split')
    p.add_argument(
        '--variant',
        choices=('map', 'mop1', 'mop2'),
        default='map',
        help='task variant of random and oracle (a checkpoint has its own; default map)',
    )
    p.add_argument('--episodes', type=int, required=True, help='number of episodes')
    p.add_argument('--seed', type=int, default=0, help='seeds the schedule and the choices')
    p.add_argument(
        '--out', type=Path, default=None, help='the bag to record (default: bags/collect-<time>)'
    )
    add_namespace_arg(p)
    add_compose_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.runs.graph_runs import collect

    if args.episodes < 1:
        raise CliError('--episodes must be >= 1')
    if not 0.0 <= args.epsilon <= 1.0:
        raise CliError(f'--epsilon must be in [0, 1], got {args.epsilon}')
    if args.behaviour == 'checkpoint' and args.checkpoint is None:
        raise CliError('--behaviour checkpoint needs --checkpoint RUN')
    if args.checkpoint is not None and args.behaviour != 'checkpoint':
        raise CliError(f'--checkpoint is for --behaviour checkpoint, not {args.behaviour}')
    data = None
    if args.scene_bag is None:
        data = args.data or default_data_dir()
        if not data.exists():
            raise CliError(f'no dataset at {data}; make one with `bilinear-aod scenes synth`')
    elif not args.scene_bag.exists():
        raise CliError(f'no scene bag at {args.scene_bag}')

    result = until_sigterm(
        lambda: collect(
            behaviour=args.behaviour,
            episodes=args.episodes,
            data=data,
            scene_bag=args.scene_bag,
            checkpoint=args.checkpoint,
            epsilon=args.epsilon,
            split=args.split,
            scenes=tuple(args.scenes),
            variant=args.variant,
            seed=args.seed,
            out=args.out,
            quiet=args.json,
            namespace=args.namespace,
            compose=args.compose,
        )
    )
    if result is None:
        return SIGTERM_STATUS
    if args.json:
        emit_json(result)
        return 0
    for row in result['graph']:
        sr = 'n/a' if row['sr'] is None else f'{row["sr"]:.1%}'
        apl = 'n/a' if row['apl'] is None else f'{row["apl"]:.2f}'
        print(
            f'{row["policy"]}: {row["episodes"]} episodes ({row["counted"]} counted), '
            f'SR {sr}, APL {apl}'
        )
    print(
        f'bag: {result["bag"]} ({"intact" if result["bag_ok"] else "DAMAGED"}), '
        f'{result["trainable"]} trainable episodes, {result["transitions"]} transitions, '
        f'{result["seconds"]:.1f} s'
    )
    print(f'next: bilinear-aod train-offline --bags {result["bag"]} --policy bilinear --out RUN')
    return 0
