"""``NavirCellEnv``: the xArm 6 cell as a Gymnasium environment, registered as ``NavirCell-v0`` (see :mod:`navir_env`).

Each reset draws a command (or takes ``options={"command": ...}`` /
``options={"sentence": ...}``), picks one of its phrasings, lays the cell out
(a seeded draw, or ``options={"layout": ...}``: a :class:`~navir_env.scene.Layout`
or its :meth:`~navir_env.scene.Layout.to_dict` mapping, checked by
:func:`~navir_env.scene.check_layout`, that puts every object and container where
a real cell has them), sets up the verb's task and asks a *clip source* for the
spoken clip of the sentence. The clip goes into ``obs["command"]``; the true command only reaches
``info`` and the task's success check.

The spoken clip comes from an :class:`~navir_env.operator.Operator` built from
``speakers``, ``noise``, ``snr_db``, ``reverb`` and ``video_degrade``: a speaker
drawn from the chosen pool says the sentence (clean clips are cached on disk per
sentence and speaker, so resets stay fast), optionally in a room of the chosen
RT60, noise is mixed in at the chosen SNR, and optionally a camera fault spoils
the lip frames.

Any other callable ``(sentence, rng) -> (audio, frames[, meta])`` can stand in
as ``clip_source``:

- ``audio``: float32, 1-D, 16 kHz, at most ``max_audio_samples`` long;
- ``frames``: uint8 ``(T, H, W)`` lip frames at 25 fps, ``T <= max_video_frames``,
  ``(H, W) = lip_shape`` (default 44 x 88);
- ``meta``: optional dict merged into ``info`` (speaker, noise, snr_db, reverb, video_degrade, ...).

It must draw all its randomness (speaker, noise, SNR) from ``rng`` so a seed
fixes the clip.

Observation (``Dict``, fixed shapes, no ground truth):

- ``robot`` and ``objects``: the arm's state and the pose of every object and
  container; their layout (sizes, order, named indices) lives in :mod:`navir_env.obs`;
- ``command``: ``audio`` (max_audio_samples,) float32 zero-padded,
  ``audio_length`` (1,), ``video`` (max_video_frames, 44, 88) uint8
  zero-padded, ``video_length`` (1,).

Action: ``control="ee"``: Box(-1, 1, (5,)) = (dx, dy, dz, dyaw, gripper),
scaled by :class:`~navir_env.robot.EELimits` (2 cm and 0.1 rad per step at
20 Hz; gripper -1 closed .. +1 open) and mapped to joints by mink IK;
``control="joint"``: (7,) joint position targets and gripper opening (m).

Besides the Gymnasium API, tools (recorders, benchmarks) read :attr:`NavirCellEnv.dt`
(seconds per step), :attr:`NavirCellEnv.command_clip` (the spoken clip of the episode,
also above a decoding wrapper) and draw any camera with :meth:`NavirCellEnv.render_camera`.

Speed (``docs/env/profile.md``, ``bench/env.py``, ``bench/env_profile.py``): physics is
the larger part of a step; the IK step is mink's QP assembled with its constant parts
cached (:mod:`navir_env.ik`, the same numbers bit for bit), the observation is filled in
place, and the cell's poses are read once per step. ``gym.make("NavirCell-v0",
disable_env_checker=True)`` leaves out gymnasium's passive API checker, which checks only
the first reset and step and then costs a function call per step; it changes no
observation.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from navir_avsr.lang.grammar import COMMANDS, VERBS, Command, check_verbs, parse, sentences_for
from navir_avsr.media.spec import LIP_SHAPE

from .errors import EnvStateError, EnvValueError
from .obs import OBJECT_NAMES, OBJECTS_SHAPE, ROBOT_SIZE, objects_array, robot_vector
from .operator import MAX_AUDIO_SAMPLES, MAX_VIDEO_FRAMES, Operator, SnrSpec
from .rendering import Renderers
from .robot import MAX_OPENING, Arm, EEController, EELimits
from .scene import CAMERAS, Cell, Layout, build_model, check_layout, sample_layout
from .tasks import Task, make_task

__all__ = ["NavirCellEnv", "ClipSource"]

ClipSource = Callable[[str, np.random.Generator], tuple]

_BAD_STATE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                       mujoco.mjtWarning.mjWARN_BADQACC)
_BAD_STATE_INDEX = np.array([int(w) for w in _BAD_STATE_WARNINGS])  # rows of data.warning.number
# m; deeper contacts mean the solver has lost the plot (an arm slammed into the table at full torque sinks ~3 cm)
_MAX_PENETRATION = 0.05


def _pixels(keyword: str, value: Any) -> int:
    """``value`` as a render size in pixels, or a ValueError naming ``keyword``."""
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        value = int(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1:
        raise EnvValueError(f"{keyword} must be a positive int (pixels), got {value!r}")
    return int(value)


class NavirCellEnv(gym.Env):
    """Spoken-command manipulation with the xArm 6 (see the module docstring).

    ## Description
    An xArm 6 with a gripper stands at a table with three cubes (blue, yellow, green), a white
    ball, a mouse and a battery (:data:`~navir_env.scene.OBJECTS`), a box and a bin. Each
    episode an operator speaks a command (verb, object, location); the policy hears it only as
    an audio-visual clip with noise mixed in, and succeeds if the robot does what was
    *spoken*. The task per verb is in :mod:`navir_env.tasks`.

    ## Action space
    ``control="ee"`` (default): ``Box(-1, 1, (5,), float32)``, (dx, dy, dz, dyaw, gripper), scaled
    by ``ee_limits`` (:class:`~navir_env.robot.EELimits`: 2 cm and 0.1 rad per step at 20 Hz;
    gripper -1 closed .. +1 open) and turned into joint targets by mink IK. ``control="joint"``:
    ``Box`` of the 6 joint position targets and the gripper opening in metres (7,), within the
    arm's limits. Actions outside the box are clipped; a wrong shape or a non-finite value is an
    :class:`~navir_env.errors.EnvValueError`.

    ## Observation space
    ``Dict``, fixed shapes, no ground truth: ``robot`` and ``objects`` (the arm's state and every
    object's and container's pose; layout, sizes and named slices in :mod:`navir_env.obs`), and
    ``command``: ``audio`` (``max_audio_samples``,) float32 at 16 kHz, zero-padded, with
    ``audio_length`` (1,), and ``video`` (``max_video_frames``, 44, 88) uint8 lip frames at 25 fps,
    zero-padded, with ``video_length`` (1,).

    ## Rewards
    ``reward_type="sparse"`` (default): 1 on the step the task succeeds, else 0. ``"dense"``: that
    plus a non-positive shaping term per verb (distances in metres, :mod:`navir_env.tasks`).

    ## Starting state
    ``reset(seed=...)`` draws a command from ``verbs`` (or takes ``options["command"]`` /
    ``options["sentence"]``), a phrasing of it, and a layout of the cell (or
    ``options["layout"]``, checked by :func:`~navir_env.scene.check_layout`); the arm starts at
    the task's start pose with a seeded base-yaw jitter of up to 0.1 rad; for ``place`` the
    object starts in the gripper. The clip source then speaks
    the sentence. The same seed gives the same episode and clip.

    ## Episode end
    Terminated when the task succeeds (``terminate_on_success``, default True). Truncated after
    300 steps (:data:`navir_env.MAX_EPISODE_STEPS`, the registration's ``max_episode_steps``,
    15 s at 20 Hz), or at once on a physics fault (``info["physics_fault"]``, with the reason).
    ``info`` carries the true command and the outcome, for scoring only.

    ## Arguments
    ``gym.make("NavirCell-v0", **kwargs)`` with the keywords below.

    ## Version history
    * v0: the first version (the cell, the five verbs, the spoken command clip).

    Args:
        snr_db: noise SNR in dB: a number, a ``(low, high)`` range drawn per
            episode, or None for clean speech.
        noise: a name of :data:`navir_avsr.speech.noise.NOISE_NAMES` (the machinery
            classes, ``machinery`` for their mix, ``babble``, ``white``, ``pink``), or a
            path to a WAV file, a folder of WAVs or an UrbanSound8K folder; checked (ValueError) even when
            ``snr_db`` is None and no noise is mixed.
        speakers: ``unseen`` (held-out accents and voices), ``seen`` (training speakers), or the path of
            a folder corpus of real recordings (``navir corpus import``; see :class:`~navir_env.operator.Operator`).
        cache_dir: root of the clip cache (default ``$NAVIR_CACHE`` or ``~/.cache/navir``).
        clip_source: replaces the operator (see the module docstring); ``speakers``,
            ``noise`` and ``snr_db`` are then unused, and ``reverb`` / ``video_degrade``
            must stay None (the clip source makes its own clips).
        control: ``"ee"`` (end-effector deltas through mink IK) or ``"joint"``.
        control_hz: control rate; physics runs at 500 Hz underneath.
        reward_type: ``"sparse"`` or ``"dense"`` (see :mod:`navir_env.tasks`).
        verbs: restrict the commands drawn at reset to these verbs.
        terminate_on_success: end the episode once the task succeeds.
        render_mode: ``"rgb_array"``, ``"human"`` (needs a display) or None.
        camera: camera for ``render()``, one of :data:`~navir_env.scene.CAMERAS`.
        width, height: render size in pixels (positive ints; a float with no fraction is read as one).
        max_audio_samples, max_video_frames: padded lengths of ``obs["command"]``.
        lip_shape: (height, width) of the lip frames the clip source produces.
        ee_limits: action scale and TCP workspace of ``ee`` control.
        reverb: RT60 in seconds of a room drawn per episode around the clean speech
            (before the noise), or None for dry speech; see :mod:`navir_avsr.speech.room`.
        video_degrade: a camera fault of :data:`navir_avsr.speech.camera.DEGRADATIONS`
            applied to the lip frames each episode, or None.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(
        self,
        snr_db: SnrSpec = None,
        noise: str = "machinery",
        speakers: str = "unseen",
        cache_dir: str | None = None,
        clip_source: ClipSource | None = None,
        control: str = "ee",
        control_hz: float = 20.0,
        reward_type: str = "sparse",
        verbs: tuple[str, ...] = VERBS,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        camera: str = "front",
        width: int = 480,
        height: int = 480,
        max_audio_samples: int = MAX_AUDIO_SAMPLES,
        max_video_frames: int = MAX_VIDEO_FRAMES,
        lip_shape: tuple[int, int] = LIP_SHAPE,
        ee_limits: EELimits = EELimits(),
        reverb: float | None = None,
        video_degrade: str | None = None,
    ):
        if control not in ("ee", "joint"):
            raise EnvValueError(f"unknown control {control!r}; expected 'ee' or 'joint'")
        if reward_type not in ("sparse", "dense"):
            raise EnvValueError(f"unknown reward_type {reward_type!r}; expected 'sparse' or 'dense'")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvValueError(f"unknown render_mode {render_mode!r}; expected one of {self.metadata['render_modes']}")
        if render_mode == "human" and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            raise EnvValueError("render_mode='human' needs a display (DISPLAY is not set); use 'rgb_array'")
        if camera not in CAMERAS:
            raise EnvValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        width, height = _pixels("width", width), _pixels("height", height)
        verbs = check_verbs(verbs)
        if not 1.0 <= control_hz <= 100.0:
            raise EnvValueError(f"control_hz={control_hz} outside [1, 100]")

        if clip_source is None:
            # Built before the model so a bad noise path, speaker split, RT60 or fault fails first and fast.
            clip_source = Operator(speakers=speakers, noise=noise, snr_db=snr_db, reverb=reverb,
                                   video_degrade=video_degrade, cache_dir=cache_dir)
        elif reverb is not None or video_degrade is not None:
            raise EnvValueError("reverb and video_degrade configure the operator; a custom clip_source makes its own "
                             "clips (apply navir_avsr.speech.room.add_reverb / camera.degrade_clip there)")
        self.clip_source: ClipSource = clip_source
        self.control = control
        self.reward_type = reward_type
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.camera = camera
        self.width, self.height = width, height
        self.max_audio_samples = int(max_audio_samples)
        self.max_video_frames = int(max_video_frames)
        self.lip_shape = (int(lip_shape[0]), int(lip_shape[1]))
        self.commands = tuple(c for c in COMMANDS if c.verb in verbs)

        self.model = build_model()
        self.data = mujoco.MjData(self.model)
        self.cell = Cell(self.model)
        self.arm = Arm(self.model)
        self.n_substeps = max(1, round(1.0 / (control_hz * self.model.opt.timestep)))
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        self.controller = EEController(self.arm, self.dt, ee_limits)
        self.object_names: tuple[str, ...] = OBJECT_NAMES

        if control == "ee":
            self.action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)
        else:
            lo = np.concatenate([self.arm.lower, [0.0]]).astype(np.float32)
            hi = np.concatenate([self.arm.upper, [MAX_OPENING]]).astype(np.float32)
            self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        self.observation_space = spaces.Dict({
            "robot": spaces.Box(-np.inf, np.inf, (ROBOT_SIZE,), np.float32),
            "objects": spaces.Box(-np.inf, np.inf, OBJECTS_SHAPE, np.float32),
            "command": spaces.Dict({
                "audio": spaces.Box(-np.inf, np.inf, (self.max_audio_samples,), np.float32),
                "audio_length": spaces.Box(0, self.max_audio_samples, (1,), np.int64),
                "video": spaces.Box(0, 255, (self.max_video_frames,) + self.lip_shape, np.uint8),
                "video_length": spaces.Box(0, self.max_video_frames, (1,), np.int64),
            }),
        })

        self.task: Task | None = None
        self.sentence = ""
        self._command_obs: dict[str, np.ndarray] = {}
        self._clip_meta: dict[str, Any] = {}
        self._renderers = Renderers(self.model)
        self._viewer = None

    # -- public state ------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Seconds of simulated time per ``step()`` (``n_substeps`` physics steps), as every Gymnasium MuJoCo env
        has."""
        return self.n_substeps * self.model.opt.timestep

    @property
    def command_clip(self) -> dict[str, np.ndarray] | None:
        """The spoken command clip of the current episode, or None before the first ``reset()``.

        The same dict the bare env puts in ``obs["command"]`` (``audio``, ``audio_length``,
        ``video``, ``video_length``, zero-padded), as fresh copies, whatever wrapper above
        has replaced that key (a decoder's one-hot). For recording and inspection; a
        policy must get its command only through its observation.
        """
        if not self._command_obs:
            return None
        return {k: v.copy() for k, v in self._command_obs.items()}

    @property
    def render_backend(self) -> str | None:
        """The GL backend offscreen rendering runs on (``egl``, ``osmesa``, ...); None before the first render."""
        return self._renderers.backend

    # -- episode -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"command", "sentence", "layout"}
        if unknown:
            raise EnvValueError(f"unknown reset options {sorted(unknown)}; expected 'command', 'sentence' or 'layout'")
        given = self._given_layout(options["layout"]) if "layout" in options else None
        rng = self.np_random
        command, sentence = self._choose_command(options, rng)
        # The clip gets its own stream so changing the speech layer never shifts layouts.
        clip_rng = np.random.default_rng(int(rng.integers(2**63)))
        # Drawn even when a layout is given, so the rest of the episode (start pose, clip) is the seed's.
        layout = sample_layout(rng)
        if given is not None:
            layout = given
        self.task = make_task(command, self.cell, self.arm)
        self.task.setup(self.data, rng, layout)
        self.controller.reset(self.data)
        self.sentence = sentence
        self._command_obs, self._clip_meta = self._make_clip(sentence, clip_rng)
        return self._obs(), self._info(self.task.evaluate(self.data))

    def step(self, action):
        if self.task is None:
            raise EnvStateError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise EnvValueError(f"action has shape {a.shape}, expected {self.action_space.shape} "
                                f"({self.control} control)")
        if not np.isfinite(a).all():
            raise EnvValueError(f"action contains NaN or infinity: {a}")
        if self.control == "ee":
            self.controller.step(self.data, a)
        else:
            a = np.clip(a, self.action_space.low, self.action_space.high)
            self.data.ctrl[self.arm.actuator_ids] = a[:6]
            self.data.ctrl[self.arm.gripper_actuator] = a[6]

        before = self.data.warning.number[_BAD_STATE_INDEX]
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        fault = self._physics_fault(before)
        if fault:
            info = self._info(None)
            info.update(is_success=False, reason=fault, physics_fault=True)
            return self._obs(), 0.0, False, True, info

        poses = self.cell.poses(self.data)  # read once: the turn bookkeeping and the observation share it
        self.task.update(self.data, poses)
        outcome = self.task.evaluate(self.data)
        reward = self.task.reward(self.data, dense=self.reward_type == "dense", outcome=outcome)
        terminated = bool(outcome.success and self.terminate_on_success)
        if self.render_mode == "human":
            self.render()
        return self._obs(poses), float(reward), terminated, False, self._info(outcome)

    # -- pieces ------------------------------------------------------------------
    @staticmethod
    def _given_layout(value: Any) -> Layout:
        layout = value if isinstance(value, Layout) else Layout.from_dict(value)
        check_layout(layout)  # ValueError naming the missing, unknown, off-table or overlapping entry
        return layout

    def _choose_command(self, options: dict, rng: np.random.Generator) -> tuple[Command, str]:
        if "sentence" in options and "command" in options:
            raise EnvValueError("give either options['sentence'] or options['command'], not both")
        if "sentence" in options:
            sentence = " ".join(str(options["sentence"]).lower().split())
            return parse(sentence), sentence  # GrammarError (a ValueError) names the bad word
        if "command" in options:
            c = options["command"]
            command = Command.from_dict(c) if isinstance(c, Mapping) else c
            if not isinstance(command, Command):
                raise EnvValueError(f"options['command'] must be a Command or a dict, got {type(c).__name__}")
        else:
            command = self.commands[int(rng.integers(len(self.commands)))]
        phrasings = sentences_for(command)  # GrammarError for a command no sentence expresses
        return command, phrasings[int(rng.integers(len(phrasings)))]

    def _make_clip(self, sentence: str, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict]:
        out = self.clip_source(sentence, rng)
        audio, frames = np.asarray(out[0]), np.asarray(out[1])
        meta = dict(out[2]) if len(out) > 2 and out[2] is not None else {}
        if audio.ndim != 1 or not np.issubdtype(audio.dtype, np.floating):
            raise EnvValueError(f"clip audio must be 1-D float, got {audio.dtype} {audio.shape}")
        if frames.ndim != 3 or frames.shape[1:] != self.lip_shape or frames.dtype != np.uint8:
            raise EnvValueError(f"clip frames must be uint8 (T, {self.lip_shape[0]}, {self.lip_shape[1]}), "
                             f"got {frames.dtype} {frames.shape}")
        if len(audio) > self.max_audio_samples or len(frames) > self.max_video_frames:
            raise EnvValueError(f"clip of {sentence!r} is {len(audio)} samples / {len(frames)} frames, over the "
                             f"limits {self.max_audio_samples} / {self.max_video_frames}; raise max_audio_samples "
                             f"or max_video_frames")
        padded_audio = np.zeros(self.max_audio_samples, np.float32)
        padded_audio[:len(audio)] = audio
        padded_video = np.zeros((self.max_video_frames,) + self.lip_shape, np.uint8)
        padded_video[:len(frames)] = frames
        obs = {
            "audio": padded_audio,
            "audio_length": np.array([len(audio)], np.int64),
            "video": padded_video,
            "video_length": np.array([len(frames)], np.int64),
        }
        return obs, meta

    def _physics_fault(self, warnings_before: np.ndarray) -> str:
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "physics blow-up: non-finite state"
        raised = d.warning.number[_BAD_STATE_INDEX] > warnings_before
        if raised.any():
            return f"physics blow-up: MuJoCo warning {_BAD_STATE_WARNINGS[int(np.argmax(raised))].name}"
        if d.ncon:
            deepest = float(d.contact.dist[:d.ncon].min())
            if deepest < -_MAX_PENETRATION:
                return f"physics blow-up: penetration {-deepest:.3f} m"
        return ""

    def _obs(self, poses: np.ndarray | None = None) -> dict[str, Any]:
        """The observation of the current state (``poses``: ``cell.poses(data)`` if already read)."""
        # Fresh arrays every call: users keep observations (replay buffers), and gymnasium checks it.
        command = {k: v.copy() for k, v in self._command_obs.items()}
        if self.control == "ee":
            target_pos, target_yaw = self.controller.target_pos, self.controller.target_yaw
        else:  # joint control has no Cartesian target: the arm's own TCP stands in (navir_env.obs)
            target_pos, target_yaw = self.arm.tcp_pos(self.data), self.arm.tcp_yaw(self.data)
        assert self.task is not None
        return {"robot": robot_vector(self.arm, self.data, target_pos, target_yaw),
                "objects": objects_array(self.cell, self.data, self.task.turns, poses), "command": command}

    def _info(self, outcome) -> dict[str, Any]:
        assert self.task is not None
        info: dict[str, Any] = {
            "sentence": self.sentence,
            "command": self.task.command,
            "is_success": bool(outcome.success) if outcome is not None else False,
            "reason": (outcome.reason if outcome is not None else ""),
            "disturbed": self.task.disturbed(self.data),
        }
        info.update(self._clip_meta)
        return info

    # -- rendering -----------------------------------------------------------
    def render(self):
        """``rgb_array``: the image of :meth:`render_camera` for ``camera``, ``width``, ``height``;
        ``human``: update the viewer window (None)."""
        if self.render_mode == "rgb_array":
            return self.render_camera(self.camera)
        if self.render_mode == "human":
            if self._viewer is None:
                import mujoco.viewer

                self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
            self._viewer.sync()
        return None

    def render_camera(self, camera: str, width: int | None = None, height: int | None = None) -> np.ndarray:
        """The current state seen from ``camera``, rendered offscreen whatever ``render_mode`` is.

        Args:
            camera: one of :data:`~navir_env.scene.CAMERAS`.
            width, height: image size (default: the env's ``width`` / ``height``).

        Returns:
            (height, width, 3) uint8 RGB. One renderer per size is kept until :meth:`close`;
            :attr:`render_backend` names its GL backend.

        Raises:
            ValueError: an unknown camera or a size that is not a positive int, naming ``width`` or ``height``.
            RuntimeError: no offscreen OpenGL backend works.
        """
        if camera not in CAMERAS:
            raise EnvValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        w = self.width if width is None else _pixels("width", width)
        h = self.height if height is None else _pixels("height", height)
        return self._renderers.render(self.data, camera, w, h)

    def close(self) -> None:
        self._renderers.close()
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
