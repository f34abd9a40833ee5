"""DQN agents: replay buffers, the DQN algorithm, schedules and checkpoints.

- :mod:`~bilinear_aod.agents.replay` -- uniform and prioritized replay (:class:`ReplayBatch`);
- :mod:`~bilinear_aod.agents.dqn` -- :class:`DQNConfig`, :class:`DQNAgent`,
  :class:`GreedyPolicy`;
- :mod:`~bilinear_aod.agents.schedules` -- :class:`LinearSchedule`;
- :mod:`~bilinear_aod.agents.inference` -- fast Q-values of trained networks
  (:func:`make_q_function`: ONNX Runtime, eager PyTorch as the fallback);
- :mod:`~bilinear_aod.agents.checkpoint` -- run folders, :func:`load_policy`, and the
  :class:`CheckpointError` hierarchy.
"""

from __future__ import annotations

from bilinear_aod.agents.checkpoint import (
    CheckpointCorruptError,
    CheckpointError,
    CheckpointMismatchError,
    CheckpointNotFoundError,
    CheckpointVersionError,
    RunConfig,
    load_agent,
    load_checkpoint,
    load_policy,
    read_run_config,
    save_checkpoint,
)
from bilinear_aod.agents.dqn import (
    TASK_TARGET_UPDATE_EPISODES,
    DQNAgent,
    DQNConfig,
    GreedyPolicy,
)
from bilinear_aod.agents.inference import (
    InferenceBackendError,
    make_q_function,
)
from bilinear_aod.agents.replay import (
    PrioritizedReplayBuffer,
    ReplayBatch,
    ReplayBuffer,
    SumTree,
    make_replay,
)
from bilinear_aod.agents.schedules import LinearSchedule

__all__ = [
    'TASK_TARGET_UPDATE_EPISODES',
    'CheckpointCorruptError',
    'CheckpointError',
    'CheckpointMismatchError',
    'CheckpointNotFoundError',
    'CheckpointVersionError',
    'DQNAgent',
    'DQNConfig',
    'GreedyPolicy',
    'InferenceBackendError',
    'LinearSchedule',
    'PrioritizedReplayBuffer',
    'ReplayBatch',
    'ReplayBuffer',
    'RunConfig',
    'SumTree',
    'load_agent',
    'load_checkpoint',
    'load_policy',
    'make_q_function',
    'make_replay',
    'read_run_config',
    'save_checkpoint',
]
