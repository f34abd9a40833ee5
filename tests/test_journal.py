"""The policy's session journal: in-place writes that always leave one whole state."""

from __future__ import annotations

import json

import pytest

from bilinear_aod.nodes.errors import SessionLockedError
from bilinear_aod.nodes.journal import SessionJournal


def test_a_shorter_state_after_a_longer_one_reads_back_whole(tmp_path):
    path = tmp_path / 'journal.json'
    journal = SessionJournal(path)
    journal.write({'episode_id': 'a' * 200, 'step': 14})
    journal.write({'episode_id': 'b', 'step': 1})
    assert json.loads(path.read_text()) == {'episode_id': 'b', 'step': 1}
    assert journal.read() == {'episode_id': 'b', 'step': 1}


def test_clear_removes_the_file_and_the_next_write_starts_a_fresh_one(tmp_path):
    path = tmp_path / 'journal.json'
    journal = SessionJournal(path)
    journal.write({'episode_id': 'x' * 300})
    journal.clear()
    assert not path.exists() and journal.read() is None
    journal.write({'episode_id': 'y'})
    assert path.read_text() == json.dumps({'episode_id': 'y'})  # no padding left from before


def test_a_journal_left_behind_is_read_by_the_next_session(tmp_path):
    path = tmp_path / 'journal.json'
    first = SessionJournal(path)
    first.write({'episode_id': 'left-open', 'step': 3})
    with pytest.raises(SessionLockedError):
        SessionJournal(path)
    first.release()  # the process ends without closing its episode
    second = SessionJournal(path)
    assert second.read() == {'episode_id': 'left-open', 'step': 3}
