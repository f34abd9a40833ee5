"""Render every verb's ``--help`` into ``docs/cli.md`` (``python -m bilinear_aod.cli.docs``).

A test checks that the committed page equals what this prints, so the page always says what
the command does.
"""

from __future__ import annotations

import argparse
import os
import sys

from bilinear_aod.cli import build_parser

__all__ = ['render']

_INTRO = """# The `bilinear-aod` command

Every verb has `--help`; verbs that print results take `--json` for machine-readable output.
Errors print one line naming the file or setting and exit with status 2. This page is
generated from the parsers: `python -m bilinear_aod.cli.docs > docs/cli.md`.
"""


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            seen: set[int] = set()
            out = {}
            for name, sub in action.choices.items():  # aliases map to the same parser
                if id(sub) not in seen:
                    seen.add(id(sub))
                    out[name] = sub
            return out
    return {}


def _help(parser: argparse.ArgumentParser) -> str:
    return parser.format_help().rstrip()


def render() -> str:
    """The page.

    :return: markdown text.
    """
    os.environ['COLUMNS'] = '96'  # stable wrapping whatever the terminal
    top = build_parser()
    out = [_INTRO, '```text', _help(top), '```', '']
    for name, verb in _subparsers(top).items():
        out += [f'## `bilinear-aod {name}`', '', '```text', _help(verb), '```', '']
        for sub_name, sub in _subparsers(verb).items():
            out += [f'### `bilinear-aod {name} {sub_name}`', '', '```text', _help(sub), '```', '']
    return '\n'.join(out)


if __name__ == '__main__':
    sys.stdout.write(render())
