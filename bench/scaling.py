"""Scaling: env steps/s with 1, 2 and 4 environments, and evaluation time as scenes double.

Env steps: the AOD env (64x64, MAP) on the cached two-scene set with random actions, in
Gymnasium's ``SyncVectorEnv`` and ``AsyncVectorEnv`` (one process per env), against one plain
env in this process. The figure counts env steps (vector steps x envs).

Evaluation: :func:`bilinear_aod.evaluate.evaluate` of a bilinear Q-network (seeded, untrained:
most episodes run to the 15-action limit, the costliest case) over every start view of the
unseen split, for sets of 2, 4 and 8 scenes; each set is compared with the one half its size
(0.5x is linear scaling). The policy is the fast path (``backend='auto'``); one more row
compares it with eager PyTorch on the largest set.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench._data import synth_dataset
from bench._harness import Row, Scale, interleaved, pick

NAME = 'scaling'
COMMAND = 'bilinear-aod bench --only scaling'


def _env_factory(data: Path, seed: int) -> Callable[[], Any]:
    def make() -> Any:
        from bilinear_aod.envs import make_aod_env

        return make_aod_env(data, split='all', image_size=64, seed=seed)

    return make


def _vector_steps(vec: Any, steps: int, rng: np.random.Generator) -> Callable[[], None]:
    n = vec.num_envs

    def run() -> None:
        for _ in range(steps):
            vec.step(rng.integers(0, 16, size=n))

    return run


def _single_steps(env: Any, steps: int, rng: np.random.Generator) -> Callable[[], None]:
    def run() -> None:
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(16)))
            if terminated or truncated:
                env.reset()

    return run


def _env_rows(scale: Scale, cache: Path) -> list[Row]:
    import gymnasium as gym

    data = synth_dataset(cache, pick(scale, 1, 2, 2))
    steps = pick(scale, 20, 400, 2000)
    rng = np.random.default_rng(0)
    single = _env_factory(data, 0)()
    single.reset(seed=0)
    cases: dict[str, Callable[[], None]] = {'1 env': _single_steps(single, steps, rng)}
    vectors = []
    counts = pick(scale, (1, 2), (1, 2, 4), (1, 2, 4))
    for mode in ('sync', 'async'):
        for n in counts:
            fns = [_env_factory(data, k) for k in range(n)]
            # spawn, not fork: this process may hold DDS or ONNX Runtime threads
            vec = (
                gym.vector.SyncVectorEnv(fns)
                if mode == 'sync'
                else gym.vector.AsyncVectorEnv(fns, context='spawn')
            )
            vec.reset(seed=0)
            vectors.append(vec)
            cases[f'{mode} {n}'] = _vector_steps(vec, steps // n, rng)
    try:
        # one untimed round first: the first visit of a view reads its files
        times = interleaved(cases, repetitions=pick(scale, 1, 3, 5), warmup=1)
    finally:
        for vec in vectors:
            vec.close()
        single.close()
    rate = {}
    for name, t in times.items():
        n = 1 if name == '1 env' else int(name.split()[1])
        rate[name] = (steps // n) * n / float(np.median(t))
    rows = []
    for name in cases:
        if name == '1 env':
            continue
        mode, n = name.split()
        rows.append(
            Row(
                NAME,
                f'env steps/s, {n} AOD env{"s" * (n != "1")}, Gymnasium {mode} vector env',
                rate[name],
                '1 env, no vector env',
                rate['1 env'],
                'steps/s',
                higher_is_better=True,
                command=COMMAND,
                note=f'random actions, {steps} env steps per run'
                + ('; one process per env' if mode == 'async' else ''),
            )
        )
    return rows


def _evaluation_rows(scale: Scale, cache: Path) -> list[Row]:
    import torch

    from bilinear_aod.agents.dqn import GreedyPolicy
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.envs.baselines import QPolicy
    from bilinear_aod.evaluate import evaluate
    from bilinear_aod.nets import make_qnet

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = make_qnet('bilinear', (3, 64, 64), 16).eval()
    stride = pick(scale, 40, 4, 1)
    sizes = pick(scale, (1, 2), (2, 4, 8), (2, 4, 8))
    fast = QPolicy(GreedyPolicy(net, backend='auto'))
    envs = {n: make_aod_env(synth_dataset(cache, n), split='unseen', image_size=64) for n in sizes}
    episodes = {n: 0 for n in sizes}

    def timed(n: int, policy: Any) -> Callable[[], None]:
        def go() -> None:
            episodes[n] = evaluate(envs[n], policy, split='unseen', start_stride=stride).n

        return go

    cases = {f'{n} scenes': timed(n, fast) for n in sizes}
    largest = sizes[-1]
    cases[f'{largest} scenes, eager'] = timed(largest, QPolicy(GreedyPolicy(net)))
    times = interleaved(cases, repetitions=pick(scale, 1, 1, 2), warmup=0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    rows = []
    for small, big in zip(sizes, sizes[1:]):
        rows.append(
            Row(
                NAME,
                f'evaluation time, unseen split of {big} scenes ({episodes[big]} episodes)',
                med[f'{big} scenes'],
                f'{small} scenes ({episodes[small]} episodes)',
                med[f'{small} scenes'],
                's',
                higher_is_better=False,
                command=COMMAND,
                note=f'0.5x = linear; {fast.greedy.backend} policy, every '
                + (f'{stride}th start view' if stride > 1 else 'start view'),
            )
        )
    rows.append(
        Row(
            NAME,
            f'evaluation time, unseen split of {largest} scenes: {fast.greedy.backend} policy',
            med[f'{largest} scenes'],
            'eager PyTorch policy',
            med[f'{largest} scenes, eager'],
            's',
            higher_is_better=False,
            command=COMMAND,
            note='the decision fast path in a whole evaluation (env steps included)',
        )
    )
    return rows


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure env and evaluation scaling.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :return: the rows.
    """
    return _env_rows(scale, cache) + _evaluation_rows(scale, cache)
