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

from glob import glob

from setuptools import find_packages, setup

package_name = 'bilinear_aod_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
    ],
    # The node logic is the bilinear_aod Python package: pip install -e it into the same
    # Python (see ros2_ws/README.md); rosdep cannot install it.
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bilinear_aod developers',
    maintainer_email='bilinear-aod@example.com',
    description='rclpy nodes of the bilinear_aod active object detection graph.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'viewpoint_server = bilinear_aod_ros.viewpoint_server:main',
            'policy = bilinear_aod_ros.policy:main',
            'detector_stub = bilinear_aod_ros.detector_stub:main',
            'episode_recorder = bilinear_aod_ros.episode_recorder:main',
        ],
    },
)
