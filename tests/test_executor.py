"""Executors: local and Ray run the same jobs to the same results; failures are reported."""

from __future__ import annotations

import json
import os
from pathlib import Path
import socket

from _executor_jobs import fail_on_three, write_and_square
import pytest
import torch

from bilinear_aod.executor import (
    ExecutorConfig,
    ExecutorError,
    Job,
    _pack,
    _ray_task,
    _unpack,
    run_jobs,
)

ray = pytest.importorskip('ray', reason='ray is not installed (pip install ray)')
RAY = ExecutorConfig('ray', cpus_per_run=1, local_cpus=2)


@pytest.fixture(autouse=True)
def _workers_import_the_test_jobs(monkeypatch: pytest.MonkeyPatch) -> None:
    # A Ray started here gives its workers this environment: they find tests/_executor_jobs.py
    tests = str(Path(__file__).parent)
    monkeypatch.setenv(
        'PYTHONPATH', os.pathsep.join(filter(None, [tests, os.environ.get('PYTHONPATH')]))
    )


def _jobs(fn=fail_on_three) -> list[Job]:
    return [Job(f'job-{x}', fn, (x,)) for x in (1, 2, 3, 4)]


@pytest.mark.parametrize('cfg', [ExecutorConfig(), RAY], ids=['local', 'ray'])
def test_a_failing_job_is_reported_and_the_others_finish(tmp_path: Path, cfg) -> None:
    outcomes = run_jobs(_jobs(), tmp_path, cfg, progress=False)
    assert [o.name for o in outcomes] == ['job-1', 'job-2', 'job-3', 'job-4']
    assert [o.ok for o in outcomes] == [True, True, False, True]
    assert [o.result['square'] for o in outcomes if o.ok] == [1, 4, 16]
    failed = outcomes[2]
    assert failed.result is None and 'RuntimeError: job 3 broke on purpose' in failed.error
    for x in (1, 2, 4):
        assert json.loads((tmp_path / f'job-{x}' / 'sub' / 'value.json').read_text()) == {'x': x}


def test_a_task_on_another_machine_gets_the_folder_and_sends_it_back(tmp_path: Path) -> None:
    run_dir = tmp_path / 'job-5'
    write_and_square(run_dir, 5)  # an earlier, interrupted attempt left files
    seed = _pack(run_dir)
    result, error, files, host = _ray_task(
        write_and_square, str(run_dir), (5,), 'another-host', seed, 1
    )
    assert error is None and result == {'square': 25, 'attempts': 2}
    assert host == socket.gethostname()
    assert files is not None and files['attempts.txt'] == b'xx'
    assert set(files) == {'attempts.txt', 'sub/value.json'}
    assert (run_dir / 'attempts.txt').read_text() == 'x'  # the worker wrote elsewhere
    _unpack(files, run_dir)
    assert (run_dir / 'attempts.txt').read_text() == 'xx'


def test_files_from_a_worker_stay_inside_the_run_folder(tmp_path: Path) -> None:
    with pytest.raises(ExecutorError, match='outside'):
        _unpack({'../evil.txt': b'x'}, tmp_path / 'run')
    assert not (tmp_path / 'evil.txt').exists()


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'kind': 'dask'}, 'executor'),
        ({'kind': 'ray', 'cpus_per_run': 0}, 'cpus per run'),
        ({'kind': 'ray', 'gpus_per_run': -1}, 'gpus per run'),
        ({'kind': 'local', 'address': 'auto'}, '--address needs --executor ray'),
    ],
)
def test_impossible_settings_are_value_errors(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        ExecutorConfig(**kwargs)


def test_job_names_must_be_unique(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='unique'):
        run_jobs([Job('a', write_and_square, (1,))] * 2, tmp_path)


def test_joining_a_cluster_that_is_not_there_is_a_clear_error(tmp_path: Path) -> None:
    cfg = ExecutorConfig('ray', address='127.0.0.1:1')
    with pytest.raises(ExecutorError, match='cannot start or join 127.0.0.1:1'):
        run_jobs(_jobs(write_and_square)[:1], tmp_path, cfg, progress=False)


@pytest.mark.slow
def test_tiny_table1_is_the_same_under_ray_and_locally(tmp_path: Path, synth_root: Path) -> None:
    from bilinear_aod.experiments import BUDGETS, with_budget_overrides
    from bilinear_aod.reproduce import reproduce_table1

    # The tiny budget on the session's tiny set (not a fresh one per call) and with fewer
    # episodes: what is compared is where the runs execute, not what they learn.
    budget = with_budget_overrides(BUDGETS['tiny'], data_scenes=None, aod_episodes=20)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # what each Ray task uses with one CPU
    try:
        tables = {
            name: reproduce_table1(
                budget,
                tmp_path / name,
                data=synth_root,
                variants=('map',),
                policies=('bilinear',),
                seeds=(0, 1),
                progress=False,
                executor=cfg,
            )
            for name, cfg in (('local', ExecutorConfig()), ('ray', RAY))
        }
    finally:
        torch.set_num_threads(threads)
    local, remote = tables['local'], tables['ray']
    assert local['failed'] == remote['failed'] == []
    assert (local['executor'], remote['executor']) == ('local', 'ray')
    # the same rows, NaN (no successful episode to average) included
    assert json.dumps(local['rows']) == json.dumps(remote['rows'])
    assert any(r['policy'] == 'bilinear' for r in local['rows'])
    for name in ('map-bilinear-s0', 'map-bilinear-s1'):
        a = json.loads((tmp_path / 'local' / 'runs' / name / 'result.json').read_text())
        b = json.loads((tmp_path / 'ray' / 'runs' / name / 'result.json').read_text())
        assert a['seen'] == b['seen'] and a['unseen'] == b['unseen']
        assert (tmp_path / 'ray' / 'runs' / name / 'checkpoint.pt').is_file()
        assert a['episodes'] == b['episodes'] == 20
