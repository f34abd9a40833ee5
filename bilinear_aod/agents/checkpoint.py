"""Run folders: a DQN checkpoint, its JSON config, and optionally the replay buffer.

A run folder holds::

    checkpoint.pt   torch.save of {format, format_version, config (JSON text), agent state}
    config.json     the same config, human-readable: task, net kind and options, obs shape,
                    action count, DQNConfig, extra (e.g. the TrainConfig), versions
    replay.npz      the replay buffer (only when saved with include_replay=True)

The agent state is :meth:`DQNAgent.state_dict`: online and target networks, optimizer,
counters, exploration generator. Checkpoints are read with ``torch.load(weights_only=True)``
only. ``checkpoint.pt`` carries its own copy of the config, so a lone ``.pt`` file still
loads; when ``config.json`` is beside it, the two must agree.

Every failure raises a :class:`CheckpointError` naming the file and what to do.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import tempfile
from typing import Any
import warnings

import numpy as np
import torch

from bilinear_aod import __version__
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig, GreedyPolicy
from bilinear_aod.agents.inference import Backend
from bilinear_aod.catalog import AOD_TASKS
from bilinear_aod.errors import BilinearAodError
from bilinear_aod.nets import QNetConfig, build_qnet

__all__ = [
    'CHECKPOINT_FILE',
    'CONFIG_FILE',
    'FORMAT',
    'FORMAT_VERSION',
    'REPLAY_FILE',
    'CheckpointCorruptError',
    'CheckpointError',
    'CheckpointMismatchError',
    'CheckpointNotFoundError',
    'CheckpointVersionError',
    'LoadedCheckpoint',
    'AodPolicySpec',
    'RunConfig',
    'aod_policy_spec',
    'checkpoint_path',
    'load_agent',
    'load_checkpoint',
    'load_policy',
    'read_run_config',
    'save_checkpoint',
]

CHECKPOINT_FILE = 'checkpoint.pt'
"""Name of the checkpoint inside a run folder."""
CONFIG_FILE = 'config.json'
"""Name of the config beside it."""
REPLAY_FILE = 'replay.npz'
"""Name of the optional replay buffer beside it."""
FORMAT = 'bilinear_aod.dqn_run'
"""The ``format`` tag of our checkpoints and configs."""
FORMAT_VERSION = 1
"""Version of the layout; readers refuse newer versions."""


class CheckpointError(BilinearAodError):
    """A checkpoint or run folder cannot be used.

    :param path: the file concerned.
    :param message: what is wrong and what to do.
    """

    def __init__(self, path: str | os.PathLike[str], message: str) -> None:
        self.path = Path(path)
        super().__init__(f'{self.path}: {message}')


class CheckpointNotFoundError(CheckpointError):
    """The checkpoint (or the folder) does not exist."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        super().__init__(
            path,
            'no checkpoint here; pass a run folder that holds '
            f'{CHECKPOINT_FILE} (written by training) or the path of such a file',
        )


class CheckpointCorruptError(CheckpointError):
    """The file exists but cannot be read as one of our checkpoints or configs.

    :param path: the file.
    :param reason: what failed.
    """

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.reason = reason
        super().__init__(
            path,
            f'not a readable bilinear_aod checkpoint ({reason}); the file may be truncated or '
            'from another program: use another checkpoint or train again',
        )


class CheckpointVersionError(CheckpointError):
    """The checkpoint was written in a newer layout than this library reads.

    :param path: the file.
    :param found: its format version.
    :param writer: library version that wrote it.
    """

    def __init__(self, path: str | os.PathLike[str], found: int, writer: str) -> None:
        super().__init__(
            path,
            f'checkpoint format {found} (written by bilinear_aod {writer}) is newer than the '
            f'format {FORMAT_VERSION} this bilinear_aod {__version__} reads: upgrade bilinear_aod',
        )


