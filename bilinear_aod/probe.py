"""A vision probe: behaviour cloning of the oracle, to show what the images carry.

The probe asks whether the task can be solved from the images at all, independent of RL. A
small plain CNN is trained by supervised learning, on the seen split only, to predict the
oracle's actions from the current view's image; it is then run greedily from every start view
of the seen and the unseen scenes, exactly as :func:`~bilinear_aod.evaluate.evaluate` scores
any policy. A probe that succeeds on unseen scenes shows that the image of a view tells which
way to move; a probe that only succeeds on seen scenes shows that the network memorised them.

Training set. Every state of every seen scene that can occur in an episode and still has work
to do: for MAP (one target) each view ``v`` where the target is not identified, with found
mask ``task.found_at(v)``; for MOP each view ``v`` and each found mask ``b`` that contains the
targets identified at ``v`` (``b`` a superset of ``task.view_bits[v]``), is not
``task.all_found`` and from which the oracle can still succeed. This includes the states off
the oracle's own path, so that the probe learns to recover from its own mistakes. The label is
the set of *all* optimal actions at the state (those ``a`` with ``1 + distance[next, next
found] == distance[v, b]``) as a normalised multi-hot distribution; the loss is the cross
entropy against it.

Inputs. The view's image, built by :func:`~bilinear_aod.envs.observation.make_observation` as
the env builds it and scaled to ``[0, 1]`` by :func:`~bilinear_aod.nets.trunk.preprocess_obs`.
For MOP the probe also gets the found flags (one float per target slot) concatenated to the
CNN features. **This is privileged input**: the oracle's MOP action depends on which targets
were found before, which one image does not show, so the MOP probe probes the images, it is
not a fair player (a fair one would need memory). :class:`ProbePolicy` reads the flags from
``info['identified']`` and nothing else from ``info``. MOP2 (target boxes in extra channels)
is not probed.

Training batches are of images: each image comes with all its states (its found masks, for
MOP), so its conv features are computed once per step and a MOP epoch costs little more than
a MAP one. Read the figures against the baselines of
:func:`~bilinear_aod.envs.baselines.make_baseline`: on MAP the uniform random policy already
succeeds from more than half of the start views (16 actions reach far in 15 steps), on MOP1
from about one in twenty.

Determinism: a run is seeded (weights, shuffling, dropout and augmentation draw from torch
generators seeded by :attr:`ProbeConfig.seed`, inside a forked RNG state so the caller's
global RNG is left alone) and repeats on one machine, unless the
:attr:`ProbeConfig.max_seconds` budget cuts training short, which depends on the machine's
speed.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
import math
import time
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm import tqdm

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.observation import make_observation
from bilinear_aod.evaluate import EvalResult, evaluate
from bilinear_aod.nets.trunk import preprocess_obs
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.grid import mirrored_actions
from bilinear_aod.task import UNREACHABLE, SceneTask

__all__ = [
    'PROBE_VARIANTS',
    'ProbeConfig',
    'ProbeNet',
    'ProbePolicy',
    'ProbeResult',
    'ProbeSamples',
    'TrainedProbe',
    'n_flag_slots',
    'optimal_actions',
    'probe_accuracy',
    'probe_samples',
    'probe_variant',
    'run_probe',
    'train_probe',
]

PROBE_VARIANTS: tuple[str, ...] = ('map', 'mop1')
"""Task variants the probe supports (MOP2's box channels are not built here)."""


def probe_variant(variant: str) -> str:
    """The probe that stands for a task variant: MOP2 shares MOP1's.

    The boxes change the networks' input, not the task, and the MOP probe already gets the
    found flags (a privileged input).

    :param variant: ``map``, ``mop1`` or ``mop2``.
    :return: ``map`` or ``mop1``.
    """
    return 'mop1' if variant == 'mop2' else variant


@dataclass(frozen=True)
class ProbeConfig:
    """Architecture and training settings of the vision probe.

    With the defaults, training on the default data set's 15 seen scenes took 75 s for MAP
    (1,653 states) and 100-115 s for MOP1 (10,434 states) on one thread of a 2-core machine
    whose cores other processes shared.
    """

    image_size: int = 32
    """Side of the square observation the probe sees, pixels (the env is built with it)."""
    channels: tuple[int, ...] = (16, 32, 64)
    """Filter counts of the conv layers; each layer is a 3x3 conv (padding 1), ReLU and a
    2x2 max pool, so ``image_size`` must be at least ``2 ** len(channels)``."""
    hidden: int = 256
    """Width of the hidden layer of the MLP head on the flattened feature map."""
    dropout: float = 0.0
    """Dropout probability before the head's output layer (training only). Off by default:
    on the default dataset 0.3 (with the jitter below) lowered the unseen MAP success rate by
    about 4 points (3 seeds each)."""
    epochs: int = 60
    """Passes over the training set (fewer when :attr:`max_steps` or :attr:`max_seconds`
    comes first)."""
    max_steps: int | None = None
    """Largest number of gradient steps (batches), ``None`` for no limit."""
    batch_size: int = 64
    """Images per gradient step; each comes with all its training states (one for MAP, one
    per found mask for MOP), which share the image's conv features."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 1e-4
    """Adam (L2) weight decay."""
    seed: int = 0
    """Seeds the weights, the shuffling, dropout and the augmentation."""
    threads: int = 1
    """``torch.set_num_threads`` while the probe trains and is evaluated (restored after). One
    by default: the convolutions are small, and with 2 threads on 2 cores that another process
    also uses, an epoch took 5-15 times longer than with 1 thread."""
    max_seconds: float = 300.0
    """Training time budget, seconds: training stops after the batch that exceeds it (a run
    cut short by it depends on the machine's speed, so is not reproducible)."""
    mirror: bool = True
    """Augmentation: each training image is flipped left-right with probability 1/2, with the
    left and right actions of its label swapped. A mirrored scene is a scene of the same
    kind (the light comes from the other side); it doubles the arrangements the probe sees
    and asks it to read the direction from the image, not to remember the scene."""
    brightness_jitter: float = 0.0
    """Augmentation: each training image is multiplied by a factor drawn uniformly from
    ``[1 - j, 1 + j]`` (then clipped to ``[0, 1]``); 0 (the default) turns it off. No flips or
    shifts: they would change the correct action."""

    def __post_init__(self) -> None:
        if self.image_size < 8:
            raise ValueError(f'image_size must be >= 8, got {self.image_size}')
        if not self.channels or any(int(c) < 1 for c in self.channels):
            raise ValueError(
                f'channels must be a non-empty list of positive counts, got {self.channels}'
            )
        if self.image_size < 2 ** len(self.channels):
            raise ValueError(
                f'{len(self.channels)} conv layers halve the image {len(self.channels)} times: '
                f'image_size must be >= {2 ** len(self.channels)}, got {self.image_size}'
            )
        if self.hidden < 1:
            raise ValueError(f'hidden must be >= 1, got {self.hidden}')
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f'dropout must be in [0, 1), got {self.dropout}')
        if self.epochs < 1:
            raise ValueError(f'epochs must be >= 1, got {self.epochs}')
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f'max_steps must be >= 1 or None, got {self.max_steps}')
        if self.batch_size < 1:
            raise ValueError(f'batch_size must be >= 1, got {self.batch_size}')
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f'lr must be a positive number, got {self.lr}')
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f'weight_decay must be >= 0, got {self.weight_decay}')
        if self.threads < 1:
            raise ValueError(f'threads must be >= 1, got {self.threads}')
        if not self.max_seconds > 0:  # also rejects NaN
            raise ValueError(f'max_seconds must be > 0, got {self.max_seconds}')
        if not 0.0 <= self.brightness_jitter < 1.0:
            raise ValueError(f'brightness_jitter must be in [0, 1), got {self.brightness_jitter}')


