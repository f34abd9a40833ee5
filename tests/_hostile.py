"""Hostile payloads for the tests: raw CDR that our own builders would never make."""

from __future__ import annotations

import dataclasses

from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode


def poisoned_event(stamp: int, episode_id: str = 'forged-1') -> bytes:
    """A well-formed EpisodeEvent whose header frame_id is not UTF-8 (issue 14's probe).

    :param stamp: its header stamp, nanoseconds.
    :param episode_id: its episode id.
    :return: the CDR payload.
    """
    event = m.episode_event(stamp, m.START, episode_id=episode_id, scene_id='000001')
    event = dataclasses.replace(event, header=m.header(stamp, frame_id='ABCD'))
    payload = encode(event, m.EPISODE_EVENT)
    assert payload.count(b'ABCD') == 1
    return payload.replace(b'ABCD', b'\xff\xfe\xfd\xfc')
