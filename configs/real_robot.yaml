# TrolleyQueueReal-v0 link defaults (units and meaning in trolley_env/real/config.py). Copy and edit, or
# pass a dict to gym.make(..., link={...}) to override single keys; unknown keys are errors.
mode: bridge                       # bridge (zenoh-bridge-ros2dds -c configs/zenoh_bridge_ros2dds.json5) | rmw_zenoh
endpoint: tcp/127.0.0.1:7447       # the robots' side listens; the env connects as a client (multicast scouting off)
domain_id: 0                       # ROS_DOMAIN_ID, the first key chunk under rmw_zenoh
ros_distro: jazzy                  # humble | iron (bridge only) | jazzy | kilted | lyrical | rolling (humble: no type hash)
namespace: ""                      # prefix of every topic (the bridge's -n), e.g. lab1
# leader, follower; diff_drive_controller listens on /<ns>/<controller>/cmd_vel: remap it to these (guide)
cmd_vel_topics: [robot0/cmd_vel, robot1/cmd_vel]
cmd_vel_type: geometry_msgs/msg/TwistStamped                # Jazzy+, Humble with use_stamped_vel: true; or Twist
cmd_vel_frame_id: ""               # header.frame_id of the TwistStamped (stamp is always zero)
pose_topics: [vrpn_mocap/robot0/pose, vrpn_mocap/robot1/pose]  # geometry_msgs/msg/PoseStamped, world frame, m
leader_faces_backward: true        # the leader's twist is in its own chassis frame: forward travel = -linear.x
stale_timeout_periods: 3.0         # no fresh pose from a robot for 3 control periods -> stop: stale_pose (rejected_pose if refused)
pose_wait_s: 2.0                   # reset waits this long for fresh poses of both robots (s)
connect_timeout_s: 5.0             # s to retry connecting; rmw_zenoh: to wait for the robots' cmd_vel subscriptions
collision_margin: 0.05             # m, footprint inflation of the hardware collision check (the planner plans with 0.15)
max_pose_tilt_deg: 20.0            # deg; a pose tilted further from the z axis is rejected (the mocap must stream Z-up)
publish_plan: false                # true: plan (nav_msgs/Path) + goal at each reset on /trolley_env/path, /trolley_env/goal
publish_queue: false               # true: the estimated trolleys (PoseArray) at reset and every step on /trolley_env/queue_estimated
require_certified: true            # move the robots only on certified commands (SafetyShield, the reference stack); false: any action
