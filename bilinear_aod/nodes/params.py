"""Node parameters: typed dataclasses, read from ROS 2 parameter files and ``key=value`` pairs.

Every node's parameters are one ``@dataclass`` whose fields are ``bool``, ``int``, ``float`` or
``str`` (the scalar ROS 2 parameter types; "none" is spelled ``''`` or ``0``), each with a
docstring. :func:`param_specs` lists them with their docstrings (read from the source, so that
the rclpy shell can put them in ``ParameterDescriptor(description=...)`` and the docs can
list them); :func:`build_params` makes the dataclass from values of any origin, checking types
and rejecting unknown keys; :func:`load_params_file` reads the ``ros__parameters`` of one
node from a parameter file in the layout ``ros2 run --params-file`` takes, keys matched
against the node's fully qualified name as rclcpp matches them (:func:`node_key_regex`)::

    /**/policy:             # the policy under any namespace; /aod/policy for that one only,
      ros__parameters:      # /** for every node; a bare "policy" reaches /policy alone
        behaviour: oracle
        episodes: 10
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator, Mapping
import dataclasses
from dataclasses import dataclass
from functools import cache
import inspect
from pathlib import Path
import re
import textwrap
import typing
from typing import Any, TypeVar

import yaml

from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.nodes.errors import ParamError

__all__ = [
    'PARAM_TYPES',
    'ParamSpec',
    'build_params',
    'fully_qualified_name',
    'load_params_file',
    'node_key_regex',
    'param_specs',
    'parse_assignments',
]

P = TypeVar('P')

PARAM_TYPES: tuple[type, ...] = (bool, int, float, str)
"""The field types a parameter dataclass may use (ROS 2 scalar parameter types)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a node."""

    name: str
    """Field name, which is also the ROS parameter name."""
    type: type
    """``bool``, ``int``, ``float`` or ``str``."""
    default: Any
    """The default value."""
    description: str
    """The field's docstring, on one line."""


