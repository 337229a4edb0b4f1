# ROS 2 interfaces of a Fetch with the suction end-effector, for deploy.ros.ros2_fetch.Ros2Fetch.
# Every key is optional in a user file: load_ros2_config(path) puts that file's keys over
# these defaults. Units: metres, radians, seconds.

node_name: sim_suction_fetch

# Frames: camera poses are looked up as world_frame -> camera_frame (an OpenCV optical frame);
# world_frame is the robot's base, which the workspace (deploy/assets/workspace.yaml) places
# in the table frame the pick loop works in.
world_frame: base_link
camera_frame: head_camera_rgb_optical_frame

# Topics (subscribed unless marked).
joint_states_topic: /joint_states
rgb_topic: /head_camera/rgb/image_raw
depth_topic: /head_camera/depth_registered/image_raw  # registered to the colour camera
camera_info_topic: /head_camera/rgb/camera_info
vacuum_command_topic: /vacuum/command  # published, std_msgs/Bool (true = suction on)
vacuum_state_topic: /vacuum/state  # std_msgs/Bool (true = seal sensed)

# control_msgs/action/FollowJointTrajectory servers.
arm_action: /arm_with_torso_controller/follow_joint_trajectory
head_action: /head_controller/follow_joint_trajectory
head_settle_s: 0.3  # s the head holds still after a move (--views) before a frame is used

# The controllers' joints, their limits and the start tolerance are the robot's, not its
# interfaces': they come from the robot description (deploy/assets/fetch_suction.yaml).

sync_tolerance_s: 0.05  # max stamp difference between a colour and a depth frame
goal_time_tolerance_s: 0.5  # FollowJointTrajectory goal_time_tolerance

# Timeouts (s).
observe_timeout_s: 5.0  # wait for a fresh colour + depth pair, camera info and joint state
server_timeout_s: 10.0  # wait for an action server / goal acceptance
result_margin_s: 5.0  # wait for a result this long beyond the trajectory's duration
tf_timeout_s: 1.0
vacuum_state_timeout_s: 2.0
# wall s a trajectory waits for the joint state to reach its first point (the arm settling
# after the goal before, its last joint states in flight) before it is refused as not starting here
start_wait_s: 2.0

# The head camera's depth noise model (sim.depth_model) the policies estimate surfaces with.
depth_model: carmine
