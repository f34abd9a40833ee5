"""``bilinear-aod demo``: the main job, the whole graph as four processes over Cyclone DDS.

Generates the synthetic scenes if they are not there, starts the episode recorder, the
viewpoint server, the detector stub and the policy as separate ``bilinear-aod node`` processes
on one DDS domain (``ROS_DOMAIN_ID`` when set, else a free private one), runs one episode from
every start view of the unseen scenes with the shipped bilinear checkpoint (or the behaviour
asked for), records everything into ``bags/demo-<time>/``, and prints SR / APL from the bag
beside the oracle's, the random policy's and the image-blind baselines' (fitted on the seen
scenes) from in-process evaluation. Every process is stopped on completion, on Ctrl-C and on
SIGTERM.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bilinear_aod.cli import CliError
from bilinear_aod.cli._common import SIGTERM_STATUS, add_json_arg, emit_json, until_sigterm
from bilinear_aod.paths import DEFAULT_DATA_HELP, default_data_dir

__all__ = ['ensure_dataset', 'register', 'run_demo']


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` verb.

    :param sub: the top-level subparsers.
    """
    p = sub.add_parser(
        'demo',
        help='the main job: the four nodes over DDS on the unseen scenes, SR/APL and a bag',
        description='Generate the synthetic T-LESS-like scenes if they are missing, start the '
        'viewpoint server, detector stub, policy and episode recorder as separate processes '
        'over Cyclone DDS (wire-compatible with ROS 2 Jazzy; ROS_DOMAIN_ID when set, else a '
        'free private domain), run one episode from every start view of the unseen scenes, '
        'record the bag under bags/demo-<time>/ and print success rate and average path '
        'length beside the oracle, random and image-blind baselines.',
    )
    p.add_argument(
        '--behaviour',
        choices=('checkpoint', 'oracle', 'random'),
        default='checkpoint',
        help='what drives the camera (default: the shipped bilinear checkpoint)',
    )
    p.add_argument(
        '--checkpoint',
        type=Path,
        default=None,
        help='run folder of a trained policy (default: the bilinear MAP checkpoint shipped '
        'in the package, bilinear_aod/data/bilinear_map)',
    )
    p.add_argument(
        '--data', type=Path, default=None, help=f'dataset (default: {DEFAULT_DATA_HELP})'
    )
    p.add_argument('--split', choices=('seen', 'unseen', 'all'), default='unseen')
    p.add_argument(
        '--episodes',
        type=int,
        default=0,
        help='only the first N episodes of the every-start-view schedule (default: all)',
    )
    p.add_argument(
        '--bags', type=Path, default=Path('bags'), help='folder for the bag (default bags/)'
    )
    add_json_arg(p)
    p.set_defaults(func=_run)


def ensure_dataset(path: Path, quiet: bool = False) -> Path:
    """Generate the default synthetic dataset at ``path`` unless one is there.

    :param path: dataset folder.
    :param quiet: no progress output.
    :return: the folder.
    """
    from bilinear_aod.scenes.synth import GENERATOR_VERSION, SynthConfig, generate_dataset

    if (path / 'splits.json').is_file():
        try:  # only a hint: a real T-LESS folder has no synth.json, a damaged one is no error
            version = json.loads((path / 'synth.json').read_text()).get('version')
        except (OSError, ValueError, AttributeError):
            version = None
        if version is not None and version != GENERATOR_VERSION and not quiet:
            print(
                f'warning: {path} was made by synthetic generator version {version}; the '
                f'default set, on which the documented results were measured, is version '
                f'{GENERATOR_VERSION} (regenerate with: bilinear-aod scenes synth --out {path})',
                flush=True,
            )
        return path
    if not quiet:
        print(f'no dataset at {path}: generating the synthetic scenes (about 2 minutes)')
    return generate_dataset(path, SynthConfig(), progress=not quiet)


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, flush=True)


def _baselines(data: Path, split: str, episodes: int) -> list[dict[str, Any]]:
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import make_baseline
    from bilinear_aod.envs.blind import split_tasks
    from bilinear_aod.evaluate import EvalResult, evaluate
    from bilinear_aod.names import BASELINE_NAMES
    from bilinear_aod.scenes.dataset import load_dataset

    dataset = load_dataset(data)
    env = make_aod_env(dataset, split=split)
    fit_on = split_tasks(dataset, 'seen', env.config) if dataset.splits.get('seen') else None
    out = []
    for name in BASELINE_NAMES:
        if fit_on is None and name not in ('oracle', 'random'):
            continue  # no seen scenes to fit a blind baseline on
        result = evaluate(env, make_baseline(name, env, 0, fit_on), split=split, seed=0)
        if episodes:
            result = EvalResult(result.policy, split, result.variant, result.episodes[:episodes])
        out.append({**result.summary(), 'where': 'in-process'})
    return out


