# The paper's first hardware path (section 4.2.1): a straight run in a corridor.
name: straight
trolleys: 5
start: [0.0, 0.0, 0.0]          # system pose x, y (m), yaw (deg)
goal: [8.0, 0.0, 0.0]
goal_radius: 0.3                # m
map:
  bounds: [-3.0, -2.5, 11.0, 2.5]   # xmin, ymin, xmax, ymax (m); the border is a wall
  obstacles: []
