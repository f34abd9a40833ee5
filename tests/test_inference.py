"""The ONNX Runtime inference path: same actions and Q-values as eager PyTorch, safe fallback."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from bilinear_aod.agents import (
    DQNAgent,
    DQNConfig,
    GreedyPolicy,
    InferenceBackendError,
    inference,
    load_policy,
    make_q_function,
    save_checkpoint,
)
from bilinear_aod.agents.inference import EagerQFunction, probe_observations
from bilinear_aod.nets import QNetConfig, make_qnet

pytest.importorskip('onnxruntime')

SHAPE = (3, 16, 16)
SMALL = {'channels': (4, 4, 6, 6, 6)}


def _net(kind: str = 'bilinear', shape: tuple[int, int, int] = SHAPE, **options):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        return make_qnet(kind, shape, 16, **{**SMALL, **options}).eval()


def _test_set(shape: tuple[int, int, int] = SHAPE) -> np.ndarray:
    return probe_observations(shape, n=64, seed=11)


@pytest.mark.parametrize(
    ('kind', 'options'),
    [('bilinear', {}), ('linear', {}), ('bilinear', {'shared_streams': True, 'head_hidden': 8})],
)
def test_onnxruntime_gives_the_actions_and_q_values_of_eager(kind, options):
    net = _net(kind, **options)
    fast = make_q_function(net, 'onnxruntime')
    assert fast.backend == 'onnxruntime'
    obs = _test_set()
    want = EagerQFunction(net)(obs)
    got = np.concatenate([fast(obs[i : i + 1]) for i in range(len(obs))])
    assert got.dtype == np.float32 and got.shape == (64, 16)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(got.argmax(1), want.argmax(1))
    np.testing.assert_allclose(fast(obs), want, rtol=1e-4, atol=1e-5)  # batched too


def test_the_paper_network_agrees_at_64_px():
    net = _net('bilinear', (3, 64, 64), channels=(16, 32, 64, 64, 64))
    obs = _test_set((3, 64, 64))[:16]
    fast, eager = GreedyPolicy(net, backend='onnxruntime'), GreedyPolicy(net)
    assert [fast.act(o) for o in obs] == [eager.act(o) for o in obs]


def test_load_policy_auto_acts_as_the_saved_agent(tmp_path):
    agent = DQNAgent(
        DQNConfig(seed=4, buffer_size=64), QNetConfig(kind='bilinear', **SMALL), SHAPE, 16
    )
    save_checkpoint(tmp_path, agent, task='fake-task')
    fast = load_policy(tmp_path)  # the default path is the fast one
    plain = load_policy(tmp_path, backend='eager')
    assert (fast.backend, plain.backend) == ('onnxruntime', 'eager')
    for obs in _test_set()[:24]:
        assert fast.act(obs) == plain.act(obs) == agent.act(obs, epsilon=0.0)
        np.testing.assert_allclose(fast.q_values(obs), agent.q_values(obs), rtol=1e-4, atol=1e-5)


def test_a_fast_policy_keeps_the_weights_it_was_built_with():
    net = _net()
    fast = GreedyPolicy(net, backend='onnxruntime')
    obs = _test_set()[0]
    before = fast.q_values(obs)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5)
    np.testing.assert_array_equal(fast.q_values(obs), before)
    assert not np.allclose(GreedyPolicy(net).q_values(obs), before)


def test_the_fast_path_refuses_bad_observations_as_the_eager_one():
    policy = GreedyPolicy(_net(), backend='onnxruntime')
    with pytest.raises(ValueError, match='uint8'):
        policy.q_values(np.zeros(SHAPE, np.float32))
    with pytest.raises(ValueError, match='shape'):
        policy.q_values(np.zeros((3, 8, 8), np.uint8))


def test_auto_falls_back_to_eager_with_a_warning_when_export_fails(monkeypatch, tmp_path):
    def broken(*args, **kwargs):
        raise RuntimeError('no exporter here')

    monkeypatch.setenv(inference.ONNX_CACHE_ENV, str(tmp_path))  # nothing cached
    monkeypatch.setattr(torch.onnx, 'export', broken)
    net = _net()
    with pytest.warns(UserWarning, match='export failed.*using eager PyTorch'):
        q = make_q_function(net, 'auto')
    assert q.backend == 'eager'
    with pytest.raises(InferenceBackendError, match='onnxruntime'):
        make_q_function(net, 'onnxruntime')


def test_auto_falls_back_when_the_fast_backend_disagrees(monkeypatch):
    monkeypatch.setattr(inference, 'CHECK_ATOL', -1.0)  # nothing can agree
    with pytest.warns(UserWarning, match='differ from eager'):
        assert make_q_function(_net(), 'auto').backend == 'eager'


def test_auto_is_eager_without_onnxruntime_and_says_nothing(monkeypatch, recwarn):
    monkeypatch.setattr(inference, 'find_spec', lambda name: None)
    assert make_q_function(_net(), 'auto').backend == 'eager'
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_unknown_backends_are_refused():
    with pytest.raises(ValueError, match='backend'):
        make_q_function(_net(), 'tensorrt')  # type: ignore[arg-type]


def test_the_policy_node_decides_on_the_fast_path_by_default():
    from bilinear_aod.nodes.policy import PolicyParams

    assert PolicyParams().backend == 'auto'
    with pytest.raises(ValueError, match='backend'):
        PolicyParams(backend='tensorrt')


def test_the_check_scales_with_the_q_values_and_guards_the_greedy_action():
    from bilinear_aod.agents.inference import CHECK_RTOL, EagerQFunction, _agrees

    eager = EagerQFunction(_net())
    obs = inference.probe_observations(eager.net.obs_shape)
    want = eager(obs)
    scale = CHECK_RTOL * np.abs(want).max(axis=1, keepdims=True)
    # Within the tolerance, as another CPU's float32 sums may be: accepted.
    assert _agrees(lambda o: eager(o) + 0.4 * scale[: len(o)], eager) == ''

    def swapped(o: np.ndarray) -> np.ndarray:
        q = eager(o).copy()
        rows = np.arange(len(q))
        best, worst = q.argmax(axis=1), q.argmin(axis=1)
        q[rows, best], q[rows, worst] = q[rows, worst], q[rows, best]
        return q

    assert 'differ' in _agrees(swapped, eager)  # a different policy is never accepted


def _no_export(*args, **kwargs):
    raise AssertionError('exported although the model is cached')


def test_an_exported_model_is_cached_and_taken_from_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv(inference.ONNX_CACHE_ENV, str(tmp_path / 'onnx'))
    net, obs = _net(), _test_set()
    first = make_q_function(net, 'onnxruntime')
    (cached,) = (tmp_path / 'onnx').glob('*.onnx')
    monkeypatch.setattr(inference, '_export_onnx', _no_export)
    again = make_q_function(net, 'onnxruntime')
    assert again.backend == 'onnxruntime'
    np.testing.assert_array_equal(again(obs), first(obs))  # the same model, the same runtime
    # other weights are another entry (and need an export)
    monkeypatch.undo()
    monkeypatch.setenv(inference.ONNX_CACHE_ENV, str(tmp_path / 'onnx'))
    other = _net()
    with torch.no_grad():
        next(other.parameters()).add_(0.5)
    make_q_function(other, 'onnxruntime')
    assert len(list((tmp_path / 'onnx').glob('*.onnx'))) == 2 and cached.is_file()


def test_a_cached_model_that_is_damaged_or_wrong_is_exported_again(monkeypatch, tmp_path, recwarn):
    monkeypatch.setenv(inference.ONNX_CACHE_ENV, str(tmp_path))
    net, other, obs = _net(), _net('linear'), _test_set()
    make_q_function(net, 'onnxruntime')
    (cached,) = tmp_path.glob('*.onnx')
    good = cached.read_bytes()
    # cut short; another network's model; a model that loads but does not run on uint8
    for bad in (good[: len(good) // 2], inference._export_onnx(other), _float_input_model()):
        cached.write_bytes(bad)
        q = make_q_function(net, 'auto')
        assert q.backend == 'onnxruntime'
        np.testing.assert_allclose(q(obs), EagerQFunction(net)(obs), rtol=1e-4, atol=1e-5)
        assert cached.read_bytes() != bad
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_the_cache_folder_is_the_environments_or_the_users_or_none(monkeypatch, tmp_path):
    from pathlib import Path

    monkeypatch.delenv(inference.ONNX_CACHE_ENV, raising=False)
    assert inference.onnx_cache_dir() == Path.home() / '.cache' / 'bilinear_aod' / 'onnx'
    monkeypatch.setenv(inference.ONNX_CACHE_ENV, 'off')
    assert inference.onnx_cache_dir() is None
    assert make_q_function(_net(), 'onnxruntime').backend == 'onnxruntime'
    # a folder that cannot be made (a file is in the way) costs the export, nothing else
    blocker = tmp_path / 'file'
    blocker.write_text('not a folder')
    monkeypatch.setenv(inference.ONNX_CACHE_ENV, str(blocker / 'onnx'))
    assert make_q_function(_net(), 'onnxruntime').backend == 'onnxruntime'
    assert blocker.read_text() == 'not a folder'


def _float_input_model() -> bytes:
    import io

    class _FloatIn(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x.reshape(x.shape[0], -1)[:, :16]

    buffer = io.BytesIO()
    probe = torch.zeros(1, *SHAPE)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        torch.onnx.export(
            _FloatIn(), (probe,), buffer, dynamo=False, input_names=['obs'],
            output_names=['q'], dynamic_axes={'obs': {0: 'batch'}, 'q': {0: 'batch'}},
        )  # fmt: skip
    return buffer.getvalue()


def test_the_cache_key_covers_the_configuration_and_the_weights():
    key = inference._model_key
    assert key(_net()) == key(_net())
    # the same weights (same seed), another setting that is in no weight
    assert key(_net(sqrt_eps=1e-3)) != key(_net(sqrt_eps=1e-4))
    other = _net()
    with torch.no_grad():
        next(other.parameters()).view(-1)[0] += 1e-6
    assert key(other) != key(_net())
