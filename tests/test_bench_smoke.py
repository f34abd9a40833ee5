"""Every benchmark still runs: once each at the ``tiny`` scale, with no threshold on figures."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bilinear_aod.cli import main
from bilinear_aod.cli.bench import BENCH_NAMES, load_suite

NEEDS = {
    'decision': ['onnxruntime'],
    'training': ['stable_baselines3'],
    'replay': ['cpprb'],
    'graph': [],
    'recorder': [],
    'scaling': ['onnxruntime'],
    'replay_eval': [],
}


@pytest.fixture(scope='module')
def bench_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One dataset cache for all benchmarks of this module."""
    return tmp_path_factory.mktemp('bench_cache')


def test_the_cli_and_the_suite_list_the_same_benchmarks():
    suite = load_suite()
    assert tuple(suite.BENCHMARKS) == BENCH_NAMES
    assert set(NEEDS) == set(BENCH_NAMES)


@pytest.mark.parametrize('name', BENCH_NAMES)
def test_each_benchmark_runs_at_the_tiny_scale(name, bench_cache):
    for module in NEEDS[name]:
        pytest.importorskip(module)
    suite = load_suite()
    rows = suite.run_suite([name], 'tiny', bench_cache)
    assert rows
    for row in rows:
        assert row.bench == name
        assert math.isfinite(row.ours) and row.ours > 0, row
        assert math.isfinite(row.peer) and row.peer > 0, row
        assert math.isfinite(row.ratio)
        assert f'--only {name}' in row.command
        assert row.met in (None, True, False)


def test_the_verb_writes_a_results_page_with_the_machine(tmp_path, bench_cache, capsys):
    pytest.importorskip('cpprb')
    out = tmp_path / 'results.md'
    status = main(
        ['bench', '--scale', 'tiny', '--only', 'replay', '--cache', str(bench_cache)]
        + ['--out', str(out)]
    )
    assert status == 0
    page = out.read_text()
    for part in ('## Machine', '- cpu: ', '- torch: ', '- date: ', '| replay |', 'cpprb'):
        assert part in page
    assert '| replay |' in capsys.readouterr().out


def test_bad_names_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(['bench', '--only', 'nonsense'])
    assert 'invalid choice' in capsys.readouterr().err