def run_demo(
    *,
    behaviour: str = 'checkpoint',
    checkpoint: Path | None = None,
    data: Path | None = None,
    split: str = 'unseen',
    episodes: int = 0,
    bags: Path = Path('bags'),
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the demo and return its report (what ``--json`` prints).

    :raises CliError: for a missing checkpoint, or a node that failed.
    :raises KeyboardInterrupt: on Ctrl-C (every process stopped first).
    """
    from bilinear_aod.episodes import check_bag, episode_stats, iter_episodes
    from bilinear_aod.graph.replay import GraphRunError, new_bag_path, run_graph
    from bilinear_aod.nodes.errors import MissingCheckpointError
    from bilinear_aod.nodes.policy import SHIPPED_CHECKPOINT

    ckpt = checkpoint or SHIPPED_CHECKPOINT
    if behaviour == 'checkpoint' and not (ckpt / 'checkpoint.pt').is_file() and not ckpt.is_file():
        raise CliError(str(MissingCheckpointError(ckpt)))
    root = ensure_dataset(data or default_data_dir(), quiet=quiet)
    bag = new_bag_path(bags, 'demo')
    policy: dict[str, Any] = {
        'behaviour': behaviour,
        'split': split,
        'schedule': 'all_starts',
        'episodes': episodes,
    }
    if behaviour == 'checkpoint':
        policy['checkpoint'] = str(ckpt.resolve())
    try:
        run = run_graph(
            bag,
            scenes={'data': str(root.resolve())},
            policy=policy,
            say=lambda text: _say(quiet, text),
            running=f'running {behaviour} on the {split} scenes over four processes ...',
        )
    except GraphRunError as exc:
        raise CliError(str(exc)) from None
    domain, logs, elapsed, own = run.domain, run.logs, run.seconds, run.policy_summary
    stats = episode_stats(iter_episodes(bag, events_only=True))
    report = check_bag(bag)
    where = 'graph (bag)' + (f', {own["backend"]}' if own.get('backend') else '')
    graph_rows = [{**s.to_dict(), 'split': split, 'where': where} for s in stats.values()]
    return {
        'data': str(root),
        'split': split,
        'behaviour': behaviour,
        'checkpoint': str(ckpt) if behaviour == 'checkpoint' else None,
        'domain': domain,
        'bag': str(bag),
        'logs': str(logs),
        'bag_ok': report.ok,
        'seconds': elapsed,
        'graph': graph_rows,
        'policy_summary': {
            k: own.get(k) for k in ('policy', 'backend', 'episodes', 'sr', 'apl', 'latency_s')
        },
        'baselines': _baselines(root, split, episodes),
    }


def _print_table(result: dict[str, Any]) -> None:
    def fmt(value: Any, spec: str) -> str:
        return 'n/a' if value is None or value != value else format(value, spec)

    print()
    print('| policy | where | episodes | SR | APL | APL (all) |')
    print('|---|---|---:|---:|---:|---:|')
    for row in result['graph'] + result['baselines']:
        count = row.get('counted', row.get('episodes'))
        print(
            f'| {row["policy"]} | {row["where"]} | {count} | {fmt(row["sr"], ".1%")} | '
            f'{fmt(row["apl"], ".2f")} | {fmt(row["apl_all"], ".2f")} |'
        )
    cycle = result['policy_summary']['latency_s']['step_cycle']
    print(
        f'\nbag: {result["bag"]} ({"intact" if result["bag_ok"] else "DAMAGED"}); '
        f'{result["seconds"]:.1f} s on domain {result["domain"]}; step cycle p50 '
        f'{fmt(cycle["p50"] and cycle["p50"] * 1e3, ".2f")} ms, '
        f'p99 {fmt(cycle["p99"] and cycle["p99"] * 1e3, ".2f")} ms'
    )


def _run(args: argparse.Namespace) -> int:
    if args.episodes < 0:
        raise CliError('--episodes must be >= 0')

    result = until_sigterm(
        lambda: run_demo(
            behaviour=args.behaviour,
            checkpoint=args.checkpoint,
            data=args.data,
            split=args.split,
            episodes=args.episodes,
            bags=args.bags,
            quiet=args.json,
        )
    )
    if result is None:
        return SIGTERM_STATUS
    if args.json:
        emit_json(result)
    else:
        _print_table(result)
    return 0
