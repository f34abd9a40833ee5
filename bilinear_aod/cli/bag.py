"""``bilinear-aod bag info|check``: what is in an episode bag, and whether it is intact."""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
import json
from pathlib import Path
import sys
from typing import Any

from bilinear_aod.episodes import (
    BagReader,
    check_bag,
    episode_stats,
    iter_episodes,
    salvage_bag,
)
from bilinear_aod.nodes.guard import session_of
from bilinear_aod.outcome import Outcome


def register(subparsers: Any) -> None:
    """Add the ``bag`` verb and its ``info`` and ``check`` sub-verbs.

    :param subparsers: the top-level parser's subparsers.
    """
    parser = subparsers.add_parser(
        'bag',
        help='inspect and check episode bags (rosbag2 MCAP)',
        description='Inspect and check episode bags: rosbag2 folders or bare .mcap files.',
    )
    verbs = parser.add_subparsers(dest='bag_verb', metavar='VERB', required=True)
    info = verbs.add_parser(
        'info',
        help='topics, time range, episodes and SR/APL per policy',
        description='Topics with types and counts, duration, start and end, episodes by '
        'outcome, and the success rate (SR) and average path length (APL) of each behaviour '
        'policy. APL is over successful episodes; APL(all) over every episode that ended. '
        'Also what the recorder counted as lost, and each message that does not decode as its '
        'schema says (skipped, with a warning).',
    )
    info.add_argument('bag', type=Path, metavar='BAG', help='bag folder or .mcap file')
    info.add_argument(
        '--namespace',
        default=None,
        help='the graph namespace of the episodes to read (default: the one the bag holds)',
    )
    info.add_argument('--json', action='store_true', help='print one JSON object')
    info.set_defaults(func=run_info)
    check = verbs.add_parser(
        'check',
        help='verify structure, CRCs, indexes and metadata; salvage a damaged bag',
        description='Verify the structure, the data-section and chunk CRCs, the message and '
        'chunk indexes, the summary and metadata.yaml, and each schema against our .msg files; '
        'then decode every message, rebuild the episodes and name each one with a gap (a STEP, '
        'view, image, detection or NextView missing), and report what the recorder counted as '
        'lost. Exits 1 when anything is damaged or wrong, when a message does not decode, when '
        'an episode that ended is incomplete, or when the recorder lost messages. The input is '
        'never modified.',
    )
    check.add_argument('bag', type=Path, metavar='BAG', help='bag folder or .mcap file')
    check.add_argument(
        '--salvage',
        type=Path,
        metavar='OUT',
        help='write every intact chunk into a new bag folder OUT (must not exist), leaving out '
        'messages that do not decode',
    )
    check.add_argument('--json', action='store_true', help='print one JSON object')
    check.set_defaults(func=run_check)


