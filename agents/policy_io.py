"""What a learned policy sees, and loading a saved stable-baselines3 policy as an evaluator policy.

The policy input is one flat float32 vector built from an *allow-list* of
observation keys, in this order::

    robot (ROBOT_SIZE = 25) | objects (OBJECTS_SHAPE = 8 x 8, row-major) | command (COMMAND_SIZE = 18 one-hots)
        ->  (OBS_SIZE = 107,)

The robot and objects layouts are :mod:`navir_env.obs`'s; the robot block comes
first, so its named indices (``TCP_POS`` ...) index the flat vector as well.

``command`` must already be the decoded one-hot of
:class:`~navir_env.wrappers.DecodeCommand` (or the reference
:class:`~agents.oracle.OracleCommand`): :class:`PolicyObservation` refuses an
env whose command is still the raw clip, so no audio or video can reach a
policy network or a replay buffer, and a key added to the env later does not
slip into training unnoticed. The same :func:`policy_vector` turns the
evaluator's ``Dict`` observation into the network input at evaluation time,
so training and ``navir eval --policy sb3:...`` share one layout.

Loading (:func:`load_sb3`) goes through SB3's own ``ALGO.load``. What it does
(stable-baselines3 2.9, ``common/save_util.load_from_zip_file``): the ``.pth``
tensors (weights, optimizer state) are read with
``torch.load(weights_only=True)``, which runs no pickled code; the ``data``
member is JSON in which every non-JSON value (spaces, schedules, the policy
class, buffers' classes, the last observation) is a base64 *cloudpickle* that
``json_to_data`` would ``cloudpickle.loads`` -- arbitrary code. SB3 skips
unpickling any key passed in ``custom_objects``, so this loader supplies
every pickled key it knows (this package's spaces, the policy class, constant
schedules, None for rollout state) and refuses a file carrying any other
pickled key. Loading a policy therefore unpickles nothing. Replay buffers
(``.pkl``, plain ``pickle``) are only read back by ``agents.sb3`` when
resuming the user's own run.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navir_env.obs import OBJECTS_SHAPE, ROBOT_SIZE
from navir_env.wrappers import COMMAND_SIZE

__all__ = [
    "OBS_LAYOUT",
    "OBS_SIZE",
    "ACTION_SIZE",
    "ALGOS",
    "SB3_PREFIX",
    "policy_vector",
    "policy_space",
    "PolicyObservation",
    "shipped_policies_dir",
    "sb3_path",
    "read_card",
    "load_sb3",
    "SB3Policy",
    "SB3PolicyFactory",
]

#: (key, shape) of the policy input, in order. The command is the decoded one-hot, never the clip.
OBS_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (("robot", (ROBOT_SIZE,)), ("objects", OBJECTS_SHAPE),
                                                       ("command", (COMMAND_SIZE,)))
OBS_SIZE = sum(int(np.prod(s)) for _, s in OBS_LAYOUT)
ACTION_SIZE = 5  # control="ee": dx, dy, dz, dyaw, gripper
ALGOS = ("sac", "ppo")
SB3_PREFIX = "sb3:"


def policy_vector(obs: Mapping[str, Any]) -> np.ndarray:
    """The (:data:`OBS_SIZE`,) float32 policy input of one ``Dict`` observation (see :data:`OBS_LAYOUT`).

    Raises:
        ValueError: a key is missing or has the wrong shape (e.g. the command is still a clip).
    """
    parts = []
    for key, shape in OBS_LAYOUT:
        if key not in obs:
            raise ValueError(f"observation has no {key!r}; expected keys {[k for k, _ in OBS_LAYOUT]}")
        try:
            value = np.asarray(obs[key], dtype=np.float32)
        except (TypeError, ValueError):
            value = np.empty(0)  # e.g. the clip's dict of arrays: reported as a wrong shape below
        if value.shape != shape:
            raise ValueError(f"observation {key!r} has shape {value.shape}, expected {shape}"
                             + (" (a decoded one-hot: wrap the env with DecodeCommand)" if key == "command" else ""))
        parts.append(value.reshape(-1))
    return np.concatenate(parts)


def policy_space() -> spaces.Box:
    """The flat observation space of :class:`PolicyObservation` (command bounded to [0, 1])."""
    low = np.full(OBS_SIZE, -np.inf, np.float32)
    high = np.full(OBS_SIZE, np.inf, np.float32)
    low[-COMMAND_SIZE:], high[-COMMAND_SIZE:] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


class PolicyObservation(gym.ObservationWrapper):
    """Flatten a decoded-command observation to the policy's (:data:`OBS_SIZE`,) vector.

    Raises:
        ValueError: the env's observation is not robot / objects / decoded command
            (for instance a bare ``NavirCellEnv`` whose command is the audio-visual clip).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.observation_space
        if not isinstance(base, spaces.Dict):
            raise ValueError(f"PolicyObservation wraps a Dict observation, got {type(base).__name__}")
        for key, shape in OBS_LAYOUT:
            sub = base.spaces.get(key)
            if not isinstance(sub, spaces.Box) or sub.shape != shape:
                raise ValueError(f"observation {key!r} is {sub}, expected a Box of shape {shape}; the command must "
                                 f"be decoded first (DecodeCommand or OracleCommand), never the raw clip")
        self.observation_space = policy_space()

    def observation(self, observation: Mapping[str, Any]) -> np.ndarray:
        return policy_vector(observation)


