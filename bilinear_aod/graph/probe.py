"""A small probe of the graph's topics over the Bus, one JSON line per event.

``python -m bilinear_aod.graph.probe listen`` subscribes to topics and prints each sample
(:func:`~bilinear_aod.graph.samples.summary` plus the payload's size and CRC-32);
``python -m bilinear_aod.graph.probe send`` publishes seeded example messages
(:func:`~bilinear_aod.graph.samples.example_message`) once readers have matched. Tests run them
as the other process of a two-process exchange; people use them to watch a running graph
without ROS (``ros2 topic echo`` sees the same data).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import sys
import time
from typing import Any
import zlib

from bilinear_aod.graph.dds import Bus, DiscoveryRange
from bilinear_aod.graph.samples import example_image, example_message, summary
from bilinear_aod.interfaces import NAMESPACE, TOPICS, topic
from bilinear_aod.interfaces.codec import decode

__all__ = ['main']


def _emit(record: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(record) + '\n')
    sys.stdout.flush()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='python -m bilinear_aod.graph.probe', description=__doc__.split('\n\n')[0]
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument('--domain', type=int, default=None, help='DDS domain (ROS_DOMAIN_ID)')
    common.add_argument(
        '--namespace', default=NAMESPACE, help=f'topic namespace (default {NAMESPACE})'
    )
    common.add_argument(
        '--discovery',
        choices=[r.value for r in DiscoveryRange],
        default=None,
        help='discovery range (ROS_AUTOMATIC_DISCOVERY_RANGE, default SUBNET)',
    )
    common.add_argument(
        '--topics',
        default=','.join(t.name for t in TOPICS),
        help='comma-separated topic names (default: every topic of the graph)',
    )
    common.add_argument('--count', type=int, default=1, help='samples per topic (default 1)')
    common.add_argument('--timeout', type=float, default=30.0, help='seconds to run at most')
    sub = parser.add_subparsers(dest='mode', required=True)
    sub.add_parser('listen', parents=[common], help='print each sample received')
    send = sub.add_parser('send', parents=[common], help='publish seeded example messages')
    send.add_argument('--seed', type=int, default=0, help='seed of the first message per topic')
    send.add_argument(
        '--image-size',
        default='64x48',
        help='WIDTHxHEIGHT of example images (default 64x48)',
    )
    return parser


def _listen(bus: Bus, names: list[str], count: int, timeout: float) -> int:
    seen = dict.fromkeys(names, 0)

    def handler(name: str, typename: str) -> Any:
        def on_sample(payload: bytes) -> None:
            seen[name] += 1
            _emit(
                {
                    'topic': bus.resolve(name),
                    'type': typename,
                    'payload_size': len(payload),
                    'payload_crc32': zlib.crc32(payload),
                    'msg': summary(decode(payload, typename), typename),
                }
            )

        return on_sample

    subs = [bus.subscribe(n, handler(n, topic(n).typename), raw=True) for n in names]
    _emit({'event': 'ready', 'mode': 'listen', 'domain': bus.domain_id, 'topics': names})
    deadline = time.monotonic() + timeout
    while any(v < count for v in seen.values()) and (left := deadline - time.monotonic()) > 0:
        bus.spin_once(left)
    matched = [s.matched() for s in subs]
    _emit({'event': 'done', 'received': sum(seen.values()), 'matched': matched})
    return 0 if all(v >= count for v in seen.values()) else 1


def _send(bus: Bus, names: list[str], args: argparse.Namespace) -> int:
    width, _, height = args.image_size.partition('x')
    pubs = {n: bus.publisher(n) for n in names}
    _emit({'event': 'ready', 'mode': 'send', 'domain': bus.domain_id, 'topics': names})
    deadline = time.monotonic() + args.timeout
    for pub in pubs.values():
        if not pub.wait_for_subscribers(1, max(deadline - time.monotonic(), 0.0)):
            _emit({'event': 'error', 'error': 'no reader matched', 'topic': pub.topic})
            return 3
    for pub in pubs.values():
        for i in range(args.count):
            seed = args.seed + i
            if pub.typename == 'sensor_msgs/msg/Image':
                msg = example_image(int(width), int(height), seed)
            else:
                msg = example_message(pub.typename, seed)
            pub.publish(msg)
            record = {'event': 'published', 'topic': pub.topic, 'type': pub.typename}
            _emit({**record, 'seed': seed, 'msg': summary(msg, pub.typename)})
        if not pub.flush(max(deadline - time.monotonic(), 0.0)):
            _emit({'event': 'error', 'error': 'not acknowledged', 'topic': pub.topic})
            return 4
    _emit({'event': 'done', 'published': sum(p.published for p in pubs.values())})
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the probe.

    :param argv: command-line arguments (``sys.argv[1:]`` when omitted).
    :return: 0 on success, 1 when fewer samples arrived than asked, 3/4 when sending failed.
    """
    args = _parser().parse_args(argv)
    names = [n.strip() for n in args.topics.split(',') if n.strip()]
    for name in names:
        topic(name)
    with Bus(
        f'probe_{args.mode}',
        namespace=args.namespace,
        domain_id=args.domain,
        discovery_range=args.discovery,
    ) as bus:
        if args.mode == 'listen':
            return _listen(bus, names, args.count, args.timeout)
        return _send(bus, names, args)


if __name__ == '__main__':
    raise SystemExit(main())
