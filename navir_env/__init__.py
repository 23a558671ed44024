"""navir_env: the MuJoCo xArm 6 cell where spoken commands are carried out.

Importing this package registers ``NavirCell-v0`` with Gymnasium::

    import gymnasium as gym
    import navir_env  # noqa: F401  (or: gym.make("navir_env:NavirCell-v0"))

    env = gym.make("NavirCell-v0", snr_db=-10, noise="machinery", speakers="unseen")

Modules: ``scene`` (the MJCF cell), ``robot`` (xArm 6 handles, mink IK), ``ik`` (mink's
differential-IK step with its constant parts cached),
``tasks`` (one per verb: initial state, success, reward), ``operator`` (the
spoken, noisy command clip), ``env`` (the Gymnasium environment),
``rendering`` (offscreen EGL / OSMesa), ``api`` (the names the layers above use: the observation
layout, the cell's geometry, the arm's limits and kinematics).
"""

from gymnasium.envs.registration import register, registry

#: 20 Hz control: 300 steps = 15 s, enough for the slowest scripted move-and-drop.
MAX_EPISODE_STEPS = 300

if "NavirCell-v0" not in registry:
    register(id="NavirCell-v0", entry_point="navir_env.env:NavirCellEnv", max_episode_steps=MAX_EPISODE_STEPS)

__all__ = ["MAX_EPISODE_STEPS"]
