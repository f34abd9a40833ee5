"""Module-level job functions for the executor tests (Ray workers import them by name)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_and_square(run_dir: Path, x: int) -> dict[str, Any]:
    """Write ``run_dir/value.json`` (keeping what an earlier attempt left) and return x**2."""
    run_dir.mkdir(parents=True, exist_ok=True)
    earlier = (run_dir / 'attempts.txt').read_text() if (run_dir / 'attempts.txt').exists() else ''
    (run_dir / 'attempts.txt').write_text(earlier + 'x')
    (run_dir / 'sub').mkdir(exist_ok=True)
    (run_dir / 'sub' / 'value.json').write_text(json.dumps({'x': x}))
    return {'square': x * x, 'attempts': len(earlier) + 1}


def fail_on_three(run_dir: Path, x: int) -> dict[str, Any]:
    """Like :func:`write_and_square`, but raise for 3."""
    if x == 3:
        raise RuntimeError(f'job {x} broke on purpose')
    return write_and_square(run_dir, x)