def _field_docs(cls: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # no source (frozen app): descriptions stay empty
        return {}
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    items = body.body
    for node, after in zip(items, items[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = ' '.join(after.value.value.split())
    return docs


def _defined_in(cls: type, name: str) -> int:
    """How far up the class's MRO a field is declared (its own: 0; inherited ones list last)."""
    return next(
        i for i, c in enumerate(cls.__mro__) if name in c.__dict__.get('__annotations__', {})
    )


@cache
def param_specs(cls: type) -> tuple[ParamSpec, ...]:
    """The parameters of a parameter dataclass: its own fields in order, then inherited ones.

    :param cls: the dataclass.
    :return: one :class:`ParamSpec` per field.
    :raises TypeError: for a field whose type is not a ROS scalar parameter type, or that has
        no default.
    """
    hints = typing.get_type_hints(cls)
    docs: dict[str, str] = {}
    for base in reversed(cls.__mro__):  # fields a parameter class inherits keep their docs
        if dataclasses.is_dataclass(base):
            docs.update(_field_docs(base))
    specs = []
    for f in sorted(dataclasses.fields(cls), key=lambda f: _defined_in(cls, f.name)):
        kind = hints[f.name]
        if kind not in PARAM_TYPES:
            raise TypeError(f'{cls.__name__}.{f.name}: {kind!r} is not a ROS parameter type')
        if f.default is dataclasses.MISSING:
            raise TypeError(f'{cls.__name__}.{f.name} needs a default (ROS parameters have one)')
        specs.append(ParamSpec(f.name, kind, f.default, docs.get(f.name, '')))
    return tuple(specs)


def _coerce(node: str, spec: ParamSpec, value: Any) -> Any:
    kind = spec.type
    ok = (
        isinstance(value, bool)
        if kind is bool
        else (isinstance(value, int) and not isinstance(value, bool))
        if kind is int
        else (isinstance(value, int | float) and not isinstance(value, bool))
        if kind is float
        else isinstance(value, str)
    )
    if not ok:
        hint = ''
        if kind is str and isinstance(value, int | float | bool):
            hint = " (quote it in YAML: '000001' is a string, 000001 a number)"
        raise ParamError(
            node,
            f'parameter {spec.name!r} must be a {kind.__name__}, got {value!r} '
            f'({type(value).__name__}){hint}',
        )
    return float(value) if kind is float else value


def build_params(cls: type[P], values: Mapping[str, Any], node: str = '') -> P:
    """Make a parameter dataclass from values, checking names and types.

    :param cls: the dataclass.
    :param values: parameter name -> value (YAML-typed: ``bool``, ``int``, ``float``, ``str``;
        an ``int`` is accepted for a ``float``).
    :param node: node name, for the messages.
    :return: the dataclass, defaults where a value is not given.
    :raises ParamError: for an unknown name or a value of the wrong type (and whatever the
        dataclass's own checks raise, as a :class:`ParamError`).
    """
    node = node or cls.__name__
    specs = {s.name: s for s in param_specs(cls)}
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ParamError(
            node,
            f'unknown parameter{"s" if len(unknown) > 1 else ""} {", ".join(unknown)}; '
            f'known: {", ".join(specs)}',
        )
    kwargs = {name: _coerce(node, specs[name], value) for name, value in values.items()}
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ParamError(node, str(exc)) from exc


def parse_assignments(cls: type, items: Iterable[str], node: str = '') -> dict[str, Any]:
    """Parse ``key=value`` strings (``--param``) into typed values.

    Values are YAML-parsed as ``ros2 run -p key:=value`` does, except for ``str`` parameters,
    which take the text as it is (so that ``scenes=000001`` stays a string).

    :param cls: the parameter dataclass (for the types).
    :param items: ``key=value`` strings (``key:=value`` is accepted too).
    :param node: node name, for the messages.
    :return: name -> value.
    :raises ParamError: for a malformed item or an unknown key.
    """
    node = node or cls.__name__
    specs = {s.name: s for s in param_specs(cls)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition(':=') if ':=' in item else item.partition('=')
        key = key.strip()
        if not sep or not key:
            raise ParamError(node, f'expected key=value, got {item!r}')
        spec = specs.get(key)
        if spec is None:
            raise ParamError(node, f'unknown parameter {key!r}; known: {", ".join(specs)}')
        if spec.type is str:
            out[key] = text
            continue
        try:
            out[key] = yaml.safe_load(text) if text.strip() else text
        except yaml.YAMLError as exc:
            raise ParamError(node, f'{key}: cannot parse {text!r}: {exc}') from None
    return out


def node_key_regex(key: str) -> re.Pattern[str]:
    """The pattern a parameter-file node key stands for, by rclcpp's rules.

    rclcpp (``parameter_map_from``, used by ``resolve_parameter_overrides``; rclpy does the
    same) puts a ``/`` before a key that lacks one, turns every ``/*`` into ``(/\\w+)`` (so
    ``/**`` becomes ``(/\\w+)*``: any namespace depth, none included) and requires the
    node's fully qualified name to match the whole pattern. A bare ``policy`` therefore
    reaches ``/policy`` only, never ``/aod/policy``; ``/**/policy`` reaches it under any
    namespace.

    :param key: the key, e.g. ``policy``, ``/aod/policy``, ``/**``, ``/*/policy``.
    :return: the compiled pattern (ASCII ``\\w`` as ECMAScript's).
    """
    name = key if key.startswith('/') else '/' + key
    return re.compile(name.replace('/*', r'(/\w+)'), re.ASCII)


def fully_qualified_name(node: str, namespace: str) -> str:
    """``/ns/node`` from a node name and its namespace (``/`` for none).

    :param node: node name.
    :param namespace: namespace, with or without the leading ``/``.
    :return: the fully qualified name.
    """
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{node}'


def _node_sections(
    data: Mapping[Any, Any], path: Path, node: str, prefix: str = ''
) -> Iterator[tuple[str, Mapping[str, Any]]]:
    """Every ``(node key, ros__parameters)`` of a file, nested namespace keys joined by ``/``
    (as rcl's YAML parser reads ``aod: {policy: {ros__parameters: ...}}``), in file order."""
    for key, section in data.items():
        name = f'{prefix}/{key}' if prefix else str(key)
        if not isinstance(section, Mapping):
            raise ParamError(node, f'{path}: section {name!r} needs a ros__parameters mapping')
        if 'ros__parameters' in section:
            params = section['ros__parameters']
            if params is not None and not isinstance(params, Mapping):
                raise ParamError(node, f'{path}: {name}.ros__parameters must be a mapping')
            yield name, params or {}
            continue
        yield from _node_sections(section, path, node, name)


def _flatten(params: Mapping[Any, Any], prefix: str = '') -> Iterator[tuple[str, Any]]:
    """Parameter names as rcl reads them: nested mappings joined by ``.``."""
    for name, value in params.items():
        full = f'{prefix}.{name}' if prefix else str(name)
        if isinstance(value, Mapping):
            yield from _flatten(value, full)
        else:
            yield full, value


def load_params_file(path: str | Path, node: str, namespace: str = NAMESPACE) -> dict[str, Any]:
    """The parameters of one node from a ROS 2 parameter file, by rclcpp's matching rules.

    A section applies when its key, read as :func:`node_key_regex` says, matches the node's
    fully qualified name (``/aod/policy``) as a whole; sections apply in file order (later
    ones win). Nested parameter mappings become dotted names (``a: {b: 1}`` is ``a.b``), which
    the node then refuses as unknown.

    :param path: the YAML file.
    :param node: the node name.
    :param namespace: the node's namespace.
    :return: parameter name -> value (maybe empty).
    :raises ParamError: for a file that is not in the ``ros__parameters`` layout.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise ParamError(node, f'cannot read parameter file {path}: {exc}') from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ParamError(node, f'{path}: expected "<node name>: ros__parameters: {{...}}"')
    fqn = fully_qualified_name(node, namespace)
    out: dict[str, Any] = {}
    for key, params in _node_sections(data, path, node):
        try:
            pattern = node_key_regex(key)
        except re.error as exc:
            raise ParamError(
                node, f'{path}: node key {key!r} is not a valid pattern: {exc}'
            ) from None
        if pattern.fullmatch(fqn):
            out.update(_flatten(params))
    return out
