# 1.5 cm radius multi-bellows cup on the modular end-effector (paper: 20 N force limit)
name: bellows_15mm
radius: 0.015            # m, cup lip radius
rings: 15                # concentric rings of the Sim-Suction seal model
vertices: 64             # vertices per ring
deformation_threshold: 0.10   # max relative change of a ring edge
standoff: 0.015          # m, ring plane distance off the surface where rays start
height: 0.02             # m, bellows length from lip to the rigid tool
force_limit: 20.0        # N, seal breaks beyond this pull
torque_limit: 0.6        # N m, seal breaks beyond this moment
bend_angle: 0.1309       # rad (pi/24), bellows swing limit
stiffness: 10000.0       # N/m, D6 drive stiffness on the linear axes
damping: 1000.0          # N s/m
tool_length: 0.12        # m, rigid tool behind the cup checked for collision
tool_radius: 0.02        # m
dexnet_cone_height: 0.02 # m, apex height of the DexNet pyramid
