# ROS 2 interfaces of a Fetch with the suction end-effector, for deploy.ros2_fetch.Ros2Fetch.
# Every key is optional in a user file: load_ros2_config(path) puts that file's keys over
# these defaults. Units: metres, radians, seconds.

node_name: sim_suction_fetch

# Frames: camera poses are looked up as world_frame -> camera_frame (an OpenCV optical frame).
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

# Joints of the arm controller, in the order of planned trajectories (torso + arm).
arm_joints:
  - torso_lift_joint
  - shoulder_pan_joint
  - shoulder_lift_joint
  - upperarm_roll_joint
  - elbow_flex_joint
  - forearm_roll_joint
  - wrist_flex_joint
  - wrist_roll_joint
head_joints:
  - head_pan_joint
  - head_tilt_joint

# Limits from the Fetch URDF; lower/upper null for continuous joints. A trajectory beyond
# them is refused before it is sent.
joint_limits:
  torso_lift_joint: {lower: 0.0, upper: 0.38615, velocity: 0.1}
  shoulder_pan_joint: {lower: -1.6056, upper: 1.6056, velocity: 1.256}
  shoulder_lift_joint: {lower: -1.221, upper: 1.518, velocity: 1.454}
  upperarm_roll_joint: {lower: null, upper: null, velocity: 1.571}
  elbow_flex_joint: {lower: -2.251, upper: 2.251, velocity: 1.521}
  forearm_roll_joint: {lower: null, upper: null, velocity: 1.571}
  wrist_flex_joint: {lower: -2.16, upper: 2.16, velocity: 2.268}
  wrist_roll_joint: {lower: null, upper: null, velocity: 2.268}
  head_pan_joint: {lower: -1.57, upper: 1.57, velocity: 1.57}
  head_tilt_joint: {lower: -0.76, upper: 1.45, velocity: 1.57}

start_tolerance: 0.05  # max |first trajectory point - current position| (rad or m)
sync_tolerance_s: 0.05  # max stamp difference between a colour and a depth frame
goal_time_tolerance_s: 0.5  # FollowJointTrajectory goal_time_tolerance

# Timeouts (s).
observe_timeout_s: 5.0  # wait for a fresh colour + depth pair, camera info and joint state
server_timeout_s: 10.0  # wait for an action server / goal acceptance
result_margin_s: 5.0  # wait for a result this long beyond the trajectory's duration
tf_timeout_s: 1.0
vacuum_state_timeout_s: 2.0
