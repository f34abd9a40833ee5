"""Decision latency: Q-values of one 64x64x3 observation, bilinear network, 16 actions.

The peer is the plain path, :class:`~bilinear_aod.agents.dqn.GreedyPolicy` with
``backend='eager'`` (the network under ``torch.inference_mode``). Ours is ONNX Runtime through
the same class (``load_policy(run, backend='auto')``). Beside them, for information: eager
PyTorch with channels-last weights, and ``torch.compile`` (full scale only: it compiles for
tens of seconds). The networks have the same weights (seeded); every candidate must give the
same greedy action as eager PyTorch on a fixed test set: every start-view observation of the
cached synthetic scenes plus seeded noise images.
"""

from __future__ import annotations

import copy
import itertools
import os
from pathlib import Path
import time
from unittest import mock

import numpy as np
import torch

from bench._data import synth_dataset
from bench._harness import Row, Scale, interleaved, percentile_ms, pick

NAME = 'decision'
COMMAND = 'bilinear-aod bench --only decision'


def _test_set(cache: Path, n_scenes: int, n_noise: int) -> np.ndarray:
    from bilinear_aod.agents.inference import probe_observations
    from bilinear_aod.envs import make_aod_env

    env = make_aod_env(synth_dataset(cache, n_scenes), split='all', image_size=64)
    views = []
    for sid in env.scene_ids:
        for v in env.task(sid).start_views():
            obs, _ = env.reset(options={'scene_id': sid, 'start_view': int(v)})
            views.append(obs)
    env.close()
    return np.concatenate([np.stack(views), probe_observations((3, 64, 64), n_noise, seed=1)])


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure batch-1 decision latency, ours against eager PyTorch.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :return: the rows.
    """
    from bilinear_aod.agents.dqn import GreedyPolicy
    from bilinear_aod.nets import make_qnet

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = make_qnet('bilinear', (3, 64, 64), 16).eval()
    test = _test_set(cache, pick(scale, 1, 2, 2), pick(scale, 8, 64, 256))
    eager = GreedyPolicy(net, backend='eager')
    from bilinear_aod.agents.inference import ONNX_CACHE_ENV

    # the build as a first start pays it: export included
    with mock.patch.dict(os.environ, {ONNX_CACHE_ENV: 'off'}):
        t0 = time.perf_counter()
        ours = GreedyPolicy(copy.deepcopy(net), backend='onnxruntime')
        build_s = time.perf_counter() - t0
    channels_last = copy.deepcopy(net).to(memory_format=torch.channels_last)

    def cl_q(obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(obs[None]).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            return channels_last(x)[0].numpy()

    candidates = {'eager': eager.q_values, 'onnxruntime': ours.q_values, 'channels-last': cl_q}
    compile_note = ''
    if scale == 'full':
        try:
            compiled = torch.compile(copy.deepcopy(net))
            t0 = time.perf_counter()
            with torch.inference_mode():
                compiled(torch.from_numpy(test[:1]))
            compile_note = f'compiled in {time.perf_counter() - t0:.0f} s'

            def compiled_q(obs: np.ndarray) -> np.ndarray:
                with torch.inference_mode():
                    return compiled(torch.from_numpy(obs[None]))[0].numpy()

            candidates['torch.compile'] = compiled_q
        except Exception as exc:  # torch.compile needs a C++ compiler; report, do not fail
            compile_note = f'torch.compile failed: {type(exc).__name__}'

    want = np.stack([eager.q_values(o) for o in test])
    checks = {}
    for name, fn in candidates.items():
        got = np.stack([fn(o) for o in test])
        same = int((got.argmax(1) == want.argmax(1)).sum())
        checks[name] = f'same action on {same}/{len(test)} test observations, max abs dQ ' + (
            f'{np.abs(got - want).max():.1e}'
        )

    cycle = {name: itertools.cycle(test) for name in candidates}
    times = interleaved(
        {name: (lambda n=name: candidates[n](next(cycle[n]))) for name in candidates},
        repetitions=pick(scale, 2, 10, 30),
        calls=pick(scale, 5, 30, 50),
        warmup=pick(scale, 2, 20, 50),
    )
    rows = []
    base = times['eager']
    note = (
        f'ONNX Runtime {torch.get_num_threads()} thread, built in {build_s:.1f} s without the '
        'export cache; '
        f'{checks["onnxruntime"]}'
    )
    for q in (50, 99):
        rows.append(
            Row(
                NAME,
                f'decision latency p{q}, bilinear 64x64x3, batch 1: ONNX Runtime',
                percentile_ms(times['onnxruntime'], q),
                'eager PyTorch',
                percentile_ms(base, q),
                'ms',
                higher_is_better=False,
                command=COMMAND,
                goal=3.0,
                note=note if q == 50 else f'{len(base)} calls each, alternating',
            )
        )
    for name in candidates:
        if name in ('eager', 'onnxruntime'):
            continue
        extra = f'; {compile_note}' if name == 'torch.compile' else ''
        rows.append(
            Row(
                NAME,
                f'decision latency p50, bilinear 64x64x3, batch 1: {name} (not chosen)',
                percentile_ms(times[name], 50),
                'eager PyTorch',
                percentile_ms(base, 50),
                'ms',
                higher_is_better=False,
                command=COMMAND,
                note=checks[name] + extra,
            )
        )
    return rows
