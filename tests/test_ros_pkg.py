"""The rclpy package ``ros2_ws/src/bilinear_aod_ros``: its files agree with each other and with
the node dataclasses; the message converter round-trips every graph type; with rclpy, the
nodes import."""

from __future__ import annotations

import array
import ast
import configparser
from pathlib import Path
import sys
import types
from typing import Any
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from bilinear_aod.graph.samples import example_image, example_message
from bilinear_aod.interfaces import TOPICS
from bilinear_aod.interfaces.codec import graph_typenames, messages_equal, wire_fields
from bilinear_aod.nodes import NODES, build_params, node_key_regex, param_specs

PKG = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src' / 'bilinear_aod_ros'
LOGIC = {cls.NAME: cls for cls in NODES.values()}
EXECUTABLES = {
    'viewpoint_server': 'viewpoint_server',
    'policy': 'policy',
    'detector_stub': 'detector_stub',
    'episode_recorder': 'episode_recorder',
}


def _setup_call() -> ast.Call:
    tree = ast.parse((PKG / 'setup.py').read_text())
    return next(
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'setup'
    )


def _kw(call: ast.Call, name: str) -> ast.AST:
    return next(k.value for k in call.keywords if k.arg == name)


def test_package_xml_is_format_3_ament_python_with_the_runtime_dependencies() -> None:
    root = ET.parse(PKG / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == 'bilinear_aod_ros'
    assert root.findtext('export/build_type') == 'ament_python'
    deps = {e.text for e in root.findall('exec_depend')} | {e.text for e in root.findall('depend')}
    needed = {'rclpy', 'rcl_interfaces', 'sensor_msgs', 'std_msgs', 'launch', 'launch_ros'}
    needed |= {spec.typename.split('/')[0] for spec in TOPICS}
    assert needed <= deps
    tests = {e.text for e in root.findall('test_depend')}
    assert {'ament_copyright', 'ament_flake8', 'ament_pep257', 'python3-pytest'} <= tests
    for linter in ('copyright', 'flake8', 'pep257'):
        assert (PKG / 'test' / f'test_{linter}.py').is_file()
    version = ast.literal_eval(_kw(_setup_call(), 'version'))
    assert root.findtext('version') == version
    assert root.findtext('license') == ast.literal_eval(_kw(_setup_call(), 'license'))


def test_setup_installs_the_marker_launch_and_config_and_four_entry_points() -> None:
    tree = ast.parse((PKG / 'setup.py').read_text())
    assigns = {
        t.id: n.value
        for n in tree.body
        if isinstance(n, ast.Assign)
        for t in n.targets
        if isinstance(t, ast.Name)
    }
    assert ast.literal_eval(assigns['package_name']) == 'bilinear_aod_ros'
    assert (PKG / 'resource' / 'bilinear_aod_ros').is_file()
    text = (PKG / 'setup.py').read_text()
    for needed in ("'resource/' + package_name", "'package.xml'", "'launch/*.launch.py'"):
        assert needed in text
    assert "'config/*.yaml'" in text
    assert list(PKG.glob('launch/*.launch.py')) and list(PKG.glob('config/*.yaml'))
    scripts = ast.literal_eval(_kw(_setup_call(), 'entry_points'))['console_scripts']
    entries = dict(s.replace(' ', '').split('=') for s in scripts)
    assert set(entries) == set(EXECUTABLES.values())
    for target in entries.values():
        module, func = target.split(':')
        path = PKG / (module.replace('.', '/') + '.py')
        funcs = {
            n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)
        }
        assert func in funcs, target
    cfg = configparser.ConfigParser()
    cfg.read(PKG / 'setup.cfg')
    assert cfg['install']['install_scripts'] == '$base/lib/bilinear_aod_ros'
    assert cfg['develop']['script_dir'] == '$base/lib/bilinear_aod_ros'