def n_flag_slots(env: AODEnv) -> int:
    """Number of found flags the probe gets: 0 for MAP, ``n_targets`` for MOP.

    :param env: the env (its task config).
    :return: the count.
    """
    return env.config.n_targets if env.config.multi_target else 0


def _check_variant(variant: str) -> None:
    if variant not in PROBE_VARIANTS:
        raise ValueError(
            f'the vision probe supports variants {PROBE_VARIANTS}, got {variant!r} '
            '(MOP2 adds box channels the probe does not build)'
        )


def optimal_actions(task: SceneTask, view: int, found: int) -> np.ndarray:
    """Every action on a shortest path to success from a state.

    :param task: the scene task.
    :param view: view index.
    :param found: bit mask of the targets found so far.
    :return: ``(n_actions,)`` bool; all False when success is impossible or already reached.
    """
    n_actions = task.config.n_actions
    here = int(task.distance[view, found])
    out = np.zeros(n_actions, dtype=bool)
    if here >= UNREACHABLE or found == task.all_found:
        return out
    for a in range(n_actions):
        nv = task.move(view, a)
        out[a] = 1 + int(task.distance[nv, task.found_at(nv, found)]) == here
    return out


def _states(task: SceneTask) -> Iterator[tuple[int, int]]:
    """The non-terminal states ``(view, found)`` of a task the probe trains on."""
    full = task.all_found
    for v in range(task.n_views):
        bits = int(task.view_bits[v])
        masks = range(full) if task.config.multi_target else [task.found_at(v)]
        for b in masks:
            if b == full or b & bits != bits or task.distance[v, b] >= UNREACHABLE:
                continue
            yield v, b