# -- finding and loading saved policies -------------------------------------------------------
def shipped_policies_dir() -> Path:
    """``agents/policies/``: shipped ``<name>.zip`` + ``<name>.json`` cards."""
    return Path(__file__).resolve().parent / "policies"


def sb3_path(spec: str | os.PathLike) -> Path:
    """The zip a ``sb3:NAME_OR_PATH`` spec (prefix optional) names.

    An existing path wins (``.zip`` may be left off, as SB3 allows); otherwise a
    bare name is looked up in :func:`shipped_policies_dir`.

    Raises:
        ValueError: nothing there (the message lists the shipped names).
    """
    s = os.fspath(spec)
    if s.startswith(SB3_PREFIX):
        s = s[len(SB3_PREFIX):]
    if not s:
        raise ValueError("sb3: needs a policy name or a path to a saved .zip (sb3:NAME_OR_PATH)")
    for candidate in (Path(s), Path(s + ".zip")):
        if candidate.is_file():
            return candidate
    if os.sep not in s and "/" not in s and not s.endswith(".zip"):
        shipped = shipped_policies_dir() / f"{s}.zip"
        if shipped.is_file():
            return shipped
    names = sorted(p.stem for p in shipped_policies_dir().glob("*.zip")) if shipped_policies_dir().is_dir() else []
    raise ValueError(f"no SB3 policy {s!r}: not a file, and not a shipped name "
                     f"(shipped: {', '.join(names) if names else 'none yet'})")


def read_card(zip_path: str | os.PathLike) -> dict:
    """The JSON card beside a policy zip (``policy.zip`` -> ``policy.json``); {} when absent or unreadable."""
    card = Path(zip_path).with_suffix(".json")
    try:
        return json.loads(card.read_text(encoding="utf-8")) if card.is_file() else {}
    except (OSError, ValueError):
        return {}  # the card documents; the zip is what runs


def _zip_data(path: Path) -> dict:
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data").decode())
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as exc:
        raise ValueError(f"{path} is not a stable-baselines3 zip ({type(exc).__name__}: {exc})") from None


def _algo_of(data: dict, card: dict, path: Path) -> str:
    algo = str(card.get("algo", "")).lower()
    if algo in ALGOS:
        return algo
    module = (data.get("policy_class") or {}).get("__module__", "")
    if module.startswith("stable_baselines3.sac"):
        return "sac"
    if module == "stable_baselines3.common.policies" and "clip_range" in data:
        return "ppo"
    raise ValueError(f"{path}: cannot tell which algorithm saved it (policy class from {module!r}); "
                     f"expected one of {ALGOS}")


def _check_shape(data: dict, key: str, expected: int, path: Path) -> None:
    shape = (data.get(key) or {}).get("_shape")
    if shape != [expected]:
        raise ValueError(f"{path}: {key} has shape {shape}, this navir's policies use ({expected},) "
                         f"(see agents.policy_io.OBS_LAYOUT)")