_HINTS = {
    'task': 'use a checkpoint trained on this task',
    'variant': 'ask for the variant it was trained on, or use a checkpoint of this variant',
    'image_size': 'leave the image size out (the checkpoint has one) or use a matching checkpoint',
    'kind': 'use a checkpoint of this network kind, or ask for the kind it has',
    'obs_shape': (
        "the environment's image size or channel count differs from training (MOP2 adds box "
        'channels): build the environment as in training or use a matching checkpoint'
    ),
    'n_actions': (
        'the action set differs from training (4 directions vs 16 MAP actions): use a '
        'matching environment variant or checkpoint'
    ),
    'architecture': (
        f'the weights do not fit the network described by its config; was {CHECKPOINT_FILE} '
        'copied from another run? use the files of one run together'
    ),
    'config': (
        f'{CONFIG_FILE} and {CHECKPOINT_FILE} describe different runs; '
        'use the files of one run together'
    ),
}


class CheckpointMismatchError(CheckpointError):
    """The checkpoint is valid but not for what was asked (task, network, shapes).

    :param path: the file.
    :param what: ``'task'``, ``'kind'``, ``'obs_shape'``, ``'n_actions'``, ``'architecture'``,
        ``'config'`` or a config field name.
    :param expected: what the caller needs.
    :param found: what the checkpoint has.
    """

    def __init__(
        self, path: str | os.PathLike[str], what: str, expected: object, found: object
    ) -> None:
        self.what = what
        self.expected = expected
        self.found = found
        hint = _HINTS.get(
            what, 'start a new run folder, or resume with the settings it was made with'
        )
        super().__init__(path, f'{what} is {found!r}, expected {expected!r}: {hint}')