def _iso(ns: int | None) -> str | None:
    if ns is None:
        return None
    stamp = datetime.fromtimestamp(ns // 1_000_000_000, tz=UTC)
    return f'{stamp:%Y-%m-%dT%H:%M:%S}.{ns % 1_000_000_000:09d}Z'


def bag_info(path: Path, namespace: str | None = None) -> dict[str, Any]:
    """Everything ``bag info`` prints, as a JSON-ready dict.

    :param path: a bag folder or ``.mcap``.
    :param namespace: the graph namespace of the episodes (``None``: the bag's own).
    :return: the info.
    """
    with BagReader(path, on_damage='ignore') as reader:
        topics = reader.topics
        episodes = list(iter_episodes(reader, events_only=True, namespace=namespace))
        stats = episode_stats(episodes)
        by_session: dict[str, list[Any]] = {}
        for ep in episodes:  # episode ids are <policy session>-<n>
            by_session.setdefault(session_of(ep.episode_id), []).append(ep)
        meta = reader.metadata
        outcomes = {o.value: sum(s.outcomes[o] for s in stats.values()) for o in Outcome}
        status = reader.recorder_status()
        return {
            'path': str(path),
            'files': [{'path': str(f), 'size': f.stat().st_size} for f in reader.files],
            'ros_distro': meta.ros_distro if meta else None,
            'metadata_version': meta.version if meta else None,
            'message_count': reader.message_count,
            'start_time_ns': reader.start_time_ns,
            'end_time_ns': reader.end_time_ns,
            'start': _iso(reader.start_time_ns),
            'end': _iso(reader.end_time_ns),
            'duration_s': reader.duration_ns / 1e9,
            'topics': [
                {'name': t.name, 'type': t.typename, 'count': t.message_count}
                for t in sorted(topics.values(), key=lambda t: t.name)
            ],
            'episodes': {'total': sum(outcomes.values()), **outcomes},
            'policies': [s.to_dict() for s in stats.values()],
            'sessions': [
                {'session': session, **s.to_dict()}
                for session, eps in sorted(by_session.items())
                for s in episode_stats(eps).values()
            ],
            'damaged': reader.damaged,
            'problems': reader.problems,
            'undecodable': [m._asdict() for m in reader.undecodable_messages],
            'undecodable_count': sum(reader.undecodable.values()),
            'recorder': status.to_dict() if status is not None else None,
        }


def _num(value: float | None, fmt: str) -> str:
    return '-' if value is None else format(value, fmt)


def run_info(args: argparse.Namespace) -> int:
    """``bag info``.

    :param args: parsed arguments.
    :return: 0.
    """
    info = bag_info(args.bag, args.namespace)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    out = [
        f'bag:        {info["path"]}',
        *(f'file:       {f["path"]} ({f["size"]} bytes)' for f in info['files']),
        f'ros_distro: {info["ros_distro"] or "-"}',
        f'messages:   {info["message_count"]}',
        f'duration:   {info["duration_s"]:.3f} s',
        f'start:      {info["start"] or "-"}',
        f'end:        {info["end"] or "-"}',
        'topics:',
    ]
    width = max([len(t['name']) for t in info['topics']] + [5])
    twidth = max([len(t['type']) for t in info['topics']] + [4])
    out.extend(
        f'  {t["name"]:<{width}}  {t["type"]:<{twidth}}  {t["count"]:>8}' for t in info['topics']
    )
    ep = info['episodes']
    out.append(
        f'episodes:   {ep["total"]} ('
        + ', '.join(f'{o.value} {ep[o.value]}' for o in Outcome)
        + ')'
    )
    if info['policies']:
        pwidth = max([len(p['policy']) for p in info['policies']] + [6])
        out.append(f'  {"policy":<{pwidth}}  episodes  counted      SR     APL  APL(all)')
        for p in info['policies']:
            out.append(
                f'  {p["policy"] or "-":<{pwidth}}  {p["episodes"]:>8}  {p["counted"]:>7}  '
                f'{_num(p["sr"], ".3f"):>6}  {_num(p["apl"], ".2f"):>6}  '
                f'{_num(p["apl_all"], ".2f"):>8}'
            )
    if len(info['sessions']) > 1:  # e.g. another graph on the domain, or forged events
        out.append('per policy session (the prefix of the episode ids):')
        for p in info['sessions']:
            out.append(
                f'  {p["session"] or "-"}  {p["policy"] or "-"}  {p["episodes"]} episodes, '
                f'{p["counted"]} counted, SR {_num(p["sr"], ".3f")}'
            )
    rec = info['recorder']
    if rec is not None:
        state = '' if rec['final'] else ' (as of its last status record: it did not close the bag)'
        out.append(
            f'recorder:   received {rec["received"]}, wrote {rec["written"]}, '
            f'lost {rec["lost"]}{state}'
        )
        out.extend(f'  {x["kind"]} {x["topic"]}: {x["count"]}' for x in rec['losses'])
    if info['undecodable_count']:
        out.append(
            f'UNDECODABLE: {info["undecodable_count"]} messages skipped (not counted above):'
        )
        for m in info['undecodable']:
            out.append(f'  {m["topic"]} at log time {m["log_time"]}: {m["error"]}')
    if info['damaged']:
        out.append(
            f'DAMAGED: {len(info["problems"])} problems; run `bilinear-aod bag check '
            f'{info["path"]}` for details'
        )
    print('\n'.join(out))
    return 0


def run_check(args: argparse.Namespace) -> int:
    """``bag check``.

    :param args: parsed arguments.
    :return: 0 where the bag is intact, 1 where it is damaged or wrong.
    """
    report = check_bag(args.bag)
    result = salvage_bag(args.bag, args.salvage, report=report) if args.salvage else None
    if args.json:
        doc = report.to_dict()
        if result is not None:
            doc['salvage'] = result.to_dict()
        print(json.dumps(doc, indent=2))
    else:
        print(report.describe())
        if result is not None:
            total = sum(result.messages.values())
            print(
                f'salvaged {total} messages from {result.chunks_kept} intact chunks into '
                f'{result.path} ({result.chunks_dropped} damaged chunks left out)'
            )
            for topic, n in sorted(result.skipped.items()):
                print(f'  not copied: {n} messages on {topic}', file=sys.stderr)
            for found in result.undecodable:
                print(f'  left out (does not decode): {found}', file=sys.stderr)
    return 0 if report.ok else 1
