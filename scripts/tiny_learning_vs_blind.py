"""Can a CI-sized bilinear DQN beat the best image-blind baseline on the tiny test set?

Trains the learning test's network (32 px, streams of 4-8 channels, mirror augmentation) on
the two seen scenes of the tests' tiny synthetic set, then scores it, the random policy and the
best blind baseline (fitted on the seen scenes) on the seen and the unseen scene::

    PYTHONPATH=tests .venv/bin/python scripts/tiny_learning_vs_blind.py --episodes 1500

It prints one line per split. ``tests/test_learning_aod.py`` quotes what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
import tempfile
import time

import torch

from bilinear_aod.agents.dqn import DQNConfig
from bilinear_aod.envs import AODEnv
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.envs.blind import blind_baselines
from bilinear_aod.evaluate import evaluate
from bilinear_aod.nets import QNetConfig
from bilinear_aod.scenes import load_dataset
from bilinear_aod.scenes.synth import generate_dataset
from bilinear_aod.task import TaskConfig
from bilinear_aod.train import TrainConfig, train


def main() -> None:
    from conftest import TINY_SYNTH  # the tests' tiny set (run with PYTHONPATH=tests)

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--episodes', type=int, default=1500)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--network', choices=('linear', 'bilinear'), default='bilinear')
    parser.add_argument('--no-augment', action='store_true')
    parser.add_argument(
        '--scenes', type=int, default=None, help='scenes in the set (default: the tiny set, 3)'
    )
    parser.add_argument('--seen', type=int, default=None, help='of which seen (default 2)')
    args = parser.parse_args()
    synth = TINY_SYNTH
    if args.scenes is not None or args.seen is not None:
        synth = dataclasses.replace(
            TINY_SYNTH,
            n_scenes=args.scenes or TINY_SYNTH.n_scenes,
            n_seen=args.seen or TINY_SYNTH.n_seen,
        )
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = generate_dataset(Path(tmp) / 'synth', synth, jobs=1, progress=False)
        ds = load_dataset(root)

        def env_of(scenes: list) -> AODEnv:
            targets = {s.scene_id: ds.targets(s.scene_id) for s in scenes}
            return AODEnv(scenes, targets, TaskConfig(), image_size=32)

        seen, unseen = list(ds.split('seen')), list(ds.split('unseen'))
        dqn = DQNConfig.for_task(
            'aod',
            batch_size=16,
            buffer_size=8000,
            learning_starts=100,
            train_every=2,
            target_update_episodes=10,
            epsilon_decay_episodes=int(args.episodes * 0.6),
            seed=args.seed,
            mirror_augment=not args.no_augment,
        )
        net = QNetConfig(kind=args.network, channels=(4, 8, 8, 8, 8))
        t0 = time.perf_counter()
        result = train(
            lambda: env_of(seen),
            Path(tmp) / 'run',
            task='aod-map',
            dqn=dqn,
            net=net,
            config=TrainConfig(
                episodes=args.episodes, progress=True, tensorboard=False, checkpoint_every=None
            ),
            device='cpu',
        )
        print(f'trained {args.episodes} episodes in {time.perf_counter() - t0:.0f} s')
        blind = blind_baselines(ds, TaskConfig())
        for split, scenes in (('seen', seen), ('unseen', unseen)):
            env = env_of(scenes)
            learned = evaluate(env, QPolicy(result.agent.greedy_policy()))
            rand = evaluate(env, make_baseline('random', env, 0))
            best = blind['best'][split]
            print(
                f'{split}: {learned.n} episodes; learned SR {learned.sr:.3f}, random '
                f'{rand.sr:.3f}, best blind ({best}) {blind[best][split]["sr"]:.3f}'
            )


if __name__ == '__main__':
    main()