@dataclass(frozen=True)
class RunConfig:
    """What a run folder's ``config.json`` describes."""

    task: str
    """Name of the task the agent was trained on (e.g. ``'aod-map'``, ``'gridworld-10'``)."""
    net: QNetConfig
    """Network kind and options."""
    obs_shape: tuple[int, int, int]
    """``(C, H, W)`` of the observations."""
    n_actions: int
    """Number of discrete actions."""
    dqn: DQNConfig
    """DQN settings."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything else the writer records (the trainer puts its ``TrainConfig`` here)."""
    library_version: str = __version__
    """Version of bilinear_aod that wrote the run."""
    format_version: int = FORMAT_VERSION
    """Layout version of the run folder."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form.

        :return: the dict written to ``config.json``.
        """
        return {
            'format': FORMAT,
            'format_version': self.format_version,
            'library_version': self.library_version,
            'task': self.task,
            'net': self.net.to_dict(),
            'obs_shape': list(self.obs_shape),
            'n_actions': self.n_actions,
            'dqn': self.dqn.to_dict(),
            'extra': self.extra,
        }

    def essentials(self) -> dict[str, Any]:
        """The fields that decide whether weights fit: all but ``extra`` and versions.

        :return: a JSON-ready dict.
        """
        d = self.to_dict()
        return {k: d[k] for k in ('task', 'net', 'obs_shape', 'n_actions', 'dqn')}

    @classmethod
    def from_dict(cls, data: Any, path: str | os.PathLike[str]) -> RunConfig:
        """Parse :meth:`to_dict` output.

        :param data: the parsed JSON.
        :param path: the file it came from, for errors.
        :return: the config.
        :raises CheckpointCorruptError: if it is not one of our configs.
        :raises CheckpointVersionError: if its layout is newer than this library's.
        """
        if not isinstance(data, dict) or data.get('format') != FORMAT:
            raise CheckpointCorruptError(path, f'no "format": "{FORMAT}" entry')
        version = data.get('format_version')
        if not isinstance(version, int):
            raise CheckpointCorruptError(path, 'no integer format_version')
        if version > FORMAT_VERSION:
            raise CheckpointVersionError(path, version, str(data.get('library_version')))
        try:
            shape = tuple(int(s) for s in data['obs_shape'])
            if len(shape) != 3:
                raise ValueError(f'obs_shape {shape} is not (C, H, W)')
            return cls(
                task=str(data['task']),
                net=QNetConfig.from_dict(data['net']),
                obs_shape=(shape[0], shape[1], shape[2]),
                n_actions=int(data['n_actions']),
                dqn=DQNConfig.from_dict(data['dqn']),
                extra=dict(data.get('extra') or {}),
                library_version=str(data.get('library_version', 'unknown')),
                format_version=version,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointCorruptError(path, f'bad config: {exc!r}') from exc


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint read from disk and checked."""

    path: Path
    """The ``checkpoint.pt`` file."""
    config: RunConfig
    """Its config."""
    agent_state: dict[str, Any]
    """:meth:`DQNAgent.state_dict` output."""


def checkpoint_path(run_or_file: str | os.PathLike[str]) -> Path:
    """The checkpoint file of a run folder, or the file itself.

    :param run_or_file: a run folder or a ``.pt`` file.
    :return: the path of the checkpoint file (which may not exist).
    """
    path = Path(run_or_file)
    return path / CHECKPOINT_FILE if path.is_dir() else path


def _atomic_write(path: Path, write: Any) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_checkpoint(
    run_dir: str | os.PathLike[str],
    agent: DQNAgent,
    *,
    task: str,
    extra: Mapping[str, Any] | None = None,
    include_replay: bool = False,
) -> Path:
    """Write the agent's checkpoint and config into a run folder (each file atomically).

    :param run_dir: the folder (created if missing).
    :param agent: the agent.
    :param task: name of the task it is trained on.
    :param extra: JSON-ready values recorded under ``extra`` (e.g. the trainer's config).
    :param include_replay: also write the replay buffer to ``replay.npz`` (as large as the
        buffer: about 120 MB for 10,000 64 x 64 RGB frames).
    :return: the path of ``checkpoint.pt``.
    """
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    config = RunConfig(
        task=task,
        net=agent.net_config,
        obs_shape=(agent.obs_shape[0], agent.obs_shape[1], agent.obs_shape[2]),
        n_actions=agent.n_actions,
        dqn=agent.config,
        extra=dict(extra or {}),
    )
    config_text = json.dumps(config.to_dict(), indent=2) + '\n'
    payload = {
        'format': FORMAT,
        'format_version': FORMAT_VERSION,
        'config': config_text,
        'agent': agent.state_dict(),
    }
    if include_replay:
        replay_state = {'agent_steps': np.array(agent.steps), **agent.replay.state_dict()}
        _atomic_write(run / REPLAY_FILE, lambda f: np.savez(f, **replay_state))
    _atomic_write(run / CONFIG_FILE, lambda f: f.write(config_text.encode('utf-8')))
    _atomic_write(run / CHECKPOINT_FILE, lambda f: torch.save(payload, f))
    return run / CHECKPOINT_FILE


def _read_json_config(path: Path) -> RunConfig:
    try:
        data = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointCorruptError(path, f'cannot read JSON: {exc}') from exc
    return RunConfig.from_dict(data, path)


def _read_payload(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointNotFoundError(path)
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file; all mean "unreadable"
        raise CheckpointCorruptError(path, f'{type(exc).__name__}: {exc}') from exc
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise CheckpointCorruptError(path, f'no "format": "{FORMAT}" entry')
    for key, kind in (('config', str), ('agent', dict), ('format_version', int)):
        if not isinstance(payload.get(key), kind):
            raise CheckpointCorruptError(path, f'missing or invalid {key!r}')
    return payload


def _embedded_config(path: Path, payload: Mapping[str, Any]) -> RunConfig:
    try:
        data = json.loads(payload['config'])
    except json.JSONDecodeError as exc:
        raise CheckpointCorruptError(path, f'embedded config is not JSON: {exc}') from exc
    return RunConfig.from_dict(data, path)


def read_run_config(run_or_file: str | os.PathLike[str]) -> RunConfig:
    """The config of a run: ``config.json`` if present, else the checkpoint's own copy.

    :param run_or_file: a run folder or a checkpoint file.
    :return: the config.
    :raises CheckpointError: if neither can be read.
    """
    ckpt = checkpoint_path(run_or_file)
    json_path = ckpt.parent / CONFIG_FILE
    if json_path.is_file():
        return _read_json_config(json_path)
    return _embedded_config(ckpt, _read_payload(ckpt))


@dataclass(frozen=True)
class AodPolicySpec:
    """What an AOD environment must be for a checkpoint's policy to act in it."""

    variant: str
    """``map``, ``mop1`` or ``mop2``."""
    image_size: int
    """Observation side, pixels."""
    config: RunConfig
    """The run's config."""


def aod_policy_spec(
    run_or_file: str | os.PathLike[str],
    variant: str | None = None,
    image_size: int | None = None,
) -> AodPolicySpec:
    """The AOD variant and observation size a checkpoint's policy needs, read from its run
    config and checked against what the caller asks for: build the env from it, then
    :func:`load_policy` with the env's shapes.

    :param run_or_file: a run folder or a checkpoint file.
    :param variant: the variant the caller wants (``None``: the checkpoint's).
    :param image_size: the observation side the caller wants (``None``: the checkpoint's).
    :return: the spec.
    :raises CheckpointMismatchError: for a Grid World checkpoint, or one of another variant or
        observation size than asked.
    :raises CheckpointError: if the config cannot be read.
    """
    cfg = read_run_config(run_or_file)
    path = checkpoint_path(run_or_file)
    if cfg.task not in AOD_TASKS:
        raise CheckpointMismatchError(path, 'task', 'an AOD task', cfg.task)
    found = cfg.task.split('-', 1)[1]
    _check(path, 'variant', variant, found)
    size = int(cfg.obs_shape[1])
    _check(path, 'image_size', image_size, size)
    return AodPolicySpec(found, size, cfg)


def _check(path: Path, what: str, expected: object, found: object) -> None:
    if expected is not None and expected != found:
        raise CheckpointMismatchError(path, what, expected, found)


def load_checkpoint(
    run_or_file: str | os.PathLike[str],
    *,
    task: str | None = None,
    kind: str | None = None,
    obs_shape: Sequence[int] | None = None,
    n_actions: int | None = None,
) -> LoadedCheckpoint:
    """Read a checkpoint and check it is what the caller needs.

    :param run_or_file: a run folder or a checkpoint file.
    :param task: required task name (``None``: any).
    :param kind: required network kind (``None``: any).
    :param obs_shape: required ``(C, H, W)`` (``None``: any).
    :param n_actions: required action count (``None``: any).
    :return: the checked checkpoint.
    :raises CheckpointNotFoundError: if there is no checkpoint file.
    :raises CheckpointCorruptError: if the checkpoint or its config cannot be read.
    :raises CheckpointVersionError: if it is in a newer layout.
    :raises CheckpointMismatchError: if it is for another task, network, shape or action
        count, or ``config.json`` belongs to another run.
    """
    path = checkpoint_path(run_or_file)
    payload = _read_payload(path)
    if payload['format_version'] > FORMAT_VERSION:
        raise CheckpointVersionError(path, payload['format_version'], 'a newer version')
    config = _embedded_config(path, payload)
    json_path = path.parent / CONFIG_FILE
    if json_path.is_file():
        beside = _read_json_config(json_path)
        if beside.essentials() != config.essentials():
            diff = sorted(k for k, v in beside.essentials().items() if config.essentials()[k] != v)
            raise CheckpointMismatchError(
                json_path, 'config', f'the config inside {CHECKPOINT_FILE}', f'different {diff}'
            )
    _check(path, 'task', task, config.task)
    _check(path, 'kind', kind, config.net.kind)
    _check(path, 'obs_shape', None if obs_shape is None else tuple(obs_shape), config.obs_shape)
    _check(path, 'n_actions', n_actions, config.n_actions)
    return LoadedCheckpoint(path=path, config=config, agent_state=payload['agent'])


def load_agent(
    run_or_file: str | os.PathLike[str],
    *,
    task: str | None = None,
    kind: str | None = None,
    obs_shape: Sequence[int] | None = None,
    n_actions: int | None = None,
    device: str | torch.device = 'cpu',
    load_replay: bool = True,
    precision: str = 'fp32',
) -> tuple[DQNAgent, RunConfig]:
    """Rebuild a training agent from a checkpoint, to resume training.

    :param run_or_file: a run folder or a checkpoint file.
    :param task: required task name (``None``: any).
    :param kind: required network kind (``None``: any).
    :param obs_shape: required ``(C, H, W)`` (``None``: any).
    :param n_actions: required action count (``None``: any).
    :param device: where the networks run.
    :param load_replay: restore ``replay.npz`` when it is beside the checkpoint and from the
        same step (otherwise the buffer starts empty, with a warning if the file was stale).
    :param precision: ``fp32`` or ``bf16`` (see :class:`DQNAgent`); a run may resume in
        another precision than it started in (its config records the latest).
    :return: the agent and its config.
    :raises CheckpointError: as :func:`load_checkpoint`, and a mismatch on ``'architecture'``
        when the weights do not fit the configured networks.
    """
    loaded = load_checkpoint(
        run_or_file, task=task, kind=kind, obs_shape=obs_shape, n_actions=n_actions
    )
    cfg = loaded.config
    agent = DQNAgent(
        cfg.dqn, cfg.net, cfg.obs_shape, cfg.n_actions, device=device, precision=precision
    )
    try:
        agent.load_state_dict(loaded.agent_state)
    except (RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise CheckpointMismatchError(
            loaded.path, 'architecture', f'{cfg.net.kind} network of config', str(exc)[:300]
        ) from exc
    replay_path = loaded.path.parent / REPLAY_FILE
    if load_replay and replay_path.is_file():
        try:
            with np.load(replay_path, allow_pickle=False) as npz:
                state = {k: npz[k] for k in npz.files}
        except Exception as exc:  # numpy raises several types for a damaged archive
            raise CheckpointCorruptError(replay_path, f'{type(exc).__name__}: {exc}') from exc
        if int(state.get('agent_steps', -1)) == agent.steps:
            try:
                agent.replay.load_state_dict(state)
            except (KeyError, ValueError) as exc:
                raise CheckpointCorruptError(replay_path, f'bad replay state: {exc}') from exc
        else:
            warnings.warn(
                f'{replay_path} is from step {int(state.get("agent_steps", -1))}, the checkpoint '
                f'from step {agent.steps}: not loaded, the replay buffer starts empty',
                stacklevel=2,
            )
    return agent, cfg


def load_policy(
    run_or_file: str | os.PathLike[str],
    *,
    task: str | None = None,
    kind: str | None = None,
    obs_shape: Sequence[int] | None = None,
    n_actions: int | None = None,
    device: str | torch.device = 'cpu',
    backend: Backend = 'auto',
    precision: str = 'fp32',
) -> GreedyPolicy:
    """The greedy policy of a checkpoint's online network, for evaluation and the nodes.

    :param run_or_file: a run folder or a checkpoint file.
    :param task: required task name (``None``: any).
    :param kind: required network kind (``None``: any).
    :param obs_shape: required ``(C, H, W)`` (``None``: any).
    :param n_actions: required action count (``None``: any).
    :param device: where the network runs.
    :param backend: ``'auto'`` (the default, what the policy node, ``evaluate``, ``replay``
        and ``reproduce`` use): ONNX Runtime on the CPU when installed and checked against
        eager PyTorch (same actions, Q-values within 1e-4 relative, faster per decision on a
        CPU), else eager. ``'eager'``: the network in PyTorch (Q-values exactly those of the
        saved agent); ``'onnxruntime'``: that or an error (see
        :func:`bilinear_aod.agents.inference.make_q_function`). ONNX Runtime uses
        ``torch.get_num_threads()`` threads.
    :param precision: ``fp32``, or ``bf16`` (eager PyTorch under bf16 autocast).
    :return: a :class:`GreedyPolicy` (``act(obs) -> int``, ``q_values(obs) -> ndarray``).
    :raises CheckpointError: as :func:`load_agent`.
    :raises InferenceBackendError: for ``backend='onnxruntime'`` where it cannot run.
    """
    loaded = load_checkpoint(
        run_or_file, task=task, kind=kind, obs_shape=obs_shape, n_actions=n_actions
    )
    cfg = loaded.config
    with torch.random.fork_rng(devices=[]):  # the initial weights are overwritten below
        net = build_qnet(cfg.net, cfg.obs_shape, cfg.n_actions)
    try:
        net.load_state_dict(loaded.agent_state['online'])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise CheckpointMismatchError(
            loaded.path, 'architecture', f'{cfg.net.kind} network of config', str(exc)[:300]
        ) from exc
    return GreedyPolicy(net.eval(), device, backend, precision)
