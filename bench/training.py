"""Training throughput: DQN updates per second at batch 64, ours against Stable-Baselines3.

Both sides fill their replay buffer with the same transitions of the AOD env (random actions,
64x64x3, 16 actions; 32x32 at the tiny scale, a smoke run) and then run gradient updates
only, so the env is not in the figure.
Both use the same network: SB3's ``DQN`` gets a ``QNetwork`` whose ``forward`` is our
:class:`~bilinear_aod.nets.DuelingQNet` on the ``uint8`` batch (no SB3 feature extractor, no
extra layer). The algorithm is set alike: Huber loss, gradient norm clipped at 10 (SB3's
defaults), plain DQN target, Adam at 1e-3. Ours keeps the paper's prioritized replay (SB3's
buffer is uniform), which is more work per update.

The FLOP rate counts each update as 4 forward passes (``bilinear_aod.nets.forward_flops`` at
batch 64): the online forward and its backward (about 2 forwards), and the target forward.
The reference is a 2048 x 2048 fp32 ``torch.mm``, timed in the same repetitions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench._data import synth_dataset
from bench._harness import Row, Scale, interleaved, pick

NAME = 'training'
COMMAND = 'bilinear-aod bench --only training'
GRAD_CLIP = 10.0  # SB3 DQN's max_grad_norm default


def _transitions(env: Any, n: int) -> list[tuple[np.ndarray, int, float, np.ndarray, bool]]:
    rng = np.random.default_rng(0)
    out = []
    obs, _ = env.reset(seed=0)
    while len(out) < n:
        action = int(rng.integers(env.action_space.n))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        out.append((obs, action, float(reward), next_obs, bool(terminated or truncated)))
        obs = env.reset()[0] if terminated or truncated else next_obs
    return out


def _sb3_model(env: Any, net_config: Any, buffer_size: int) -> Any:
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.dqn.policies import DQNPolicy, QNetwork

    from bilinear_aod.nets import build_qnet

    class OursQNetwork(QNetwork):
        """SB3's Q-network slot holding our network; ``forward`` is ours on the uint8 batch."""

        def __init__(self, *args: Any, ours_config: Any, **kwargs: Any) -> None:
            kwargs.update(net_arch=[], normalize_images=False)
            super().__init__(*args, **kwargs)
            shape = self.observation_space.shape
            self.q_net = build_qnet(ours_config, shape, int(self.action_space.n))

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.q_net(obs)

    class OursPolicy(DQNPolicy):
        def __init__(self, *args: Any, ours_config: Any, **kwargs: Any) -> None:
            self.ours_config = ours_config
            super().__init__(*args, **kwargs)

        def make_q_net(self) -> QNetwork:
            net_args = self._update_features_extractor(self.net_args, features_extractor=None)
            return OursQNetwork(**net_args, ours_config=self.ours_config).to(self.device)

    model = DQN(
        OursPolicy,
        env,
        learning_rate=1e-3,
        buffer_size=buffer_size,
        learning_starts=0,
        batch_size=64,
        gamma=0.99,
        max_grad_norm=GRAD_CLIP,
        policy_kwargs={'ours_config': net_config},
        device='cpu',
        seed=0,
    )
    model.set_logger(Logger(None, []))  # no output files
    model._current_progress_remaining = 1.0  # what learn() sets before train() reads it
    return model


