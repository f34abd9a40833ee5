"""Step round-trip latency of the four-process graph, beside the in-process env step time.

For each image size it makes (once, cached) a one-scene synthetic dataset of that width and height,
then in one run:

- times ``AODEnv.step`` in process (random actions, resets between episodes);
- starts the recorder, viewpoint server, detector stub and a random policy as separate
  processes over Cyclone DDS and runs random episodes until at least ``--steps`` steps; the
  policy measures every step cycle, ``NextView`` published -> image, viewpoint and detection
  back -> the next ``NextView`` published (its ``latency_s.step_cycle``);
- after the schedule, measures the idle graph's CPU use from ``/proc`` over ``--idle-s``.

Prints one table; nothing is asserted. Run: ``.venv/bin/python bench/graph_latency.py``
(``--sizes 64,640x480 --steps 1000``).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import sys
import tempfile
import time

import numpy as np

from bench._data import synth_dataset
from bilinear_aod.envs import make_aod_env
from bilinear_aod.graph.launch import GraphLauncher, free_domain


def env_step_times(data: Path, steps: int) -> np.ndarray:
    env = make_aod_env(data, split='all', seed=0)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    times = []
    while len(times) < steps:
        action = int(rng.integers(env.action_space.n))
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        times.append(time.perf_counter() - t0)
        if terminated or truncated:
            env.reset()
    return np.asarray(times)


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def graph_run(data: Path, steps: int, idle_s: float, work: Path) -> dict[str, float]:
    env = os.environ.get('ROS_DOMAIN_ID', '').strip()
    domain = int(env) if env else free_domain(seed=random.randrange(10**6))
    summary = work / 'summary.json'
    with GraphLauncher(domain, work / 'logs') as graph:
        graph.start('recorder', {'output': str(work / 'bag')})
        graph.start('viewpoint-server', {'data': str(data)})
        graph.start('detector', {'data': str(data)})
        graph.start(
            'policy',
            {
                'data': str(data),
                'split': 'all',
                'behaviour': 'random',
                'schedule': 'random',
                'episodes': max(10, steps // 6),  # random episodes average about 10 steps
                'journal': str(work / 'journal.json'),
                'summary_file': str(summary),
            },
        )
        while not summary.is_file():
            time.sleep(0.2)
            dead = [n.name for n in graph.nodes.values() if not n.alive()]
            if dead:
                raise SystemExit(f'{dead[0]} died:\n{graph.nodes[dead[0]].log()[-2000:]}')
        time.sleep(1.0)
        pids = graph.pids()
        before = [cpu_seconds(p) for p in pids]
        time.sleep(idle_s)
        idle = sum(cpu_seconds(p) - b for p, b in zip(pids, before)) / idle_s
        graph.stop()
    s = json.loads(summary.read_text())
    cycle = s['latency_s']['step_cycle']
    view = s['latency_s']['request_to_view']
    return {
        'steps': cycle['n'],
        'cycle_p50': cycle['p50'],
        'cycle_p99': cycle['p99'],
        'view_p50': view['p50'],
        'view_p99': view['p99'],
        'idle_cpu': idle,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--sizes',
        default='64,640x480',
        help='image sizes, WIDTH or WIDTHxHEIGHT (default 64,640x480)',
    )
    parser.add_argument('--steps', type=int, default=1000, help='graph steps per size')
    parser.add_argument('--idle-s', type=float, default=10.0, help='idle CPU window, seconds')
    parser.add_argument(
        '--cache',
        type=Path,
        default=Path(tempfile.gettempdir()) / 'bilinear_aod_bench',
        help='where the datasets are kept',
    )
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rows = []
    for size in args.sizes.split(','):
        width, _, height = size.partition('x')
        data = synth_dataset(args.cache, 1, int(width), int(height) if height else None)
        env_times = env_step_times(data, args.steps)
        with tempfile.TemporaryDirectory() as work:
            g = graph_run(data, args.steps, args.idle_s, Path(work))
        rows.append((size, env_times, g))
    print(f'\n{os.cpu_count()} CPUs; random policy; recorder on; times in ms')
    print(
        '| image | env step p50 | env step p99 | graph steps | step cycle p50 | '
        'step cycle p99 | view back p50 | view back p99 | cycle / env p50 | idle CPU |'
    )
    print('|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|')
    for size, env_times, g in rows:
        e50, e99 = np.percentile(env_times, [50, 99]) * 1e3
        print(
            f'| {size} | {e50:.3f} | {e99:.3f} | {g["steps"]} | '
            f'{g["cycle_p50"] * 1e3:.2f} | {g["cycle_p99"] * 1e3:.2f} | '
            f'{g["view_p50"] * 1e3:.2f} | {g["view_p99"] * 1e3:.2f} | '
            f'{g["cycle_p50"] * 1e3 / e50:.0f}x | {100 * g["idle_cpu"]:.2f} % of a core |'
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