def test_each_node_module_is_a_thin_shell_over_its_logic_class() -> None:
    for node, module in EXECUTABLES.items():
        source = (PKG / 'bilinear_aod_ros' / f'{module}.py').read_text()
        assert f'import {LOGIC[node].__name__}' in source
        assert len(source.splitlines()) < 40
    shell = (PKG / 'bilinear_aod_ros' / 'shell.py').read_text()
    for needed in (
        'rclpy.init(args=args',
        'except (KeyboardInterrupt, ExternalShutdownException)',
        'node.destroy_node()',
        'rclpy.try_shutdown()',
        'ParameterDescriptor(description=spec.description)',
        'build_node(logic_cls, params, ports)',
        'wiring.connect(',
    ):
        assert needed in shell
    assert 'inspect' not in shell  # the shell contract (nodes.base.build_node) says it all


def test_the_shell_hands_each_subscriptions_message_lost_event_to_the_logic() -> None:
    # source-level: rclpy is not here. rmw maps DDS SAMPLE_LOST to rclpy's message_lost event
    tree = ast.parse((PKG / 'bilinear_aod_ros' / 'shell.py').read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    (events,) = [c for c in calls if getattr(c.func, 'id', '') == 'SubscriptionEventCallbacks']
    lost = _kw(events, 'message_lost')
    assert isinstance(lost, ast.Lambda)
    (handed,) = [
        c
        for c in ast.walk(lost)
        if isinstance(c, ast.Call) and getattr(c.func, 'attr', '') == 'on_transport_loss'
    ]
    assert ast.literal_eval(handed.args[1]) == 'sample_lost'
    assert ast.unparse(handed.args[2]).endswith('.total_count_change')
    (create,) = [c for c in calls if getattr(c.func, 'attr', '') == 'create_subscription']
    assert any(k.arg == 'event_callbacks' for k in create.keywords)


def test_config_yaml_holds_valid_parameters_of_every_node() -> None:
    data = yaml.safe_load((PKG / 'config' / 'aod.yaml').read_text())
    # Keyed so that they reach the nodes under the default namespace and under any other.
    assert set(data) == {f'/**/{node}' for node in LOGIC}
    for key, section in data.items():
        node = key.removeprefix('/**/')
        for ns in ('/aod', '/robot1/aod', '/'):
            assert node_key_regex(key).fullmatch(f'{ns.rstrip("/")}/{node}')
        values = section['ros__parameters']
        fields = {s.name for s in param_specs(LOGIC[node].PARAMS)}
        assert set(values) <= fields, set(values) - fields
        defaults = {s.name: s.default for s in param_specs(LOGIC[node].PARAMS)}
        assert values == {k: defaults[k] for k in values}, node
        build_params(LOGIC[node].PARAMS, values, node)


def test_the_launch_file_starts_the_four_nodes_with_parameters_they_have() -> None:
    tree = ast.parse((PKG / 'launch' / 'aod.launch.py').read_text())
    consts = {
        t.id: ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign)
        for t in n.targets
        if isinstance(t, ast.Name) and t.id in ('ARGUMENTS', 'NODES', 'PACKAGE')
    }
    assert consts['PACKAGE'] == 'bilinear_aod_ros'
    assert dict(consts['NODES']) == EXECUTABLES
    for name, (nodes, default, description) in consts['ARGUMENTS'].items():
        assert description
        for node in nodes:
            spec = {s.name: s for s in param_specs(LOGIC[node].PARAMS)}[name]
            assert spec.type is str  # given as ParameterValue(..., value_type=str)
            if default:
                build_params(LOGIC[node].PARAMS, {name: default}, node)
    declared = {
        ast.literal_eval(n.args[0])
        for n in ast.walk(tree)
        if isinstance(n, ast.Call)
        and getattr(n.func, 'id', '') == 'DeclareLaunchArgument'
        and n.args
        and isinstance(n.args[0], ast.Constant)
    }
    assert {'namespace', 'params_file', 'record', 'enclaves'} <= declared
    assert 'def generate_launch_description' in (PKG / 'launch' / 'aod.launch.py').read_text()


