"""The robot link (DESIGN.md 4-6): Zenoh with ROS 2 CDR payloads, the real backend, the emulator.

* :mod:`trolley_env.real.config`: :class:`LinkConfig` (``configs/real_robot.yaml``);
* :mod:`trolley_env.real.wire`: key expressions, CDR encode/decode, rmw_zenoh attachments, sessions;
* :mod:`trolley_env.real.graph`: rmw_zenoh's ROS graph (liveliness tokens, QoS, who subscribes to cmd_vel);
* :mod:`trolley_env.real.backend`: :class:`RealBackend`, behind ``TrolleyQueueReal-v0``;
* :mod:`trolley_env.real.live`: the plan and goal published live at reset (``link.publish_plan``), the
  estimated queue at every step (``link.publish_queue``);
* :mod:`trolley_env.real.bag`: rosbag2 MCAP bags of a run, the project's message types;
* :mod:`trolley_env.real.emulator`: ``python -m trolley_env.real.emulator``, the robots' side on one machine;
* :mod:`trolley_env.real.check`: ``python -m trolley_env.real.check``, the preflight check
  (:mod:`trolley_env.real.preflight` measures it).
"""

from trolley_env.real.config import LinkConfig, load_link_config

__all__ = ["LinkConfig", "load_link_config"]