@dataclass(eq=False)
class ProbeSamples:
    """The probe's supervised data set: one row per state."""

    variant: str
    """Task variant."""
    images: np.ndarray
    """``(n_images, 3, S, S)`` uint8: each (scene, view) image once."""
    image_index: np.ndarray
    """``(N,)`` int64: row of :attr:`images` of each sample."""
    flags: np.ndarray
    """``(N, n_flags)`` float32: found flag per target slot (``n_flags`` is 0 for MAP)."""
    targets: np.ndarray
    """``(N, n_actions)`` float32: uniform over the optimal actions, each row sums to 1."""
    scene_ids: tuple[str, ...]
    """Scene of each sample."""
    views: np.ndarray
    """``(N,)`` int64: view index of each sample."""
    found: np.ndarray
    """``(N,)`` int64: found bit mask of each sample."""

    def __len__(self) -> int:
        return len(self.image_index)

    @property
    def n_flags(self) -> int:
        """Found flags per sample."""
        return int(self.flags.shape[1])

    @property
    def n_actions(self) -> int:
        """Size of the action space."""
        return int(self.targets.shape[1])

    @property
    def optimal(self) -> np.ndarray:
        """``(N, n_actions)`` bool: the optimal actions of each sample."""
        return self.targets > 0

    def obs(self, i: int) -> np.ndarray:
        """The observation of sample ``i``.

        :param i: sample index.
        :return: ``(3, S, S)`` uint8.
        """
        return self.images[self.image_index[i]]


def probe_samples(env: AODEnv) -> ProbeSamples:
    """Every non-terminal state of every scene of an env, with its image and its label.

    :param env: the env of the training split (its variant, image size and tasks are used,
        so the states and images are those evaluation meets).
    :return: the samples, by scene, then view, then found mask.
    :raises ValueError: for an unsupported variant, or when no scene has a state to learn.
    """
    _check_variant(env.config.variant)
    n_flags = n_flag_slots(env)
    images: list[np.ndarray] = []
    image_index: list[int] = []
    flags: list[list[float]] = []
    targets: list[np.ndarray] = []
    scene_ids: list[str] = []
    views: list[int] = []
    found: list[int] = []
    for sid in env.scene_ids:
        task = env.task(sid)
        seen_views: dict[int, int] = {}
        for v, b in _states(task):
            if v not in seen_views:
                seen_views[v] = len(images)
                images.append(make_observation(task.scene.image(v), env.image_size))
            opt = optimal_actions(task, v, b)
            image_index.append(seen_views[v])
            flags.append([float(b >> i & 1) for i in range(n_flags)])
            targets.append(opt / opt.sum())
            scene_ids.append(sid)
            views.append(v)
            found.append(b)
    if not image_index:
        raise ValueError(
            f'no state to learn in scenes {env.scene_ids}: the targets are identified '
            'everywhere or nowhere'
        )
    return ProbeSamples(
        variant=env.config.variant,
        images=np.stack(images),
        image_index=np.asarray(image_index, dtype=np.int64),
        flags=np.asarray(flags, dtype=np.float32).reshape(len(image_index), n_flags),
        targets=np.stack(targets).astype(np.float32),
        scene_ids=tuple(scene_ids),
        views=np.asarray(views, dtype=np.int64),
        found=np.asarray(found, dtype=np.int64),
    )