def test_the_sros2_policy_lets_each_node_publish_and_subscribe_what_topics_say() -> None:
    import xml.etree.ElementTree as ET

    from bilinear_aod.interfaces import TOPICS

    root = ET.parse(PKG / 'config' / 'aod.policy.xml').getroot()
    enclaves = {e.get('path'): e for e in root.iter('enclave')}
    assert set(enclaves) == {f'/aod/{name}' for name in EXECUTABLES}
    for name in EXECUTABLES:
        (profile,) = enclaves[f'/aod/{name}'].iter('profile')
        assert (profile.get('ns'), profile.get('node')) == ('/aod', name)
        allowed = {
            mode: {t.text for g in profile.iter('topics') if g.get(mode) == 'ALLOW' for t in g}
            for mode in ('publish', 'subscribe')
        }
        graph = {t.name for t in TOPICS}
        assert allowed['publish'] & graph == {t.name for t in TOPICS if name in t.publishers}
        assert allowed['subscribe'] & graph == {t.name for t in TOPICS if name in t.subscribers}


# ---- the converter, against rosidl-like classes ------------------------------------------


def _fake_rosidl_modules(monkeypatch: pytest.MonkeyPatch) -> None:
    """Modules ``<pkg>.msg`` with classes that store values as rosidl's generated ones do."""
    from bilinear_aod_ros.convert import TYPECODES

    packages: dict[str, types.ModuleType] = {}
    for typename in graph_typenames():
        pkg, _, name = typename.split('/')

        def init(self: Any, _t: str = typename) -> None:
            for f in wire_fields(_t):
                if f.nested and not f.container:
                    value: Any = _class(f.element)()
                elif f.container == 'sequence' and f.element in TYPECODES:
                    value = array.array(TYPECODES[f.element])
                elif f.container:
                    value = []
                else:
                    value = '' if f.element == 'string' else False if f.element == 'bool' else 0
                object.__setattr__(self, f.name, value)

        def setattr_(self: Any, key: str, value: Any, _t: str = typename) -> None:
            f = next(f for f in wire_fields(_t) if f.name == key)
            if f.container == 'sequence' and f.element in TYPECODES:
                assert isinstance(value, array.array) and value.typecode == TYPECODES[f.element]
            elif not f.container and not f.nested and f.element != 'string':
                assert type(value) in (int, float, bool), (key, type(value))
            object.__setattr__(self, key, value)

        module = packages.setdefault(pkg, types.ModuleType(f'{pkg}.msg'))
        setattr(module, name, type(name, (), {'__init__': init, '__setattr__': setattr_}))
        monkeypatch.setitem(sys.modules, f'{pkg}.msg', module)

    def _class(typename: str) -> type:
        pkg, _, name = typename.split('/')
        return getattr(packages[pkg], name)


@pytest.fixture
def convert(monkeypatch: pytest.MonkeyPatch) -> Any:
    monkeypatch.syspath_prepend(str(PKG))
    _fake_rosidl_modules(monkeypatch)
    import bilinear_aod_ros.convert as module

    return module


@pytest.mark.parametrize('typename', sorted({s.typename for s in TOPICS}))
def test_messages_survive_the_trip_through_rclpy_classes(convert: Any, typename: str) -> None:
    for seed in range(3):
        msg = example_message(typename, seed=seed)
        ros = convert.to_ros(msg, typename)
        assert messages_equal(convert.from_ros(ros, typename), msg, typename)


def test_image_data_crosses_as_one_buffer(convert: Any) -> None:
    msg = example_image(640, 480, seed=4)
    ros = convert.to_ros(msg, 'sensor_msgs/msg/Image')
    assert isinstance(ros.data, array.array) and ros.data.typecode == 'B'
    back = convert.from_ros(ros, 'sensor_msgs/msg/Image')
    assert isinstance(back.data, np.ndarray)
    assert np.shares_memory(back.data, np.frombuffer(ros.data, np.uint8))  # a view, no copy
    np.testing.assert_array_equal(back.data, msg.data)


# ---- with rclpy --------------------------------------------------------------------------


@pytest.mark.ros
def test_the_nodes_import_under_rclpy(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip(
        'rclpy', reason='rclpy is missing (no ROS 2 Jazzy here): source /opt/ros/jazzy/setup.bash'
    )
    pytest.importorskip(
        'bilinear_aod_interfaces.msg', reason='build ros2_ws with colcon and source install/'
    )
    monkeypatch.syspath_prepend(str(PKG))
    import importlib

    for module in EXECUTABLES.values():
        assert callable(importlib.import_module(f'bilinear_aod_ros.{module}').main)
