"""``--device`` and ``--precision``: what each resolves to, the errors, bf16 updates."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from bilinear_aod import compute
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
from bilinear_aod.compute import (
    DeviceUnavailableError,
    autocast,
    resolve_compute,
    resolve_device,
)
from bilinear_aod.nets import QNetConfig

NO_CUDA = not torch.cuda.is_available()
TINY = QNetConfig(kind='bilinear', channels=(4, 4, 6, 6, 6))


def test_cpu_and_auto_resolve_without_a_gpu() -> None:
    assert resolve_device('cpu') == torch.device('cpu')
    assert resolve_device('CPU') == torch.device('cpu')
    expected = 'cuda' if torch.cuda.is_available() else 'cpu'
    assert resolve_device('auto').type == expected
    assert resolve_device(None).type == expected


@pytest.mark.skipif(not NO_CUDA, reason='this machine has a CUDA device')
@pytest.mark.parametrize('spec', ['cuda', 'cuda:0', 'cuda:3'])
def test_cuda_where_there_is_none_says_so(spec: str) -> None:
    with pytest.raises(DeviceUnavailableError, match='no CUDA device') as info:
        resolve_device(spec)
    assert spec in str(info.value) and '--device cpu' in str(info.value)


@pytest.mark.parametrize('spec', ['mps', 'gpu', 'cuda:x', 'cuda:-1', ''])
def test_unknown_devices_are_value_errors(spec: str) -> None:
    with pytest.raises(ValueError, match='--device'):
        resolve_device(spec)


def test_unknown_precision_is_a_value_error() -> None:
    with pytest.raises(ValueError, match='--precision fp16'):
        resolve_compute('cpu', 'fp16')


@pytest.mark.parametrize(
    ('flags', 'speedup', 'expected'),
    [
        ({'avx2', 'amx_bf16', 'amx_tile'}, 0.5, 'bf16'),  # AMX: no measurement needed
        ({'avx512f', 'avx512_bf16'}, 2.0, 'bf16'),
        ({'avx512f', 'avx512_bf16'}, 1.0, 'fp32'),
        ({'avx2', 'fma'}, 9.0, 'fp32'),
        (set(), 9.0, 'fp32'),
    ],
)
def test_auto_follows_the_cpu_flags(
    monkeypatch: pytest.MonkeyPatch, flags: set[str], speedup: float, expected: str
) -> None:
    monkeypatch.setattr(compute, 'cpu_flags', lambda: frozenset(flags))
    monkeypatch.setattr(compute, '_bf16_matmul_speedup', lambda: speedup)
    chosen = resolve_compute('cpu', 'auto')
    assert chosen.precision == expected
    assert chosen.requested == 'auto' and chosen.reason.startswith('auto: ')
    assert chosen.to_dict()['precision'] == expected
    assert expected in chosen.describe()


def test_explicit_precisions_are_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compute, 'cpu_flags', lambda: frozenset())
    assert resolve_compute('cpu', 'fp32').precision == 'fp32'
    emulated = resolve_compute('cpu', 'bf16')
    assert emulated.precision == 'bf16' and 'slower' in emulated.reason


def test_autocast_changes_nothing_in_fp32_and_lowers_matmuls_in_bf16() -> None:
    a, b = torch.randn(8, 8), torch.randn(8, 8)
    with autocast('fp32'):
        assert (a @ b).dtype == torch.float32
    with autocast('bf16'):
        assert (a @ b).dtype == torch.bfloat16
    with pytest.raises(ValueError, match='fp16'):
        autocast('fp16')


def _batch_agent(precision: str) -> DQNAgent:
    cfg = DQNConfig(batch_size=8, buffer_size=64, learning_starts=8, train_every=1, seed=3)
    agent = DQNAgent(cfg, TINY, (3, 16, 16), 4, precision=precision)
    rng = np.random.default_rng(0)
    for i in range(16):
        obs = rng.integers(0, 255, (3, 16, 16), dtype=np.uint8)
        nxt = rng.integers(0, 255, (3, 16, 16), dtype=np.uint8)
        agent.replay.add(obs, i % 4, float(i % 3 == 0), nxt, i % 5 == 0)
    return agent


def test_bf16_update_keeps_weights_loss_and_optimizer_in_fp32() -> None:
    agent = _batch_agent('bf16')
    reference = _batch_agent('fp32')
    obs = np.full((3, 16, 16), 128, np.uint8)
    q32, q16 = reference.q_values(obs), agent.q_values(obs)
    assert q16.dtype == np.float32
    # same initial weights; bf16 keeps about 3 significant digits
    np.testing.assert_allclose(q16, q32, rtol=0.05, atol=0.05 * float(np.abs(q32).max()) + 1e-3)
    metrics = agent.update()
    assert all(np.isfinite(v) for v in metrics.values())
    assert all(p.dtype == torch.float32 for p in agent.online.parameters())
    assert all(p.dtype == torch.float32 for p in agent.target.parameters())
    for state in agent.optimizer.state.values():
        assert state['exp_avg'].dtype == torch.float32
    assert agent.greedy_policy().precision == 'bf16'
    assert agent.act(obs, epsilon=0.0) in range(4)


def test_agent_refuses_an_unknown_precision() -> None:
    with pytest.raises(ValueError, match='precision'):
        DQNAgent(DQNConfig(), TINY, (3, 16, 16), 4, precision='auto')


def _train_cli(tmp_path, device: str) -> subprocess.CompletedProcess[str]:
    args = ['train', '--task', 'gridworld10', '--policy', 'linear', '--budget', 'tiny']
    return subprocess.run(
        [
            sys.executable,
            '-m',
            'bilinear_aod',
            *args,
            '--out',
            str(tmp_path / 'run'),
            '--device',
            device,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.skipif(not NO_CUDA, reason='this machine has a CUDA device')
def test_train_cli_says_no_cuda_in_one_line_with_status_2(tmp_path) -> None:
    proc = _train_cli(tmp_path, 'cuda')
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr
    assert 'no CUDA device' in proc.stderr and '--device cpu' in proc.stderr
    assert not (tmp_path / 'run' / 'checkpoint.pt').exists()


def test_cli_rejects_a_malformed_device_before_doing_anything(tmp_path) -> None:
    proc = _train_cli(tmp_path, 'gpu0')
    assert proc.returncode == 2
    assert "'gpu0': expected auto, cpu, cuda or cuda:N" in proc.stderr


@pytest.mark.parametrize('precision', ['fp32', 'bf16'])
def test_a_run_records_its_device_and_precision(tmp_path, precision: str) -> None:
    from _fake_envs import CorridorEnv
    from bilinear_aod.agents.checkpoint import load_policy, read_run_config
    from bilinear_aod.train import TrainConfig, train

    cfg = DQNConfig(batch_size=8, buffer_size=200, learning_starts=16, seed=1)
    result = train(
        CorridorEnv,
        tmp_path,
        task='corridor',
        dqn=cfg,
        net=TINY,
        config=TrainConfig(episodes=6, progress=False, tensorboard=False),
        device='cpu',
        precision=precision,
    )
    assert result.agent.updates > 0 and result.agent.precision == precision
    recorded = read_run_config(tmp_path).extra['compute']
    assert recorded['device'] == 'cpu' and recorded['precision'] == precision
    assert recorded['requested'] == precision
    policy = load_policy(tmp_path, backend='auto', precision=precision)
    if precision == 'bf16':  # ONNX Runtime runs fp32: the bf16 policy is eager PyTorch
        assert policy.backend == 'eager' and policy.precision == 'bf16'
    assert policy.act(CorridorEnv().reset(seed=0)[0]) in range(CorridorEnv().action_space.n)
