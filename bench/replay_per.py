"""Prioritized replay: one ``sample(64)`` plus its ``update_priorities``, per sampled item.

Ours is :class:`~bilinear_aod.agents.replay.PrioritizedReplayBuffer`, the peer ``cpprb``'s
``PrioritizedReplayBuffer`` (C++ segment trees), both full, alpha 0.6, beta 0.4. A million
64x64x3 frames (12 GB) do not fit in memory, so both store 1-byte observations: the figure is
the priority structure plus the per-batch bookkeeping, not frame copying. Ours is filled by
writing its priority structure directly (a million ``add`` calls would take minutes), cpprb
by one batched ``add``. The new priorities are a function of the slot, so that a slot drawn
twice in a batch gets one value, as it does from one TD error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bench._harness import Row, Scale, interleaved, pick

NAME = 'replay'
COMMAND = 'bilinear-aod bench --only replay'
BATCH = 64


def _priorities(indices: np.ndarray) -> np.ndarray:
    return np.abs(np.sin(indices * 0.7)) + 1e-3


def _ours(capacity: int, rng: np.random.Generator) -> Any:
    from bilinear_aod.agents.replay import PrioritizedReplayBuffer

    buf = PrioritizedReplayBuffer(capacity, (1,), alpha=0.6, seed=0)
    buf.add(np.zeros(1, np.uint8), 0, 0.0, np.ones(1, np.uint8), False)
    buf.tree.update(np.arange(capacity), rng.random(capacity) + 0.01)
    buf._size = capacity  # every slot refers to the frames of the one transition added

    def step() -> None:
        batch = buf.sample(BATCH, 0.4)
        buf.update_priorities(batch.indices, _priorities(batch.indices))

    return step


def _cpprb(capacity: int, rng: np.random.Generator) -> Any:
    import cpprb

    spec = {
        'obs': {'shape': (1,), 'dtype': np.uint8},
        'act': {'dtype': np.int64},
        'rew': {},
        'next_obs': {'shape': (1,), 'dtype': np.uint8},
        'done': {},
    }
    buf = cpprb.PrioritizedReplayBuffer(capacity, spec, alpha=0.6)
    buf.add(
        obs=np.zeros((capacity, 1), np.uint8),
        act=np.zeros(capacity, np.int64),
        rew=np.zeros(capacity),
        next_obs=np.ones((capacity, 1), np.uint8),
        done=np.zeros(capacity),
        priorities=rng.random(capacity) + 0.01,
    )

    def step() -> None:
        batch = buf.sample(BATCH, beta=0.4)
        buf.update_priorities(batch['indexes'], _priorities(batch['indexes']))

    return step


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure sample + priority update per item at two capacities.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: unused (no dataset needed).
    :return: the rows.
    """
    del cache
    rows = []
    for capacity in pick(scale, (1000,), (10_000, 1_000_000), (10_000, 1_000_000)):
        rng = np.random.default_rng(0)
        cases = {'ours': _ours(capacity, rng), 'cpprb': _cpprb(capacity, rng)}
        times = interleaved(
            cases,
            repetitions=pick(scale, 2, 20, 60),
            calls=pick(scale, 5, 20, 30),
            warmup=pick(scale, 2, 20, 50),
        )
        per_item = {k: float(np.median(v)) / BATCH * 1e6 for k, v in times.items()}
        rows.append(
            Row(
                NAME,
                f'prioritized replay, sample + priority update, capacity {capacity:,}',
                per_item['ours'],
                'cpprb PrioritizedReplayBuffer',
                per_item['cpprb'],
                'us per item',
                higher_is_better=False,
                command=COMMAND,
                goal=1.0,
                note=f'batch {BATCH}, 1-byte observations; {len(times["ours"])} batches each',
            )
        )
    return rows
