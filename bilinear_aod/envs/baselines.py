"""The policy vocabulary of the AOD task, and its baselines.

:class:`Policy` is what every player is, wherever it plays (the Gymnasium env under
:func:`bilinear_aod.evaluate.evaluate`, or the policy node over the graph): ``reset(seed)``
per episode, ``act(obs, info) -> int`` per step. ``info`` has at least the env's ``scene_id``,
``view_index``, ``targets`` and ``step``. The players:

- :class:`QPolicy`, a trained Q-network, greedy (its Q-values in :attr:`QPolicy.last_q`);
- :class:`OraclePolicy` reads the true task state (it is the upper bound, not a fair player);
- :class:`RandomPolicy` ignores the input;
- the image-blind baselines of :mod:`bilinear_aod.envs.blind` (``sweep``, ``open-loop``,
  ``open-loop-rot``) are fitted on the seen scenes and know only the start view and the step;
- :class:`EpsilonPolicy` wraps any of them with epsilon noise.

A policy that never looks at the observation says so (``needs_observation = False``), so that
the node does not build one for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bilinear_aod.catalog import BASELINE_NAMES, BLIND_KINDS
from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.blind import BlindPolicy, fit_blind
from bilinear_aod.task import SceneTask

__all__ = [
    'EpsilonPolicy',
    'OraclePolicy',
    'Policy',
    'QPolicy',
    'RandomPolicy',
    'TaskState',
    'make_baseline',
    'needs_observation',
]


@runtime_checkable
class Policy(Protocol):
    """What evaluation and the policy node need of a policy."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Prepare for a new episode."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        """The action at an observation.

        :param obs: the observation.
        :param info: the env's info dict for that observation.
        :return: action id.
        """
        ...


def needs_observation(policy: Policy) -> bool:
    """Whether a policy looks at its observation (a learned one does, the baselines do not).

    :param policy: the policy.
    :return: its ``needs_observation``, ``True`` where it does not say.
    """
    return bool(getattr(policy, 'needs_observation', True))


class TaskState(Protocol):
    """Where the true state of a running episode is read: the env, or the policy node."""

    @property
    def current_task(self) -> SceneTask | None:
        """The task of the running episode."""
        ...

    @property
    def state(self) -> tuple[int, int]:
        """``(view index, found bit mask)`` of the running episode."""
        ...


class OraclePolicy:
    """Moves along a shortest path to success (knows every view's detection in advance)."""

    name = 'oracle'
    needs_observation = False

    def __init__(self, env: TaskState) -> None:
        """Bind to what it reads the true state from.

        :param env: the env (or the policy node) running the episode.
        """
        self.env = env

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, obs: np.ndarray | None, info: dict[str, Any]) -> int:
        """The lowest action id on a shortest path from the current state."""
        task = self.env.current_task
        if task is None:
            raise RuntimeError('the env has no running episode')
        view, found = self.env.state
        return task.oracle_action(view, found)


class RandomPolicy:
    """Uniformly random actions from its own seeded generator."""

    name = 'random'
    needs_observation = False

    def __init__(self, n_actions: int, seed: int | None = None) -> None:
        """Create the policy.

        :param n_actions: size of the action space.
        :param seed: seed of its generator.
        """
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Reseed when a seed is given."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray | None, info: dict[str, Any]) -> int:
        """A uniformly random action."""
        return int(self.rng.integers(self.n_actions))


