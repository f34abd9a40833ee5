"""The layers of the tree: each imports only the layers below it, and no adapter another.

The order (docs/architecture.md): the base (errors, paths, catalog), interfaces, scenes,
detection, task, envs, the learning layer (nets, agents, train, evaluate...), episodes, nodes,
graph, runs, cli. Every import counts, also one inside a function: a layer that needs a higher
one has its code in the wrong place. The rclpy package may import every layer but ``graph``;
neither it nor the node logic loads ``cyclonedds``.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path
import subprocess
import sys
import textwrap

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'bilinear_aod'
ROS_PKG = ROOT / 'ros2_ws' / 'src' / 'bilinear_aod_ros'

LAYERS: tuple[tuple[str, ...], ...] = (
    ('__init__', 'errors', 'paths', 'catalog'),
    ('interfaces',),
    ('scenes',),
    ('detection', 'scenes.synth'),
    ('task', 'task_stats'),
    ('envs',),
    ('nets', 'agents', 'train', 'evaluate', 'outcome', 'probe', 'plots', 'experiments', 'compute'),
    ('episodes', 'train_offline'),
    ('nodes',),
    ('graph',),
    ('runs', 'reproduce', 'executor'),
    ('cli', '__main__'),
)
"""Top-level modules and subpackages of ``bilinear_aod``, lowest layer first. A dotted name
ranks one module apart from its package: the scene generator checks its layouts with the
detector stub, so it sits above ``detection`` though it lives with the scenes it writes."""

RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def _part(module: str) -> str:
    """The layer key of a ``bilinear_aod`` module name (``bilinear_aod`` itself: base)."""
    parts = module.split('.')
    if len(parts) > 2 and '.'.join(parts[1:3]) in RANK:
        return '.'.join(parts[1:3])
    return parts[1] if len(parts) > 1 else '__init__'


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every ``bilinear_aod`` module a file imports, anywhere in it, with the line."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.append((node.lineno, node.module))
            # `from bilinear_aod import scenes` imports the subpackage scenes
            if node.module == 'bilinear_aod':
                out += [(node.lineno, f'bilinear_aod.{a.name}') for a in node.names]
    return [(line, name) for line, name in out if name.split('.')[0] == 'bilinear_aod']


def _part_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix('')
    return _part('.'.join(('bilinear_aod', *rel.parts)))


def test_every_part_of_the_package_has_a_layer() -> None:
    parts = {_part_of(p) for p in PACKAGE.rglob('*.py')}
    assert parts - set(RANK) == set(), 'add the new module to LAYERS (and the architecture doc)'


def test_no_layer_imports_a_higher_one() -> None:
    wrong = []
    for path in sorted(PACKAGE.rglob('*.py')):
        me = _part_of(path)
        for line, name in _imports(path):
            other = _part(name)
            if other in RANK and RANK[other] > RANK[me]:
                wrong.append(f'{path.relative_to(ROOT)}:{line} ({me}) imports {name}')
    assert wrong == []


def test_the_rclpy_package_imports_no_ros_free_transport() -> None:
    wrong = [
        f'{path.relative_to(ROOT)}:{line} imports {name}'
        for path in sorted(ROS_PKG.rglob('*.py'))
        for line, name in _imports(path)
        if _part(name) == 'graph'
    ]
    assert wrong == []


# Stand-ins for the ROS 2 Python packages where they are not installed: every attribute is a
# class, which is all the shell modules need at import time.
_FAKE_ROS = textwrap.dedent(
    """
    import importlib.abc, importlib.machinery, sys, types

    class _Module(types.ModuleType):
        def __getattr__(self, name):
            if name.startswith('__'):
                raise AttributeError(name)
            value = type(name, (), {})
            setattr(self, name, value)
            return value

    class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
        def find_spec(self, name, path, target=None):
            if name.split('.')[0] in ('rclpy', 'rcl_interfaces'):
                return importlib.machinery.ModuleSpec(name, self, is_package=True)
            return None

        def create_module(self, spec):
            return _Module(spec.name)

        def exec_module(self, module):
            module.__path__ = []

    try:
        import rclpy  # noqa: F401
    except ImportError:
        sys.meta_path.insert(0, _Finder())
    """
)


def _loaded_after(modules: list[str]) -> set[str]:
    code = _FAKE_ROS + textwrap.dedent(
        f"""
        import importlib, json
        sys.path.insert(0, {str(ROS_PKG)!r})
        for name in {modules!r}:
            importlib.import_module(name)
        print(json.dumps(sorted(sys.modules)))
        """
    )
    done = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return set(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(
    'modules',
    [
        ['bilinear_aod.nodes'],
        ['bilinear_aod.nodes.recorder', 'bilinear_aod.episodes'],
        [
            f'bilinear_aod_ros.{p.stem}'
            for p in sorted((ROS_PKG / 'bilinear_aod_ros').glob('*.py'))
            if p.stem != '__init__'
        ],
    ],
    ids=['nodes', 'recorder', 'rclpy-package'],
)
def test_a_ros2_process_never_loads_cyclonedds(modules: list[str]) -> None:
    loaded = _loaded_after(modules)
    assert set(modules) <= loaded
    assert sorted(m for m in loaded if m.split('.')[0] == 'cyclonedds') == []
    assert sorted(m for m in loaded if m.startswith('bilinear_aod.graph')) == []
