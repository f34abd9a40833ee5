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
from bilinear_aod.paths import DEFAULT_DATA_HELP

__all__ = ['register']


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
        'length beside the oracle, random and image-blind baselines. The nodes discover '
        'each other on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless it is '
        'set: nothing off this host can inject into the run; set it to SUBNET, or name peers '
        'in ROS_STATIC_PEERS, to watch the graph from another machine). A pinned '
        'ROS_DOMAIN_ID that already carries a graph under the same namespace is refused.',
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
    add_namespace_arg(p)
    add_compose_arg(p)
    add_json_arg(p)
    p.set_defaults(func=_run)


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
    print(
        f'\nsession {result["session"]}: {result["episodes_run"]} episodes run, '
        f'{result["episodes_recorded"]} recorded; {result["recorder_pauses"]} pauses for want '
        f'of a recorder; discovery {result["discovery_range"]}'
    )
    for row in result['other_sessions']:
        print(
            f"not this run's: {row['episodes']} episodes of session {row['session']!r} "
            f'(policy {row["policy"]!r}) in the bag, left out of the table'
        )
    if result['rejected']:
        print(f'dropped by the policy: {result["rejected"]}')
    cycle = result['policy_summary']['latency_s']['step_cycle']
    print(
        f'\nbag: {result["bag"]} ({"intact" if result["bag_ok"] else "DAMAGED"}); '
        f'{result["seconds"]:.1f} s on domain {result["domain"]}; step cycle p50 '
        f'{fmt(cycle["p50"] and cycle["p50"] * 1e3, ".2f")} ms, '
        f'p99 {fmt(cycle["p99"] and cycle["p99"] * 1e3, ".2f")} ms'
    )
    rec = result.get('recorder')
    if rec is not None and rec['lost']:
        print(f'recorder: did not record {rec["lost"]} of {rec["received"]} messages')
    if result.get('incomplete_episodes'):
        print(f'incomplete episodes in the bag: {len(result["incomplete_episodes"])}')
    if result.get('undecodable'):
        print(f'undecodable messages skipped: {sum(result["undecodable"].values())}')
    for problem in result.get('bag_problems', []):
        print(f'  {problem}')


def _run(args: argparse.Namespace) -> int:
    from bilinear_aod.runs.demo import run_demo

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
            namespace=args.namespace,
            compose=args.compose,
        )
    )
    if result is None:
        return SIGTERM_STATUS
    if args.json:
        emit_json(result)
    else:
        _print_table(result)
    return 0
