"""Motion: the suction Fetch's kinematics, its limits and the one trajectory check, and the
pick planner (IK, ruckig segments, collision checks against the cloud and the table)."""
