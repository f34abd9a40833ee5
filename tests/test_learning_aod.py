"""Learning evidence on the AOD task itself: a tiny bilinear DQN beats the random policy.

One seen scene of the tiny synthetic set, 32 px observations, narrow streams, 300 episodes
(about half a minute on two cores), in fp32 and, where the CPU multiplies bf16 natively, in
bf16 autocast. Measured when the test was written: the trained greedy
policy succeeds from 92 % of the start views, the random policy from 59 %, the untrained
network from far fewer; the margin asserted is set well inside that gap.

Why random and not the best image-blind baseline: on the scenes a policy trains on, the
open-loop baseline (one fitted action sequence per start view) is an oracle by construction,
so no learner can beat it there; beating it on unseen scenes takes a policy that reads the
image, which on the default set took 8,000 episodes with augmentation (about 30 min on one
core, ``docs/results/shipped_v2``), far beyond a CI test. That claim is measured by the
committed results, which always print the blind baselines beside the learner.

On this tiny set the comparison on the unseen scene says nothing either way.
``scripts/tiny_learning_vs_blind.py`` measured it on a 2-core AMD EPYC (seed 0, bilinear,
mirror augmentation, trained on the two seen scenes):
- every blind baseline fitted on the seen scenes scores 0 % on the unseen one, and random
  6.4 % (8 of 125), so even random "beats" them there;
- after 500 episodes (1.7 min) the learner scores 20.4 % seen and 0.0 % unseen;
- after 1,500 episodes (6 min) it scores 71.6 % seen and 12.0 % unseen (15 of 125). Against
  random's 8 of 125 that difference is not significant.
More seen scenes do not bring it within CI either: the same script on a 12-scene version of
the tiny set (``--scenes 12 --seen 10 --episodes 2000``, 10 min on one core of the same machine)
scored 60.4 % seen and 20.0 % unseen (250 episodes), below the best blind baseline there
(sweep, 38.8 % unseen; open-loop 80.6 % seen) and above random (10.8 %).
A test of "learned beats the best blind baseline and random on unseen scenes" therefore needs
a larger set and a longer run than CI has.
"""

from __future__ import annotations

import pytest
import torch

from bilinear_aod.agents.dqn import DQNConfig
from bilinear_aod.compute import resolve_compute
from bilinear_aod.envs import AODEnv
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.evaluate import evaluate
from bilinear_aod.nets import QNetConfig
from bilinear_aod.scenes import load_dataset
from bilinear_aod.task import TaskConfig
from bilinear_aod.train import TrainConfig, train


def _bf16_native() -> bool:
    return resolve_compute('cpu', 'auto').precision == 'bf16'


@pytest.mark.slow
@pytest.mark.parametrize(
    'precision',
    [
        'fp32',
        pytest.param(
            'bf16',
            marks=pytest.mark.skipif(
                not _bf16_native(), reason='this CPU has no bf16 matrix units (AMX/AVX512-BF16)'
            ),
        ),
    ],
)
def test_bilinear_dqn_beats_random_on_a_seen_scene(synth_root, tmp_path, precision):
    torch.set_num_threads(1)
    ds = load_dataset(synth_root)
    scene = ds.scene('000001')

    def make_env() -> AODEnv:
        return AODEnv([scene], {'000001': ds.targets('000001')}, TaskConfig(), image_size=32)

    dqn = DQNConfig.for_task(
        'aod',
        batch_size=16,
        buffer_size=4000,
        learning_starts=100,
        train_every=2,
        target_update_episodes=10,
        epsilon_decay_episodes=180,
        seed=0,
    )
    net = QNetConfig(kind='bilinear', channels=(4, 8, 8, 8, 8))
    env = make_env()
    from bilinear_aod.agents.dqn import DQNAgent

    untrained = DQNAgent(
        dqn, net, env.observation_space.shape, int(env.action_space.n), precision=precision
    )
    result = train(
        make_env,
        tmp_path / 'run',
        task='aod-map',
        dqn=dqn,
        net=net,
        config=TrainConfig(episodes=300, progress=False, tensorboard=False, checkpoint_every=None),
        device='cpu',
        precision=precision,
    )
    assert result.agent.precision == precision
    learned = evaluate(env, QPolicy(result.agent.greedy_policy()))
    random = evaluate(env, make_baseline('random', env, 0))
    before = evaluate(env, QPolicy(untrained.greedy_policy()))
    assert learned.sr >= random.sr + 0.15, (learned.sr, random.sr)
    # APL over all episodes (a failure counts 15): the random policy's APL over its few
    # successes alone is biased towards the lucky short paths
    assert learned.apl_all < random.apl_all, (learned.apl_all, random.apl_all)
    assert before.sr <= learned.sr - 0.2, (before.sr, learned.sr)
