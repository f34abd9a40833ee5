"""Replay evaluation throughput: a policy through the node graph vs in-process.

Both evaluate the shipped bilinear MAP checkpoint greedily from every start view of the same
cached synthetic scenes, read from the same scene bag. Ours is ``bilinear-aod replay``, the
episodes recorded, in both layouts: ``--compose`` (viewpoint server, detector stub and policy
in one process with intra-process delivery, the recorder in its own over Cyclone DDS; the
row with the goal) and four processes over Cyclone DDS (the default). Its time is the policy's
own ``running_s``, from its first episode's start to its schedule's end (process start-up and
discovery left out). The peer is :func:`bilinear_aod.evaluate.evaluate` in one process on the
scene bag's scenes. All give the same episodes (the replay compares them one by one when
asked; here it is timed alone). Each repetition runs the three one after the other.

The note gives each process's CPU time per view while running, beside in-process evaluation's
time per view: what the graph spends where, on the two cores it shares. The policy's process
(the container, composed) measures its CPU time over the running time itself
(``running_cpu_s`` of its summary); the others log their CPU time at exit, less the median of
one-episode replays' as start-up.
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import tempfile
import time

import numpy as np

from bench._data import synth_dataset
from bench._harness import Row, Scale, pick

NAME = 'replay_eval'
COMMAND = 'bilinear-aod bench --only replay_eval'

_CPU_LINE = re.compile(r'([\d.]+) s of CPU in all')
_NODES = ('policy', 'episode_recorder', 'detector_stub', 'viewpoint_server')
"""The log files: one per process (a composed run's container logs as viewpoint_server)."""


def _node_cpu(logs: Path) -> dict[str, float]:
    """Each node's CPU seconds, start-up included, from its exit line in ``<bag>-logs``."""
    out = {}
    for node in _NODES:
        log = logs / f'{node}.log'
        found = _CPU_LINE.findall(log.read_text()) if log.is_file() else []
        if found:
            out[node] = float(found[-1])
    return out


def _graph_run(
    scene_bag: Path, episodes: int = 0, *, compose: bool = False
) -> tuple[dict[str, object], dict[str, float]]:
    """One replay through the graph: the policy's summary and each process's CPU seconds."""
    from bilinear_aod.runs.graph_runs import replay

    with tempfile.TemporaryDirectory() as work:
        report = replay(
            scene_bag,
            episodes=episodes,
            compare=False,
            quiet=True,
            out=Path(work) / 'bag',
            bags=Path(work),
            compose=compose,
        )
        return report['policy_summary'], _node_cpu(Path(report['logs']))


def _in_process_s(scene_bag: Path, ckpt: Path) -> tuple[float, int]:
    import torch

    from bilinear_aod.agents.checkpoint import aod_policy_spec, load_policy
    from bilinear_aod.envs.aod import AODEnv
    from bilinear_aod.envs.baselines import QPolicy
    from bilinear_aod.episodes.scene_bag import SceneBagDataset
    from bilinear_aod.evaluate import evaluate
    from bilinear_aod.task import TaskConfig

    torch.set_num_threads(1)
    truth = SceneBagDataset(scene_bag)
    spec = aod_policy_spec(ckpt)
    ids = truth.scene_ids
    env = AODEnv(
        [truth.scene(s) for s in ids],
        {s: truth.targets(s) for s in ids},
        TaskConfig(variant=spec.variant),
        image_size=spec.image_size,
    )
    policy = QPolicy(load_policy(ckpt))
    t0 = time.perf_counter()
    result = evaluate(env, policy, seed=0)
    return time.perf_counter() - t0, result.n


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure episodes/s through the graph and in-process, on the same scenes.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :return: the rows.
    """
    from bilinear_aod.episodes.scene_bag import write_scene_bag
    from bilinear_aod.nodes.policy import SHIPPED_CHECKPOINT
    from bilinear_aod.scenes.dataset import load_dataset
    from bilinear_aod.scenes.source import BopSceneSource

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    n_scenes = pick(scale, 1, 2, 5)
    dataset = load_dataset(synth_dataset(cache, n_scenes))
    scene_bag = cache / f'scene-bag-{n_scenes}'
    if not (scene_bag / 'metadata.yaml').is_file():
        write_scene_bag(BopSceneSource(dataset), scene_bag, dataset=dataset)
    reps = pick(scale, 1, 3, 3)
    layouts = {'composed': True, 'four processes': False}
    if scale == 'tiny':  # the smoke test: one graph run (the layouts differ by one flag)
        layouts = {'composed': True}
    rates: dict[str, list[float]] = {k: [] for k in layouts}
    cpu_runs: dict[str, list[dict[str, float]]] = {k: [] for k in layouts}
    views: dict[str, list[int]] = {k: [] for k in layouts}
    policy_cpu: dict[str, list[float]] = {k: [] for k in layouts}
    local_rate, episodes = [], 0
    for _ in range(reps):
        for name, compose in layouts.items():
            summary, cpu = _graph_run(scene_bag, compose=compose)
            episodes = int(summary['episodes'])  # type: ignore[call-overload]
            rates[name].append(episodes / float(summary['running_s']))  # type: ignore[arg-type]
            cpu_runs[name].append(cpu)
            views[name].append(int(summary['latency_s']['request_to_view']['n']))  # type: ignore[index]
            policy_cpu[name].append(float(summary['running_cpu_s']) / views[name][-1])  # type: ignore[arg-type]
        seconds, n = _in_process_s(scene_bag, SHIPPED_CHECKPOINT)
        local_rate.append(n / seconds)
    local = float(np.median(local_rate))
    in_process_ms = 1e3 / local * episodes / float(np.median(views['composed']))
    rows = []
    for name, compose in layouts.items():
        # each process's CPU per view while running: the policy's process measures its own
        # over the running time; the others', a whole run's less the median of one-episode
        # runs' (start-up CPU moves by seconds from run to run); not at the tiny scale
        per_view: dict[str, float] = {}
        if scale != 'tiny':
            starts = [_graph_run(scene_bag, episodes=1, compose=compose)[1] for _ in range(reps)]
            startup = {  # a composed run has a log for its two processes only
                n: float(np.median([s[n] for s in starts]))
                for n in _NODES
                if all(n in s for s in starts)
            }
            own = 'viewpoint_server' if compose else 'policy'
            per_view = {
                node: float(
                    np.median(policy_cpu[name])
                    if node == own
                    else np.median(
                        [
                            (c[node] - startup[node]) / v
                            for c, v in zip(cpu_runs[name], views[name])
                        ]
                    )
                )
                for node in _NODES
                if all(node in c for c in cpu_runs[name])
            }
        label = {'viewpoint_server': 'server + detector + policy'} if compose else {}
        cpu_note = (
            ', '.join(f'{label.get(node, node)} {1e3 * s:.2f}' for node, s in per_view.items())
            or 'not measured'
        )
        what = (
            'viewpoint server, detector and policy in one process (--compose), the recorder in '
            'its own'
            if compose
            else 'four processes (the default)'
        )
        rows.append(
            Row(
                NAME,
                f'replay evaluation throughput, shipped bilinear MAP policy, every start view: '
                f'{what}',
                float(np.median(rates[name])),
                'in-process evaluate, same scenes',
                local,
                'episodes/s',
                higher_is_better=True,
                command=COMMAND,
                goal=0.5 if compose else None,
                note=f'{episodes} episodes on {n_scenes} scenes of 64 px, {reps} runs each; the '
                "graph records every message; CPU per view while running (ms; the policy's "
                'process measures its own, the others a whole run less one-episode runs): '
                f'{cpu_note}; in-process {in_process_ms:.2f} ms per view',
            )
        )
    return rows
