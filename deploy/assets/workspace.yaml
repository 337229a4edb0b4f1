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
# the arm's rest pose (torso + 7 arm joints): the cup beside the table, out of the camera's
# view but for the table's near right corner (it hides 5.7 % of the workspace's pixels in
# the twin's camera; the earlier pose 4.9 %: the forearm's shadow in the depth camera's
# projector light, 7 % of the workspace square; docs/deploy.md), clear of the robot's head and torso by 7 cm
# (deploy/assets/fetch_suction.yaml body_links); the twin computes the
# same pose by IK from its home point, seeded with this. The earlier rest pose
# [0.3629, -0.4444, -1.221, 1.9844, -1.5632, -2.823, 1.4413, 1.0884] held the upper arm
# 1-3 mm from the head's collision mesh
home: [0.386, -0.633, -0.196, -2.242, 2.038, -2.099, -2.045, 2.251]
# where the arm goes to look again when no view from the rest pose shows anything
# plannable (--views fallback): the cup 10 cm further right, at (-0.5, -0.45, 0.35), the arm
# out of the projector's light in the first and the left head view; [] for never
aside: [0.386, -0.837, -0.182, -2.13, 1.785, -1.904, -2.061, 2.355]
# a bin the objects lie in: [centre x, centre y, inner x, inner y, wall height, wall
# thickness] in the table frame; [] for objects on the table. Its walls are never targets
# and nudges push inside it. The twin's bins: [0, 0, 0.40, 0.40, 0.12, 0.01]
bin: []
# m above the table top or the bin's floor (as thick as its walls) that is still that
# surface, whatever the segmenter says: the depth noise plus the calibration's error there
# (the twin's calibrated Carmine: within 0.7 mm; a dish's inside bottom lies 6 mm up)
support_band: 0.004
