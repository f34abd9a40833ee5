"""The command line: every verb documented, errors in one line, machine-readable output."""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys

import pytest

from bilinear_aod.cli import main
from bilinear_aod.cli.docs import render

REPO = Path(__file__).resolve().parent.parent


def test_docs_page_matches_the_parsers():
    page = (REPO / 'docs' / 'cli.md').read_text()
    assert page == render(), 'docs/cli.md is stale: python -m bilinear_aod.cli.docs > docs/cli.md'


def test_every_verb_has_help(capsys):
    from bilinear_aod.cli import build_parser
    from bilinear_aod.cli.docs import _subparsers

    verbs = _subparsers(build_parser())
    assert {'demo', 'scenes', 'train', 'train-offline', 'evaluate', 'reproduce', 'bag'} <= set(
        verbs
    )
    for name in verbs:
        with pytest.raises(SystemExit) as exc:
            main([name, '--help'])
        assert exc.value.code == 0
        assert f'bilinear-aod {name}' in capsys.readouterr().out


def test_scenes_info_json(synth_root, capsys):
    assert main(['scenes', 'info', str(synth_root), '--json', '--no-sheets']) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data['scenes']) == {'000001', '000002', '000003'}
    pooled = data['splits']['all']['map']
    assert pooled['oracle_success'] == 1.0
    assert 0.0 < pooled['random_sr'] < 1.0


def test_scenes_info_writes_contact_sheets(synth_root, tmp_path, capsys):
    assert main(['scenes', 'info', str(synth_root), '--sheets', str(tmp_path)]) == 0
    sheets = sorted(p.name for p in tmp_path.glob('*.png'))
    assert sheets == ['000001.png', '000002.png', '000003.png']
    assert 'oracle SR' in capsys.readouterr().out


def test_evaluate_baselines_json(synth_root, capsys):
    assert main(['evaluate', '--policy', 'oracle', '--data', str(synth_root), '--json']) == 0
    oracle = json.loads(capsys.readouterr().out)['results'][0]
    assert oracle['sr'] == 1.0 and oracle['split'] == 'unseen'
    assert main(['evaluate', '--policy', 'random', '--data', str(synth_root), '--json']) == 0
    random = json.loads(capsys.readouterr().out)['results'][0]
    assert random['sr'] < 1.0 and random['apl'] > oracle['apl']


def test_evaluate_writes_report(synth_root, tmp_path):
    assert (
        main(
            [
                'evaluate',
                '--policy',
                'random',
                '--data',
                str(synth_root),
                '--split',
                'seen',
                '--out',
                str(tmp_path),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / 'eval.json').read_text())
    assert report['results'][0]['episodes'] == len(report['details'][0]['episode_records'])
    assert (tmp_path / 'trajectories.png').stat().st_size > 10_000
    assert '| random | map | seen |' in (tmp_path / 'eval.md').read_text()


def test_missing_dataset_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'bilinear_aod',
            'evaluate',
            '--policy',
            'oracle',
            '--data',
            str(tmp_path / 'nowhere'),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count('\n') == 0
    assert 'nowhere' in proc.stderr and 'scenes synth' in proc.stderr


def test_evaluate_refuses_a_non_aod_checkpoint(tmp_path, synth_root):
    from bilinear_aod.agents import DQNAgent, DQNConfig
    from bilinear_aod.agents.checkpoint import save_checkpoint
    from bilinear_aod.nets import QNetConfig

    agent = DQNAgent(
        DQNConfig(batch_size=4, buffer_size=8),
        QNetConfig(channels=(2, 2, 2, 2, 2)),
        (3, 32, 32),
        4,
    )
    save_checkpoint(tmp_path / 'gw', agent, task='gridworld10')
    assert main(['evaluate', '--checkpoint', str(tmp_path / 'gw'), '--data', str(synth_root)]) == 2


def test_a_checkpoint_gives_its_variant_and_image_size_and_refuses_others(
    tmp_path, synth_root, capsys
):
    from bilinear_aod.agents import DQNAgent, DQNConfig
    from bilinear_aod.agents.checkpoint import (
        CheckpointMismatchError,
        aod_policy_spec,
        save_checkpoint,
    )
    from bilinear_aod.nets import QNetConfig

    agent = DQNAgent(
        DQNConfig(batch_size=4, buffer_size=8),
        QNetConfig(channels=(2, 2, 2, 2, 2)),
        (3, 32, 32),
        4,
    )
    save_checkpoint(tmp_path / 'mop1', agent, task='aod-mop1')
    spec = aod_policy_spec(tmp_path / 'mop1')
    assert (spec.variant, spec.image_size) == ('mop1', 32)
    with pytest.raises(CheckpointMismatchError, match='variant'):
        aod_policy_spec(tmp_path / 'mop1', variant='map')
    with pytest.raises(CheckpointMismatchError, match='image_size'):
        aod_policy_spec(tmp_path / 'mop1', image_size=64)
    args = ['evaluate', '--checkpoint', str(tmp_path / 'mop1'), '--data', str(synth_root)]
    assert main([*args, '--image-size', '64']) == 2
    assert 'image_size is 32, expected 64' in capsys.readouterr().err