def run(scale: Scale, cache: Path) -> list[Row]:
    """Measure updates/s of ours and SB3 for both networks, and the achieved FLOP rate.

    :param scale: ``tiny``, ``quick`` or ``full``.
    :param cache: dataset cache folder.
    :return: the rows.
    """
    from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
    from bilinear_aod.compute import resolve_compute
    from bilinear_aod.envs import make_aod_env
    from bilinear_aod.nets import QNetConfig, build_qnet, forward_flops

    n = pick(scale, 96, 500, 2000)
    dataset = synth_dataset(cache, pick(scale, 1, 2, 2))
    side_px = pick(scale, 32, 64, 64)  # tiny: a smoke run; the figures are quick's and full's
    env = make_aod_env(dataset, split='all', image_size=side_px, seed=0)
    data = _transitions(env, n)
    shape, n_actions = (3, side_px, side_px), int(env.action_space.n)
    cases: dict[str, Any] = {}
    flops: dict[str, int] = {}
    for kind in ('linear', 'bilinear'):
        net_cfg = QNetConfig(kind=kind)
        flops[kind] = 4 * forward_flops(build_qnet(net_cfg, shape, n_actions), 64)
        dqn = DQNConfig(
            batch_size=64,
            buffer_size=n,
            learning_starts=0,
            loss='huber',
            grad_clip_norm=GRAD_CLIP,
            seed=0,
        )
        agents = {
            'ours': DQNAgent(dqn, net_cfg, shape, n_actions),
            'ours, contiguous layout': DQNAgent(
                dqn, net_cfg, shape, n_actions, channels_last=False
            ),
            'ours, bf16': DQNAgent(dqn, net_cfg, shape, n_actions, precision='bf16'),
        }
        for label, agent in agents.items():
            for obs, a, r, nxt, done in data:
                agent.replay.add(obs, a, r, nxt, done)
            cases[f'{kind}/{label}'] = agent.update
        model = _sb3_model(env, net_cfg, n)
        for obs, a, r, nxt, done in data:
            model.replay_buffer.add(
                obs[None], nxt[None], np.array([[a]]), np.array([r]), np.array([done]), [{}]
            )
        cases[f'{kind}/sb3'] = lambda m=model: m.train(gradient_steps=1, batch_size=64)
    side = pick(scale, 256, 2048, 2048)
    a, b = torch.randn(side, side), torch.randn(side, side)
    cases['matmul'] = lambda: torch.mm(a, b)
    times = interleaved(
        cases,
        repetitions=pick(scale, 1, 3, 5),
        calls=pick(scale, 1, 2, 2),
        warmup=pick(scale, 0, 1, 2),
    )
    med = {k: float(np.median(v)) for k, v in times.items()}
    matmul_gflops = 2 * side**3 / med['matmul'] / 1e9
    rows = []
    threads = torch.get_num_threads()
    auto = resolve_compute('cpu', 'auto')
    auto_precision, auto_reason = auto.precision, auto.reason.removeprefix('auto: ')
    for kind in ('linear', 'bilinear'):
        ours, sb3 = 1 / med[f'{kind}/ours'], 1 / med[f'{kind}/sb3']
        rows.append(
            Row(
                NAME,
                f'training updates/s, {kind}, batch 64 (prioritized replay vs SB3 uniform)',
                ours,
                'Stable-Baselines3 DQN, same network',
                sb3,
                'updates/s',
                higher_is_better=True,
                command=COMMAND,
                goal=1.5,
                note=f'{threads} torch thread; {len(times[f"{kind}/ours"])} updates each',
            )
        )
        bf16 = 1 / med[f'{kind}/ours, bf16']
        rows.append(
            Row(
                NAME,
                f'training updates/s, {kind}: ours in bf16 autocast (--precision bf16)',
                bf16,
                'ours in fp32, same run',
                ours,
                'updates/s',
                higher_is_better=True,
                command=COMMAND,
                note=f'--precision auto chooses {auto_precision} here ({auto_reason})',
            )
        )
        plain = 1 / med[f'{kind}/ours, contiguous layout']
        rows.append(
            Row(
                NAME,
                f'training updates/s, {kind}: ours without the channels-last layout',
                plain,
                'Stable-Baselines3 DQN, same network',
                sb3,
                'updates/s',
                higher_is_better=True,
                command=COMMAND,
                note='what the layout adds: compare with the row above',
            )
        )
        rows.append(
            Row(
                NAME,
                f'training FLOP rate, {kind} (4 forward passes per update)',
                flops[kind] * ours / 1e9,
                f'fp32 matmul {side}x{side}, same run',
                matmul_gflops,
                'GFLOP/s',
                higher_is_better=True,
                command=COMMAND,
                goal=0.5,
                note=f'{flops[kind] / 4e9:.2f} GFLOP per forward at batch 64',
            )
        )
    return rows
