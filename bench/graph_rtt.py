"""Graph step round trip against the raw Cyclone DDS round trip of the same payload.

Ours: the four-process graph of :mod:`bench.graph_latency` (recorder, viewpoint server,
detector stub, random policy over Cyclone DDS); the policy times each step cycle,
``NextView`` published -> image, viewpoint and detection back -> the next ``NextView``, and
within it the view round trip, ``NextView`` published -> image and viewpoint received.

The floors, each a request of 128 bytes (a ``NextView``) answered by one sample the size of
the step's ``sensor_msgs/Image`` (one image to one reader, where the graph sends it to three):

- :mod:`bench._pingpong`: two Python processes with cyclonedds-python's C write/take calls,
  the graph's QoS and discovery settings;
- ``ddsperf ping``/``pong`` (Debian's ``cyclonedds-tools``, C), loopback only, when installed;
  its pings carry the image size both ways.

Images of 64x64 and 640x480 pixels (a VGA camera; the synthetic generator renders any
width and height). Graph runs and floors alternate, several times per size.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import random
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np

from bench._data import synth_dataset
from bench._harness import Row, Scale, pick

NAME = 'graph'
COMMAND = 'bilinear-aod bench --only graph'
REPO = Path(__file__).resolve().parents[1]
REQUEST = 128
SQUARE = (64, 64)
VGA = (640, 480)


def image_payload(width: int, height: int) -> int:
    """Bytes of the CDR ``sensor_msgs/Image`` of a ``width`` x ``height`` rgb8 image.

    :param width: image width, pixels.
    :param height: image height, pixels.
    :return: the payload size, encapsulation header included.
    """
    from bilinear_aod.interfaces import cdr_serialize, typestore

    T = typestore().types
    header = T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id='camera'
    )
    image = T['sensor_msgs/msg/Image'](
        header=header,
        height=height,
        width=width,
        encoding='rgb8',
        is_bigendian=0,
        step=3 * width,
        data=np.zeros(3 * width * height, np.uint8),
    )
    return len(cdr_serialize(image, 'sensor_msgs/msg/Image'))


def _domain() -> int:
    from bilinear_aod.graph.launch import free_domain

    return free_domain(seed=random.randrange(10**6))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH', '')]))
    return env


def pingpong(reply: int, count: int) -> np.ndarray:
    """Round trips of the Python floor.

    :param reply: answer payload bytes.
    :param count: round trips.
    :return: seconds per round trip.
    """
    domain = str(_domain())
    base = [sys.executable, '-m', 'bench._pingpong']
    pong = subprocess.Popen(
        [*base, 'pong', '--domain', domain, '--reply', str(reply)],
        env=_env(),
        stdout=subprocess.DEVNULL,
    )
    try:
        out = subprocess.run(
            [*base, 'ping', '--domain', domain, '--request', str(REQUEST)]
            + ['--count', str(count)],
            env=_env(),
            capture_output=True,
            text=True,
            timeout=120 + count,
            check=True,
        )
    finally:
        pong.terminate()
        pong.wait(timeout=10)
    return np.asarray(json.loads(out.stdout)['round_trip_s'])


def _ddsperf_config() -> str:
    from bilinear_aod.graph.dds import DiscoveryRange, discovery_config

    return discovery_config(DiscoveryRange.LOCALHOST)


def ddsperf(size: int, seconds: int) -> float | None:
    """Median round trip of ``ddsperf ping size <size>`` against ``ddsperf pong``, seconds
    (twice the figure ddsperf prints, which is half a round trip).

    :param size: payload bytes (both ways).
    :param seconds: how long to ping.
    :return: the median of its per-second medians, or ``None`` without ``ddsperf``.
    """
    tool = shutil.which('ddsperf')
    if tool is None:
        return None
    domain = str(_domain())
    env = {**_env(), 'CYCLONEDDS_URI': _ddsperf_config()}
    pong = subprocess.Popen(
        [tool, '-i', domain, '-D', str(seconds + 15), 'pong'],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        out = subprocess.run(
            [tool, '-i', domain, '-D', str(seconds), '-Qminmatch:1', '-Qinitwait:10']
            + ['ping', 'size', str(size)],
            env=env,
            capture_output=True,
            text=True,
            timeout=seconds + 30,
        )
    finally:
        pong.terminate()
        pong.wait(timeout=10)
    # ddsperf reports half the round trip: its pong handler records (t_now - t_sent) / 2
    medians = [2 * float(m) for m in re.findall(r' 50% ([0-9.]+)us', out.stdout)]
    return float(np.median(medians)) * 1e-6 if medians else None


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure the graph's step cycle and the raw round trips at each image size.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :return: the rows.
    """
    from bench.graph_latency import graph_run

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rows = []
    reps = pick(scale, 1, 2, 3)
    steps = pick(scale, 12, 150, 400)
    for width, height in pick(scale, (SQUARE,), (SQUARE, VGA), (SQUARE, VGA)):
        data = synth_dataset(cache, 1, width, None if height == width else height)
        payload = image_payload(width, height)
        size = f'{width}x{height}'

        cycles: list[float] = []
        views: list[float] = []
        raw: list[np.ndarray] = []
        c_floor: list[float] = []
        for _ in range(reps):
            with tempfile.TemporaryDirectory() as work:
                g = graph_run(data, steps, 0.2, Path(work))
            cycles.append(g['cycle_p50'])
            views.append(g['view_p50'])
            raw.append(pingpong(payload, pick(scale, 30, 500, 1000)))
            if scale != 'tiny':
                c = ddsperf(payload, pick(scale, 0, 3, 5))
                if c is not None:
                    c_floor.append(c)
        ours = float(np.median(cycles)) * 1e3
        floor = float(np.median(np.concatenate(raw))) * 1e3
        what = f'graph step round trip p50, {size} rgb8 ({payload:,} B image)'
        note = f'{reps} graph runs of about {steps} steps, recorder on'
        rows.append(
            Row(
                NAME,
                what,
                ours,
                'raw cyclonedds-python ping-pong',
                floor,
                'ms',
                higher_is_better=False,
                command=COMMAND,
                goal=1 / 3,
                note=note,
            )
        )
        rows.append(
            Row(
                NAME,
                f'graph view round trip p50 (NextView -> image + viewpoint back), {size}',
                float(np.median(views)) * 1e3,
                'raw cyclonedds-python ping-pong',
                floor,
                'ms',
                higher_is_better=False,
                command=COMMAND,
                note='the part of the step that is one request and one image answer',
            )
        )
        if c_floor:
            rows.append(
                Row(
                    NAME,
                    what,
                    ours,
                    'ddsperf ping-pong (C)',
                    float(np.median(c_floor)) * 1e3,
                    'ms',
                    higher_is_better=False,
                    command=COMMAND,
                    goal=1 / 3,
                    note='ddsperf carries the image size both ways',
                )
            )
    return rows
