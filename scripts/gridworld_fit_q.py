"""Can a Grid World Q-network fit the true Q-values from the rendered images? No RL involved.

    .venv/bin/python scripts/gridworld_fit_q.py --network bilinear --image-size 30
    .venv/bin/python scripts/gridworld_fit_q.py --network linear --agent 255,255,255 \\
        --image-size 20

Value iteration gives ``Q*`` of the 10 x 10 world (the env's rewards, gamma 0.99) on every cell
from which the goal can be reached; the script renders the agent on each of those cells and
regresses the network (the ``small`` budget's Grid World streams, Adam at the paper's learning
rate, Huber loss, batches of 32) onto ``Q*``. Every ``--report`` steps it prints the mean squared
error, the share of cells whose greedy action is optimal, and the spread of the predicted state
values across cells: a spread of 0 means the network gives every cell the same values, i.e. it
does not see where the agent is.

It separates "the images do not show the state to this network" from "DQN fails to learn": a
render on which even this regression stays at a constant cannot be learned by DQN either.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from bilinear_aod.envs import gridworld
from bilinear_aod.experiments import BUDGETS
from bilinear_aod.nets import QNetConfig, build_qnet


def true_q(env: gridworld.GridWorldEnv, gamma: float) -> tuple[list[tuple[int, int]], np.ndarray]:
    """``Q*`` by value iteration on the cells that can reach the goal.

    :param env: the world.
    :param gamma: discount.
    :return: the cells and their ``[cells, 4]`` Q-values (actions in the env's order).
    """
    n = env.size
    moves = [gridworld._MOVES[d] for d in gridworld.DIRECTIONS]
    cells = [(r, c) for r in range(n) for c in range(n) if not env.walls[r, c]]

    def step(cell: tuple[int, int], a: int) -> tuple[tuple[int, int], float, bool]:
        r, c = cell[0] + moves[a][0], cell[1] + moves[a][1]
        if not (0 <= r < n and 0 <= c < n) or env.walls[r, c]:
            return cell, -0.1, False
        return (r, c), (1.0 if (r, c) == env.goal else 0.0), (r, c) == env.goal

    value = dict.fromkeys(cells, 0.0)
    for _ in range(1000):
        for cell in cells:
            if cell != env.goal:
                value[cell] = max(
                    rw + (0.0 if done else gamma * value[nxt])
                    for nxt, rw, done in (step(cell, a) for a in range(4))
                )
    reachable = [
        cell
        for cell in cells
        if cell != env.goal and gridworld.shortest_path_length(env.walls, cell, env.goal) > 0
    ]
    rows = []
    for cell in reachable:
        outcomes = (step(cell, a) for a in range(4))
        rows.append([rw + (0.0 if done else gamma * value[nxt]) for nxt, rw, done in outcomes])
    q = np.array(rows, dtype=np.float32)
    return reachable, q


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--network', choices=('linear', 'bilinear'), default='bilinear')
    parser.add_argument(
        '--agent',
        default=','.join(str(v) for v in gridworld._AGENT),
        help="the agent colour, R,G,B (default: the env's)",
    )
    parser.add_argument('--image-size', type=int, default=30)
    parser.add_argument('--size', type=int, default=10, help='cells per side')
    parser.add_argument('--steps', type=int, default=3000)
    parser.add_argument('--report', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    colour = tuple(int(v) for v in args.agent.split(','))
    if len(colour) != 3 or not all(0 <= v <= 255 for v in colour):
        parser.error(f'--agent must be three values in 0..255, got {args.agent!r}')
    gridworld._AGENT = colour  # the one rendering knob this diagnostic turns
    env = gridworld.GridWorldEnv(args.size, args.image_size)
    cells, q_star = true_q(env, gamma=0.99)
    images = []
    for cell in cells:
        env._pos = cell
        images.append(env._obs())
    x, y = torch.from_numpy(np.stack(images)), torch.from_numpy(q_star)
    channels = BUDGETS['small'].gridworld_net.channels  # type: ignore[union-attr]
    torch.manual_seed(args.seed)
    net = build_qnet(QNetConfig(kind=args.network, channels=channels), x.shape[1:], 4)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(args.seed)
    start = time.perf_counter()
    for it in range(args.steps + 1):
        if it % args.report == 0:
            with torch.no_grad():
                pred = net(x)
            chosen = y.gather(1, pred.argmax(1, keepdim=True)).squeeze(1)
            optimal = (chosen >= y.max(1).values - 1e-6).float().mean()
            print(
                f'{args.network} agent {colour} {args.image_size} px, step {it}: '
                f'mse {F.mse_loss(pred, y).item():.5f}, optimal greedy action on '
                f'{optimal.item():.0%} of {len(cells)} cells, spread of V across cells '
                f'{pred.max(1).values.std().item():.3f} '
                f'(true {y.max(1).values.std().item():.3f}), '
                f'{time.perf_counter() - start:.0f} s',
                flush=True,
            )
        if it == args.steps:
            break
        idx = torch.randint(len(x), (32,), generator=gen)
        loss = F.huber_loss(net(x[idx]), y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()


if __name__ == '__main__':
    main()
