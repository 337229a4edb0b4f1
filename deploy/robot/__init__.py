"""The robot boundary: the one description of the suction Fetch
(:mod:`deploy.robot.description`) and the protocol every robot, twin or real, implements
(:mod:`deploy.types`)."""
