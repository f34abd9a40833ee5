"""The convolutional trunk of the paper's Fig. 3 and the one place images become floats.

Fig. 3 (Fang et al.), for a 64 x 64 x 3 input, as built here::

    conv 5x5/16 pad 2 -> ReLU -> maxpool 2    (32, 32, 16)
    conv 5x5/32 pad 2 -> ReLU -> maxpool 2    (16, 16, 32)
    conv 5x5/64 pad 2 -> ReLU -> maxpool 2    (8, 8, 64)
    conv 3x3/64 pad 1 -> ReLU                 (8, 8, 64)
    conv 3x3/64 pad 1 -> ReLU                 (8, 8, 64)

Kernels, strides, padding, filter counts and the 2x2 stride-2 pooling are Fig. 3's. The ReLU
and the *max* pooling are ours: Fig. 3 names no activation and writes only "Pool" (see
``docs/paper-departures.md``). The input size, the input channel count and the five filter
counts are parameters (the filter counts so that budgets and tests can run a narrow trunk); a
32 x 32 input, as in the ``small`` and ``tiny`` budgets, ends at (4, 4, 64).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

__all__ = ['FIG3_CHANNELS', 'FIG3_LAYERS', 'ConvLayer', 'ConvTrunk', 'preprocess_obs']


@dataclass(frozen=True)
class ConvLayer:
    """One conv layer of the trunk: conv (stride 1), ReLU, then an optional 2x2 max pool."""

    kernel: int
    """Square kernel size."""
    padding: int
    """Zero padding on each side."""
    pool: bool
    """Whether a 2x2, stride-2 max pool follows the ReLU."""


FIG3_LAYERS: tuple[ConvLayer, ...] = (
    ConvLayer(kernel=5, padding=2, pool=True),
    ConvLayer(kernel=5, padding=2, pool=True),
    ConvLayer(kernel=5, padding=2, pool=True),
    ConvLayer(kernel=3, padding=1, pool=False),
    ConvLayer(kernel=3, padding=1, pool=False),
)
"""Kernels, padding and pooling of the five conv layers of Fig. 3 (the pooling as max pooling,
which Fig. 3 does not specify)."""

FIG3_CHANNELS: tuple[int, ...] = (16, 32, 64, 64, 64)
"""Filter counts of the five conv layers of Fig. 3."""


def preprocess_obs(obs: torch.Tensor) -> torch.Tensor:
    """Turn an observation batch into the network's float input; the only such conversion.

    Observations travel and are stored as ``uint8`` in ``[0, 255]``; every Q-network calls this
    first thing in ``forward``, so nothing else ever divides by 255.

    :param obs: ``[B, C, H, W]``; ``uint8`` is scaled to ``[0, 1]``, a floating tensor is taken
        as already scaled (for gradient-based inspection of inputs).
    :return: a ``float32`` tensor (or the input's floating dtype) of the same shape.
    :raises TypeError: for any other dtype (e.g. ``int64`` pixel values, which would be
        ambiguous).
    """
    if obs.dtype == torch.uint8:
        return obs.float().div_(255.0)
    if obs.is_floating_point():
        return obs
    raise TypeError(
        f'observations must be uint8 images (or floats already in [0, 1]), got {obs.dtype}'
    )


class ConvTrunk(nn.Module):
    """The Fig. 3 conv stack: ``[B, C, H, W]`` float -> ``[B, D, H', W']`` non-negative features.

    The output shape comes from a dry forward pass at construction, never from arithmetic on
    the layer list: see :attr:`out_shape`.

    :param obs_shape: ``(C, H, W)`` of one observation.
    :param channels: filter counts of the five layers (default: the paper's).
    :param layers: kernel, padding and pooling per layer (default: the paper's).
    :raises ValueError: if the lists differ in length or the image is too small for the
        pooling (fewer than one output location).
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        channels: Sequence[int] = FIG3_CHANNELS,
        layers: Sequence[ConvLayer] = FIG3_LAYERS,
    ) -> None:
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f'obs_shape must be (C, H, W), got {tuple(obs_shape)}')
        if len(channels) != len(layers):
            raise ValueError(
                f'one filter count per conv layer: {len(channels)} counts for {len(layers)} layers'
            )
        if any(c < 1 for c in channels):
            raise ValueError(f'filter counts must be positive, got {tuple(channels)}')
        self.obs_shape = tuple(int(s) for s in obs_shape)
        modules: list[nn.Module] = []
        in_channels = self.obs_shape[0]
        for out_channels, layer in zip(channels, layers, strict=True):
            modules.append(
                nn.Conv2d(in_channels, out_channels, layer.kernel, padding=layer.padding)
            )
            modules.append(nn.ReLU(inplace=True))
            if layer.pool:
                modules.append(nn.MaxPool2d(2))
            in_channels = out_channels
        self.body = nn.Sequential(*modules)
        c, h, w = self.obs_shape
        with torch.no_grad():
            try:
                out = self.body(torch.zeros(1, c, h, w))
            except RuntimeError as exc:
                raise ValueError(
                    f'a {h}x{w} image is too small for this trunk ({len(layers)} layers, '
                    f'{sum(x.pool for x in layers)} poolings): {exc}'
                ) from exc
        if out.numel() == 0:
            raise ValueError(f'a {h}x{w} image leaves no feature location after pooling')
        self.out_shape: tuple[int, int, int] = (out.shape[1], out.shape[2], out.shape[3])
        """``(D, H', W')`` of the features of one observation."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Features of a float batch.

        :param x: ``[B, C, H, W]`` float input (see :func:`preprocess_obs`).
        :return: ``[B, D, H', W']``, non-negative (a ReLU ends every layer).
        """
        return self.body(x)
