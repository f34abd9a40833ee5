"""No single message poisons a bag; ``bag check`` names episodes with protocol gaps."""

from __future__ import annotations

from collections.abc import Callable
import json
from pathlib import Path
from typing import Any
import warnings

from _hostile import poisoned_event
import pytest

from bilinear_aod.cli import main
from bilinear_aod.episodes import (
    BagDecodeWarning,
    BagError,
    BagReader,
    BagWriter,
    check_bag,
    iter_episodes,
    iter_transitions,
    salvage_bag,
)
from bilinear_aod.episodes.synthetic import write_synthetic_bag
from bilinear_aod.interfaces import messages as m

OUTCOMES = ['success', 'failure', 'success', 'error']


def copy_bag(
    src: Path,
    dst: Path,
    keep: Callable[[Any], bool] = lambda _msg: True,
    insert: tuple[int, bytes] | None = None,
) -> int:
    """Copy a bag message by message (raw), leaving out what ``keep`` refuses.

    :return: the log time of the inserted message (``insert`` = (position, payload)).
    """
    at = -1
    with BagReader(src) as reader, BagWriter(dst) as writer:
        for i, msg in enumerate(reader.messages()):
            if insert is not None and i == insert[0]:
                at = msg.log_time
                writer.write('/aod/episode', insert[1], at, m.EPISODE_EVENT)
            if keep(msg):
                writer.write(msg.topic, msg.data, msg.log_time, msg.typename)
    return at


@pytest.fixture(scope='module')
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('poison') / 'clean'
    write_synthetic_bag(path, OUTCOMES, steps=3, chunk_size=4096)
    return path


@pytest.fixture(scope='module')
def poisoned(clean: Path) -> tuple[Path, int]:
    path = clean.parent / 'poisoned'
    at = copy_bag(clean, path, insert=(40, poisoned_event(1)))
    return path, at


def test_the_poisoned_payload_is_cdr_that_only_fails_on_its_string() -> None:
    payload = poisoned_event(1)
    with pytest.raises(UnicodeDecodeError):
        payload[payload.index(b'\xff') : payload.index(b'\xff') + 4].decode('utf-8')
    assert payload[:4] == b'\x00\x01\x00\x00'


def test_the_reader_skips_an_undecodable_message_with_a_warning_and_counts_it(
    clean: Path, poisoned: tuple[Path, int]
) -> None:
    path, at = poisoned
    with BagReader(path) as reader:
        with pytest.warns(BagDecodeWarning, match=rf'/aod/episode at log time {at}'):
            got = [(x.topic, x.log_time) for x in reader.messages()]
        assert reader.undecodable == {'/aod/episode': 1}
        (found,) = reader.undecodable_messages
        assert (found.topic, found.log_time) == ('/aod/episode', at)
        assert 'utf-8' in found.error.lower()
    with BagReader(clean) as reader:
        assert got == [(x.topic, x.log_time) for x in reader.messages()]


def test_the_reader_can_still_be_asked_to_raise(poisoned: tuple[Path, int]) -> None:
    with (
        BagReader(poisoned[0], on_undecodable='raise') as reader,
        pytest.raises(BagError, match='does not decode as its schema says'),
    ):
        list(reader.messages())
    with pytest.raises(ValueError, match='on_undecodable'):
        BagReader(poisoned[0], on_undecodable='ignore')


def test_episodes_and_transitions_read_as_from_the_clean_bag(
    clean: Path, poisoned: tuple[Path, int]
) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        eps = [(e.episode_id, e.outcome, e.actions) for e in iter_episodes(poisoned[0])]
        n = sum(1 for _ in iter_transitions(poisoned[0]))
    assert any(issubclass(w.category, BagDecodeWarning) for w in caught)
    assert eps == [(e.episode_id, e.outcome, e.actions) for e in iter_episodes(clean)]
    assert n == sum(1 for _ in iter_transitions(clean)) > 0


def test_bag_info_skips_and_reports_it(poisoned: tuple[Path, int], capsys) -> None:
    path, at = poisoned
    with pytest.warns(BagDecodeWarning):
        assert main(['bag', 'info', str(path), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['undecodable_count'] == 1
    assert [(u['topic'], u['log_time']) for u in info['undecodable']] == [('/aod/episode', at)]
    assert info['episodes']['total'] == len(OUTCOMES)
    with pytest.warns(BagDecodeWarning):
        assert main(['bag', 'info', str(path)]) == 0
    assert f'/aod/episode at log time {at}' in capsys.readouterr().out


def test_bag_check_names_it_and_salvage_leaves_it_out(
    poisoned: tuple[Path, int], tmp_path: Path, capsys
) -> None:
    path, at = poisoned
    report = check_bag(path)
    decode = [p for p in report.errors if p.kind == 'decode']
    assert len(decode) == 1 and f'/aod/episode at log time {at}' in decode[0].text
    assert report.undecodable == {'/aod/episode': 1}
    out = tmp_path / 'salvaged'
    assert main(['bag', 'check', str(path), '--salvage', str(out)]) == 1
    captured = capsys.readouterr()
    assert 'left out (does not decode)' in captured.err
    assert check_bag(out).ok
    with BagReader(out) as a, BagReader(path) as b:
        assert a.message_count == b.message_count - 1
    result = salvage_bag(path, tmp_path / 'again')
    assert [(u.topic, u.log_time) for u in result.undecodable] == [('/aod/episode', at)]


def test_a_clean_bag_checks_ok_with_its_episodes_counted(clean: Path) -> None:
    report = check_bag(clean)
    assert report.ok and report.incomplete == []
    assert sum(report.episodes.values()) == len(OUTCOMES)
    assert report.recorder is None  # written by BagWriter alone, not by the recorder
    assert 'no loss counts' in report.describe()


def test_bag_check_names_the_episodes_with_a_missing_step_or_image(
    clean: Path, tmp_path: Path
) -> None:
    eps = list(iter_episodes(clean))
    first, second = eps[0].episode_id, eps[1].episode_id
    stamp = eps[1].views[2].stamp_ns

    def keep(msg: Any) -> bool:
        if msg.topic == '/aod/episode':
            return not (
                msg.msg.episode_id == first and msg.msg.event == m.STEP and msg.msg.step == 1
            )
        if msg.topic == '/aod/image':
            header = msg.msg.header.stamp
            return header.sec * 1_000_000_000 + header.nanosec != stamp
        return True

    gaps = tmp_path / 'gaps'
    copy_bag(clean, gaps, keep)
    report = check_bag(gaps)
    assert not report.ok
    assert sorted(report.incomplete) == sorted([first, second])
    texts = {p.text for p in report.errors if p.kind == 'protocol'}
    assert any(first in t and 'no STEP event for step 1' in t for t in texts)
    assert any(second in t and 'no image for step 2' in t for t in texts)
    doc = report.to_dict()
    assert sorted(doc['incomplete_episodes']) == sorted([first, second])
    assert 'incomplete' in report.describe()
