"""Dueling Q-networks on the Fig. 3 trunk: the single-stream ("linear") and the bilinear one.

Both end in the same dueling heads, paper eq. 9::

    Q(s, a) = V(s) + (A(s, a) - mean_a' A(s, a'))

- :class:`LinearQNet`: one trunk, flattened features (``D * H' * W'``: 4096 for 64 x 64, 1024
  for 32 x 32) into the heads: the paper's baseline "linear policy network" (whose
  architecture the paper does not give; this one differs from the bilinear network only in
  the bilinear part).
- :class:`BilinearQNet`: streams A and B (two trunks, or one with ``shared_streams=True``),
  the outer product of their features at every location, average pooling over locations,
  signed square root and L2 normalisation (paper eq. 3-5 and Fig. 2), ``D_A * D_B`` features
  (4096 at any image size) into the heads.

The heads are one linear layer each by default (the paper: the feature is "linearly converted"
to the state value and the action advantages); ``head_hidden`` adds a hidden ReLU layer.
Every network takes ``uint8`` observations ``[B, C, H, W]`` and scales them itself
(:func:`~bilinear_aod.nets.trunk.preprocess_obs`). Feature sizes come from a dry forward pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
import math
from typing import Any, Literal, get_args

import torch
from torch import nn
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from bilinear_aod.nets.trunk import FIG3_CHANNELS, ConvTrunk, preprocess_obs

__all__ = [
    'BilinearQNet',
    'DuelingHeads',
    'DuelingQNet',
    'LinearQNet',
    'QNetConfig',
    'QNetKind',
    'bilinear_feature',
    'bilinear_pool',
    'build_qnet',
    'count_parameters',
    'forward_flops',
    'make_qnet',
    'signed_sqrt',
]

QNetKind = Literal['linear', 'bilinear']
"""The two policy networks the paper compares."""

_L2_EPS = 1e-12
"""Floor of the L2 norm in the bilinear normalisation (that of :func:`F.normalize`)."""


@dataclass(frozen=True)
class QNetConfig:
    """Options of a Q-network; the defaults are the paper's network (Fig. 2 and 3, with the
    ReLU, max pooling and epsilons the paper does not state: ``docs/paper-departures.md``)."""

    kind: QNetKind = 'bilinear'
    """``'bilinear'`` (the paper's proposal) or ``'linear'`` (its single-stream baseline)."""
    channels: tuple[int, ...] = FIG3_CHANNELS
    """Filter counts of the five conv layers of every trunk (Fig. 3: 16, 32, 64, 64, 64)."""
    head_hidden: int | None = None
    """``None``: V and A are each one linear layer on the feature, as in the paper. An integer
    adds a hidden ReLU layer of that width to each head (a departure from the paper)."""
    shared_streams: bool = False
    """Bilinear only. ``False``: streams A and B have their own weights (Fig. 2 draws two
    policy networks; sec. 2.1's "shared" network and eq. 9's single ``theta^bf`` leave it
    ambiguous). ``True``: one trunk feeds both sides of the outer product (symmetric
    bilinear pooling, half the conv parameters and compute)."""
    sqrt_eps: float = 1e-8
    """Bilinear only. The ``eps`` of the signed square root ``sign(x)(sqrt(|x| + eps) -
    sqrt(eps))`` that keeps its slope finite at 0 (at most ``1 / (2 sqrt(eps))``); the paper's
    eq. 5 has no epsilon."""

    def __post_init__(self) -> None:
        """Check the options.

        :raises ValueError: for an unknown kind, a wrong number of filter counts, a non-positive
            width or epsilon, or ``shared_streams`` on the linear network.
        """
        if self.kind not in get_args(QNetKind):
            raise ValueError(f"kind must be 'linear' or 'bilinear', got {self.kind!r}")
        object.__setattr__(self, 'channels', tuple(int(c) for c in self.channels))
        if len(self.channels) != len(FIG3_CHANNELS):
            raise ValueError(
                f'channels needs {len(FIG3_CHANNELS)} filter counts (one per Fig. 3 layer), '
                f'got {self.channels}'
            )
        if self.head_hidden is not None and self.head_hidden < 1:
            raise ValueError(f'head_hidden must be None or positive, got {self.head_hidden}')
        if self.shared_streams and self.kind != 'bilinear':
            raise ValueError('shared_streams only applies to the bilinear network')
        if not self.sqrt_eps > 0:
            raise ValueError(f'sqrt_eps must be positive, got {self.sqrt_eps}')

    def to_dict(self) -> dict[str, Any]:
        """The options as JSON-ready values.

        :return: a dict with one entry per field (``channels`` as a list).
        """
        d = asdict(self)
        d['channels'] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QNetConfig:
        """Build a config from :meth:`to_dict` output.

        :param data: field values; missing fields take their defaults.
        :return: the config.
        :raises ValueError: for unknown fields or invalid values.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'unknown Q-network options: {", ".join(unknown)}')
        values = dict(data)
        if 'channels' in values:
            values['channels'] = tuple(values['channels'])
        return cls(**values)


def signed_sqrt(x: torch.Tensor, eps: float) -> torch.Tensor:
    """Signed square root with a bounded slope: ``sign(x) (sqrt(|x| + eps) - sqrt(eps))``.

    ``sqrt`` has an infinite slope at 0, and zeros are common here: the trunk ends in a ReLU,
    so a channel that is off everywhere makes its whole row of the bilinear matrix exactly 0.
    Adding ``eps`` under the root bounds the slope by ``1 / (2 sqrt(eps))``; subtracting
    ``sqrt(eps)`` keeps ``0 -> 0``, continuity and odd symmetry, so the map differs from
    ``sign(x) sqrt(|x|)`` by less than ``sqrt(eps)`` everywhere.

    :param x: any tensor.
    :param eps: positive smoothing constant.
    :return: a tensor of the same shape.
    """
    return torch.sign(x) * (torch.sqrt(x.abs() + eps) - math.sqrt(eps))


def bilinear_pool(fa: torch.Tensor, fb: torch.Tensor) -> torch.Tensor:
    """Outer product of two feature maps at every location, averaged over locations.

    This is eq. 3-4 with average pooling (sec. 1, describing Fig. 2) instead of eq. 4's sum: a
    constant factor ``1 / (H W)``, which the signed square root turns into ``1 / sqrt(H W)`` and
    the L2 normalisation after it removes again (exactly for the plain square root, to within
    ``sqrt_eps`` with :func:`signed_sqrt`), and which keeps the magnitudes independent of the
    image size.

    :param fa: ``[B, M, H, W]`` features of stream A.
    :param fb: ``[B, N, H, W]`` features of stream B, same locations.
    :return: ``[B, M, N]``, ``out[b, i, j] = mean_l fa[b, i, l] * fb[b, j, l]``.
    :raises ValueError: if batch or spatial sizes differ.
    """
    if fa.shape[0] != fb.shape[0] or fa.shape[2:] != fb.shape[2:]:
        raise ValueError(f'feature maps differ in batch or locations: {fa.shape} vs {fb.shape}')
    locations = fa.shape[2] * fa.shape[3]
    a = fa.flatten(2)  # [B, M, L]
    b = fb.flatten(2)  # [B, N, L]
    # sum over locations of the [B, M, N] outer products, as one batched matmul
    return torch.bmm(a, b.transpose(1, 2)) / locations


class DuelingHeads(nn.Module):
    """State-value and advantage heads combined as in eq. 9.

    :param in_features: size of the feature vector.
    :param n_actions: number of discrete actions.
    :param hidden: ``None`` for one linear layer per head, else a hidden ReLU layer width.
    """

    def __init__(self, in_features: int, n_actions: int, hidden: int | None = None) -> None:
        super().__init__()
        self.value = self._head(in_features, 1, hidden)
        self.advantage = self._head(in_features, n_actions, hidden)

    @staticmethod
    def _head(in_features: int, out_features: int, hidden: int | None) -> nn.Module:
        if hidden is None:
            return nn.Linear(in_features, out_features)
        return nn.Sequential(
            nn.Linear(in_features, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_features)
        )

    def streams(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """State value and raw advantages.

        :param features: ``[B, F]``.
        :return: ``V`` as ``[B, 1]`` and ``A`` as ``[B, n_actions]``.
        """
        return self.value(features), self.advantage(features)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Q-values, eq. 9.

        :param features: ``[B, F]``.
        :return: ``[B, n_actions]``, ``V + (A - mean(A))``.
        """
        v, a = self.streams(features)
        return v + (a - a.mean(dim=1, keepdim=True))


class DuelingQNet(nn.Module):
    """Base of the Q-networks: ``uint8`` observations in, ``[B, n_actions]`` Q-values out.

    Subclasses build their trunk(s), then call :meth:`_init_heads`, which measures the feature
    size with a dry forward pass.

    :param config: the options (``config.kind`` must match the subclass).
    :param obs_shape: ``(C, H, W)`` of one observation.
    :param n_actions: number of discrete actions.
    """

    kind: QNetKind

    def __init__(self, config: QNetConfig, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__()
        if config.kind != self.kind:
            raise ValueError(
                f'{type(self).__name__} needs kind={self.kind!r}, got {config.kind!r}'
            )
        if n_actions < 1:
            raise ValueError(f'n_actions must be positive, got {n_actions}')
        if len(obs_shape) != 3:
            raise ValueError(f'obs_shape must be (C, H, W), got {tuple(obs_shape)}')
        self.config = config
        self.obs_shape = (int(obs_shape[0]), int(obs_shape[1]), int(obs_shape[2]))
        self.n_actions = int(n_actions)
        self.feature_dim = 0

    def _init_heads(self) -> None:
        with torch.no_grad():
            probe = self.features(torch.zeros(1, *self.obs_shape))
        self.feature_dim = int(probe.shape[1])
        self.heads = DuelingHeads(self.feature_dim, self.n_actions, self.config.head_hidden)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The feature vector the heads read.

        :param x: ``[B, C, H, W]`` float input.
        :return: ``[B, feature_dim]``.
        """
        raise NotImplementedError

    def streams(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """State value and raw advantages, before eq. 9 combines them.

        :param obs: ``[B, C, H, W]`` ``uint8`` observations.
        :return: ``V`` ``[B, 1]`` and ``A`` ``[B, n_actions]``.
        """
        return self.heads.streams(self.features(preprocess_obs(obs)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values.

        :param obs: ``[B, C, H, W]`` ``uint8`` observations.
        :return: ``[B, n_actions]``.
        """
        return self.heads(self.features(preprocess_obs(obs)))


class LinearQNet(DuelingQNet):
    """The single-stream dueling Q-network: trunk, flatten, dueling heads."""

    kind: QNetKind = 'linear'

    def __init__(self, config: QNetConfig, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__(config, obs_shape, n_actions)
        self.trunk = ConvTrunk(self.obs_shape, config.channels)
        self._init_heads()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Flattened trunk features.

        :param x: ``[B, C, H, W]`` float input.
        :return: ``[B, D * H' * W']``.
        """
        return self.trunk(x).flatten(1)


class BilinearQNet(DuelingQNet):
    """The bilinear dueling Q-network of the paper (Fig. 2)."""

    kind: QNetKind = 'bilinear'

    def __init__(self, config: QNetConfig, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__(config, obs_shape, n_actions)
        self.stream_a = ConvTrunk(self.obs_shape, config.channels)
        self.stream_b: ConvTrunk | None = (
            None if config.shared_streams else ConvTrunk(self.obs_shape, config.channels)
        )
        self._init_heads()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised bilinear feature.

        :param x: ``[B, C, H, W]`` float input.
        :return: ``[B, D_A * D_B]``, unit L2 norm (or all zero).
        """
        fa = self.stream_a(x)  # [B, D, H', W']
        fb = fa if self.stream_b is None else self.stream_b(x)
        return bilinear_feature(fa, fb, self.config.sqrt_eps)


def bilinear_feature(fa: torch.Tensor, fb: torch.Tensor, sqrt_eps: float) -> torch.Tensor:
    """Pool, signed square root and L2-normalise two feature maps (eq. 4-5).

    :param fa: ``[B, M, H, W]``.
    :param fb: ``[B, N, H, W]``.
    :param sqrt_eps: see :func:`signed_sqrt`.
    :return: ``[B, M * N]``; a zero vector stays zero (its norm is floored, not divided by).
    """
    pooled = bilinear_pool(fa, fb).flatten(1)  # [B, M * N]
    return F.normalize(signed_sqrt(pooled, sqrt_eps), p=2.0, dim=1, eps=_L2_EPS)


_NETS: dict[str, type[DuelingQNet]] = {'linear': LinearQNet, 'bilinear': BilinearQNet}


def build_qnet(config: QNetConfig, obs_shape: Sequence[int], n_actions: int) -> DuelingQNet:
    """Build the Q-network a config describes (weights from torch's global generator).

    :param config: the options.
    :param obs_shape: ``(C, H, W)``.
    :param n_actions: number of discrete actions.
    :return: a :class:`LinearQNet` or :class:`BilinearQNet`.
    """
    return _NETS[config.kind](config, obs_shape, n_actions)


def make_qnet(
    kind: QNetKind, obs_shape: Sequence[int], n_actions: int, **options: Any
) -> DuelingQNet:
    """Build a Q-network by kind and options.

    :param kind: ``'linear'`` or ``'bilinear'``.
    :param obs_shape: ``(C, H, W)``.
    :param n_actions: number of discrete actions.
    :param options: other :class:`QNetConfig` fields.
    :return: the network.
    :raises ValueError: for unknown options or invalid values.
    """
    return build_qnet(QNetConfig.from_dict({'kind': kind, **options}), obs_shape, n_actions)


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters.

    :param net: any module.
    :return: the count.
    """
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def forward_flops(net: DuelingQNet, batch_size: int = 1) -> int:
    """Floating-point operations of one forward pass (multiply-add = 2), counted by torch.

    Counts convolutions and matrix products (torch's :class:`FlopCounterMode`); ReLU, pooling,
    the square root and the normalisation are not counted (under 1% here).

    :param net: the network.
    :param batch_size: batch to count for.
    :return: the FLOP count.
    """
    obs = torch.zeros(batch_size, *net.obs_shape, dtype=torch.uint8)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        net(obs)
    return int(counter.get_total_flops())
