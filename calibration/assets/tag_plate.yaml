# The head-camera calibration plate: 2 x 2 AprilTag 36h11 tags (ids 0-3), 45 mm black
# squares 10 mm apart. Print it at 100 % (calibration board --board THIS --out plate.png),
# glue it on a rigid flat plate and hold it on the cup by suction, printed side out.
format: sim-suction-board/1
units: m
family: tag36h11
tags:
- id: 0
  size: 0.045
  center: [0.028124999999999997, 0.028124999999999997]
- id: 1
  size: 0.045
  center: [0.083125, 0.028124999999999997]
- id: 2
  size: 0.045
  center: [0.028124999999999997, 0.083125]
- id: 3
  size: 0.045
  center: [0.083125, 0.083125]
