# The pick loop's world for a real robot (deploy.robot.workspace): the table frame, with its
# origin at the centre of the table top, z up, x away from the robot. These values are the
# twin's default layout (a Fetch 0.58 m behind the centre of a 0.8 m square table whose top
# is 0.72 m above the floor); measure yours (the calibration board gives the table's pose)
# and pass the file with --workspace. Units: metres, radians.
base_xyz: [-0.58, 0.0, -0.72]          # base_link in the table frame
base_quat_wxyz: [1.0, 0.0, 0.0, 0.0]
table_half: 0.40                       # half size of the square table top
height: 0.6                            # how far above the table top the loop looks
drop_xyz: [-0.25, -0.58, 0.25]         # where held objects are released (over a box)
# the arm's rest pose (torso + 7 arm joints): the cup beside the table at (-0.5, -0.45,
# 0.35), the arm out of the depth camera's view and out of its projector's light. The
# Carmine's projector sits 7.5 cm right of its camera, so an arm near the head throws a
# wide shadow across the table: the earlier pose [0.386, -0.633, -0.196, -2.242, 2.038,
# -2.099, -2.045, 2.251] (cup at (-0.45, -0.35, 0.35)) blanked 7 % of the workspace square
# in the first head view (the table's near right corner, where level-1 objects were never
# seen) and 45 % of the view turned right; this one none in the first and the left view,
# 11 % in the right (tests/deploy/test_twin_sensing.py). Clear of the robot's head and torso
# (deploy/assets/fetch_suction.yaml body_links); the twin computes the same pose by IK from
# its home point, seeded with this
home: [0.386, -0.837, -0.182, -2.13, 1.785, -1.904, -2.061, 2.355]
# a bin the objects lie in: [centre x, centre y, inner x, inner y, wall height, wall
# thickness] in the table frame; [] for objects on the table. Its walls are never targets
# and nudges push inside it. The twin's bins: [0, 0, 0.40, 0.40, 0.12, 0.01]
bin: []
