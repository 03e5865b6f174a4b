# The paper's hardest hardware path (section 4.2.3): a U-shaped turn of about 150 deg, tight for a
# system over 2 m long, around a divider. The lanes' centres are 2.7 m apart, less than the
# 1.87 R a single 150 deg arc needs at the 30 deg steering of R = 1.71 m (5 trolleys): forward-only,
# the turn is feasible only at about 35 deg steering or more (the planner uses 40 deg, R = 1.18 m).
name: u_turn
trolleys: 5
start: [0.0, 0.0, 0.0]          # system pose x, y (m), yaw (deg)
goal: [-0.5, 2.7, 150.0]
goal_radius: 0.3                # m
map:
  bounds: [-4.0, -2.0, 4.5, 4.7]
  obstacles:
    - {type: box, center: [-1.75, 1.35], size: [4.5, 0.3], yaw: 0.0}   # the divider between the lanes
