"""Gymnasium environments of the EHA rig (optional extra ``rl``: ``pip install ehakit[rl]``).

Importing this package registers ``ehakit/EHA-v0``::

    import gymnasium as gym
    import ehakit.envs  # noqa: F401  (registers the id)

    env = gym.make("ehakit/EHA-v0", scenario="fast-light", rig="default-rig")
    envs = gym.make_vec("ehakit/EHA-v0", num_envs=64, vectorization_mode="vector_entry_point")

``make_vec`` with ``vector_entry_point`` builds :class:`EHAVectorEnv`, which steps all
plants in one compiled call instead of N Python copies.
"""

from __future__ import annotations

try:
    import gymnasium as gym
except ImportError as exc:  # pragma: no cover - depends on the install
    raise ImportError("ehakit.envs needs gymnasium: pip install 'ehakit[rl]'") from exc

from ehakit.envs.eha import EHAEnv
from ehakit.envs.policy import ControllerPolicy
from ehakit.envs.vector import EHAVectorEnv

ENV_ID = "ehakit/EHA-v0"
"""The Gymnasium id that importing :mod:`ehakit.envs` registers."""

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="ehakit.envs.eha:EHAEnv",
        vector_entry_point="ehakit.envs.vector:EHAVectorEnv",
        disable_env_checker=False,
    )

__all__ = ["ENV_ID", "ControllerPolicy", "EHAEnv", "EHAVectorEnv"]
