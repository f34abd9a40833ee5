"""Bounds on what a node accepts from the graph, and a log that says each kind of trouble once.

Anything on the DDS domain can publish on the graph's topics, so a node checks what it takes
before it uses it: the size of a sample's CDR payload before it is decoded
(:meth:`InputGuard.payload_ok`, called by the transport), then, once decoded, the length of
every string field and an image's width, height, byte count and layout
(:meth:`InputGuard.check`). What fails is dropped, counted by kind
(:attr:`InputGuard.rejected`) and logged through a :class:`RateLimitedLog`: the first of a
kind at once, then at most once per second per kind with the number held back, so that a
flood of hostile messages costs one log line a second, not one per message. Strings are
clipped in log lines (:func:`clip`), so that a 1 MB scene id is never echoed whole.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
import threading
from typing import Any, Protocol

from bilinear_aod.interfaces import topic as topic_spec

__all__ = ['InputGuard', 'InputLimits', 'RateLimitedLog', 'clip', 'session_of']

_IMAGE_TYPE = 'sensor_msgs/msg/Image'
_CHANNELS = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}
_CLIP = 80
_STRING_FIELDS = ('episode_id', 'scene_id', 'message', 'policy', 'encoding', 'image_id')


class _Warns(Protocol):
    def warning(self, msg: str) -> Any: ...

    def error(self, msg: str) -> Any: ...


def clip(text: object, limit: int = _CLIP, *, quote: bool = True) -> str:
    """A string for a log line: at most ``limit`` characters of it, with the full length.

    :param text: any value (a message field, an error).
    :param limit: characters kept.
    :param quote: as ``repr`` (a field's value) rather than as it is (a sentence).
    :return: ``'abc'``, or ``'abcd'... (1000268 characters)``.
    """
    s = str(text)
    head = s[:limit]
    head = repr(head) if quote else head
    return head if len(s) <= limit else f'{head}... ({len(s)} characters)'


def session_of(episode_id: str) -> str:
    """The policy session an episode id names (``<session>-<n>``); ``''`` for none.

    :param episode_id: an episode id.
    :return: its session prefix.
    """
    head, sep, _ = episode_id.rpartition('-')
    return head if sep else ''


@dataclass(frozen=True)
class InputLimits:
    """Bounds on the messages a node accepts (parameters every checking node has)."""

    max_image_width: int = 4096
    """Widest image accepted, pixels; wider ones are dropped before use (with a warning)."""
    max_image_height: int = 4096
    """Tallest image accepted, pixels."""
    max_image_bytes: int = 4096 * 4096 * 4
    """Largest image ``data`` accepted, bytes; a larger sample is dropped before decoding."""
    max_message_bytes: int = 65536
    """Largest CDR payload accepted on every topic but the image, bytes; a larger sample is
    dropped before decoding."""
    max_string_length: int = 1024
    """Longest string field accepted (scene id, episode id, frame id, message), characters."""

    def __post_init__(self) -> None:
        values = (
            self.max_image_width,
            self.max_image_height,
            self.max_image_bytes,
            self.max_message_bytes,
            self.max_string_length,
        )
        if min(values) < 1:
            raise ValueError(
                'max_image_width, max_image_height, max_image_bytes, max_message_bytes and '
                'max_string_length must be >= 1'
            )


class RateLimitedLog:
    """Logs each kind of trouble at most once per period, with the count held back since the
    last line of that kind (thread-safe: the recorder logs from its writer thread too).

    :param log: where the lines go.
    :param monotonic: the clock, seconds.
    :param period_s: at most one line per kind in this many seconds.
    """

    def __init__(self, log: _Warns, monotonic: Callable[[], float], period_s: float = 1.0) -> None:
        self._log = log
        self._clock = monotonic
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()
        self._lock = threading.Lock()

    def warning(self, kind: str, text: str, count: int = 1) -> bool:
        """Log ``text`` as a warning unless a line of ``kind`` went out within the period.

        :param kind: what sort of trouble (one rate limit each).
        :param text: the line.
        :param count: events it stands for (held back with it when it is not logged).
        :return: whether it was logged now.
        """
        return self._emit(kind, text, count, self._log.warning)

    def error(self, kind: str, text: str, count: int = 1) -> bool:
        """Log ``text`` as an error unless a line of ``kind`` went out within the period.

        :param kind: what sort of trouble (one rate limit each).
        :param text: the line.
        :param count: events it stands for.
        :return: whether it was logged now.
        """
        return self._emit(kind, text, count, self._log.error)

    def _emit(self, kind: str, text: str, count: int, emit: Callable[[str], Any]) -> bool:
        with self._lock:
            now = self._clock()
            last = self._last.get(kind)
            if last is not None and now - last < self.period_s:
                self._held[kind] += count
                return False
            held = self._held.pop(kind, 0)
            self._last[kind] = now
        more = f' (and {held} more of this kind held back since the last line)' if held else ''
        first = '' if last is not None else ' (more of this kind: at most one line a second)'
        emit(f'{text}{more}{first}')
        return True

    def flush(self, *, everything: bool = False) -> None:
        """Log the counts held back for longer than the period (call it from a tick).

        :param everything: log every count held back, however recent (on shutdown).
        """
        with self._lock:
            now = self._clock()
            due = [
                (kind, held)
                for kind, held in self._held.items()
                if everything or now - self._last.get(kind, now) >= self.period_s
            ]
            for kind, _ in due:
                self._last[kind] = now
                del self._held[kind]
        for kind, held in due:
            self._log.warning(f'{held} more rejected: {kind}')


class InputGuard:
    """Checks a node's incoming messages against its :class:`InputLimits`, and counts drops.

    :param name: the node's name (the prefix of its log lines).
    :param limits: the bounds.
    :param log: the node's logger.
    :param monotonic: the node's clock, seconds.
    """

    def __init__(
        self, name: str, limits: InputLimits, log: _Warns, monotonic: Callable[[], float]
    ) -> None:
        self.name = name
        self.limits = limits
        self.log = RateLimitedLog(log, monotonic)
        """The rate-limited log of rejections (other rate-limited warnings may use it too)."""
        self.rejected: Counter[str] = Counter()
        """Kind of rejection -> messages dropped."""

    def reject(self, kind: str, text: str) -> None:
        """Count one dropped message of ``kind`` and log it (rate-limited).

        :param kind: what was wrong (``image too large``, ``string too long``...).
        :param text: the details (clip strings with :func:`clip`).
        """
        self.rejected[kind] += 1
        self.log.warning(kind, f'{self.name}: dropped {text} [{kind}]')

    def payload_limit(self, topic: str) -> int:
        """The largest CDR payload accepted on a topic, bytes.

        :param topic: relative topic name.
        :return: the bound.
        """
        lim = self.limits
        if topic_spec(topic).typename == _IMAGE_TYPE:
            # data plus the header, encoding and the fixed fields
            return lim.max_image_bytes + 4 * lim.max_string_length + 64
        return lim.max_message_bytes

    def payload_ok(self, topic: str, nbytes: int) -> bool:
        """Whether a sample of ``nbytes`` CDR bytes may be decoded (else dropped and counted).

        :param topic: relative topic name.
        :param nbytes: the payload's length.
        :return: whether to decode it.
        """
        limit = self.payload_limit(topic)
        if nbytes <= limit:
            return True
        self.reject('message too large', f'a {nbytes}-byte sample on {topic} (limit {limit})')
        return False

    def undecodable(self, topic: str, error: object) -> None:
        """Count and log a sample that does not decode as its type (called by the transport).

        :param topic: relative topic name.
        :param error: the decoder's error.
        """
        self.reject('undecodable sample', f'a sample on {topic}: {clip(error, 200)}')

    def check(self, topic: str, msg: Any) -> bool:
        """Whether a decoded message is within bounds (else dropped, counted and logged).

        :param topic: relative topic name.
        :param msg: the message.
        :return: whether to use it.
        """
        limit = self.limits.max_string_length
        fields = [('frame_id', getattr(getattr(msg, 'header', None), 'frame_id', ''))]
        fields += [(f, getattr(msg, f)) for f in _STRING_FIELDS if hasattr(msg, f)]
        for name, value in fields:
            if not isinstance(value, str):
                continue
            if len(value) > limit:
                self.reject(
                    'string too long', f'a message on {topic} whose {name} is {clip(value)}'
                )
                return False
        if topic_spec(topic).typename == _IMAGE_TYPE:
            problem = self.image_problem(msg)
            if problem:
                self.reject('malformed image', f'an image on {topic}: {problem}')
                return False
        return True

    def image_problem(self, msg: Any) -> str:
        """What is wrong with an image's size or layout; ``''`` when nothing is.

        :param msg: a decoded ``sensor_msgs/msg/Image``.
        :return: the problem, in words.
        """
        lim = self.limits
        try:
            height, width, step = int(msg.height), int(msg.width), int(msg.step)
            size = len(msg.data)
            encoding = str(msg.encoding)
        except (AttributeError, TypeError, ValueError) as exc:
            return f'not an image ({exc})'
        if width > lim.max_image_width or height > lim.max_image_height:
            return f'{width} x {height} px exceeds {lim.max_image_width} x {lim.max_image_height}'
        if size > lim.max_image_bytes:
            return f'{size} bytes of data exceed {lim.max_image_bytes}'
        channels = _CHANNELS.get(encoding)
        if channels is None:
            return f'encoding {clip(encoding, 20)} is not supported'
        if width < 1 or height < 1 or step < width * channels or size != step * height:
            return (
                f'{size} bytes of data do not fit {width} x {height} px {encoding} with step '
                f'{step}'
            )
        return ''
