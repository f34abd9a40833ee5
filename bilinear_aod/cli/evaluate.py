"""``bilinear-aod evaluate``: SR and APL of a checkpoint or a baseline on a split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bilinear_aod.catalog import BASELINE_NAMES, BLIND_KINDS
from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import (
    add_compute_args,
    add_data_arg,
    add_json_arg,
    emit_json,
    jsonable,
)
from bilinear_aod.paths import default_data_dir

__all__ = ['register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``evaluate`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'evaluate',
        help='SR and APL of a checkpoint or a baseline policy on a split',
        description='Run one episode from every start view of every scene of a split and '
        'report the success rate (SR) and average path length (APL), with the oracle, random '
        'and image-blind baselines (fitted on the seen split) beside a checkpoint.',
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument('--checkpoint', type=Path, help='run folder or checkpoint file')
    who.add_argument(
        '--policy',
        choices=BASELINE_NAMES,
        help='a baseline policy: oracle, random, or an image-blind one fitted on the seen '
        'split (sweep, open-loop, open-loop-rot)',
    )
    add_data_arg(p)
    p.add_argument('--split', default='unseen', choices=('seen', 'unseen', 'all'))
    p.add_argument(
        '--variant',
        choices=('map', 'mop1', 'mop2'),
        default=None,
        help="task variant (default: the checkpoint's, or map)",
    )
    p.add_argument('--image-size', type=int, default=None, help='observation side (default 64)')
    p.add_argument('--seed', type=int, default=0, help='seed of the random policy (default 0)')
    p.add_argument(
        '--no-baselines',
        action='store_true',
        help='with --checkpoint: skip the oracle, random and blind baselines',
    )
    p.add_argument(
        '--out', type=Path, default=None, help='folder for eval.json, eval.md, trajectories.png'
    )
    add_compute_args(p, default_device='cpu')
    add_json_arg(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import QPolicy, make_baseline
    from bilinear_aod.envs.blind import split_tasks
    from bilinear_aod.evaluate import evaluate, markdown_table
    from bilinear_aod.scenes.dataset import load_dataset

    data = args.data or default_data_dir()
    dataset = load_dataset(data)
    policies: list[tuple[str, Any]] = []
    variant = args.variant
    image_size = args.image_size
    if args.checkpoint is not None:
        from bilinear_aod.agents.checkpoint import (
            CheckpointMismatchError,
            aod_policy_spec,
            load_policy,
        )
        from bilinear_aod.compute import resolve_compute

        try:
            spec = aod_policy_spec(args.checkpoint, variant, image_size)
        except CheckpointMismatchError as exc:
            if exc.what == 'task':
                raise CliError(
                    f'{args.checkpoint} was trained on {exc.found!r}, not an AOD task; '
                    'evaluate Grid World runs with: bilinear-aod reproduce fig5'
                ) from None
            raise CliError(str(exc)) from None
        variant, image_size = spec.variant, spec.image_size
    variant = variant or 'map'
    image_size = image_size or 64
    env = make_aod_env(dataset, split=args.split, variant=variant, image_size=image_size)
    if args.checkpoint is not None:
        compute = resolve_compute(args.device, args.precision)
        greedy = load_policy(
            args.checkpoint,
            obs_shape=env.observation_space.shape,
            n_actions=int(env.action_space.n),
            device=compute.torch_device,
            precision=compute.precision,
            # ONNX Runtime runs on the CPU: another device means eager PyTorch there
            backend='auto' if compute.device == 'cpu' else 'eager',
        )
        policies.append(('checkpoint', QPolicy(greedy)))
        names = () if args.no_baselines else BASELINE_NAMES
    else:
        names = (args.policy,)
    fit_on = None
    if any(n in BLIND_KINDS for n in names):
        if not dataset.splits.get('seen'):
            raise CliError(f'{dataset.root} has no seen split to fit the blind baselines on')
        fit_on = split_tasks(dataset, 'seen', env.config)
    policies += [(n, make_baseline(n, env, args.seed, fit_on)) for n in names]
    results = [
        evaluate(env, pol, split=args.split, seed=args.seed, progress=not args.json)
        for _, pol in policies
    ]
    report = {
        'data': str(dataset.root),
        'split': args.split,
        'variant': variant,
        'checkpoint': str(args.checkpoint) if args.checkpoint else None,
        'results': [r.summary() for r in results],
    }
    if args.out is not None:
        from bilinear_aod.plots import plot_trajectories

        args.out.mkdir(parents=True, exist_ok=True)
        full = {**report, 'details': [r.as_dict(episodes=True) for r in results]}
        (args.out / 'eval.json').write_text(json.dumps(jsonable(full), indent=2) + '\n')
        (args.out / 'eval.md').write_text(markdown_table(results) + '\n')
        ident = {sid: env.task(sid).identifiable for sid in env.scene_ids}
        plot_trajectories(
            results[0].episodes,
            ident,
            args.out / 'trajectories.png',
            title=f'{results[0].policy} on {args.split} scenes ({variant})',
        )
    if args.json:
        emit_json(report)
    else:
        print(markdown_table(results))
        if args.out is not None:
            print(f'\nwrote {args.out}/eval.json, eval.md, trajectories.png')
    return 0
