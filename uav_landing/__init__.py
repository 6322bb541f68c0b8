"""uav_landing: land an AR.Drone 2.0 on the inclined platform of a moving Pioneer.

The maths (models, collision geometry, parameters) lives in ROS-free modules that tests
import directly; the ROS 2 nodes are thin wrappers over them.
"""

__version__ = "0.1.0"
