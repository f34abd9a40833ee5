"""``bilinear-aod demo``: the main job.

Generates the synthetic scenes if they are not there, then runs the task on the seen and
unseen scenes and prints the SR / APL table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bilinear_aod.cli._common import add_json_arg, emit_json
from bilinear_aod.paths import default_data_dir

__all__ = ['ensure_dataset', 'register']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'demo',
        help='the main job: make the scenes if needed, run the task, print SR/APL',
        description='Generate the synthetic T-LESS-like scenes if they are missing, run '
        'active object detection episodes from every start view of the seen and unseen '
        'scenes, and print success rate and average path length.',
    )
    p.add_argument(
        '--data', type=Path, default=None, help=f'dataset (default {default_data_dir()})'
    )
    p.add_argument('--variant', choices=('map', 'mop1', 'mop2'), default='map')
    add_json_arg(p)
    p.set_defaults(func=_run)


def ensure_dataset(path: Path, quiet: bool = False) -> Path:
    """Generate the default synthetic dataset at ``path`` unless one is there.

    :param path: dataset folder.
    :param quiet: no progress output.
    :return: the folder.
    """
    from bilinear_aod.scenes.synth import SynthConfig, generate_dataset

    if (path / 'splits.json').is_file():
        return path
    if not quiet:
        print(f'no dataset at {path}: generating the synthetic scenes (about 2 minutes)')
    return generate_dataset(path, SynthConfig(), progress=not quiet)


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import make_baseline
    from bilinear_aod.evaluate import evaluate, markdown_table
    from bilinear_aod.scenes.dataset import load_dataset

    data = ensure_dataset(args.data or default_data_dir(), quiet=args.json)
    dataset = load_dataset(data)
    results = []
    for split in ('seen', 'unseen'):
        env = make_aod_env(dataset, split=split, variant=args.variant)
        for name in ('oracle', 'random'):
            results.append(evaluate(env, make_baseline(name, env, 0), split=split))
    if args.json:
        emit_json({'data': str(data), 'results': [r.summary() for r in results]})
    else:
        print(f'\n{dataset}\n')
        print(markdown_table(results))
    return 0