def _safe_objects(algo: str, data: dict, path: Path) -> dict[str, Any]:
    """custom_objects for every cloudpickled key of ``data``, so SB3's load unpickles nothing."""
    from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
    from stable_baselines3.common.utils import ConstantSchedule
    from stable_baselines3.sac.policies import SACPolicy

    known: dict[str, Any] = {
        "observation_space": policy_space(),
        "action_space": spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32),
        "policy_class": SACPolicy if algo == "sac" else ActorCriticPolicy,
        # Schedules only drive training; a loaded policy acts, so constants do.
        "lr_schedule": ConstantSchedule(0.0),
        "learning_rate": 0.0,
        "clip_range": ConstantSchedule(0.2),
        "clip_range_vf": None,
        "replay_buffer_class": ReplayBuffer,
        "rollout_buffer_class": RolloutBuffer,
        "train_freq": TrainFreq(1, TrainFrequencyUnit.STEP),
        "action_noise": None,
        "_last_obs": None,
        "_last_original_obs": None,
        "_last_episode_starts": None,
        "ep_info_buffer": None,
        "ep_success_buffer": None,
    }
    pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
    unknown = sorted(pickled - set(known))
    if unknown:
        raise ValueError(f"{path}: refusing to unpickle {unknown} (arbitrary code); a navir policy zip carries "
                         f"only plain hyperparameters besides the keys this loader supplies")
    return {k: known[k] for k in pickled}


def load_sb3(spec: str | os.PathLike, *, device: str = "cpu"):
    """Load a saved SB3 SAC/PPO policy without unpickling anything (see the module docstring).

    Args:
        spec: ``sb3:NAME_OR_PATH``, a shipped name or a path to the zip.
        device: torch device for the network (CPU: these are small MLPs).

    Returns:
        ``(model, path, card)``: the SB3 model, the zip it came from, its JSON card ({} if none).

    Raises:
        ValueError: no such policy, not an SB3 zip, another observation/action layout,
            an unknown algorithm, or pickled content this loader does not supply.
    """
    path = sb3_path(spec)
    card = read_card(path)
    data = _zip_data(path)
    algo = _algo_of(data, card, path)
    _check_shape(data, "observation_space", OBS_SIZE, path)
    _check_shape(data, "action_space", ACTION_SIZE, path)
    custom = _safe_objects(algo, data, path)
    from stable_baselines3 import PPO, SAC

    cls = SAC if algo == "sac" else PPO
    extra = {"buffer_size": 1} if algo == "sac" else {}  # acting needs no replay memory
    try:
        model = cls.load(path, device=device, custom_objects=custom, **extra)
    except Exception as exc:  # noqa: BLE001 - torch/zip/shape errors all mean "this file does not load"
        raise ValueError(f"{path}: stable-baselines3 could not load it: {type(exc).__name__}: {exc}") from None
    return model, path, card


class SB3Policy:
    """An SB3 model as an evaluator policy: ``reset()`` and ``act(obs) -> action``, deterministic.

    ``obs`` is the decoded-command ``Dict`` observation the evaluator gives the
    scripted expert; it is flattened with :func:`policy_vector`, as in training.
    """

    def __init__(self, model: Any):
        self.model = model

    def reset(self) -> None:
        """Nothing to reset: the SB3 MLP policies are memoryless."""

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        action, _ = self.model.predict(policy_vector(obs), deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape(ACTION_SIZE)

    __call__ = act


# One loaded model per (file, version) per process: evaluation episodes and spawn workers reuse it.
_MODELS: dict[tuple[str, int, int], Any] = {}


class SB3PolicyFactory:
    """Zero-argument factory of :class:`SB3Policy` for a saved zip; picklable (spawn workers load their own).

    Args:
        spec: ``sb3:NAME_OR_PATH``, a shipped name or a path; resolved (and checked) at construction.
    """

    def __init__(self, spec: str | os.PathLike):
        self.spec = os.fspath(spec)
        self.path = str(sb3_path(spec).resolve())
        self._model()  # a bad file fails here, before any episode

    def _model(self):
        st = os.stat(self.path)
        key = (self.path, st.st_mtime_ns, st.st_size)
        if key not in _MODELS:
            import torch

            torch.set_num_threads(1)  # a tiny MLP; evaluation parallelises over processes instead
            _MODELS[key] = load_sb3(self.path)[0]
        return _MODELS[key]

    def __call__(self) -> SB3Policy:
        return SB3Policy(self._model())

    def __repr__(self) -> str:
        return f"{SB3_PREFIX}{self.spec}"
