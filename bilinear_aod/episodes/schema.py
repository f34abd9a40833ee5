"""Compare a bag's schemas with our definitions, and decode types we do not define.

A bag records each type's full ``ros2msg`` text. For a type of ``bilinear_aod_interfaces``, the
bag's text must describe the same fields (names, types, order) and constants as our ``.msg``
files, or its CDR would be read wrongly: a difference is an error. Comments and whitespace may
differ. A standard type (``sensor_msgs``...) that differs from the Jazzy definition we carry
(a bag from another distro) and a type we do not know at all are decoded with a typestore built
from the bag's own text, which is what the recorder saw.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype, TypesysError
from rosbags.typesys.store import Typestore

from bilinear_aod.interfaces import INTERFACES_PACKAGE, msgdef, typestore

__all__ = [
    'foreign_typestore',
    'is_ours',
    'normalize_typename',
    'parse_schema',
    'schema_differences',
]

_Defs = dict[str, Any]


def normalize_typename(typename: str) -> str:
    """``pkg/msg/Name`` for the old ``pkg/Name`` form some bags record.

    :param typename: a type name as a bag's schema names it.
    :return: the full form.
    """
    parts = typename.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else typename


def is_ours(typename: str) -> bool:
    """Whether a type is one of ``bilinear_aod_interfaces``' (whose ``.msg`` files we own).

    :param typename: full type name.
    :return: ``True`` for ``bilinear_aod_interfaces/...``.
    """
    return typename.startswith(INTERFACES_PACKAGE + '/')


def parse_schema(typename: str, text: str, encoding: str = 'ros2msg') -> _Defs:
    """Parse a bag schema into rosbags field definitions.

    :param typename: the schema's type name.
    :param text: the schema text (with its ``MSG:`` sections).
    :param encoding: ``ros2msg`` or ``ros2idl``.
    :return: full type name -> (constants, fields), for the type and every nested type.
    :raises ValueError: where the text does not parse.
    """
    try:
        if encoding == 'ros2idl':
            return dict(get_types_from_idl(text))
        return dict(get_types_from_msg(text, typename))
    except (TypesysError, Exception) as exc:
        raise ValueError(f'schema of {typename} does not parse as {encoding}: {exc}') from exc


def _type_text(node: Any) -> str:
    kind, detail = node
    if kind == Nodetype.BASE:
        name, bound = detail
        return f'{name}<={bound}' if bound else name
    if kind == Nodetype.NAME:
        return str(detail)
    sub, size = detail
    if kind == Nodetype.ARRAY:
        return f'{_type_text(sub)}[{size}]'
    return f'{_type_text(sub)}[<={size}]' if size else f'{_type_text(sub)}[]'


def _short(typename: str) -> str:
    return typename.rsplit('/', 1)[-1]


def schema_differences(typename: str, text: str, encoding: str = 'ros2msg') -> list[str]:
    """How the bag's definition of a type differs from ours.

    :param typename: the type, e.g. ``bilinear_aod_interfaces/msg/NextView``.
    :param text: the bag's schema text.
    :param encoding: its schema encoding.
    :return: one line per difference, naming type and field (``NextView.step: uint32 in our
        .msg, int32 in the bag``); empty where they agree or where we do not know the type.
    """
    return list(_differences(normalize_typename(typename), text, encoding))


@cache
def _differences(typename: str, text: str, encoding: str) -> tuple[str, ...]:
    ours = typestore().fielddefs
    if typename not in ours:
        return ()
    if text == msgdef(typename):
        return ()
    try:
        theirs = parse_schema(typename, text, encoding)
    except ValueError as exc:
        return (str(exc),)
    out: list[str] = []
    seen: set[str] = set()
    here = 'our .msg' if is_ours(typename) else 'the Jazzy definition'

    def compare(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        if name not in theirs:
            out.append(f'{_short(name)}: not defined in the bag schema')
            return
        if name not in ours:
            out.append(f'{_short(name)}: defined in the bag but unknown here')
            return
        our_consts, our_fields = ours[name]
        bag_consts, bag_fields = theirs[name]
        our_map = {f: t for f, t in our_fields}
        bag_map = {f: t for f, t in bag_fields}
        for field_name, node in our_fields:
            if field_name not in bag_map:
                out.append(
                    f'{_short(name)}.{field_name}: field missing in the bag '
                    f'({here} has {_type_text(node)} {field_name})'
                )
            elif bag_map[field_name] != node:
                out.append(
                    f'{_short(name)}.{field_name}: {_type_text(node)} in {here}, '
                    f'{_type_text(bag_map[field_name])} in the bag'
                )
        for field_name, node in bag_fields:
            if field_name not in our_map:
                out.append(
                    f'{_short(name)}.{field_name}: field only in the bag '
                    f'({_type_text(node)} {field_name}); renamed or added'
                )
        common_ours = [f for f, _ in our_fields if f in bag_map]
        common_bag = [f for f, _ in bag_fields if f in our_map]
        if common_ours != common_bag:
            out.append(f'{_short(name)}: fields in a different order in the bag')
        our_c = {c[0]: c[1:] for c in our_consts}
        bag_c = {c[0]: c[1:] for c in bag_consts}
        for const in sorted(set(our_c) | set(bag_c)):
            if our_c.get(const) != bag_c.get(const):
                a = '{}={!r}'.format(*our_c[const]) if const in our_c else 'absent'
                b = '{}={!r}'.format(*bag_c[const]) if const in bag_c else 'absent'
                out.append(f'{_short(name)}.{const}: constant {a} in {here}, {b} in the bag')
        for _, node in our_fields:
            for sub in _names(node):
                compare(sub)

    compare(typename)
    return tuple(out)


def _names(node: Any) -> list[str]:
    kind, detail = node
    if kind == Nodetype.NAME:
        return [str(detail)]
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _names(detail[0])
    return []


@cache
def foreign_typestore(typename: str, encoding: str, text: str) -> Typestore:
    """A typestore that decodes a type exactly as the bag's own schema text defines it.

    :param typename: the schema's type name.
    :param encoding: ``ros2msg`` or ``ros2idl``.
    :param text: the schema text, with the definitions of every nested type.
    :return: a typestore holding those definitions (and the standard Jazzy types for any
        nested type the text leaves out).
    :raises ValueError: where the schema does not parse or cannot be registered.
    """
    types = parse_schema(normalize_typename(typename), text, encoding)
    complete = all(
        n in types for _, fields in types.values() for _, t in fields for n in _names(t)
    )
    if complete:
        try:
            store = get_typestore(Stores.EMPTY)
            store.register(types)
            return store
        except (TypesysError, KeyError, SyntaxError, NameError):
            pass
    store = get_typestore(Stores.ROS2_JAZZY)
    missing = sorted(
        {
            n
            for _, fields in types.values()
            for _, t in fields
            for n in _names(t)
            if n not in types and n not in store.fielddefs
        }
    )
    if missing:
        raise ValueError(f'schema of {typename} uses undefined types {", ".join(missing)}')
    try:
        store.register({k: v for k, v in types.items() if k not in store.fielddefs})
    except (TypesysError, KeyError, SyntaxError, NameError) as exc:
        raise ValueError(f'schema of {typename} cannot be used for decoding: {exc}') from exc
    return store
