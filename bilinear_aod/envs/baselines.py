"""Baseline policies of the AOD task: the oracle, the uniform random policy, the blind ones.

A policy here is anything with ``act(obs, info) -> int`` and ``reset(seed)``; learned
policies (:mod:`bilinear_aod.agents`) have the same shape. The oracle reads the true task state
from the env (it is the upper bound, not a fair player); the random policy ignores the input;
the image-blind baselines of :mod:`bilinear_aod.envs.blind` (``sweep``, ``open-loop``,
``open-loop-rot``) are fitted on the seen scenes and know only the start view and the step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.blind import BlindPolicy, fit_blind
from bilinear_aod.names import BASELINE_NAMES, BLIND_KINDS
from bilinear_aod.task import SceneTask

__all__ = ['OraclePolicy', 'Policy', 'QPolicy', 'RandomPolicy', 'make_baseline']


@runtime_checkable
class Policy(Protocol):
    """What evaluation needs of a policy."""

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


class OraclePolicy:
    """Moves along a shortest path to success (knows every view's detection in advance)."""

    name = 'oracle'

    def __init__(self, env: AODEnv) -> None:
        """Bind to the env whose state it reads.

        :param env: the env.
        """
        self.env = env

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        """The lowest action id on a shortest path from the env's current state."""
        task = self.env.current_task
        if task is None:
            raise RuntimeError('the env has no running episode')
        view, found = self.env.state
        return task.oracle_action(view, found)


class RandomPolicy:
    """Uniformly random actions from its own seeded generator."""

    name = 'random'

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

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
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

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the policy is deterministic."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        """The greedy action."""
        return int(self.greedy.act(obs))

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """The Q-values behind it."""
        return np.asarray(self.greedy.q_values(obs))


def make_baseline(
    name: str,
    env: AODEnv,
    seed: int | None = None,
    fit_on: Sequence[SceneTask] | None = None,
) -> Policy:
    """A baseline policy by name.

    :param name: one of :data:`bilinear_aod.names.BASELINE_NAMES`.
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
