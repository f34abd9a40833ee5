"""Q-networks: the Fig. 3 conv trunk, the linear and the bilinear dueling Q-networks.

Build one with :func:`make_qnet` (kind and options) or :func:`build_qnet` (a
:class:`QNetConfig`). Networks take ``uint8`` observations ``[B, C, H, W]``.
"""

from __future__ import annotations

from bilinear_aod.nets.qnets import (
    BilinearQNet,
    DuelingHeads,
    DuelingQNet,
    LinearQNet,
    QNetConfig,
    QNetKind,
    bilinear_feature,
    bilinear_pool,
    build_qnet,
    count_parameters,
    forward_flops,
    make_qnet,
    signed_sqrt,
)
from bilinear_aod.nets.trunk import (
    FIG3_CHANNELS,
    FIG3_LAYERS,
    ConvLayer,
    ConvTrunk,
    preprocess_obs,
)

__all__ = [
    'FIG3_CHANNELS',
    'FIG3_LAYERS',
    'BilinearQNet',
    'ConvLayer',
    'ConvTrunk',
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
    'preprocess_obs',
    'signed_sqrt',
]
