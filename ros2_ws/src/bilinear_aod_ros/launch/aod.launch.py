# Copyright 2026 bilinear_aod developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Launch the bilinear_aod graph: viewpoint server, detector stub, policy, episode recorder.

ros2 launch bilinear_aod_ros aod.launch.py [data:=DIR] [checkpoint:=RUN] [split:=unseen]
    [behaviour:=checkpoint|oracle|random] [output:=BAG] [namespace:=aod] [params_file:=YAML]
    [enclaves:=/aod]

Every parameter is in ``config/aod.yaml`` (or the file given as params_file); the launch
arguments override the few that are usually changed (empty: the file's / the node's default).
``enclaves:=/aod`` runs each node in its SROS2 enclave ``/aod/<node name>`` (``--ros-args
--enclave``); security itself is switched on by ``ROS_SECURITY_KEYSTORE``,
``ROS_SECURITY_ENABLE=true`` and ``ROS_SECURITY_STRATEGY=Enforce`` (docs/security.md).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'bilinear_aod_ros'

# launch argument -> (nodes it is given to, default, description)
ARGUMENTS = {
    'data': (
        ('viewpoint_server', 'detector_stub', 'policy'),
        '',
        'dataset root (BOP / T-LESS layout); empty: bilinear_aod default data folder',
    ),
    'checkpoint': (
        ('policy',),
        '',
        'run folder of a trained policy; empty: the shipped bilinear MAP checkpoint',
    ),
    'split': (('policy',), 'unseen', 'scenes to run episodes on: seen, unseen or all'),
    'behaviour': (('policy',), 'checkpoint', 'checkpoint, oracle or random'),
    'output': (('episode_recorder',), '', 'bag folder; empty: bags/episodes-<time>'),
}

NODES = (
    ('episode_recorder', 'episode_recorder'),
    ('viewpoint_server', 'viewpoint_server'),
    ('detector_stub', 'detector_stub'),
    ('policy', 'policy'),
)


def _overrides(node_name):
    """Return the launch-argument parameters of one node (typed as str: '000001' stays)."""
    return {
        name: ParameterValue(LaunchConfiguration(name), value_type=str)
        for name, (nodes, _, _) in ARGUMENTS.items()
        if node_name in nodes
    }


def generate_launch_description():
    """Return the launch description of the graph."""
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=description)
        for name, (_, default, description) in ARGUMENTS.items()
    ]
    declared += [
        DeclareLaunchArgument(
            'namespace', default_value='aod', description='namespace of the graph topics'
        ),
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'aod.yaml']),
            description='ROS 2 parameter file of the four nodes',
        ),
        DeclareLaunchArgument(
            'record', default_value='true', description='start the episode recorder'
        ),
        DeclareLaunchArgument(
            'enclaves',
            default_value='',
            description='SROS2 enclave root: each node runs in <enclaves>/<node name> '
            '(made by ros2 security create_enclave); empty: no --enclave',
        ),
    ]
    return LaunchDescription(declared + [OpaqueFunction(function=_nodes)])


def _nodes(context):
    """Return the four nodes, each in its enclave when an enclave root is given."""
    root = LaunchConfiguration('enclaves').perform(context).rstrip('/')
    return [
        Node(
            package=PACKAGE,
            executable=executable,
            name=name,
            namespace=LaunchConfiguration('namespace'),
            parameters=[LaunchConfiguration('params_file'), _overrides(name)],
            ros_arguments=['--enclave', f'{root}/{name}'] if root else [],
            output='screen',
            condition=IfCondition(LaunchConfiguration('record'))
            if name == 'episode_recorder'
            else None,
        )
        for name, executable in NODES
    ]
