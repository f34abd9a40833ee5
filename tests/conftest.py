"""Shared fixtures: a tiny synthetic dataset and a hand-built T-LESS-like scene."""

from __future__ import annotations

from collections.abc import Iterator
import os
from pathlib import Path
import random
import shutil
import tempfile
from typing import Any

import pytest

from bilinear_aod.scenes.synth import SynthConfig, generate_dataset

# DDS traffic of the tests stays on this host: no multicast on the machine's network.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

HEAVY_FIRST = (
    'test_collect_offline.py',
    'test_reproduce.py',
    'test_learning_aod.py',
    'test_train.py',
    'test_train_offline_select.py',
    'test_demo.py',
    'test_synth.py',
    'test_executor.py',
    'test_bench_smoke.py',
    'test_hostile.py',
    'test_replay_bag.py',
)
"""The test files that take longest (each 1-3.5 min of test time in a full run on two workers,
``--durations`` on the 2-core development machine), longest first. They are collected first:
with ``--no-loadscope-reorder`` (``scripts/test.sh``) pytest-xdist's ``loadfile`` hands out
files in collection order, and one of them last would keep one worker busy minutes after the
other ran out of work (xdist's own order, files with the most tests first, did that)."""


_ONNX_CACHE = pytest.StashKey[str]()


def pytest_configure(config: pytest.Config) -> None:
    """Exported ONNX models go to a folder of this run, not to the user's ``~/.cache``: set
    before pytest-xdist starts its workers, so that they and the node processes they start
    share it; removed at the end."""
    if 'BILINEAR_AOD_ONNX_CACHE' not in os.environ:
        folder = tempfile.mkdtemp(prefix='bilinear_aod_onnx_')
        os.environ['BILINEAR_AOD_ONNX_CACHE'] = folder
        config.stash[_ONNX_CACHE] = folder


def pytest_unconfigure(config: pytest.Config) -> None:
    folder = config.stash.get(_ONNX_CACHE, None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)
        os.environ.pop('BILINEAR_AOD_ONNX_CACHE', None)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Move the :data:`HEAVY_FIRST` files to the front (a stable sort: the order within a
    file, and among the other files, stays as collected)."""
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


TINY_SYNTH = SynthConfig(n_scenes=3, n_seen=2, image_size=64, azimuth_step_deg=20.0, seed=7)
"""Three 126-view scenes at 64 px: what the env, evaluation and learning tests run on."""


TINY_SYNTH_V1 = SynthConfig(
    n_scenes=3, n_seen=2, image_size=64, azimuth_step_deg=20.0, seed=7, version=1
)
"""The same with the first generator: targets seen from 6-22 % of the views, an easy set on
which the learning machinery (offline training from bags) shows in CI-sized runs."""


@pytest.fixture(scope='session')
def synth_v1_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny synthetic dataset of the first generator, generated once per test session."""
    root = tmp_path_factory.mktemp('synth_v1')
    return generate_dataset(root, TINY_SYNTH_V1, jobs=1, progress=False)


@pytest.fixture(scope='session')
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny synthetic dataset, generated once per test session."""
    root = tmp_path_factory.mktemp('synth')
    return generate_dataset(root, TINY_SYNTH, jobs=1, progress=False)


@pytest.fixture(scope='session')
def tless_scene(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, dict[int, tuple[float, float]]]:
    """A hand-built 504-view scene with shuffled ids and jittered poses, and its truth."""
    from _tless_fixture import build_scene

    folder = tmp_path_factory.mktemp('tless') / '000001'
    truth = build_scene(folder)
    return folder, truth


def private_domain() -> int:
    """A random DDS domain in 1..200, so that concurrent test runs do not see each other's
    graphs (``ROS_DOMAIN_ID`` when set). Under pytest-xdist each worker draws from its own
    slice of that range, so that the workers of one run never share a domain."""
    env = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if env:
        return int(env)
    low, high = 1, 200
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')  # gw0, gw1, ...
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1') or 1)
    if worker.startswith('gw') and workers > 1:
        size = max(1, (high - low + 1) // workers)
        low += int(worker[2:]) * size
        high = low + size - 1
    return random.SystemRandom().randint(low, high)


def announced(bus: Any, timeout: float = 5.0) -> Any:
    """What a bus announces on ``ros_discovery_info`` (its latest ``ParticipantEntitiesInfo``),
    read as a ROS 2 peer reads it: reliable, transient local, keep last 1."""
    import time

    from cyclonedds.core import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from bilinear_aod.graph import types

    info_type = 'rmw_dds_common/msg/ParticipantEntitiesInfo'
    qos = Qos(
        Policy.Reliability.Reliable(0),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
    )
    participant = bus._participant
    topic = Topic(participant, 'ros_discovery_info', types.idl_struct(info_type))
    reader = DataReader(participant, topic, qos)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        taken = reader.take(N=10)
        if taken:
            return types.from_idl(taken[-1], info_type)
        time.sleep(0.05)
    raise AssertionError(f'{bus} announced nothing on ros_discovery_info in {timeout} s')


@pytest.fixture
def launcher(tmp_path: Path) -> Iterator[Any]:
    """A :class:`~bilinear_aod.graph.launch.GraphLauncher` on a private domain, logs in
    ``tmp_path / 'logs'``; every node it started is stopped at the end."""
    from bilinear_aod.graph.launch import GraphLauncher

    with GraphLauncher(private_domain(), tmp_path / 'logs') as g:
        yield g


@pytest.fixture(scope='session')
def dataset(synth_root: Path) -> Any:
    """The tiny synthetic dataset, loaded once."""
    from bilinear_aod.scenes.dataset import Dataset

    return Dataset(synth_root)


@pytest.fixture(scope='session')
def source(dataset: Any) -> Any:
    """A scene source over :func:`dataset`."""
    from bilinear_aod.scenes.source import BopSceneSource

    return BopSceneSource(dataset)
