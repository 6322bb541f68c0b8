"""Hardware conventions, ROS-free: what the drone's drivers expect and how to speak to them."""
