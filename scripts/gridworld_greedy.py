"""What the greedy policy of a Grid World run does: its actions, how often it does not move,
and how far apart its Q-values are.

    .venv/bin/python scripts/gridworld_greedy.py runs/fig5_small_v2/runs/gridworld10-bilinear-s0

Rolls the run's latest checkpoint greedily for a few episodes (100 steps each) in the run's
own env (the budget's render and step limit) and prints one line: the greedy action counts,
the steps on which the observation did not change (a bump: the agent stays), and the median
spread max Q - min Q. A collapsed run shows one action, every step a bump, and a spread far
below the 0.1 a bump costs.

``--plot PNG`` also draws the first greedy episode's path over the observation the network
sees at the start (the budget's render, enlarged).
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np
import torch

from bilinear_aod.agents.checkpoint import load_agent
from bilinear_aod.experiments import BUDGETS, env_factory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('run', type=Path, help='a Grid World run folder')
    parser.add_argument('--budget', default='small', choices=sorted(BUDGETS))
    parser.add_argument('--episodes', type=int, default=5)
    parser.add_argument('--plot', type=Path, help="draw the first episode's path here (PNG)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent, config = load_agent(args.run, load_replay=False)
    task = config.task
    budget = BUDGETS[args.budget]
    env = env_factory(task, None, budget.observation_size(task), **budget.env_options(task))()
    actions: collections.Counter[int] = collections.Counter()
    spreads: list[float] = []
    still = 0
    first_obs: np.ndarray | None = None
    path: list[tuple[int, int]] = []
    reached = False
    for episode in range(args.episodes):
        obs, info = env.reset(seed=1000 + episode)
        if episode == 0:
            first_obs, path = obs, [info['position']]
        for _ in range(100):
            q = agent.q_values(obs)  # the agent's own path: uint8 in, scaled by the network
            action = int(q.argmax())
            actions[action] += 1
            spreads.append(float(q.max() - q.min()))
            nxt, _, terminated, truncated, info = env.step(action)
            if episode == 0:
                path.append(info['position'])
                reached = reached or terminated
            still += int(np.array_equal(nxt, obs))
            obs = nxt
            if terminated or truncated:
                break
    steps = sum(actions.values())
    print(
        f'{args.run}: greedy actions {dict(sorted(actions.items()))}; the agent stayed on '
        f'{still} of {steps} steps; median Q spread {np.median(spreads):.4f}'
    )
    if args.plot is not None and first_obs is not None:
        _plot(args.plot, first_obs, path, env.unwrapped.size, reached, args.run)


def _plot(
    out: Path, obs: np.ndarray, path: list[tuple[int, int]], size: int, reached: bool, run: Path
) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    image = obs.transpose(1, 2, 0)
    cell = image.shape[0] / size
    fig, ax = plt.subplots(figsize=(4.8, 5.0))
    ax.imshow(image, interpolation='nearest')
    ys = [(r + 0.5) * cell - 0.5 for r, _ in path]
    xs = [(c + 0.5) * cell - 0.5 for _, c in path]
    ax.plot(xs, ys, color='tab:blue', linewidth=2, marker='o', markersize=3)
    moves = len(path) - 1
    ax.set_title(
        f'{run.name}: greedy path, {moves} moves, '
        + ('goal reached' if reached else 'goal not reached'),
        fontsize=9,
    )
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
