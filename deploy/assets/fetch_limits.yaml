# Motion limits of the suction Fetch (torso + arm), enforced in the robot layer.
# Position and velocity limits come from the URDF; continuous joints get +-pi.
# Acceleration and jerk are not in the URDF: conservative values for a Fetch arm.
velocity_scale: 0.6        # fraction of the URDF velocity limits used for planning
position:                  # tighter position limits than the URDF's, [lower, upper]
  torso_lift_joint: [0.20, 0.38615]   # keeps the shoulder 20 cm above the table top
acceleration:              # rad/s^2 (m/s^2 for the torso)
  torso_lift_joint: 0.3
  shoulder_pan_joint: 1.5
  shoulder_lift_joint: 1.5
  upperarm_roll_joint: 2.0
  elbow_flex_joint: 2.0
  forearm_roll_joint: 2.5
  wrist_flex_joint: 2.5
  wrist_roll_joint: 2.5
jerk:                      # rad/s^3 (m/s^3 for the torso)
  torso_lift_joint: 2.0
  shoulder_pan_joint: 8.0
  shoulder_lift_joint: 8.0
  upperarm_roll_joint: 10.0
  elbow_flex_joint: 10.0
  forearm_roll_joint: 12.0
  wrist_flex_joint: 12.0
  wrist_roll_joint: 12.0
