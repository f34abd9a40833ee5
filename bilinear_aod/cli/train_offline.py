"""``bilinear-aod train-offline``: train a Q-network from recorded episode bags only."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import add_compute_args, add_data_arg, add_json_arg, emit_json
from bilinear_aod.paths import default_data_dir

__all__ = ['BEST_LIVE_DIR', 'LIVE_SR', 'register']

BEST_LIVE_DIR = 'best_live'
"""The live-selected copy's folder when the bag selection holds ``best/``."""

LIVE_SR = 'select/sr_seen'
"""The live selection's metric: greedy SR on the seen scenes of the dataset."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train-offline`` verb.

    :param sub: the top-level subparsers.
    """
    from bilinear_aod.catalog import AOD_TASKS, BUDGET_NAMES, NETWORKS

    p = sub.add_parser(
        'train-offline',
        help='train a DQN from recorded episode bags (no environment)',
        description="Rebuild (s, a, r, s', done) from the bags' /aod/image, /aod/next_view, "
        '/aod/episode and /aod/detection, fill the replay buffer with them and run DQN updates '
        'on that fixed data. Writes the same run folder as online training. Model selection '
        'from the bags alone (--select-from-bags): a seeded share of the recorded episodes is '
        'held out of the replay buffer, and every --select-every updates the greedy policy is '
        "rolled out from each held-out episode's start view on the views the bags recorded "
        "(the task's moves are known; a move to a view never recorded counts as a failure); "
        'the best pessimistic SR is kept in OUT/best/. Live selection (--select-every alone, '
        'or --select-live beside the bag selection) plays the seen scenes of --data instead. '
        'With --data, the result is evaluated in-process on the unseen scenes beside the '
        'random and oracle policies.',
    )
    p.add_argument('--bags', nargs='+', type=Path, required=True, help='episode bags')
    p.add_argument('--task', default='aod-map', choices=AOD_TASKS)
    p.add_argument('--policy', required=True, choices=NETWORKS)
    p.add_argument('--out', type=Path, required=True, help='run folder (must not hold a run)')
    p.add_argument('--budget', choices=BUDGET_NAMES, default='paper', help='network preset')
    p.add_argument('--updates', type=int, default=20_000, help='gradient updates (20,000)')
    p.add_argument('--sync', type=int, default=500, help='target sync period, updates (500)')
    p.add_argument('--batch-size', type=int, default=None, help='mini-batch (budget default)')
    p.add_argument('--image-size', type=int, default=None, help='observation side (budget)')
    p.add_argument('--behaviour', nargs='+', default=None, help='only these behaviour policies')
    p.add_argument(
        '--namespace',
        default=None,
        help='graph namespace the bags were recorded in (default: the one each bag holds)',
    )
    p.add_argument(
        '--gamma', type=float, default=None, help='discount factor (default: the paper, 0.99)'
    )
    p.add_argument(
        '--select-every',
        type=int,
        default=None,
        help='every N updates, score the greedy policy and keep the best: alone, in-process '
        'on the seen scenes of --data into OUT/best/ (live selection); with '
        '--select-from-bags, on the held-out episodes into OUT/best/',
    )
    p.add_argument(
        '--select-from-bags',
        action='store_true',
        help='model selection from the bags alone: hold out --holdout of the episodes and keep '
        'the best pessimistic SR of their starts on the recorded views in OUT/best/ (needs '
        '--select-every; no dataset folder)',
    )
    p.add_argument(
        '--holdout',
        type=float,
        default=0.2,
        help='with --select-from-bags: share of the episodes held out of training (0.2)',
    )
    p.add_argument(
        '--holdout-by',
        choices=('episode', 'scene'),
        default='episode',
        help="with --select-from-bags: hold out that share of each behaviour's episodes, or "
        'every episode of that share of the scenes (default episode)',
    )
    p.add_argument(
        '--select-live',
        action='store_true',
        help='with --select-from-bags: also select live on the seen scenes of --data, into '
        'OUT/best_live/ (the two selections side by side)',
    )
    p.add_argument(
        '--select-stride',
        type=int,
        default=1,
        help='model selection from every k-th start view of each seen scene (default 1)',
    )
    p.add_argument(
        '--seed',
        type=int,
        default=0,
        help='seeds the network, the replay sampling and the held-out draw (default 0)',
    )
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    add_compute_args(p)
    add_data_arg(p)
    p.add_argument('--no-eval', action='store_true', help='skip the in-process evaluation')
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import torch

    from bilinear_aod.experiments import BUDGETS
    from bilinear_aod.nets import QNetConfig
    from bilinear_aod.train import BEST_DIR
    from bilinear_aod.train_offline import BAG_SR, OfflineConfig, train_offline

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.select_every is not None and args.select_every < 1:
        raise CliError('--select-every must be >= 1')
    if (args.select_from_bags or args.select_live) and args.select_every is None:
        raise CliError('--select-from-bags and --select-live need --select-every N')
    if args.select_live and not args.select_from_bags:
        raise CliError(
            '--select-live goes with --select-from-bags (alone, --select-every is live)'
        )
    if args.select_from_bags and not 0.0 < args.holdout < 1.0:
        raise CliError(
            f'--holdout must be a share strictly between 0 and 1 (e.g. 0.2), got {args.holdout}'
        )
    if args.select_stride < 1:
        raise CliError('--select-stride must be >= 1')
    if args.gamma is not None and not 0.0 < args.gamma <= 1.0:
        raise CliError(f'--gamma must be in (0, 1], got {args.gamma}')
    missing = [str(b) for b in args.bags if not b.exists()]
    if missing:
        raise CliError(f'no such bag: {", ".join(missing)}')
    if (args.out / 'checkpoint.pt').exists():
        raise CliError(f'{args.out} already holds a run; choose another --out')
    budget = BUDGETS[args.budget]
    overrides: dict[str, Any] = {}
    if args.batch_size:
        overrides['batch_size'] = args.batch_size
    if args.gamma is not None:
        overrides['gamma'] = args.gamma
    dqn = budget.dqn_config(args.task, args.seed, **overrides)
    net = QNetConfig.from_dict({**budget.net.to_dict(), 'kind': args.policy})
    image_size = args.image_size or budget.image_size
    live = bool(args.select_every) and (args.select_live or not args.select_from_bags)
    callback = _selection(args, image_size) if live else None
    copies: dict[str, str] = {}
    if args.select_from_bags:
        copies[BEST_DIR] = BAG_SR
    if live:
        copies[BEST_LIVE_DIR if args.select_from_bags else BEST_DIR] = LIVE_SR
    cfg = OfflineConfig(
        updates=args.updates,
        target_sync_updates=args.sync,
        log_every=args.select_every or 100,
        image_size=image_size,
        policies=tuple(args.behaviour) if args.behaviour else None,
        namespace=args.namespace,
        progress=not args.json,
        keep_best=copies or None,
        holdout=args.holdout if args.select_from_bags else 0.0,
        holdout_by=args.holdout_by,
        holdout_seed=args.seed,
    )
    result = train_offline(
        args.bags,
        args.out,
        task=args.task,
        net=net,
        dqn=dqn,
        config=cfg,
        eval_callback=callback,
        eval_every=args.select_every,
        device=args.device,
        precision=args.precision,
    )
    report: dict[str, Any] = {
        'run_dir': str(result.run_dir),
        'transitions': result.transitions,
        'episodes_by_policy': result.episodes_by_policy,
        'updates': cfg.updates,
        'best': result.best,
        'selection': {
            folder: {'metric': metric, **result.bests.get(folder, {})}
            for folder, metric in copies.items()
        },
        'holdout': result.holdout,
        'seconds': result.history[-1]['seconds'] if result.history else None,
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
        labels = {
            BAG_SR: 'best pessimistic SR of the held-out starts on the recorded views',
            LIVE_SR: 'best SR on the seen scenes (live)',
        }
        for folder, metric in copies.items():
            kept = result.bests.get(folder)
            if kept is not None:
                print(
                    f'  {folder}: {labels[metric]} after {kept["updates"]:.0f} updates '
                    f'(SR {kept[metric]:.1%}): {result.run_dir / folder}'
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
    from bilinear_aod.agents.checkpoint import load_policy

    learned = [QPolicy(result.agent.greedy_policy(), f'offline-{args.policy}')]
    for folder in result.bests:
        copy = load_policy(result.run_dir / folder)
        learned.append(QPolicy(copy, f'offline-{args.policy}-{folder.replace("_", "-")}'))
    rows = []
    for pol in (*learned, make_baseline('random', env, 0), make_baseline('oracle', env)):
        rows.append(evaluate(env, pol, split='unseen').summary())
    return rows


def _selection(args: argparse.Namespace, image_size: int) -> Any:
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import QPolicy
    from bilinear_aod.evaluate import evaluate
    from bilinear_aod.experiments import task_variant

    data = args.data or default_data_dir()
    if not Path(data).exists():
        raise CliError(f'--select-every needs the seen scenes: no dataset at {data}')
    env = make_aod_env(data, split='seen', variant=task_variant(args.task), image_size=image_size)

    def select(agent: Any, updates: int) -> dict[str, float]:
        result = evaluate(
            env, QPolicy(agent.greedy_policy()), split='seen', start_stride=args.select_stride
        )
        return {LIVE_SR: result.sr, 'select/apl_seen': result.apl}

    return select