class QPolicy:
    """A trained Q-network as a policy: greedy, batch 1, deterministic."""

    def __init__(self, greedy: Any, name: str | None = None) -> None:
        """Wrap anything with ``act(obs)`` and ``q_values(obs)``.

        :param greedy: e.g. :class:`~bilinear_aod.agents.dqn.GreedyPolicy` (from
            ``load_policy(run)`` or ``agent.greedy_policy()``).
        :param name: name in reports (default: the network kind, e.g. ``bilinear``).
        """
        self.greedy = greedy
        net = getattr(greedy, 'net', None)
        self.name = name or (net.config.kind if net is not None else 'q-network')
        self.last_q = np.zeros(0, np.float32)
        """The Q-values behind the last action (the node publishes them)."""
        self._prepared: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self, seed: int | None = None) -> None:
        """Forget a prepared observation; the policy is deterministic otherwise."""
        self._prepared = None

    def prepare(self, obs: np.ndarray) -> None:
        """Compute the Q-values of an observation ahead of :meth:`act`.

        The next :meth:`act` on this very array (the same object) takes them instead of a
        forward pass of its own; any other call forgets them. The policy node prepares the
        observation of a view as soon as its image is here, while the detector works on it.

        :param obs: the observation the next action may be asked for.
        """
        self._prepared = (obs, np.asarray(self.greedy.q_values(obs), dtype=np.float32))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        """The greedy action (lowest index among ties), from one forward pass (or the Q-values
        :meth:`prepare` computed for this observation)."""
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared[0] is obs:
            self.last_q = prepared[1]
        else:
            self.last_q = np.asarray(self.greedy.q_values(obs), dtype=np.float32)
        return int(np.argmax(self.last_q))

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """The Q-values behind it."""
        return np.asarray(self.greedy.q_values(obs))


class EpsilonPolicy:
    """Any policy with epsilon noise: a uniformly random action with probability epsilon.

    The noise has its own generator, seeded from the episode's seed, so that the wrapped policy
    sees the same seeds as without noise.
    """

    def __init__(self, base: Policy, epsilon: float, n_actions: int) -> None:
        """Wrap a policy.

        :param base: the policy.
        :param epsilon: probability of a random action.
        :param n_actions: size of the action space.
        """
        self.base = base
        self.epsilon = epsilon
        self.n_actions = n_actions
        self.name = f'{base.name}-eps{epsilon:g}'
        self.needs_observation = needs_observation(base)
        self._rng = np.random.default_rng(0)

    @property
    def last_q(self) -> np.ndarray:
        """The wrapped policy's Q-values behind the last action (none for a baseline)."""
        return np.asarray(getattr(self.base, 'last_q', np.zeros(0, np.float32)))

    def reset(self, seed: int | None = None) -> None:
        """Reset the wrapped policy, and seed the noise from the same seed."""
        self.base.reset(seed)
        self._rng = np.random.default_rng([0 if seed is None else seed, 0x65707331])

    def prepare(self, obs: np.ndarray) -> None:
        """What the wrapped policy prepares (see :meth:`QPolicy.prepare`); the noise is drawn
        in :meth:`act`, as without it."""
        prepare = getattr(self.base, 'prepare', None)
        if prepare is not None:
            prepare(obs)

    def act(self, obs: np.ndarray | None, info: dict[str, Any]) -> int:
        """The wrapped policy's action, or with probability epsilon a random one."""
        action = self.base.act(obs, info)  # type: ignore[arg-type]
        if self._rng.random() < self.epsilon:
            action = int(self._rng.integers(self.n_actions))
        return int(action)


def make_baseline(
    name: str,
    env: AODEnv,
    seed: int | None = None,
    fit_on: Sequence[SceneTask] | None = None,
) -> Policy:
    """A baseline policy by name.

    :param name: one of :data:`bilinear_aod.catalog.BASELINE_NAMES`.
    :param env: the env it acts in.
    :param seed: seed (random policy).
    :param fit_on: the seen scenes' tasks a blind baseline is fitted on (required for them;
        :func:`bilinear_aod.envs.blind.split_tasks` makes them).
    :return: the policy.
    :raises ValueError: for another name, or a blind baseline without ``fit_on``.
    """
    if name == 'oracle':
        return OraclePolicy(env)
    if name == 'random':
        return RandomPolicy(int(env.action_space.n), seed)
    if name in BLIND_KINDS:
        if not fit_on:
            raise ValueError(f'the blind baseline {name!r} needs the seen scenes to fit on')
        return BlindPolicy(fit_blind(name, fit_on))
    raise ValueError(f'unknown baseline {name!r}; expected one of {BASELINE_NAMES}')
