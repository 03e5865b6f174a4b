# TrolleyQueueReal-v0 link defaults (units and meaning in trolley_env/real/config.py). Copy and edit, or
# pass a dict to gym.make(..., link={...}) to override single keys; unknown keys are errors.
mode: bridge                       # bridge (zenoh-bridge-ros2dds) | rmw_zenoh (nodes on rmw_zenoh + rmw_zenohd)
endpoint: tcp/127.0.0.1:7447       # the robots' side listens; the env connects as a client (multicast scouting off)
domain_id: 0                       # ROS_DOMAIN_ID, the first key chunk under rmw_zenoh
ros_distro: jazzy                  # humble | iron | jazzy | kilted (humble: TypeHashNotSupported in keys)
namespace: ""                      # prefix of every topic (the bridge's -n), e.g. lab1
cmd_vel_topics: [robot0/cmd_vel, robot1/cmd_vel]            # leader, follower
cmd_vel_type: geometry_msgs/msg/TwistStamped                # or geometry_msgs/msg/Twist
cmd_vel_frame_id: ""               # header.frame_id of the TwistStamped (stamp is always zero)
pose_topics: [vrpn_mocap/robot0/pose, vrpn_mocap/robot1/pose]  # geometry_msgs/msg/PoseStamped, world frame, m
leader_faces_backward: true        # the leader's twist is in its own chassis frame: forward travel = -linear.x
stale_timeout_periods: 3.0         # no fresh pose from a robot for 3 control periods -> stop, stale_pose
pose_wait_s: 2.0                   # reset waits this long for fresh poses of both robots (s)
connect_timeout_s: 5.0             # how long to retry connecting to the endpoint (s)
collision_margin: 0.05             # m, footprint inflation of the hardware collision check (the planner plans with 0.15)
