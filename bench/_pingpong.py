"""A minimal Cyclone DDS ping-pong in Python: the floor under the graph's step round trip.

Two processes, no node logic, no message decoding: ``pong`` answers every sample on
``rt/bench/ping`` with one ``reply``-byte sample on ``rt/bench/pong``; ``ping`` sends
``request`` bytes, waits for the answer and times the round trip. Samples are written and
taken with cyclonedds-python's C calls (``ddspy_write``/``ddspy_take``), as the graph's Bus
does, on a ``sequence<uint8>`` type, with the graph's QoS (RELIABLE, VOLATILE, KEEP_LAST 10)
and its discovery settings (``ROS_AUTOMATIC_DISCOVERY_RANGE``).

Run: ``python -m bench._pingpong pong --domain 7 --reply 12336`` beside ``python -m
bench._pingpong ping --domain 7 --request 128 --count 1000`` (prints JSON round-trip times).
"""

import argparse
import json
import struct
import sys
import time

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import sequence, uint8

__all__ = ['Blob', 'cdr_blob', 'main']


class Blob(IdlStruct, typename='bench::Blob_'):
    """The sample type of both topics: bytes (no ``from __future__ import annotations`` in
    this module: cyclonedds-python cannot resolve a string ``sequence[uint8]``)."""

    data: sequence[uint8]


def cdr_blob(size: int) -> bytes:
    """An XCDR1 ``sequence<uint8>`` sample of ``size`` bytes in all (header included).

    :param size: total payload size, at least 8.
    :return: the payload.
    """
    n = max(0, size - 8)
    return b'\x00\x01\x00\x00' + struct.pack('<I', n) + bytes(n) + b'\0' * (-n % 4)


def main(argv: list[str] | None = None) -> int:
    """Run one side.

    :param argv: arguments (see ``--help``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('mode', choices=('ping', 'pong'))
    parser.add_argument('--domain', type=int, required=True)
    parser.add_argument('--request', type=int, default=128, help='ping payload bytes')
    parser.add_argument('--reply', type=int, default=12336, help='pong payload bytes')
    parser.add_argument('--count', type=int, default=1000, help='round trips (ping)')
    parser.add_argument('--warmup', type=int, default=20, help='untimed round trips (ping)')
    parser.add_argument('--timeout', type=float, default=30.0, help='seconds to wait for peers')
    args = parser.parse_args(argv)

    from cyclonedds._clayer import ddspy_take, ddspy_write
    from cyclonedds.core import InstanceState, Qos, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from bilinear_aod.graph.dds import _env_discovery_range, dds_qos, discovery_config
    from bilinear_aod.interfaces import QosProfile

    config = discovery_config(_env_discovery_range(), tag='bench_pingpong')
    domain = Domain(args.domain, config) if config else None
    participant = DomainParticipant(args.domain)
    qos: Qos = dds_qos(QosProfile())
    ping_topic = Topic(participant, 'rt/bench/ping', Blob)
    pong_topic = Topic(participant, 'rt/bench/pong', Blob)
    mine, theirs = (ping_topic, pong_topic) if args.mode == 'ping' else (pong_topic, ping_topic)
    writer = DataWriter(participant, mine, qos)
    reader = DataReader(participant, theirs, qos)
    any_state = SampleState.Any | ViewState.Any | InstanceState.Any
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(reader, any_state))
    deadline = time.monotonic() + args.timeout
    while (
        writer.get_publication_matched_status().current_count < 1
        or reader.get_subscription_matched_status().current_count < 1
    ):
        if time.monotonic() > deadline:
            print('no peer matched', file=sys.stderr)
            return 1
        time.sleep(0.01)

    def take_one() -> bool:
        while True:
            if waitset.wait(duration(seconds=1.0)) == 0:
                return False
            batch = ddspy_take(reader._ref, any_state, 16)
            if isinstance(batch, list) and any(info.valid_data for _, info in batch):
                return True

    if args.mode == 'pong':
        reply = cdr_blob(args.reply)
        idle = 0
        while idle < max(args.timeout, 5.0):
            if take_one():
                ddspy_write(writer._ref, reply)
                idle = 0
            else:
                idle += 1.0
        return 0
    request = cdr_blob(args.request)
    times = []
    for k in range(args.warmup + args.count):
        t0 = time.perf_counter()
        ddspy_write(writer._ref, request)
        if not take_one():
            print('pong stopped answering', file=sys.stderr)
            return 1
        if k >= args.warmup:
            times.append(time.perf_counter() - t0)
    json.dump({'round_trip_s': times}, sys.stdout)
    del domain
    return 0


if __name__ == '__main__':
    sys.exit(main())