class ProbeNet(nn.Module):
    """A small plain CNN: conv-ReLU-pool layers, flatten (no global pooling: where things are
    in the image tells where to move), the found flags appended, then an MLP to action logits.
    """

    def __init__(
        self, obs_shape: Sequence[int], n_flags: int, n_actions: int, config: ProbeConfig
    ) -> None:
        """Build the network; the flatten size comes from a dry forward pass.

        :param obs_shape: ``(C, H, W)`` of one observation.
        :param n_flags: found flags appended to the features (0 for none).
        :param n_actions: number of logits.
        :param config: architecture settings.
        """
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f'obs_shape must be (C, H, W), got {tuple(obs_shape)}')
        if n_flags < 0 or n_actions < 1:
            raise ValueError(f'bad n_flags {n_flags} or n_actions {n_actions}')
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.n_flags = int(n_flags)
        self.n_actions = int(n_actions)
        layers: list[nn.Module] = []
        c_in = self.obs_shape[0]
        for c in config.channels:
            layers += [nn.Conv2d(c_in, int(c), 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            c_in = int(c)
        layers.append(nn.Flatten())
        self.features = nn.Sequential(*layers)
        with torch.no_grad():
            n_features = int(self.features(torch.zeros(1, *self.obs_shape)).shape[1])
        if n_features == 0:
            raise ValueError(f'a {self.obs_shape} image leaves no feature after pooling')
        self.n_features = n_features
        """Length of the flattened conv features (before the flags)."""
        self.head = nn.Sequential(
            nn.Linear(n_features + self.n_flags, config.hidden),
            nn.ReLU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.hidden, self.n_actions),
        )

    def image_features(self, obs: torch.Tensor) -> torch.Tensor:
        """Flattened conv features of images.

        :param obs: ``[B, C, H, W]`` uint8 observations (or floats already in ``[0, 1]``).
        :return: ``[B, n_features]``.
        """
        return self.features(preprocess_obs(obs))

    def head_logits(self, features: torch.Tensor, flags: torch.Tensor | None) -> torch.Tensor:
        """Action logits from image features and found flags.

        :param features: ``[N, n_features]`` from :meth:`image_features`.
        :param flags: ``[N, n_flags]`` float found flags (``None`` when ``n_flags`` is 0).
        :return: ``[N, n_actions]`` logits.
        """
        if self.n_flags:
            if flags is None or tuple(flags.shape) != (features.shape[0], self.n_flags):
                got = None if flags is None else tuple(flags.shape)
                raise ValueError(
                    f'expected flags of shape ({features.shape[0]}, {self.n_flags}), got {got}'
                )
            features = torch.cat([features, flags.to(features.dtype)], dim=1)
        return self.head(features)

    def forward(
        self,
        obs: torch.Tensor,
        flags: torch.Tensor | None = None,
        index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Action logits.

        :param obs: ``[B, C, H, W]`` uint8 observations (or floats already in ``[0, 1]``).
        :param flags: ``[N, n_flags]`` float found flags (``None`` when ``n_flags`` is 0).
        :param index: ``[N]`` long: the row of ``obs`` of each output, so that one image's
            features serve several found masks; ``None`` for one output per image (N = B).
        :return: ``[N, n_actions]`` logits.
        """
        features = self.image_features(obs)
        if index is not None:
            features = features[index]
        return self.head_logits(features, flags)


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(eq=False)
class TrainedProbe:
    """A trained probe network and how its training went."""

    net: ProbeNet
    """The network, in eval mode."""
    config: ProbeConfig
    """Its settings."""
    n_samples: int
    """Training samples."""
    epoch_losses: list[float]
    """Mean training loss (with dropout and augmentation) of each epoch run; a cut-short
    last epoch counts the batches it ran."""
    epochs_completed: int
    """Epochs run to the end."""
    steps: int
    """Gradient steps taken."""
    stop_reason: str
    """What ended training: ``epochs``, ``max_steps`` or ``max_seconds``."""
    train_seconds: float
    """Wall time of the training loop."""
    train_accuracy: float
    """Fraction of training samples whose greedy action (eval mode) is optimal."""

    @property
    def stopped_early(self) -> bool:
        """Whether the :attr:`ProbeConfig.max_seconds` budget cut training short."""
        return self.stop_reason == 'max_seconds'


def _predict(net: ProbeNet, samples: ProbeSamples, chunk: int = 512) -> np.ndarray:
    """Greedy actions of the net on every sample (eval mode, no augmentation)."""
    net.eval()
    with torch.no_grad():
        images = torch.from_numpy(samples.images)
        feats = torch.cat(
            [net.image_features(images[s : s + chunk]) for s in range(0, len(images), chunk)]
        )
        index = torch.from_numpy(samples.image_index)
        flags = torch.from_numpy(samples.flags)
        out = [
            net.head_logits(feats[index[s : s + chunk]], flags[s : s + chunk]).argmax(dim=1)
            for s in range(0, len(samples), chunk)
        ]
    return torch.cat(out).numpy()


def probe_accuracy(net: ProbeNet, samples: ProbeSamples) -> float:
    """Fraction of samples where the net's greedy action is optimal.

    :param net: the network.
    :param samples: the samples.
    :return: the fraction.
    """
    pred = _predict(net, samples)
    return float(samples.optimal[np.arange(len(samples)), pred].mean())


def train_probe(
    samples: ProbeSamples, config: ProbeConfig = ProbeConfig(), progress: bool = False
) -> TrainedProbe:
    """Train a probe network on samples (Adam, cross entropy against the label distribution).

    :param samples: the training set (see :func:`probe_samples`).
    :param config: settings (its ``image_size`` must match the samples').
    :param progress: show a progress bar over epochs.
    :return: the trained network and its training statistics.
    :raises ValueError: when the samples' image size is not ``config.image_size``.
    """
    obs_shape = tuple(samples.images.shape[1:])
    if obs_shape[1:] != (config.image_size, config.image_size):
        raise ValueError(
            f'samples have {obs_shape[1]}x{obs_shape[2]} images, the config says '
            f'image_size {config.image_size}'
        )
    images = torch.from_numpy(samples.images)
    mirror_perm = torch.from_numpy(mirrored_actions(samples.n_actions))
    flags = torch.from_numpy(samples.flags)
    targets = torch.from_numpy(samples.targets)
    # Batches are of images; each brings all its samples (its found masks, for MOP), so its
    # conv features are computed once per step.
    counts = np.bincount(samples.image_index, minlength=len(samples.images))
    rows_by_image = np.argsort(samples.image_index, kind='stable')
    offsets = np.concatenate([[0], np.cumsum(counts)])
    used = np.flatnonzero(counts)
    n = len(samples)
    losses: list[float] = []
    completed = steps = 0
    reason = 'epochs'
    with _torch_threads(config.threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = ProbeNet(obs_shape, samples.n_flags, samples.n_actions, config)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        gen = torch.Generator().manual_seed(config.seed + 1)
        t0 = time.perf_counter()
        bar = tqdm(range(config.epochs), desc='probe', unit='epoch', disable=not progress)
        for _epoch in bar:
            net.train()
            order = used[torch.randperm(len(used), generator=gen).numpy()]
            total, count = 0.0, 0
            for s in range(0, len(order), config.batch_size):
                batch = order[s : s + config.batch_size]
                rows = np.concatenate([rows_by_image[offsets[i] : offsets[i + 1]] for i in batch])
                local = torch.from_numpy(np.repeat(np.arange(len(batch)), counts[batch]))
                x = preprocess_obs(images[torch.from_numpy(batch)])
                if config.brightness_jitter > 0:
                    j = config.brightness_jitter
                    scale = 1 - j + 2 * j * torch.rand(len(batch), 1, 1, 1, generator=gen)
                    x = (x * scale).clamp_(0.0, 1.0)
                rows_t = torch.from_numpy(rows)
                target = targets[rows_t]
                if config.mirror:
                    flip = torch.rand(len(batch), generator=gen) < 0.5
                    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
                    target = torch.where(flip[local][:, None], target[:, mirror_perm], target)
                logits = net(x, flags[rows_t], local)
                loss = -(target * F.log_softmax(logits, dim=1)).sum(dim=1).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.item() * len(rows)
                count += len(rows)
                steps += 1
                if config.max_steps is not None and steps >= config.max_steps:
                    reason = 'max_steps'
                elif time.perf_counter() - t0 > config.max_seconds:
                    reason = 'max_seconds'
                if reason != 'epochs':
                    break
            losses.append(total / count)
            bar.set_postfix(loss=f'{losses[-1]:.3f}', steps=steps)
            if count == n:
                completed += 1
            if reason != 'epochs':
                break
        bar.close()
        seconds = time.perf_counter() - t0
        net.eval()
        accuracy = probe_accuracy(net, samples)
    return TrainedProbe(net, config, n, losses, completed, steps, reason, seconds, accuracy)


class ProbePolicy:
    """The trained probe as a greedy policy.

    It sees the observation's image and, for MOP, the found flags from ``info['identified']``
    (privileged: an image-only player would have to remember them); it reads nothing else
    from ``info``.
    """

    name = 'vision-probe'

    def __init__(self, net: ProbeNet) -> None:
        """Wrap a trained network.

        :param net: the network (put in eval mode).
        """
        self.net = net.eval()

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the policy is deterministic."""

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        """The greedy action.

        :param obs: ``(3, S, S)`` uint8 observation.
        :param info: the env's info; only ``identified`` is read, and only for MOP.
        :return: action id.
        """
        x = torch.from_numpy(np.ascontiguousarray(obs))[None]
        flags = None
        if self.net.n_flags:
            found = [float(bool(f)) for f in info['identified']]
            if len(found) > self.net.n_flags:
                raise ValueError(
                    f'{len(found)} targets, but the probe has {self.net.n_flags} flag slots'
                )
            found += [0.0] * (self.net.n_flags - len(found))
            flags = torch.tensor([found], dtype=torch.float32)
        with torch.no_grad():
            return int(self.net(x, flags).argmax(dim=1)[0])


@dataclass(eq=False)
class ProbeResult:
    """A probe run: training on seen, greedy evaluation on seen and unseen."""

    variant: str
    """Task variant."""
    config: ProbeConfig
    """Probe settings."""
    n_train_samples: int
    """Training states."""
    n_train_scenes: int
    """Seen scenes trained on."""
    train_seconds: float
    """Wall time of training."""
    epochs_completed: int
    """Epochs run to the end."""
    steps: int
    """Gradient steps taken."""
    stop_reason: str
    """What ended training: ``epochs``, ``max_steps`` or ``max_seconds`` (the time budget,
    which makes the run depend on the machine's speed)."""
    final_loss: float
    """Mean training loss of the last epoch run."""
    train_accuracy: float
    """Fraction of training states whose greedy action is optimal."""
    seen: EvalResult
    """Greedy evaluation on the seen scenes (every start view)."""
    unseen: EvalResult
    """Greedy evaluation on the unseen scenes (every start view)."""
    probe: TrainedProbe | None = field(default=None, repr=False)
    """The trained network and its per-epoch losses."""

    @property
    def stopped_early(self) -> bool:
        """Whether the time budget cut training short."""
        return self.stop_reason == 'max_seconds'

    @property
    def sr_seen(self) -> float:
        """Success rate on seen scenes."""
        return self.seen.sr

    @property
    def sr_unseen(self) -> float:
        """Success rate on unseen scenes."""
        return self.unseen.sr

    @property
    def apl_seen(self) -> float:
        """Mean path length of the successful episodes on seen scenes."""
        return self.seen.apl

    @property
    def apl_unseen(self) -> float:
        """Mean path length of the successful episodes on unseen scenes."""
        return self.unseen.apl

    def as_dict(self) -> dict[str, Any]:
        """Settings, training figures and both evaluations' summaries, JSON-ready."""
        cfg = asdict(self.config)
        cfg['channels'] = list(cfg['channels'])
        return {
            'variant': self.variant,
            'config': cfg,
            'n_train_samples': self.n_train_samples,
            'n_train_scenes': self.n_train_scenes,
            'train_seconds': self.train_seconds,
            'epochs_completed': self.epochs_completed,
            'steps': self.steps,
            'stop_reason': self.stop_reason,
            'stopped_early': self.stopped_early,
            'final_loss': self.final_loss,
            'train_accuracy': self.train_accuracy,
            'privileged_found_flags': self.variant != 'map',
            'seen': self.seen.summary(),
            'unseen': self.unseen.summary(),
        }


def run_probe(
    dataset: Dataset,
    variant: str = 'map',
    config: ProbeConfig = ProbeConfig(),
    progress: bool = False,
    *,
    scene_ids: Mapping[str, Sequence[str]] | None = None,
    start_stride: int = 1,
) -> ProbeResult:
    """Train the probe on the seen scenes and score it greedily on seen and unseen.

    :param dataset: the dataset (needs seen and unseen scenes).
    :param variant: ``map`` or ``mop1``.
    :param config: probe settings.
    :param progress: show progress bars.
    :param scene_ids: score only these scenes of a split (``{'seen': [...], 'unseen': [...]}``;
        a split left out: all of its scenes). Training always uses every seen scene.
    :param start_stride: score from every ``start_stride``-th start view (1: all), so that the
        probe is scored on the same episodes as a network evaluated with the same subset.
    :return: the result.
    :raises ValueError: for an unsupported variant, or a dataset without seen or unseen
        scenes.
    """
    _check_variant(variant)
    for split in ('seen', 'unseen'):
        if not dataset.splits.get(split):
            raise ValueError(
                f'the vision probe trains on seen scenes and tests on unseen ones; '
                f'{dataset.root} has no {split} scenes ({dataset!r})'
            )
    seen_env = make_aod_env(dataset, split='seen', variant=variant, image_size=config.image_size)
    unseen_env = make_aod_env(
        dataset, split='unseen', variant=variant, image_size=config.image_size
    )
    samples = probe_samples(seen_env)
    trained = train_probe(samples, config, progress=progress)
    policy = ProbePolicy(trained.net)
    with _torch_threads(config.threads):
        seen, unseen = (
            evaluate(
                env,
                policy,
                split=split,
                progress=progress,
                scene_ids=(scene_ids or {}).get(split),
                start_stride=start_stride,
            )
            for split, env in (('seen', seen_env), ('unseen', unseen_env))
        )
    return ProbeResult(
        variant=variant,
        config=config,
        n_train_samples=len(samples),
        n_train_scenes=len(seen_env.scene_ids),
        train_seconds=trained.train_seconds,
        epochs_completed=trained.epochs_completed,
        steps=trained.steps,
        stop_reason=trained.stop_reason,
        final_loss=trained.epoch_losses[-1],
        train_accuracy=trained.train_accuracy,
        seen=seen,
        unseen=unseen,
        probe=trained,
    )
