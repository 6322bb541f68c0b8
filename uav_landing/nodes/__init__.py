"""ROS 2 nodes: thin shells that turn messages into arrays, call the ROS-free core and back."""
