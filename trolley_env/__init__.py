"""trolley-env: two differential-drive robots carrying a queue of nested luggage trolleys.

``import trolley_env`` registers ``TrolleyQueue-v0`` (the PyBullet simulation) and
``TrolleyQueueReal-v0`` (the same env on the real robots over Zenoh, :mod:`trolley_env.real`) with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

if "TrolleyQueue-v0" not in registry:
    register(id="TrolleyQueue-v0", entry_point="trolley_env.env:TrolleyQueueEnv")
if "TrolleyQueueReal-v0" not in registry:
    # real robots: the same reset seed cannot give the same observation
    register(id="TrolleyQueueReal-v0", entry_point="trolley_env.factory:make_real_env", nondeterministic=True)
