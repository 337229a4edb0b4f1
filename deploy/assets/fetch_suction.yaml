# The Fetch with the paper's suction end effector, described once: read by
# deploy.robot.description.load_description() and used by the kinematics, the limits and
# the trajectory check, the planner, the twin and the ROS 2 adapter.
# Units: metres, radians, seconds. Position and velocity limits are the Fetch URDF's
# (tests/deploy/test_robot_description.py checks them against it); acceleration and jerk
# are not in the URDF: conservative values for a Fetch arm.
name: fetch_suction
frames:
  base: base_link                          # the robot's root; a real Fetch's world frame
  camera: head_camera_rgb_optical_frame    # OpenCV optical frame of the head camera
  camera_mount: head_tilt_link            # the moving link the camera is fixed to (calibrated)
  tool: gripper_link                       # the suction tool (replaces the gripper)
  cup: suction_cup_link                    # the bellows
  tip: suction_tip_link                    # the cup lip; +x is the approach direction
# the planned joints, in trajectory order (the arm_with_torso controller's)
arm_joints: [torso_lift_joint, shoulder_pan_joint, shoulder_lift_joint, upperarm_roll_joint,
             elbow_flex_joint, forearm_roll_joint, wrist_flex_joint, wrist_roll_joint]
head_joints: [head_pan_joint, head_tilt_joint]
joints:  # lower/upper null: continuous
  torso_lift_joint:    {lower: 0.0,     upper: 0.38615, velocity: 0.1,   acceleration: 0.3, jerk: 2.0}
  shoulder_pan_joint:  {lower: -1.6056, upper: 1.6056,  velocity: 1.256, acceleration: 1.5, jerk: 8.0}
  shoulder_lift_joint: {lower: -1.221,  upper: 1.518,   velocity: 1.454, acceleration: 1.5, jerk: 8.0}
  upperarm_roll_joint: {lower: null,    upper: null,    velocity: 1.571, acceleration: 2.0, jerk: 10.0}
  elbow_flex_joint:    {lower: -2.251,  upper: 2.251,   velocity: 1.521, acceleration: 2.0, jerk: 10.0}
  forearm_roll_joint:  {lower: null,    upper: null,    velocity: 1.571, acceleration: 2.5, jerk: 12.0}
  wrist_flex_joint:    {lower: -2.16,   upper: 2.16,    velocity: 2.268, acceleration: 2.5, jerk: 12.0}
  wrist_roll_joint:    {lower: null,    upper: null,    velocity: 2.268, acceleration: 2.5, jerk: 12.0}
  head_pan_joint:      {lower: -1.57,   upper: 1.57,    velocity: 1.57,  acceleration: 3.0, jerk: 15.0}
  head_tilt_joint:     {lower: -0.76,   upper: 1.45,    velocity: 1.57,  acceleration: 3.0, jerk: 15.0}
torso_floor: 0.20        # m: the torso stays this high, the shoulder 20 cm above the table top
velocity_scale: 0.6      # fraction of the velocity limits the planner uses
continuous_slack: 0.25   # rad a continuous joint may go beyond +-pi (tracking overshoot)
start_tolerance: 0.05    # rad/m a trajectory's first point may be from the current state
tuck: [0.38, 1.32, 1.40, -0.20, 1.72, 0.0, 1.66, 0.0]  # arm folded beside the body
# coarse arm model for collision checks against the cloud: per link, sphere centres along
# the link's x axis (links' origins sit on the joint axes) and one radius
collision_spheres:
  shoulder_lift_link: {offsets: [0.05, 0.12, 0.19], radius: 0.065}
  upperarm_roll_link: {offsets: [0.0, 0.07, 0.13], radius: 0.06}
  elbow_flex_link:    {offsets: [0.05, 0.12, 0.19], radius: 0.06}
  forearm_roll_link:  {offsets: [0.0, 0.06, 0.12], radius: 0.055}
  wrist_flex_link:    {offsets: [0.03, 0.09], radius: 0.05}
  wrist_roll_link:    {offsets: [0.0], radius: 0.045}
  gripper_link:       {offsets: [0.02, 0.05, 0.08, 0.11], radius: 0.022}
# the body the arm's spheres must clear (self-collision beyond the arm's own links): the
# URDF collision meshes of these links, sampled every ~1 cm on their surfaces; links not in
# the planned chain (the head) ride on the chain link named as parent, at the joint positions given
# (the head at pan 0 over the tilts the loop looks at the table with). The planner does not
# plan the head: a loop that pans it must give the planner the head's state first
body_links:
  base_link: {}
  torso_lift_link: {}
  head_pan_link: {parent: torso_lift_link, joints: {head_pan_joint: [0.0]}}
  head_tilt_link: {parent: torso_lift_link, joints: {head_pan_joint: [0.0], head_tilt_joint: [0.6, 0.8, 1.0, 1.2]}}
