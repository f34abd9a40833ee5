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

"""The viewpoint server node: ``ros2 run bilinear_aod_ros viewpoint_server``."""

from bilinear_aod.nodes import ViewpointServer
from bilinear_aod_ros import shell


def main(args=None):
    """Run the viewpoint server (logic: ``bilinear_aod.nodes.ViewpointServer``)."""
    shell.main(ViewpointServer, args)


if __name__ == '__main__':
    main()
