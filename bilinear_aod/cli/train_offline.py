"""``bilinear-aod train-offline``: train a Q-network from recorded episode bags only."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import add_data_arg, add_json_arg, emit_json
from bilinear_aod.paths import default_data_dir

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train-offline`` verb.

    :param sub: the top-level subparsers.
    """
    from bilinear_aod.names import AOD_TASKS, BUDGET_NAMES

    p = sub.add_parser(
        'train-offline',
        help='train a DQN from recorded episode bags (no environment)',
        description="Rebuild (s, a, r, s', done) from the bags' /aod/image, /aod/next_view, "
        '/aod/episode and /aod/detection, fill the replay buffer with them and run DQN updates '
        'on that fixed data. Writes the same run folder as online training. With --data, '
        'the result is evaluated in-process on the unseen scenes beside the behaviour '
        'policies recorded in the bags.',
    )
    p.add_argument('--bags', nargs='+', type=Path, required=True, help='episode bags')
    p.add_argument('--task', default='aod-map', choices=AOD_TASKS)
    p.add_argument('--policy', required=True, choices=('linear', 'bilinear'))
    p.add_argument('--out', type=Path, required=True, help='run folder (must not hold a run)')
    p.add_argument('--budget', choices=BUDGET_NAMES, default='paper', help='network preset')
    p.add_argument('--updates', type=int, default=20_000, help='gradient updates (20,000)')
    p.add_argument('--sync', type=int, default=500, help='target sync period, updates (500)')
    p.add_argument('--batch-size', type=int, default=None, help='mini-batch (budget default)')
    p.add_argument('--image-size', type=int, default=None, help='observation side (budget)')
    p.add_argument('--behaviour', nargs='+', default=None, help='only these behaviour policies')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    add_data_arg(p)
    p.add_argument('--no-eval', action='store_true', help='skip the in-process evaluation')
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import torch

    from bilinear_aod.experiments import BUDGETS
    from bilinear_aod.nets import QNetConfig
    from bilinear_aod.train_offline import OfflineConfig, train_offline

    if args.threads:
        torch.set_num_threads(args.threads)
    missing = [str(b) for b in args.bags if not b.exists()]
    if missing:
        raise CliError(f'no such bag: {", ".join(missing)}')
    if (args.out / 'checkpoint.pt').exists():
        raise CliError(f'{args.out} already holds a run; choose another --out')
    budget = BUDGETS[args.budget]
    overrides: dict[str, Any] = {}
    if args.batch_size:
        overrides['batch_size'] = args.batch_size
    dqn = budget.dqn_config(args.task, args.seed, **overrides)
    net = QNetConfig.from_dict({**budget.net.to_dict(), 'kind': args.policy})
    cfg = OfflineConfig(
        updates=args.updates,
        target_sync_updates=args.sync,
        image_size=args.image_size or budget.image_size,
        policies=tuple(args.behaviour) if args.behaviour else None,
        progress=not args.json,
    )
    result = train_offline(args.bags, args.out, task=args.task, net=net, dqn=dqn, config=cfg)
    report: dict[str, Any] = {
        'run_dir': str(result.run_dir),
        'transitions': result.transitions,
        'episodes_by_policy': result.episodes_by_policy,
        'updates': cfg.updates,
    }
    if not args.no_eval:
        report['evaluation'] = _evaluate(args, result, cfg.image_size)
    if args.json:
        emit_json(report)
    else:
        print(
            f'trained {args.policy} on {result.transitions} transitions from '
            f'{sum(result.episodes_by_policy.values())} episodes '
            f'({", ".join(f"{k}: {v}" for k, v in result.episodes_by_policy.items())})'
        )
        for row in report.get('evaluation', []):
            print(
                f'  {row["policy"]:>10} on {row["split"]}: SR {row["sr"]:.1%}, '
                f'APL {row["apl"]:.2f}'
            )
        print(f'run folder: {result.run_dir}')
    return 0


def _evaluate(args: argparse.Namespace, result: Any, image_size: int) -> list[dict[str, Any]]:
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import QPolicy, make_baseline
    from bilinear_aod.evaluate import evaluate
    from bilinear_aod.experiments import task_variant

    data = args.data or default_data_dir()
    if not Path(data).exists():
        return []
    env = make_aod_env(
        data, split='unseen', variant=task_variant(args.task), image_size=image_size
    )
    learned = QPolicy(result.agent.greedy_policy(), f'offline-{args.policy}')
    rows = []
    for pol in (learned, make_baseline('random', env, 0), make_baseline('oracle', env)):
        rows.append(evaluate(env, pol, split='unseen').summary())
    return rows
