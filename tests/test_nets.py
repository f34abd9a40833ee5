"""Q-networks: shapes, the bilinear feature, eq. 9, sizes against Fig. 3 and FACTS."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest
import torch

from bilinear_aod.nets import (
    FIG3_CHANNELS,
    FIG3_LAYERS,
    BilinearQNet,
    ConvTrunk,
    LinearQNet,
    QNetConfig,
    bilinear_feature,
    bilinear_pool,
    count_parameters,
    forward_flops,
    make_qnet,
    preprocess_obs,
    signed_sqrt,
)

TINY = (4, 4, 6, 6, 6)


def _obs(batch: int, shape: tuple[int, int, int], seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, *shape), generator=g, dtype=torch.uint8)


@pytest.mark.parametrize('kind', ['linear', 'bilinear'])
@pytest.mark.parametrize(
    ('shape', 'features_hw'),
    [((3, 16, 16), (2, 2)), ((3, 32, 32), (4, 4)), ((5, 32, 32), (4, 4)), ((1, 20, 28), (2, 3))],
)
@pytest.mark.parametrize('n_actions', [4, 16])
def test_q_shape_for_input_sizes_and_channels(kind, shape, features_hw, n_actions):
    net = make_qnet(kind, shape, n_actions, channels=TINY)
    trunk = net.trunk if kind == 'linear' else net.stream_a
    assert trunk.out_shape == (TINY[-1], *features_hw)
    expected_features = (
        TINY[-1] * features_hw[0] * features_hw[1] if kind == 'linear' else TINY[-1] ** 2
    )
    assert net.feature_dim == expected_features
    q = net(_obs(3, shape))
    assert q.shape == (3, n_actions)
    assert q.dtype == torch.float32


def test_paper_trunk_maps_64x64x3_to_8x8x64():
    trunk = ConvTrunk((3, 64, 64))
    assert trunk.out_shape == (64, 8, 8)
    assert trunk(torch.zeros(2, 3, 64, 64)).shape == (2, 64, 8, 8)


def test_image_too_small_for_the_pooling_is_a_value_error():
    with pytest.raises(ValueError, match='too small|no feature'):
        make_qnet('bilinear', (3, 4, 4), 4, channels=TINY)


@settings(max_examples=25, deadline=None)
@given(
    batch=st.integers(1, 3),
    m=st.integers(1, 5),
    n=st.integers(1, 5),
    h=st.integers(1, 4),
    w=st.integers(1, 4),
    seed=st.integers(0, 2**16),
)
def test_bilinear_pool_matches_a_per_location_loop(batch, m, n, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    fa = torch.randn(batch, m, h, w, generator=g, dtype=torch.float64)
    fb = torch.randn(batch, n, h, w, generator=g, dtype=torch.float64)
    naive = torch.zeros(batch, m, n, dtype=torch.float64)
    for b in range(batch):
        for y in range(h):
            for x in range(w):
                naive[b] += torch.outer(fa[b, :, y, x], fb[b, :, y, x])  # [M, N] per location
    naive /= h * w
    torch.testing.assert_close(bilinear_pool(fa, fb), naive)


def test_bilinear_feature_is_signed_sqrt_then_unit_norm():
    g = torch.Generator().manual_seed(1)
    fa, fb = torch.randn(2, 3, 2, 2, generator=g), torch.randn(2, 4, 2, 2, generator=g)
    out = bilinear_feature(fa, fb, 1e-8)
    pooled = bilinear_pool(fa, fb).flatten(1)
    root = torch.sign(pooled) * torch.sqrt(pooled.abs())
    torch.testing.assert_close(out, root / root.norm(dim=1, keepdim=True), atol=1e-4, rtol=1e-3)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))


def test_signed_sqrt_is_odd_close_to_sqrt_and_has_a_bounded_slope():
    eps = 1e-8
    x = torch.tensor([-4.0, -1e-3, 0.0, 1e-3, 4.0], dtype=torch.float64)
    y = signed_sqrt(x, eps)
    torch.testing.assert_close(y, -signed_sqrt(-x, eps))
    assert y[2] == 0
    assert torch.all((y - torch.sign(x) * x.abs().sqrt()).abs() <= eps**0.5)
    tiny = torch.tensor([1e-30, -1e-30, 0.0], dtype=torch.float64, requires_grad=True)
    signed_sqrt(tiny, eps).sum().backward()
    assert torch.all(torch.isfinite(tiny.grad))
    assert tiny.grad.abs().max() <= 1 / (2 * eps**0.5) + 1e-6


@pytest.mark.parametrize('scale', [0.0, 1e-30])
def test_bilinear_feature_gradient_is_finite_at_an_all_zero_feature(scale):
    fa = torch.full((2, 4, 3, 3), scale, requires_grad=True)
    fb = torch.full((2, 5, 3, 3), scale, requires_grad=True)
    out = bilinear_feature(fa, fb, 1e-8)
    (out * torch.arange(out.shape[1], dtype=out.dtype)).sum().backward()
    assert torch.all(torch.isfinite(fa.grad)) and torch.all(torch.isfinite(fb.grad))


def test_whole_bilinear_net_has_finite_gradients_when_the_trunk_outputs_zero():
    net = make_qnet('bilinear', (3, 16, 16), 4, channels=TINY)
    with torch.no_grad():
        for trunk in (net.stream_a, net.stream_b):
            last = trunk.body[-2]  # the last conv, before its ReLU
            last.bias.fill_(-1e3)  # every feature is 0 after the ReLU
    obs = _obs(2, (3, 16, 16))
    assert torch.all(net.stream_a(preprocess_obs(obs)) == 0)
    q = net(obs)
    q.sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is None or torch.all(torch.isfinite(p.grad)), name


@pytest.mark.parametrize('kind', ['linear', 'bilinear'])
@pytest.mark.parametrize('head_hidden', [None, 8])
def test_q_is_value_plus_advantage_minus_mean_advantage(kind, head_hidden):
    net = make_qnet(kind, (3, 16, 16), 5, channels=TINY, head_hidden=head_hidden)
    obs = _obs(4, (3, 16, 16))
    v, a = net.streams(obs)
    assert v.shape == (4, 1) and a.shape == (4, 5)
    q = net(obs)
    torch.testing.assert_close(q, v + a - a.mean(dim=1, keepdim=True))
    torch.testing.assert_close(q.mean(dim=1, keepdim=True), v)  # eq. 9: mean_a Q = V


def test_head_hidden_adds_one_hidden_layer_per_head():
    linear_heads = make_qnet('bilinear', (3, 16, 16), 4, channels=TINY)
    hidden_heads = make_qnet('bilinear', (3, 16, 16), 4, channels=TINY, head_hidden=7)
    assert isinstance(linear_heads.heads.value, torch.nn.Linear)
    assert isinstance(hidden_heads.heads.value, torch.nn.Sequential)
    f = hidden_heads.feature_dim
    assert count_parameters(hidden_heads.heads) == 2 * (f * 7 + 7) + (7 + 1) + (7 * 4 + 4)


def _trunk_params(in_channels: int, channels=FIG3_CHANNELS) -> int:
    total, c_in = 0, in_channels
    for c_out, layer in zip(channels, FIG3_LAYERS):
        total += layer.kernel * layer.kernel * c_in * c_out + c_out
        c_in = c_out
    return total


def test_shared_streams_halve_the_conv_parameters_and_give_a_symmetric_feature():
    separate = make_qnet('bilinear', (3, 16, 16), 4, channels=TINY)
    shared = make_qnet('bilinear', (3, 16, 16), 4, channels=TINY, shared_streams=True)
    assert shared.stream_b is None
    assert count_parameters(separate) - count_parameters(shared) == _trunk_params(3, TINY)
    assert count_parameters(shared.stream_a) == _trunk_params(3, TINY)
    fa = shared.stream_a(preprocess_obs(_obs(2, (3, 16, 16))))
    pooled = bilinear_pool(fa, fa)
    torch.testing.assert_close(pooled, pooled.transpose(1, 2))


def test_shared_streams_are_refused_on_the_linear_net():
    with pytest.raises(ValueError, match='shared_streams'):
        make_qnet('linear', (3, 16, 16), 4, shared_streams=True)


@pytest.mark.parametrize('n_actions', [4, 16])
def test_paper_sizes_for_64x64x3_match_fig3_and_facts(n_actions):
    bilinear = make_qnet('bilinear', (3, 64, 64), n_actions)
    linear = make_qnet('linear', (3, 64, 64), n_actions)
    trunk = _trunk_params(3)
    heads = (64 * 64 + 1) * (1 + n_actions)  # V and A, one linear layer each
    assert count_parameters(bilinear) == 2 * trunk + heads
    assert count_parameters(linear) == trunk + heads  # 8 x 8 x 64 = 4096 features too
    # FACTS: "~315k parameters" for the bilinear net (315,209 with 8 actions)
    assert abs(count_parameters(bilinear) - 315e3) / 315e3 < 0.11
    # FACTS: "~144 MFLOP per image forward"; two trunks, the linear net one
    flops = forward_flops(bilinear)
    assert 135e6 < flops < 155e6
    assert forward_flops(linear) == pytest.approx(flops / 2, rel=0.02)


def test_uint8_is_scaled_once_and_floats_pass_through():
    obs = _obs(2, (3, 16, 16))
    torch.testing.assert_close(preprocess_obs(obs), obs.float() / 255)
    x = torch.rand(2, 3, 16, 16)
    assert preprocess_obs(x) is x
    with pytest.raises(TypeError, match='uint8'):
        preprocess_obs(obs.long())
    net = make_qnet('linear', (3, 16, 16), 4, channels=TINY)
    torch.testing.assert_close(net(obs), net(obs.float() / 255))


def test_config_round_trip_and_unknown_options():
    cfg = QNetConfig(kind='bilinear', channels=TINY, head_hidden=3, shared_streams=True)
    assert QNetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match='unknown'):
        make_qnet('bilinear', (3, 16, 16), 4, channel=TINY)
    with pytest.raises(ValueError, match='kind'):
        QNetConfig(kind='trilinear')  # type: ignore[arg-type]
    with pytest.raises(ValueError, match='filter counts'):
        QNetConfig(channels=(4, 4))


def test_factory_builds_the_right_classes():
    assert isinstance(make_qnet('linear', (3, 16, 16), 4, channels=TINY), LinearQNet)
    assert isinstance(make_qnet('bilinear', (3, 16, 16), 4, channels=TINY), BilinearQNet)
