"""Backends: what moves the robots (PyBullet simulation, real robots)."""

from trolley_env.backends.base import Backend, BackendError, Measurement

__all__ = ["Backend", "BackendError", "Measurement"]
