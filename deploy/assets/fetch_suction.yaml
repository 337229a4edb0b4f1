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
# the arm's collision model, checked against the cloud, the table, the bin and the body:
# per link, spheres [x, y, z, radius] in the link's frame (m). Fitted to the URDF
# collision meshes: every surface point within 8 mm of a sphere, no sphere more than 1.5 cm
# past the surface nearest its centre (benchmarks/bench_arm_cover.py measures it). The
# suction tool is a cylinder (r 2 cm), not a mesh: four spheres on its axis, 2 mm over it
sphere_tol: 0.008  # m the meshes may lie outside the spheres: the planner's narrow phase flags within it
collision_spheres:  # fitted by scripts/fit_arm_spheres.py --tol 0.008 --overshoot 0.015 --min-radius 0.025
  shoulder_lift_link: [[0.1175, 0.0055, -0.0022, 0.0672], [0.0425, 0.0205, 0.0028, 0.0640], [-0.0175, 0.0305, 0.0078, 0.0550], [-0.0075, 0.0305, -0.0222, 0.0514], [0.1225, -0.0045, 0.0028, 0.0616], [-0.0125, 0.0305, 0.0178, 0.0529]]
  upperarm_roll_link: [[0.0045, -0.0030, 0.0005, 0.0665], [0.1295, -0.0280, 0.0005, 0.0576], [0.0695, -0.0180, 0.0005, 0.0645], [-0.0005, 0.0020, 0.0005, 0.0625]]
  elbow_flex_link: [[0.1105, 0.0055, 0.0005, 0.0665], [0.0105, 0.0255, 0.0005, 0.0574], [0.0305, 0.0255, 0.0005, 0.0600], [-0.0145, 0.0305, 0.0005, 0.0524], [0.1155, 0.0005, 0.0005, 0.0655]]
  forearm_roll_link: [[0.0205, -0.0145, 0.0005, 0.0639], [0.0955, -0.0495, 0.0005, 0.0525], [0.1355, -0.0595, 0.0005, 0.0414], [0.0055, 0.0055, 0.0005, 0.0527], [0.1005, -0.0545, -0.0195, 0.0475], [0.1005, -0.0545, 0.0205, 0.0464], [-0.0195, 0.0105, -0.0395, 0.0262], [-0.0195, 0.0055, 0.0255, 0.0275], [0.1105, -0.0595, -0.0245, 0.0425], [0.0205, -0.0195, 0.0005, 0.0628], [0.1105, -0.0645, 0.0255, 0.0377]]
  wrist_flex_link: [[0.0605, -0.0015, 0.0005, 0.0665], [0.0005, 0.0085, 0.0005, 0.0664], [0.0005, -0.0015, 0.0005, 0.0664], [0.0605, 0.0085, 0.0005, 0.0665], [-0.0095, 0.0335, -0.0145, 0.0486], [0.0655, -0.0115, -0.0095, 0.0570]]
  wrist_roll_link: [[-0.0005, 0.0206, -0.0095, 0.0350], [-0.0055, -0.0144, -0.0295, 0.0325], [-0.0055, 0.0106, 0.0305, 0.0327], [-0.0055, -0.0294, 0.0105, 0.0326], [-0.0105, 0.0206, 0.0005, 0.0275], [-0.0105, -0.0044, -0.0395, 0.0273]]
  gripper_link: [[0.0200, 0.0000, 0.0000, 0.0220], [0.0500, 0.0000, 0.0000, 0.0220], [0.0800, 0.0000, 0.0000, 0.0220], [0.1100, 0.0000, 0.0000, 0.0220]]
self_collision_ignore:  # links two apart whose meshes stayed 0.01 m apart or more over 20000 random joint positions (scripts/fit_arm_spheres.py)
  - [shoulder_lift_link, elbow_flex_link]  # closest 58 mm
  - [upperarm_roll_link, forearm_roll_link]  # closest 44 mm
  - [elbow_flex_link, wrist_flex_link]  # closest 53 mm
  - [forearm_roll_link, wrist_roll_link]  # closest 16 mm
# the closest pairs: shoulder_lift_link - gripper_link -19 mm, forearm_roll_link - wrist_roll_link 16 mm, shoulder_lift_link - wrist_roll_link 34 mm, upperarm_roll_link - forearm_roll_link 44 mm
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
