"""Recorder throughput: :class:`~bilinear_aod.episodes.writer.BagWriter` against plain ``mcap``.

Both write the same messages of synthetic episodes (:mod:`bilinear_aod.episodes.synthetic`:
START, image, viewpoint, detection, next view and step events, END), already CDR-encoded as
the recorder receives them from DDS, into a fresh file each time. The plain
``mcap.writer.Writer`` gets BagWriter's settings (zstd chunks of 256 KiB, chunk and data CRCs,
every index) so that the figure is the cost of BagWriter's own work: topic checks, ROS 2
metadata, QoS and type-hash records, per-chunk handing to the OS, ``metadata.yaml``.
"""

from __future__ import annotations

from collections.abc import Callable
import itertools
from pathlib import Path
import random
import tempfile
from typing import Any

import numpy as np

from bench._harness import Row, Scale, interleaved, pick

NAME = 'recorder'
COMMAND = 'bilinear-aod bench --only recorder'


def _messages(n_episodes: int, image: tuple[int, int]) -> list[tuple[str, str, bytes, int]]:
    from bilinear_aod.episodes.synthetic import synthetic_episode
    from bilinear_aod.interfaces import cdr_serialize

    rng = random.Random(0)
    out = []
    t0 = 1_700_000_000_000_000_000
    for k in range(n_episodes):
        ep = synthetic_episode(k, t0, rng=rng, steps=8, image_size=image)
        for topic, msg, t in ep.messages:
            out.append((topic, msg.__msgtype__, cdr_serialize(msg, msg.__msgtype__), t))
        t0 = ep.messages[-1][2] + 1_000_000
    return out


def _bagwriter(messages: list[tuple[str, str, bytes, int]], folder: Path) -> None:
    from bilinear_aod.episodes.writer import BagWriter

    with BagWriter(folder) as bag:
        for topic, _typename, data, t in messages:
            bag.write(topic, data, t)


def _plain(messages: list[tuple[str, str, bytes, int]], path: Path) -> None:
    from mcap.writer import CompressionType, IndexType, Writer

    from bilinear_aod.episodes.writer import DEFAULT_CHUNK_SIZE
    from bilinear_aod.interfaces import msgdef

    with path.open('wb') as f:
        writer = Writer(
            f,
            chunk_size=DEFAULT_CHUNK_SIZE,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        writer.start(profile='ros2', library='bench')
        channels: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for topic, typename, data, t in messages:
            channel = channels.get(topic)
            if channel is None:
                schema = schemas.get(typename)
                if schema is None:
                    text = msgdef(typename).encode()
                    schema = schemas[typename] = writer.register_schema(typename, 'ros2msg', text)
                channel = channels[topic] = writer.register_channel(topic, 'cdr', schema)
            writer.add_message(channel, log_time=t, data=data, publish_time=t)
        writer.finish()


def _fresh(
    write: Callable[[list[tuple[str, str, bytes, int]], Path], None],
    messages: list[tuple[str, str, bytes, int]],
    stem: Path,
) -> Callable[[], None]:
    """A call that writes ``messages`` into a new path each time (``stem`` + a number)."""
    counter = itertools.count()

    def go() -> None:
        write(messages, stem.with_name(f'{stem.stem}{next(counter)}{stem.suffix}'))

    return go


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure messages/s written by BagWriter and by the plain MCAP writer.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: unused (no dataset needed).
    :return: the rows.
    """
    del cache
    rows = []
    for image in pick(scale, ((64, 64),), ((64, 64), (480, 640)), ((64, 64), (480, 640))):
        episodes = pick(scale, 3, 60, 200) if image == (64, 64) else pick(scale, 2, 8, 25)
        messages = _messages(episodes, image)
        mbytes = sum(len(m[2]) for m in messages) / 1e6
        with tempfile.TemporaryDirectory() as work:
            cases: dict[str, Any] = {
                'ours': _fresh(_bagwriter, messages, Path(work) / 'bag'),
                'plain': _fresh(_plain, messages, Path(work) / 'plain.mcap'),
            }
            times = interleaved(cases, repetitions=pick(scale, 1, 5, 10), warmup=1)
        rate = {k: len(messages) / float(np.median(v)) for k, v in times.items()}
        rows.append(
            Row(
                NAME,
                f'recorder throughput, {image[1]}x{image[0]} images, zstd',
                rate['ours'],
                'plain mcap Writer, same settings',
                rate['plain'],
                'messages/s',
                higher_is_better=True,
                command=COMMAND,
                goal=0.8,
                note=f'{len(messages):,} messages ({mbytes:.1f} MB CDR) per run, '
                f'{len(times["ours"])} runs each',
            )
        )
    return rows
