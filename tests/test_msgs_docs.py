"""``msgs_docs/`` agrees with the ``.msg`` files and ``TOPICS``: every field, type and node."""

from __future__ import annotations

from pathlib import Path
import re

import pytest

from bilinear_aod.interfaces import MSG_DIR, TOPICS, TopicSpec, msg_names
from bilinear_aod.interfaces.codec import wire_fields

DOCS = Path(__file__).resolve().parents[1] / 'msgs_docs'
_ROW = re.compile(r'^\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|(.*)\|\s*$')


def msg_file(name: str) -> tuple[list[tuple[str, str]], list[tuple[str, str, str]]]:
    """Fields ``(name, type)`` and constants ``(name, type, value)`` of a ``.msg`` file."""
    fields, consts = [], []
    for raw in (MSG_DIR / f'{name}.msg').read_text(encoding='utf-8').splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        if '=' in line:
            decl, value = line.split('=', 1)
            ros_type, cname = decl.split()
            consts.append((cname, ros_type, value.strip()))
        else:
            ros_type, fname = line.split()[:2]
            fields.append((fname, ros_type))
    return fields, consts


def section(text: str, title: str) -> str:
    """The body of a ``## title`` section (empty when absent)."""
    match = re.search(rf'^## {re.escape(title)}\s*$(.*?)(?=^## |\Z)', text, re.M | re.S)
    return match.group(1) if match else ''


def table_rows(body: str) -> list[tuple[str, str, list[str]]]:
    """Rows of a Markdown table whose first two cells are code: ``(first, second, rest)``."""
    rows = []
    for line in body.splitlines():
        match = _ROW.match(line.strip())
        if match:
            rest = [cell.strip() for cell in match.group(3).split('|')]
            rows.append((match.group(1), match.group(2), rest))
    return rows


def header_cell(text: str, key: str) -> str:
    """A cell of a topic page's summary table (``| key | value |``)."""
    match = re.search(rf'^\|\s*{re.escape(key)}\s*\|(.*)\|\s*$', text, re.M)
    assert match, f'no {key!r} row'
    return match.group(1)


def documented_fields(text: str) -> list[tuple[str, str]]:
    rows = table_rows(section(text, 'Fields'))
    assert rows, 'no Fields table'
    for name, _, rest in rows:
        assert len(rest) == 2 and rest[1], f'field {name} needs a unit cell and a meaning'
    return [(name, ros_type) for name, ros_type, _ in rows]


def _short_names() -> list[str]:
    return [name.rsplit('/', 1)[1] for name in msg_names()]


@pytest.mark.parametrize('name', _short_names())
def test_message_page_lists_exactly_the_msg_fields(name: str) -> None:
    page = DOCS / 'msg' / f'{name}.md'
    assert page.is_file(), f'{page} is missing'
    text = page.read_text(encoding='utf-8')
    assert text.startswith(f'# `bilinear_aod_interfaces/msg/{name}`')
    fields, consts = msg_file(name)
    assert documented_fields(text) == fields
    documented_consts = [
        (cname, ros_type, rest[0])
        for cname, ros_type, rest in table_rows(section(text, 'Constants'))
    ]
    assert documented_consts == consts


def _topic_ids() -> list[str]:
    return [spec.name for spec in TOPICS]


@pytest.mark.parametrize('spec', TOPICS, ids=_topic_ids())
def test_topic_page_matches_topics_table_and_type(spec: TopicSpec) -> None:
    page = DOCS / 'topics' / f'{spec.name}.md'
    assert page.is_file(), f'{page} is missing'
    text = page.read_text(encoding='utf-8')
    assert text.startswith(f'# `{spec.ros_name}`')
    assert f'`{spec.typename}`' in header_cell(text, 'type')
    assert set(re.findall(r'`(\w+)`', header_cell(text, 'publishers'))) == set(spec.publishers)
    assert set(re.findall(r'`(\w+)`', header_cell(text, 'subscribers'))) == set(spec.subscribers)
    assert 'RELIABLE, VOLATILE, KEEP_LAST 10' in header_cell(text, 'QoS')
    assert f'`{spec.dds_name}`' in header_cell(text, 'DDS')
    assert header_cell(text, 'rate').strip()
    pkg, _, name = spec.typename.split('/')
    if pkg == 'bilinear_aod_interfaces':
        expected = msg_file(name)[0]
        assert f'(../msg/{name}.md)' in header_cell(text, 'type')
    else:  # a standard type: as the typestore (the Jazzy definition) has it
        expected = [(f.name, f.msg_type) for f in wire_fields(spec.typename)]
    assert documented_fields(text) == expected


def test_no_page_without_a_message_or_topic() -> None:
    assert {p.stem for p in (DOCS / 'msg').glob('*.md')} == set(_short_names())
    assert {p.stem for p in (DOCS / 'topics').glob('*.md')} == set(_topic_ids())


def test_index_links_every_page() -> None:
    text = (DOCS / 'README.md').read_text(encoding='utf-8')
    for spec in TOPICS:
        assert f'(topics/{spec.name}.md)' in text
    for name in _short_names():
        assert f'(msg/{name}.md)' in text
    for target in re.findall(r'\]\(((?:msg|topics)/[^)]+)\)', text):
        assert (DOCS / target).is_file(), target


def test_pages_link_only_to_pages_that_exist() -> None:
    for page in DOCS.rglob('*.md'):
        for target in re.findall(r'\]\(([^)#]+\.md)\)', page.read_text(encoding='utf-8')):
            assert (page.parent / target).resolve().is_file(), f'{page.name} -> {target}'
