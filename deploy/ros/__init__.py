"""ROS 2: the Fetch over a live graph (:mod:`deploy.ros.ros2_fetch`), the twin served on
one (:mod:`deploy.ros.twin_node`), and the message conversions both use
(:mod:`deploy.ros.messages`)."""
