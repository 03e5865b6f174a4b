# The paper's right-angle curve (section 4.1.1 and 4.2.2): a left turn through an L-shaped corridor.
name: right_angle
trolleys: 5
start: [0.0, 0.0, 0.0]          # system pose x, y (m), yaw (deg)
goal: [5.5, 6.0, 90.0]
goal_radius: 0.3                # m
map:
  bounds: [-3.0, -2.5, 8.5, 9.5]
  obstacles:
    - {type: box, center: [0.25, 6.0], size: [6.5, 7.0], yaw: 0.0}   # the inner corner block
