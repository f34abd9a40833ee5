"""The episode recorder keeps up with 1,000 images a second over DDS and drops none.

A publisher on its own DDS participant sends 64 x 64 ``rgb8`` images on ``/aod/image`` at
1,000 a second (an absolute schedule, so it catches up after a pause) to the real recorder
node (``bilinear-aod node recorder`` as a process, its reader at the graph's QoS); the bag
must then hold every one of them, each once, in order. Nothing is asserted about time: the
rate reached is printed.
"""

from __future__ import annotations

from pathlib import Path
import time

from conftest import private_domain
import numpy as np
import pytest

from bilinear_aod.episodes import BagReader, check_bag
from bilinear_aod.graph import dds
from bilinear_aod.graph.launch import GraphLauncher
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode

RATE_HZ = 1000
SECONDS = 3
_IMAGE = 'sensor_msgs/msg/Image'


@pytest.mark.slow
def test_the_recorder_keeps_every_image_at_a_thousand_a_second(tmp_path: Path) -> None:
    n = RATE_HZ * SECONDS
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    # stamps 1..n tell the images apart; one pixel changes too, so that no two are equal
    payloads = []
    for i in range(1, n + 1):
        pixels = base.copy()
        pixels[i % 64, (i // 64) % 64] = i % 251
        payloads.append(encode(m.image(pixels, i), _IMAGE))
    bag = tmp_path / 'bag'
    with GraphLauncher(private_domain(), tmp_path / 'logs') as graph:
        recorder = graph.start('recorder', {'output': str(bag), 'topics': 'image'})
        with dds.Bus('rate_publisher', domain_id=graph.domain_id) as bus:
            pub = bus.publisher('image')
            assert pub.wait_for_subscribers(1, 60), recorder.log()
            # and the recorder's reader has matched this writer: a sample written before that
            # is not delivered to a volatile reader, yet counts as acknowledged
            deadline = time.monotonic() + 60
            while '/aod/image: 1 publisher matched' not in recorder.log():
                assert time.monotonic() < deadline, recorder.log()
                time.sleep(0.02)
            t0 = time.monotonic()
            for i, payload in enumerate(payloads):
                delay = t0 + i / RATE_HZ - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pub.publish_raw(payload)
            sent_s = time.monotonic() - t0
            assert pub.flush(30.0), recorder.log()
        status = graph.stop()
    assert status == {'episode_recorder': 0}, recorder.log()
    print(f'published {n} images in {sent_s:.2f} s ({n / sent_s:.0f} a second)')
    assert check_bag(bag).ok
    with BagReader(bag) as reader:
        assert reader.topics['/aod/image'].message_count == n, recorder.log()[-2000:]
        stamps = [m.stamp_ns(msg.msg) for msg in reader.messages('/aod/image')]
    assert stamps == list(range(1, n + 1))
