"""Helpers for the users'-own-recordings tests: raw recording folders and small folder corpora."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navir_avsr.data.folder import FolderCorpus, FolderCorpusWriter
from navir_avsr.lang.grammar import NAVIR, Grammar
from navir_avsr.media.clip import Clip
from navir_avsr.media.io import resample_frames, write_video, write_wav

from .avsr_helpers import lips, speechlike
from .fixtures_grid import face_frames


def tone(seconds: float, rate: int) -> np.ndarray:
    """A voiced-sounding tone with an envelope (not silent, not speech)."""
    t = np.arange(int(round(seconds * rate))) / rate
    return (0.3 * np.sin(2 * np.pi * 190 * t) * np.sin(np.pi * t / seconds) ** 2).astype(np.float32)


def write_utterance(folder: Path, name: str, sentence: str | None, *, rate: int = 16000, seconds: float = 3.0,
                    video: str | None = "face", fps: float = 25.0, video_seconds: float | None = None) -> Path:
    """``folder/<name>.wav`` (+ ``.mp4``, + ``.txt`` when ``sentence``); video ``face`` (a drawn face, 288x360),
    ``lips`` (a 44x88 crop), ``blank`` (grey 288x360, no face) or None."""
    folder.mkdir(parents=True, exist_ok=True)
    write_wav(folder / f"{name}.wav", tone(seconds, rate), rate)
    if video is not None:
        vs = seconds if video_seconds is None else video_seconds
        if video == "face":
            frames = resample_frames(face_frames(288, 360), 25.0, fps)  # 3 s of face
        elif video == "lips":
            frames = lips(3.0, (44, 88)).copy()
            frames = resample_frames(frames, 25.0, fps)
        else:
            frames = np.full((int(round(3.0 * fps)), 288, 360), 90, np.uint8)
        n = int(round(vs * fps))
        frames = frames[np.arange(n) % len(frames)]
        write_video(folder / f"{name}.mp4", frames, fps)
    if sentence is not None:
        (folder / f"{name}.txt").write_text(sentence + "\n")
    return folder / f"{name}.wav"


def folder_corpus(root: Path, speakers: dict[str, list[str]], *, grammar: Grammar = NAVIR,
                  seconds: float = 1.5) -> FolderCorpus:
    """A folder corpus written directly (no media decoding): ``speakers[name]`` lists the sentences said."""
    w = FolderCorpusWriter(root, grammar)
    for s_i, (speaker, sentences) in enumerate(speakers.items()):
        for j, sentence in enumerate(sentences):
            clip = Clip(audio=speechlike(seconds, seed=100 * s_i + j), sample_rate=16000,
                        frames=lips(seconds, (44, 88), seed=100 * s_i + j), fps=25.0, sentence=sentence,
                        speaker=speaker)
            w.add(w.unique_id(speaker, f"{j:03d}"), clip, has_video=True)
    w.finish()
    return FolderCorpus(root)
