"""bilinear_aod: active object detection with a bilinear dueling DQN, with or without ROS 2.

The core library has no ROS in it. Subpackages:

- :mod:`bilinear_aod.scenes` -- BOP / T-LESS scenes, the 7 x 18 view grid, synthetic scenes;
- :mod:`bilinear_aod.detection` -- the ground-truth detector stub;
- :mod:`bilinear_aod.envs` -- Gymnasium envs (active object detection, Grid World), baselines;
- :mod:`bilinear_aod.nets`, :mod:`bilinear_aod.agents` -- Q-networks, DQN, replay;
- :mod:`bilinear_aod.episodes` -- rosbag2-compatible MCAP episode logs;
- :mod:`bilinear_aod.nodes`, :mod:`bilinear_aod.graph` -- node logic and the Cyclone DDS runner.
"""

__version__ = '0.1.0'
