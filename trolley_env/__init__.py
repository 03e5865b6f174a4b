"""trolley-env: two differential-drive robots carrying a queue of nested luggage trolleys.

``import trolley_env`` registers ``TrolleyQueue-v0`` (the PyBullet simulation) and
``TrolleyQueueReal-v0`` (the same env on the real robots over Zenoh, :mod:`trolley_env.real`) with Gymnasium.
"""

from gymnasium.envs.registration import WrapperSpec, register, registry

__version__ = "0.1.0"

#: outermost on both envs: a wrapper's end (gymnasium's TimeLimit of max_episode_steps) stops the robots and
#: latches the env too, as its own ends do (trolley_env.wrappers.EpisodeEnd)
_END = (WrapperSpec("EpisodeEnd", "trolley_env.wrappers:EpisodeEnd", {}),)

if "TrolleyQueue-v0" not in registry:
    register(id="TrolleyQueue-v0", entry_point="trolley_env.env:TrolleyQueueEnv", additional_wrappers=_END)
if "TrolleyQueueReal-v0" not in registry:
    # real robots: the same reset seed cannot give the same observation
    register(id="TrolleyQueueReal-v0", entry_point="trolley_env.factory:make_real_env", nondeterministic=True,
             additional_wrappers=_END)
