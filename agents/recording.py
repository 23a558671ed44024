"""``RecordEpisode``: record any policy's NavirCell episode to an MP4 with the spoken command as sound.

Wrap a ``NavirCell-v0`` env (raw, or already wrapped by ``DecodeCommand`` /
``OracleCommand`` / ``TimeLimit``) and run your policy as usual::

    env = RecordEpisode(make_env({"snr_db": -10}, "av"), "episode.mp4")
    obs, info = env.reset(seed=0)
    while True:
        obs, r, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break          # the file is written now
    env.close()

The wrapper passes observations, rewards and infos through unchanged, so the
policy sees exactly what it would see without it.

Timeline of a video (one choice, made so that the sound and the lips stay in
sync and the video is never shorter than the sound):

1. *speaking* (``0 .. ceil(speech_s * fps) / fps``): the scene is held at its
   reset state while the noisy command clip plays as the sound track and its
   lip frames (25 fps) play as a picture-in-picture, each video frame showing
   the lip frame of its own timestamp; the recognizer decodes after the clip,
   as a robot would, so the decoded caption appears when speaking ends.
2. *acting*: one rendered state per control step, shown in real time (at the
   env's control rate when ``fps`` is None, 20 fps by default; other rates
   repeat or drop states by timestamp).
3. *outcome*: the last state is held for ``tail_s`` seconds with success or
   the failure reason.

Where the clip comes from: below a decoding wrapper the observation still
holds the clip; above one, the observation carries only the decoded one-hot,
so the clip is read from the base env's ``command_clip``, for the video only
(the policy still gets the wrapped observation). The scene is drawn with the
base env's ``render_camera`` and timed by its ``dt``: the wrapper uses only the
env's public API.

Files: the video is written when the episode ends (terminated or truncated),
when the next ``reset()`` cuts an episode short, or on ``close()``, each time
as far as the episode got. Writing goes to a temporary name beside ``path``,
renamed into place when complete. An exception escaping ``reset``/``step``
(Ctrl-C included), or one leaving a ``with RecordEpisode(...)`` block, drops
the recording and its temporary file: nothing partial is ever left under
``path``. ``path`` may contain ``{episode}`` (the episode index) to keep every
episode; otherwise each episode replaces the last.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from navir_avsr.media.mp4 import Mp4Writer
from navir_avsr.media.spec import FPS, SAMPLE_RATE

from . import overlay

__all__ = ["RecordEpisode"]


class RecordEpisode(gym.Wrapper):
    """Record episodes of a NavirCell env to MP4 (H.264 + AAC) with captions and the lip clip.

    Args:
        env: a ``NavirCellEnv`` or any wrapper of one.
        path: target ``.mp4``; may contain ``{episode}``.
        camera: one of ``navir_env.scene.CAMERAS``.
        width, height: video size (even).
        fps: video frame rate; None = the env's control rate (one frame per step).
        with_audio: put the noisy command clip (16 kHz) in the file as its sound track.
        captions: draw the spoken / decoded sentences and the outcome.
        pip: show the lip clip as a picture-in-picture while it is spoken.
        label: name of what decoded the command, for the caption (e.g. the modality).
        tail_s: seconds to hold the last frame with the outcome.

    Attributes:
        paths: files written so far, in order.
        last: facts about the last file written (path, frames, fps, seconds, speech_s, steps, ...).
        dt: seconds per env step (the env's ``dt``).
        render_backend: the GL backend the frames were drawn with (None before the first).

    Raises:
        ValueError: an env that is not a NavirCell env, an unknown camera, a bad size or fps.
    """

    def __init__(self, env: gym.Env, path: str | os.PathLike, camera: str = "front", width: int = 480,
                 height: int = 480, fps: float | None = None, with_audio: bool = True, *, captions: bool = True,
                 pip: bool = True, label: str | None = None, tail_s: float = 1.5):
        super().__init__(env)
        from navir_env.api import CAMERAS

        base = env.unwrapped
        if not all(hasattr(base, name) for name in ("dt", "command_clip", "render_camera")):
            raise ValueError(f"RecordEpisode needs a NavirCell env, got {type(base).__name__}")
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        if width % 2 or height % 2 or min(width, height) < 64:
            raise ValueError(f"width and height must be even and at least 64, got {width}x{height}")
        if fps is not None and not 1.0 <= float(fps) <= 120.0:
            raise ValueError(f"fps must lie in [1, 120], got {fps}")
        if tail_s < 0:
            raise ValueError(f"tail_s must be >= 0, got {tail_s}")
        self.path_template = str(path)
        self.camera, self.width, self.height = camera, int(width), int(height)
        self.dt = float(base.dt)  # seconds per env step
        self.fps = float(fps) if fps is not None else 1.0 / self.dt
        self.with_audio, self.captions, self.pip = bool(with_audio), bool(captions), bool(pip)
        self.label = label
        self.tail_s = float(tail_s)
        self.paths: list[Path] = []
        self.last: dict[str, Any] | None = None
        self.render_backend: str | None = None
        self._writer: Mp4Writer | None = None
        self._episode = -1

    # -- gym API -------------------------------------------------------------------
    def reset(self, **kwargs):
        self._finish("cut short by reset()")
        try:
            obs, info = self.env.reset(**kwargs)
            self._episode += 1
            self._begin(obs, info)
            return obs, info
        except BaseException:
            self._abort()
            raise

    def step(self, action):
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
            if self._writer is not None:
                self._steps += 1
                self._show_state(info)
                if terminated or truncated:
                    self._outcome(info, terminated, truncated)
                    self._finish()
            return obs, reward, terminated, truncated, info
        except BaseException:
            self._abort()
            raise

    def close(self) -> None:
        """Write an episode still being recorded (as far as it got), then close the env (and its renderers)."""
        try:
            self._finish("stopped by close()")
        finally:
            super().close()

    def abort(self) -> None:
        """Drop the episode being recorded (its temporary file is removed); nothing is written."""
        self._abort()

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self._abort()
        self.close()
        return False

    # -- recording -----------------------------------------------------------------
    def _begin(self, obs: Mapping, info: Mapping) -> None:
        clip = self._spoken_clip(obs)
        n = int(np.asarray(clip["audio_length"]).reshape(-1)[0]) if clip is not None else 0
        t = int(np.asarray(clip["video_length"]).reshape(-1)[0]) if clip is not None else 0
        audio = np.asarray(clip["audio"][:n], np.float32) if n else np.zeros(0, np.float32)
        self._lips = np.asarray(clip["video"][:t]) if t else None
        self._speech_s = n / SAMPLE_RATE
        self._info0 = dict(info)
        self._steps = 0
        self._decoded_shown = False
        path = Path(self.path_template.format(episode=self._episode))
        with_audio = self.with_audio and n > 0
        self._writer = Mp4Writer(path, self.width, self.height, self.fps,
                                 audio_rate=SAMPLE_RATE if with_audio else None)
        if with_audio:
            peak = float(np.max(np.abs(audio))) if n else 0.0
            # Loud mixtures (speech under -10 dB machinery noise) can peak above full scale:
            # scale those down rather than let AAC clip them; quieter clips keep their level.
            self._writer.write_audio(audio / peak if peak > 1.0 else audio)

        scene = self._render()
        n_speak = math.ceil(self._speech_s * self.fps - 1e-9)
        for k in range(n_speak):
            self._writer.write_frame(self._compose(scene, "speaking", k / self.fps))
        self._act_frame0 = self._writer.frames
        self._state_img = scene
        self._show_state(info, image=scene)

    def _show_state(self, info: Mapping, image: np.ndarray | None = None) -> None:
        """Emit the frames whose timestamps fall in this control step, rendering only if any does."""
        w = self._writer
        assert w is not None
        end = (self._steps + 1) * self.dt * self.fps  # frames past the acting start, exclusive
        if w.frames - self._act_frame0 >= end - 1e-9:
            return
        self._state_img = image if image is not None else self._render()
        self._step_info = info
        while w.frames - self._act_frame0 < end - 1e-9:
            w.write_frame(self._compose(self._state_img, "acting", w.frames / self.fps, info))

    def _outcome(self, info: Mapping, terminated: bool, truncated: bool) -> None:
        w = self._writer
        assert w is not None
        ok = bool(info.get("is_success")) and terminated
        self._result = {"success": ok, "reason": info.get("reason", ""), "truncated": bool(truncated)}
        for _ in range(int(round(self.tail_s * self.fps))):
            w.write_frame(self._compose(self._state_img, "outcome", w.frames / self.fps, info))

    def _finish(self, why: str | None = None) -> None:
        w = self._writer
        if w is None:
            return
        self._writer = None
        if why is not None:  # the episode did not end by itself
            self._result = {"success": None, "reason": why, "truncated": None}
        path = w.finish()
        self.paths.append(path)
        self.last = {"path": str(path), "frames": w.frames, "fps": self.fps, "seconds": w.frames / self.fps,
                     "speech_s": self._speech_s, "audio_samples": w.audio_samples, "steps": self._steps,
                     "speaking_frames": self._act_frame0, "camera": self.camera,
                     "render_backend": self.render_backend, **self._result}

    def _abort(self) -> None:
        if self._writer is not None:
            self._writer.abort()
            self._writer = None

    # -- pieces --------------------------------------------------------------------
    def _spoken_clip(self, obs: Mapping) -> Mapping | None:
        cmd = obs.get("command") if isinstance(obs, Mapping) else None
        if isinstance(cmd, Mapping) and "audio" in cmd:
            return cmd
        # Above DecodeCommand / OracleCommand the observation holds the decoded one-hot only; the
        # clip spoken this episode is still the base env's (video use only).
        return self.env.unwrapped.command_clip

    def _render(self) -> np.ndarray:
        base = self.env.unwrapped
        image = base.render_camera(self.camera, self.width, self.height)
        self.render_backend = base.render_backend
        return image

    def _compose(self, scene: np.ndarray, phase: str, t: float, info: Mapping | None = None) -> np.ndarray:
        img = scene
        top = 0
        if self.captions:
            img, top = overlay.banner(img, self._top_lines(phase), where="top")
            img, _ = overlay.banner(img, self._bottom_lines(phase, t, info or {}), where="bottom")
        if self.pip and phase == "speaking" and self._lips is not None and len(self._lips):
            i = min(int(t * FPS), len(self._lips) - 1)  # the lip frame of this timestamp
            img = overlay.picture_in_picture(img, self._lips[i], top=top, label=f"operator, lip clip {t:4.2f} s")
        return img

    def _top_lines(self, phase: str) -> list[overlay.Line]:
        i0 = self._info0
        lines: list[overlay.Line] = [(f'said:  "{i0.get("sentence", "?")}"', overlay.WHITE)]
        label = self.label or "decoded"
        if "decoded_sentence" in i0:
            if phase == "speaking":
                lines.append((f"heard ({label}):  listening...", overlay.GREY))
            else:
                ok = bool(i0.get("decoded_correct"))
                mark = "[match]" if ok else "[WRONG COMMAND]"
                lines.append((f'heard ({label}):  "{i0.get("decoded_sentence")}"  {mark}',
                              overlay.GREEN if ok else overlay.RED))
        return lines

    def _bottom_lines(self, phase: str, t: float, info: Mapping) -> list[overlay.Line]:
        i0 = self._info0
        snr = i0.get("snr_db")
        noise = f"{i0.get('noise')} noise at {snr:g} dB SNR" if snr is not None else "clean speech"
        if phase == "speaking":
            return [(f"operator speaking  {t:4.1f} / {self._speech_s:.1f} s", overlay.YELLOW),
                    (f"{noise}, speaker {i0.get('speaker', '?')}", overlay.GREY)]
        if phase == "acting":
            return [(f"acting  step {self._steps}  ({self._steps * self.dt:4.1f} s)", overlay.WHITE),
                    (f"{noise}, speaker {i0.get('speaker', '?')}", overlay.GREY)]
        r = self._result
        if r["success"]:
            return [(f"SUCCESS after {self._steps} steps", overlay.GREEN)]
        why = r["reason"] or ("time limit" if r["truncated"] else "failed")
        return [(f"FAILED after {self._steps} steps{' (time limit)' if r['truncated'] else ''}", overlay.RED),
                (why, overlay.RED)]
