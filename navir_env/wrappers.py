"""``DecodeCommand``: what a policy sees: the *decoded* command instead of the clip.

At reset the wrapper runs a recognizer on ``obs["command"]`` (the noisy clip)
and replaces it by fixed-size one-hot vectors of the decoded
:class:`~navir_avsr.lang.grammar.Command`; the decoded sentence, its command and
whether it matches the spoken one go into ``info``. Recognition errors
therefore cost task success, as in the paper's pipeline.

The recognizer is any callable of the :class:`Recognize` protocol,
``(audio float32 1-D, frames uint8 (T, H, W)) -> sentence``; navir's
``navir_avsr.Recognizer`` is one. This package never loads a model: turning a
model's name or path into a recognizer is :mod:`agents.factory`'s job, so the
env does not depend on the recognizer's implementation (or on torch).

``obs["command"]`` becomes one flat float32 vector (SB3's ``MultiInputPolicy``
takes it as is), the concatenation of
verb (len(VERBS)) | object (len(OBJECTS) + 1, last = none) | location (len(LOCATIONS) + 1, last = none).
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navir_avsr.lang.grammar import LOCATIONS, OBJECTS, VERBS, Command, GrammarError, parse

from .errors import EnvValueError

__all__ = ["CommandWrapper", "DecodeCommand", "Recognize", "COMMAND_SIZE", "COMMAND_VERB", "COMMAND_OBJECT",
           "COMMAND_LOCATION", "command_one_hot", "command_from_one_hot"]


class Recognize(Protocol):
    """What :class:`DecodeCommand` calls once per reset: ``recognize(audio, frames) -> sentence``.

    Args (positional):
        audio: the clip's samples, float32 1-D at ``navir_avsr.media.spec.SAMPLE_RATE``
            (the valid ``audio_length`` samples of ``obs["command"]``, no padding).
        frames: its lip frames, uint8 ``(T, H, W)`` (the valid ``video_length`` frames).

    Returns:
        The decoded sentence. Anything outside the grammar decodes to "no command"
        (an all-zero one-hot); raising aborts the reset.
    """

    def __call__(self, audio: np.ndarray, frames: np.ndarray, /) -> str: ...


_SIZES = (len(VERBS), len(OBJECTS) + 1, len(LOCATIONS) + 1)
COMMAND_SIZE = sum(_SIZES)
#: The three one-hots of :func:`command_one_hot`: the verb (over ``VERBS``), the object (over ``OBJECTS``, then
#: one for "no object") and the location (over ``LOCATIONS``, then one for "no location").
COMMAND_VERB = slice(0, _SIZES[0])
COMMAND_OBJECT = slice(_SIZES[0], _SIZES[0] + _SIZES[1])
COMMAND_LOCATION = slice(_SIZES[0] + _SIZES[1], COMMAND_SIZE)


def command_one_hot(command: Command | None) -> np.ndarray:
    """Verb | object-or-none | location-or-none one-hots; all zeros for ``None`` (nothing decoded)."""
    out = np.zeros(COMMAND_SIZE, np.float32)
    if command is None:
        return out
    out[VERBS.index(command.verb)] = 1.0
    o = OBJECTS.index(command.object) if command.object is not None else len(OBJECTS)
    out[_SIZES[0] + o] = 1.0
    loc = LOCATIONS.index(command.location) if command.location is not None else len(LOCATIONS)
    out[_SIZES[0] + _SIZES[1] + loc] = 1.0
    return out


def command_from_one_hot(vec: np.ndarray) -> Command | None:
    """Inverse of :func:`command_one_hot` (``None`` for the all-zero vector)."""
    vec = np.asarray(vec)
    if not vec.any():
        return None
    v, o, loc = np.split(vec, np.cumsum(_SIZES)[:-1])
    obj = OBJECTS[int(o.argmax())] if int(o.argmax()) < len(OBJECTS) else None
    location = LOCATIONS[int(loc.argmax())] if int(loc.argmax()) < len(LOCATIONS) else None
    return Command(VERBS[int(v.argmax())], obj, location)


class CommandWrapper(gym.Wrapper):
    """Base of the wrappers that put a command's one-hot where the clip was.

    Subclasses say, once per reset, which command the policy gets (:meth:`_decode`);
    this class builds the observation space, carries the one-hot through every
    step and adds the ``decoded_*`` keys to ``info``.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.observation_space
        if not isinstance(base, spaces.Dict) or "command" not in base.spaces:
            raise EnvValueError(f"{type(self).__name__} wraps an env whose Dict observation has a 'command' clip")
        self.observation_space = spaces.Dict({
            **{k: v for k, v in base.spaces.items() if k != "command"},
            "command": spaces.Box(0.0, 1.0, (COMMAND_SIZE,), np.float32),
        })
        self._decoded = command_one_hot(None)
        self._decode_info: dict[str, Any] = {}

    def _decode(self, obs: dict, info: dict) -> tuple[str, Command | None]:
        """The sentence the policy is told and its command (None: nothing understood)."""
        raise NotImplementedError

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        sentence, decoded = self._decode(obs, info)
        self._decoded = command_one_hot(decoded)
        self._decode_info = {
            "decoded_sentence": sentence,
            "decoded_command": decoded,
            "decoded_correct": decoded == info["command"],
        }
        return self._replace(obs), {**info, **self._decode_info}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._replace(obs), reward, terminated, truncated, {**info, **self._decode_info}

    def _replace(self, obs: dict) -> dict:
        return {**{k: v for k, v in obs.items() if k != "command"}, "command": self._decoded.copy()}


class DecodeCommand(CommandWrapper):
    """Replace the spoken clip in the observation by the recognizer's decoded command.

    Args:
        env: a :class:`~navir_env.env.NavirCellEnv` (or a wrapper of one).
        recognizer: a :class:`Recognize` callable ``(audio, frames) -> sentence``, called once
            per reset (``agents.factory.make_env`` builds this wrapper from a modality or a model).

    Raises:
        ValueError: ``recognizer`` is not callable (a model's name or path is loaded by
            ``agents.factory.load_recognizer``, not here).
    """

    def __init__(self, env: gym.Env, recognizer: Recognize):
        if not callable(recognizer):
            raise EnvValueError(f"recognizer must be a callable (audio, frames) -> sentence, got "
                             f"{type(recognizer).__name__} (agents.factory loads a model by name or path)")
        super().__init__(env)
        self.recognizer = recognizer

    def _decode(self, obs: dict, info: dict) -> tuple[str, Command | None]:
        clip = obs["command"]
        n = int(np.asarray(clip["audio_length"]).reshape(-1)[0])
        t = int(np.asarray(clip["video_length"]).reshape(-1)[0])
        sentence = self.recognizer(clip["audio"][:n], clip["video"][:t])
        try:
            return sentence, parse(sentence)
        except GrammarError:
            return sentence, None  # an ungrammatical hypothesis decodes to "no command"
