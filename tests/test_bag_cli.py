"""``bilinear-aod bag info|check``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bilinear_aod.cli import main
from bilinear_aod.episodes import BagReader, check_bag
from bilinear_aod.episodes.synthetic import write_synthetic_bag

OUTCOMES = ['success', 'failure', 'success', 'aborted', 'error', 'success']


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('cli') / 'bag'
    write_synthetic_bag(
        path, OUTCOMES, steps=[2, 4, 3, 2, 1, 5], policies=('bilinear', 'random'), chunk_size=4096
    )
    return path


def test_info_json_lists_topics_episodes_and_sr_apl(bag: Path, capsys) -> None:
    assert main(['bag', 'info', str(bag), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    topics = {t['name']: t for t in info['topics']}
    assert topics['/aod/image']['type'] == 'sensor_msgs/msg/Image'
    assert topics['/aod/image']['count'] == topics['/aod/viewpoint']['count'] > 0
    assert info['episodes'] == {
        'total': 6,
        'success': 3,
        'failure': 1,
        'aborted': 1,
        'error': 1,
        'incomplete': 0,
    }
    policies = {p['policy']: p for p in info['policies']}
    # Episodes alternate policies: bilinear gets 0, 2, 4 and random 1, 3, 5.
    assert policies['bilinear']['sr'] == 1.0 and policies['bilinear']['apl'] == 2.5
    assert policies['random']['sr'] == 0.5 and policies['random']['apl'] == 5.0
    assert policies['random']['apl_all'] == 4.5
    assert info['duration_s'] > 0 and info['start'].endswith('Z')
    assert not info['damaged']


def test_info_text_names_the_policies(bag: Path, capsys) -> None:
    assert main(['bag', 'info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'sensor_msgs/msg/Image' in out and 'bilinear' in out and 'SR' in out


def test_check_of_an_intact_bag_exits_zero(bag: Path, capsys) -> None:
    assert main(['bag', 'check', str(bag)]) == 0
    assert 'OK' in capsys.readouterr().out


def test_check_of_a_truncated_bag_says_what_is_lost_and_salvages(
    bag: Path, tmp_path: Path, capsys
) -> None:
    data = next(bag.glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / 'salvaged'
    assert main(['bag', 'check', str(cut), '--salvage', str(out), '--json']) == 1
    doc = json.loads(capsys.readouterr().out)
    assert not doc['ok']
    assert any(p['kind'] == 'truncated' and p['offset'] is not None for p in doc['problems'])
    assert doc['lost_unknown'] is True
    kept = doc['salvage']['messages']
    assert kept == doc['recoverable'] and sum(kept.values()) > 0
    assert check_bag(out).ok
    with BagReader(out) as reader:
        assert {t: i.message_count for t, i in reader.topics.items()} == kept
    assert main(['bag', 'info', str(cut)]) == 0
    assert 'DAMAGED' in capsys.readouterr().out


def test_a_missing_bag_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    assert main(['bag', 'check', str(tmp_path / 'nothing')]) == 2
    err = capsys.readouterr().err
    assert 'no bag at' in err and err.count('\n') == 1


def test_help_is_there(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(['bag', 'check', '--help'])
    assert exit_info.value.code == 0
    assert '--salvage' in capsys.readouterr().out
