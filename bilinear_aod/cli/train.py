"""``bilinear-aod train``: train a linear or bilinear dueling DQN online."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import add_compute_args, add_data_arg, add_json_arg, emit_json
from bilinear_aod.paths import default_data_dir

__all__ = ['load_config_file', 'register']

_SECTIONS = ('dqn', 'net', 'train')


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train`` verb.

    :param sub: the top-level subparsers.
    """
    from bilinear_aod.catalog import BUDGET_NAMES, NETWORKS, TASKS

    p = sub.add_parser(
        'train',
        help='train a linear or bilinear dueling DQN on an AOD or Grid World task',
        description='Train a dueling DQN online. AOD tasks train on the seen scenes of the '
        'dataset. The run folder gets checkpoint.pt + config.json (state_dict and JSON '
        "config), episodes.csv, eval.csv and TensorBoard logs (tb/). Settings: the paper's "
        'by default, a --budget preset, then --config FILE (YAML or JSON with sections dqn, '
        'net, train), then the flags.',
    )
    p.add_argument('--task', required=True, choices=TASKS)
    p.add_argument('--policy', required=True, choices=NETWORKS)
    add_data_arg(p)
    p.add_argument('--out', type=Path, required=True, help='run folder (must not hold a run)')
    p.add_argument('--budget', choices=BUDGET_NAMES, default='paper', help='preset (paper)')
    p.add_argument('--config', type=Path, default=None, help='YAML or JSON settings file')
    p.add_argument('--seed', type=int, default=0, help='seed of weights, exploration, episodes')
    p.add_argument('--episodes', type=int, default=None, help='training episodes')
    p.add_argument('--image-size', type=int, default=None, help='observation side, pixels')
    p.add_argument('--eval-every', type=int, default=None, help='greedy evaluation period')
    p.add_argument(
        '--eval-split',
        choices=('seen', 'unseen'),
        default='seen',
        help='scenes of the periodic evaluation (default seen: select models on seen scenes)',
    )
    p.add_argument(
        '--eval-episodes', type=int, default=100, help='episodes per periodic evaluation (100)'
    )
    p.add_argument(
        '--keep-best',
        action='store_true',
        help='also keep the checkpoint with the best periodic evaluation in OUT/best/',
    )
    p.add_argument('--resume', action='store_true', help='continue the run in --out')
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    add_compute_args(p)
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_json_arg(p)
    p.set_defaults(func=_run)


def load_config_file(path: Path) -> dict[str, dict[str, Any]]:
    """Read a settings file: sections ``dqn``, ``net``, ``train`` (and ``image_size``).

    :param path: YAML or JSON file.
    :return: the sections.
    :raises CliError: for a missing or malformed file or unknown sections.
    """
    import yaml

    if not path.is_file():
        raise CliError(f'{path}: config file does not exist')
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8')) or {}
    except yaml.YAMLError as exc:
        raise CliError(f'{path}: malformed YAML/JSON: {exc}') from None
    if not isinstance(data, dict):
        raise CliError(f'{path}: expected a mapping with sections {", ".join(_SECTIONS)}')
    unknown = sorted(set(data) - set(_SECTIONS) - {'image_size'})
    if unknown:
        raise CliError(f'{path}: unknown sections {unknown}; expected {", ".join(_SECTIONS)}')
    for key in _SECTIONS:
        if not isinstance(data.get(key, {}), dict):
            raise CliError(f'{path}: section {key!r} must be a mapping')
    return data


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from bilinear_aod.compute import resolve_compute
    from bilinear_aod.experiments import BUDGETS, env_factory, make_env, task_family
    from bilinear_aod.nets import QNetConfig
    from bilinear_aod.train import make_greedy_eval, train

    budget = BUDGETS[args.budget]
    file_cfg = load_config_file(args.config) if args.config else {}
    image_size = (
        args.image_size or file_cfg.get('image_size') or budget.observation_size(args.task)
    )
    env_options = budget.env_options(args.task)
    try:
        net = QNetConfig.from_dict(
            {**budget.net_config(args.task, args.policy).to_dict(), **file_cfg.get('net', {})}
        )
        net = replace(net, kind=args.policy)
        dqn = budget.dqn_config(args.task, args.seed, **file_cfg.get('dqn', {}))
        train_over: dict[str, Any] = dict(file_cfg.get('train', {}))
        if args.episodes is not None:
            train_over['episodes'] = args.episodes
        if args.eval_every is not None:
            train_over['eval_every'] = args.eval_every
        if args.threads is not None:
            train_over['torch_threads'] = args.threads
        if args.keep_best:
            train_over['keep_best'] = 'eval/success_rate'
        train_over['progress'] = not (args.no_progress or args.json)
        config = budget.train_config(args.task, **train_over)
    except (TypeError, ValueError) as exc:
        raise CliError(f'bad settings: {exc}') from None
    data = None
    if task_family(args.task) == 'aod':
        data = args.data or default_data_dir()
        if not Path(data).exists():
            raise CliError(
                f'{data}: no dataset; make one with: bilinear-aod scenes synth --out {data}'
            )
    eval_cb = None
    if config.eval_every:
        # Grid World has one layout: its evaluation runs on the training world.
        split = args.eval_split if data is not None else 'seen'
        eval_cb = make_greedy_eval(
            lambda: make_env(args.task, data, split, image_size, **env_options),
            episodes=args.eval_episodes,
        )
    if args.resume and (args.out / 'checkpoint.pt').exists():
        from bilinear_aod.agents.checkpoint import read_run_config

        saved = read_run_config(args.out)
        if saved.task != args.task or saved.net.kind != args.policy:
            raise CliError(
                f'{args.out} is a {saved.net.kind} run on {saved.task}, not {args.policy} on '
                f'{args.task}; resume it with --task {saved.task} --policy {saved.net.kind}'
            )
    if (args.out / 'checkpoint.pt').exists() and not args.resume:
        raise CliError(
            f'{args.out} already holds a run; pass --resume to continue it (with a larger '
            '--episodes) or choose another --out'
        )
    compute = resolve_compute(args.device, args.precision)
    if not args.json:
        print(compute.describe(), file=sys.stderr)
    result = train(
        env_factory(args.task, data, image_size, **env_options),
        args.out,
        task=args.task,
        dqn=None if args.resume and not file_cfg.get('dqn') else dqn,
        net=None if args.resume else net,
        config=config,
        eval_callback=eval_cb,
        resume=args.resume,
        device=args.device,
        precision=args.precision,
    )
    summary = {
        'run_dir': str(result.run_dir),
        'task': args.task,
        'policy': args.policy,
        'episodes': result.episodes,
        'resumed': result.resumed,
        'device': compute.device,
        'precision': compute.precision,
        'last_100_success': _tail_mean(result.history, 'charts/success'),
        'last_100_return': _tail_mean(result.history, 'charts/episodic_return'),
    }
    if args.json:
        emit_json(summary)
    else:
        print(json.dumps(summary, indent=2))
        if task_family(args.task) == 'aod':
            print(f'next: bilinear-aod evaluate --checkpoint {result.run_dir} --split unseen')
    return 0


def _tail_mean(rows: list[dict[str, float]], key: str, n: int = 100) -> float:
    vals = [r[key] for r in rows[-n:] if key in r]
    return float(sum(vals) / len(vals)) if vals else float('nan')
