"""What a learned policy sees, and loading a saved stable-baselines3 policy as an evaluator policy.

The policy input is one flat float32 vector built from an *allow-list* of
observation keys, then one block derived from them, in this order::

    robot (ROBOT_SIZE = 25) | objects (OBJECTS_SHAPE = 8 x 8, row-major) | command (COMMAND_SIZE = 18 one-hots)
    | focus (FOCUS_SIZE = 15)      ->  (OBS_SIZE = 122,)

The robot and objects layouts are :mod:`navir_env.obs`'s; the robot block comes
first, so its named indices (``TCP_POS`` ...) index the flat vector as well.

``focus`` (:func:`focus_features`, fields :data:`FOCUS_FIELDS`) is the decoded
command's object and container seen from the controller's TCP target: the
object's position minus ``TARGET_POS``, its heading relative to ``TARGET_YAW``
as ``sin(k d), cos(k d)`` for ``k`` in :data:`HEADING_HARMONICS` (a cube's grasp
repeats each quarter turn, the mouse's and battery's each half turn), its
accumulated turn, whether the command names an object, then the container's
position minus ``TARGET_POS`` and whether it names one. It holds nothing the
observation does not (it is recomputed from the vector's own blocks by
:func:`refresh_focus`), but an MLP gets from it directly what it otherwise has
to compute by gating eight poses with a one-hot and unwrapping a quaternion's
half-angle: behaviour cloning of pick stalled 1-2 cm short of the object, the
wrist label's sign averaged away, at 1 % success without it.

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

from navir_avsr.lang.grammar import CONTAINERS, OBJECTS
from navir_env.api import OBJECTS_SHAPE, POSE_POS, POSE_QUAT, ROBOT_SIZE, TARGET_POS, TARGET_YAW, TURN, field_slices
from navir_env.tasks import twists_about_z
from navir_env.wrappers import COMMAND_LOCATION, COMMAND_OBJECT, COMMAND_SIZE

__all__ = [
    "OBS_LAYOUT",
    "HEADING_HARMONICS",
    "FOCUS_FIELDS",
    "FOCUS_SIZE",
    "RAW_SIZE",
    "OBS_SIZE",
    "COMMAND_SLICE",
    "ACTION_SIZE",
    "ALGOS",
    "SB3_PREFIX",
    "policy_vector",
    "focus_features",
    "refresh_focus",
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
#: Size of the observation blocks of :data:`OBS_LAYOUT`; the derived ``focus`` follows them.
RAW_SIZE = sum(int(np.prod(s)) for _, s in OBS_LAYOUT)
#: Harmonics ``k`` of the named object's relative heading in the ``focus`` block.
HEADING_HARMONICS: tuple[int, ...] = (1, 2, 4)
#: (name, size) of the derived ``focus`` block (see the module docstring), in order.
FOCUS_FIELDS: tuple[tuple[str, int], ...] = (
    ("object_offset", 3), ("object_heading", 2 * len(HEADING_HARMONICS)), ("object_turn", 1), ("object_named", 1),
    ("container_offset", 3), ("container_named", 1))
FOCUS_SIZE = sum(size for _, size in FOCUS_FIELDS)
_FOCUS = field_slices(FOCUS_FIELDS)
OBS_SIZE = RAW_SIZE + FOCUS_SIZE
ACTION_SIZE = 5  # control="ee": dx, dy, dz, dyaw, gripper
ALGOS = ("sac", "ppo")
SB3_PREFIX = "sb3:"
#: Where the decoded command's one-hot lies in a policy vector.
COMMAND_SLICE = slice(RAW_SIZE - COMMAND_SIZE, RAW_SIZE)
_OBJECTS_AT = int(np.prod(OBS_LAYOUT[0][1]))  # the objects block follows the robot block
_OBJECTS_SIZE = int(np.prod(OBJECTS_SHAPE))
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def focus_features(robot: np.ndarray, objects: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The ``focus`` block (:data:`FOCUS_FIELDS`) for a batch: (N, :data:`FOCUS_SIZE`) float32.

    Args:
        robot: (N, ROBOT_SIZE) ``obs["robot"]``; objects: (N, *OBJECTS_SHAPE) ``obs["objects"]``;
        command: (N, COMMAND_SIZE) decoded one-hots (all zeros: nothing decoded, nothing named).
    """
    robot = np.asarray(robot, np.float64)
    objects = np.asarray(objects, np.float64)
    command = np.asarray(command)
    n = len(robot)
    rows = np.arange(n)
    target = robot[:, TARGET_POS]
    out = np.zeros((n, FOCUS_SIZE))
    at = _FOCUS
    obj_hot = command[:, COMMAND_OBJECT][:, :len(OBJECTS)]
    named = obj_hot.max(axis=1) > 0.5
    obj = objects[rows, obj_hot.argmax(axis=1)]  # object rows come first in obs["objects"]
    quat = obj[:, POSE_QUAT].copy()
    quat[~np.isfinite(quat).all(axis=1) | (np.linalg.norm(quat, axis=1) < 1e-6)] = _IDENTITY  # a zeroed pose
    d = twists_about_z(np.broadcast_to(_IDENTITY, quat.shape), quat) - robot[:, TARGET_YAW]
    kd = d[:, None] * np.asarray(HEADING_HARMONICS, np.float64)
    out[:, at["object_offset"]] = obj[:, POSE_POS] - target
    out[:, at["object_heading"]] = np.concatenate([np.sin(kd), np.cos(kd)], axis=1)
    out[:, at["object_turn"]] = obj[:, TURN:TURN + 1]
    out[:, at["object_named"]] = 1.0
    out[~named, :at["object_named"].stop] = 0.0
    loc_hot = command[:, COMMAND_LOCATION][:, :len(CONTAINERS)]  # LOCATIONS = CONTAINERS + POSES
    in_container = loc_hot.max(axis=1) > 0.5
    box = objects[rows, len(OBJECTS) + loc_hot.argmax(axis=1)]  # container rows follow the objects
    out[:, at["container_offset"]] = box[:, POSE_POS] - target
    out[:, at["container_named"]] = 1.0
    out[~in_container, at["container_offset"].start:] = 0.0
    return out.astype(np.float32)


def refresh_focus(x: np.ndarray) -> np.ndarray:
    """Recompute the ``focus`` block of policy vectors ``x`` (N, OBS_SIZE) from their own robot, objects and
    command blocks, in place (for data whose blocks were edited, e.g. augmentation); returns ``x``."""
    objects = x[:, _OBJECTS_AT:_OBJECTS_AT + _OBJECTS_SIZE].reshape((-1,) + OBJECTS_SHAPE)
    x[:, RAW_SIZE:] = focus_features(x[:, :ROBOT_SIZE], objects, x[:, COMMAND_SLICE])
    return x


def policy_vector(obs: Mapping[str, Any]) -> np.ndarray:
    """The (:data:`OBS_SIZE`,) float32 policy input of one ``Dict`` observation (see the module docstring).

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
    focus = focus_features(parts[0][None], parts[1].reshape((1,) + OBJECTS_SHAPE), parts[2][None])
    return np.concatenate([*parts, focus[0]])


def policy_space() -> spaces.Box:
    """The flat observation space of :class:`PolicyObservation` (the command's one-hots in [0, 1])."""
    low = np.full(OBS_SIZE, -np.inf, np.float32)
    high = np.full(OBS_SIZE, np.inf, np.float32)
    low[COMMAND_SLICE], high[COMMAND_SLICE] = 0.0, 1.0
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
