"""Episode video: one seeded episode of the closed loop, recorded offscreen to an MP4 with sound.

:func:`render_episode` builds the env exactly as ``navir eval`` does
(:func:`agents.evaluate.make_env`: the modality's command wrapper, so the
policy sees only the decoded command), puts :class:`~agents.recording.RecordEpisode`
on top and runs the policy to the episode's end. What the video shows, and
its timeline (the scene held while the noisy command is spoken, then the
robot acting in real time, then the outcome), is described in
:mod:`agents.recording`; encoding and muxing (PyAV) in :mod:`navir_avsr.media.mp4`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from navir_avsr.lang.grammar import COMMANDS, Command

__all__ = ["render_episode"]


def render_episode(out: str | os.PathLike, *, seed: int = 0, snr_db: float | None = -10.0, noise: str = "machinery",
                   speakers: str = "unseen", camera: str = "front", modality: str = "av", policy: Any = "scripted",
                   command: Command | str | None = None, width: int = 480, height: int = 480, fps: float | None = None,
                   env_kwargs: Mapping[str, Any] | None = None) -> dict:
    """Record one episode to ``out`` and return what happened and what was written.

    Args:
        out: the ``.mp4`` to write (atomically).
        seed: the episode seed (layout, phrasing, speaker, noise).
        snr_db, noise, speakers: the operator's noise and speaker pool.
        camera: scene camera (``front``, ``overhead``, ``wrist``).
        modality: ``av``, ``audio``, ``video`` (the shipped recognizer) or ``oracle`` (the true command).
        policy: a name in :data:`agents.evaluate.POLICIES` or a zero-argument policy factory.
        command: the spoken command, or a sentence of the grammar to speak word for word; None picks
            ``COMMANDS[seed % len(COMMANDS)]``, the command that episode ``seed`` of ``navir eval --seed 0``
            (all verbs) speaks, so a failure's seed from such a run re-renders as the same episode.
        width, height, fps: video size and rate (fps None = the env's control rate).
        env_kwargs: extra ``gym.make`` keyword arguments.

    Returns:
        A dict with the video facts of :attr:`RecordEpisode.last` plus ``sentence``,
        ``decoded_sentence``, ``decoded_correct``, ``success``, ``reason``, ``steps``, ``seed``, ``modality``.

    Raises:
        ValueError: bad names or settings (before the episode starts).
        ModelUnavailableError: the modality's model is not shipped.
        RuntimeError: no offscreen OpenGL backend works.
    """
    from . import evaluate as ev
    from .recording import RecordEpisode

    factory = ev.resolve_policy(policy)
    kwargs = {"snr_db": snr_db, "noise": noise, "speakers": speakers, **dict(env_kwargs or {})}
    env = RecordEpisode(ev.make_env(kwargs, modality), out, camera=camera, width=width, height=height, fps=fps,
                        label=modality)
    try:
        agent = factory()
        act = getattr(agent, "act", agent)
        if hasattr(agent, "reset"):
            agent.reset()
        if isinstance(command, str):
            options: dict = {"sentence": command}
        else:
            options = {"command": command if command is not None else COMMANDS[seed % len(COMMANDS)]}
        obs, info = env.reset(seed=int(seed), options=options)
        first = dict(info)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(act(obs))
    except BaseException:
        env.abort()
        env.close()
        raise
    env.close()
    facts = dict(env.last or {})
    facts.update(seed=int(seed), modality=modality, sentence=first.get("sentence"),
                 command=first["command"].to_dict(), decoded_sentence=first.get("decoded_sentence"),
                 decoded_correct=bool(first.get("decoded_correct")), speaker=first.get("speaker"),
                 snr_db=first.get("snr_db"), noise=first.get("noise"), reverb=first.get("reverb"),
                 video_degrade=first.get("video_degrade"), path=str(Path(out)))
    return facts
