"""Rerun issue 14's recorder probes against a live four-process graph.

Each probe starts the graph (recorder, viewpoint server, detector, an oracle policy over the
synthetic scenes) on a free DDS domain, waits until episodes run, injects hostile samples with
cyclonedds directly (its own participant and writers, raw CDR through ``ddspy_write``), lets
the schedule finish, and then compares what the policy ran with what the bag holds::

    PYTHONPATH=. .venv/bin/python scripts/probe_recorder.py --probes burst flood big utf8

``burst``: 40 valid images at once; ``flood``: 20,000 small images as fast as the writer goes
(more than the readers' 1,000-deep history and the injector's KEEP_LAST 10 writer history);
``big``: one 50 MB image (4096 x 4096 rgb8), ``big20``: 20 of them; ``utf8``: one
well-formed EpisodeEvent whose frame_id is not UTF-8. It prints one JSON object per probe,
with every node's peak memory just before and just after the injection.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path
import tempfile
import time
from typing import Any
import warnings

from cyclonedds._clayer import ddspy_write
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from cyclonedds.util import duration
import numpy as np

from bilinear_aod.episodes import BagReader, check_bag, episode_stats, iter_episodes
from bilinear_aod.graph.dds import DiscoveryRange, discovery_config
from bilinear_aod.graph.launch import GraphLauncher, free_domain
from bilinear_aod.graph.types import idl_struct
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode


def _writer(participant: DomainParticipant, name: str, typename: str) -> DataWriter:
    qos = Qos(
        Policy.Reliability.Reliable(duration(seconds=30)),
        Policy.History.KeepLast(10),
    )
    return DataWriter(participant, Topic(participant, f'rt/aod/{name}', idl_struct(typename)), qos)


def _payloads(probe: str) -> tuple[str, str, list[bytes]]:
    if probe == 'burst':
        out = []
        for i in range(40):
            img = m.image(np.full((64, 64, 3), i, np.uint8), 1_000 + i)
            out.append(encode(img, img.__msgtype__))
        return 'image', 'sensor_msgs/msg/Image', out
    if probe == 'flood':
        out = []
        for i in range(20_000):
            img = m.image(np.full((8, 8, 3), i % 256, np.uint8), 10_000 + i)
            out.append(encode(img, img.__msgtype__))
        return 'image', 'sensor_msgs/msg/Image', out
    if probe in ('big', 'big20'):
        img = m.image(np.zeros((4096, 4096, 3), np.uint8), 7)
        one = encode(img, img.__msgtype__)
        return 'image', 'sensor_msgs/msg/Image', [one] * (20 if probe == 'big20' else 1)
    event = m.episode_event(5, m.START, episode_id='forged-1', scene_id='000001')
    event = dataclasses.replace(event, header=m.header(5, frame_id='A' * 100))
    payload = encode(event, m.EPISODE_EVENT).replace(b'A' * 100, b'\xff' * 100)
    return 'episode', m.EPISODE_EVENT, [payload]


def _peaks(graph: GraphLauncher) -> dict[str, float | None]:
    """Each running node's peak resident memory so far, MB."""
    return {name: _peak_rss_mb(node.proc.pid) for name, node in graph.nodes.items()}


def _peak_rss_mb(pid: int) -> float | None:
    with contextlib.suppress(OSError):
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmHWM:'):
                return int(line.split()[1]) / 1024
    return None


def run_probe(probe: str, data: Path, episodes: int, work: Path) -> dict[str, Any]:
    """Run the graph with one probe injected; return what happened."""
    bag = work / f'{probe}-bag'
    logs = work / f'{probe}-logs'
    domain = free_domain()
    policy = {
        'data': str(data),
        'behaviour': 'oracle',
        'split': 'all',
        'schedule': 'all_starts',
        'episodes': episodes,
        'exit_when_done': True,
        'journal': str(logs / 'journal.json'),
        'summary_file': str(logs / 'summary.json'),
    }
    topic, typename, payloads = _payloads(probe)
    with GraphLauncher(domain, logs) as graph:
        graph.start('recorder', {'output': str(bag)})
        graph.start('viewpoint-server', {'data': str(data)})
        graph.start('detector', {'data': str(data)})
        graph.start('policy', policy)
        # the launcher's nodes discover on LOCALHOST only (its default): so must the injector
        dds_domain = Domain(domain, discovery_config(DiscoveryRange.LOCALHOST))
        participant = DomainParticipant(domain)
        writer = _writer(participant, topic, typename)
        deadline = time.monotonic() + 60
        while writer.get_publication_matched_status().current_count < 1:
            if time.monotonic() > deadline:
                raise SystemExit(f'probe {probe}: no reader of {topic} matched in 60 s')
            time.sleep(0.1)
        time.sleep(3.0)  # episodes are running by now
        before = _peaks(graph)
        for payload in payloads:
            ddspy_write(writer._ref, payload + b'\0' * (-len(payload) % 4))
        # cyclonedds-python's timeout path raises AttributeError (it names a missing constant)
        with contextlib.suppress(AttributeError):
            writer.wait_for_acks(duration(seconds=120))
        time.sleep(1.0)  # every node has taken the hostile samples by now
        after = _peaks(graph)
        while graph.wait('policy', 0.5) is None:
            pass
        rss = _peak_rss_mb(graph.nodes['episode_recorder'].proc.pid)
        graph.stop()
        del writer, participant, dds_domain
    summary = json.loads((logs / 'summary.json').read_text())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        stats = episode_stats(iter_episodes(bag, events_only=True))
    report = check_bag(bag)
    with BagReader(bag) as reader:
        status = reader.recorder_status()
        images = reader.topics.get('/aod/image')
    log = (logs / 'episode_recorder.log').read_text()
    return {
        'probe': probe,
        'policy_episodes': summary.get('episodes'),
        'bag_episodes': sum(sum(s.outcomes.values()) for s in stats.values()),
        'bag_images': images.message_count if images else 0,
        'bag_ok': report.ok,
        'bag_errors': [str(p) for p in report.errors][:10],
        'incomplete': report.incomplete[:10],
        'recorder': status.to_dict() if status is not None else None,
        'recorder_peak_rss_mb': rss,
        'peak_rss_mb_before_after': {n: [before[n], after[n]] for n in before},
        'recorder_warnings': [x for x in log.splitlines() if 'WARN' in x.upper()][:10],
        'reader_warnings': [str(w.message)[:200] for w in caught][:5],
    }


def main() -> None:
    """Parse the arguments and run the probes."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=Path('data/synth'))
    parser.add_argument('--probes', nargs='+', default=['burst', 'flood', 'big', 'utf8'])
    parser.add_argument('--episodes', type=int, default=600)
    parser.add_argument('--work', type=Path, default=None)
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix='probe-recorder-'))
    for probe in args.probes:
        print(json.dumps(run_probe(probe, args.data.resolve(), args.episodes, work)), flush=True)


if __name__ == '__main__':
    main()
