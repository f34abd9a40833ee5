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
    """``Q*`` by value iteration on the cells that can reach the goal, with the env's own moves
    and rewards (one step from every free cell, read back from :meth:`GridWorldEnv.step`).

    :param env: the world.
    :param gamma: discount.
    :return: the cells and their ``[cells, 4]`` Q-values (actions in the env's order).
    """
    cells = [
        (int(r), int(c))
        for r, c in np.argwhere(~env.walls)
        if (r, c) != env.goal and gridworld.shortest_path_length(env.walls, (r, c), env.goal) > 0
    ]
    outcome: dict[tuple[tuple[int, int], int], tuple[tuple[int, int], float, bool]] = {}
    for cell in cells:
        for a in range(int(env.action_space.n)):
            env.reset(options={'start': cell})
            _, reward, terminated, _, info = env.step(a)
            outcome[cell, a] = (info['position'], float(reward), bool(terminated))
    value = dict.fromkeys(cells, 0.0)

    def q(cell: tuple[int, int], a: int) -> float:
        nxt, reward, done = outcome[cell, a]
        return reward + (0.0 if done else gamma * value[nxt])

    for _ in range(1000):
        for cell in cells:
            value[cell] = max(q(cell, a) for a in range(4))
    return cells, np.array([[q(c, a) for a in range(4)] for c in cells], dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--network', choices=('linear', 'bilinear'), default='bilinear')
    parser.add_argument(
        '--agent',
        default=','.join(str(v) for v in gridworld.AGENT_COLOUR),
        help="the agent colour, R,G,B (default: the env's)",
    )
    parser.add_argument('--image-size', type=int, default=30)
    parser.add_argument('--size', type=int, default=10, help='cells per side')
    parser.add_argument('--steps', type=int, default=3000)
    parser.add_argument('--report', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    try:
        colour = tuple(int(v) for v in args.agent.split(','))
        env = gridworld.GridWorldEnv(args.size, args.image_size, agent_colour=colour)
    except ValueError as exc:
        parser.error(f'--agent {args.agent!r}: {exc}')
    cells, q_star = true_q(env, gamma=0.99)
    images = [env.reset(options={'start': cell})[0] for cell in cells]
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
