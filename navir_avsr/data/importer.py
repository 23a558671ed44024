"""``navir corpus import``: a folder of recorded utterances becomes a folder corpus (:mod:`navir_avsr.data.folder`).

Input folder ``DIR``
--------------------
Each utterance is an audio file (WAV, FLAC, or anything FFmpeg reads: MP3, M4A...),
optionally a video (MP4, AVI, MPG, MOV, MKV, WebM) of the whole face or of a lip crop,
and its transcript, at any sample rate and frame rate.  Where the transcripts are:

1. ``DIR/manifest.jsonl``: one JSON object per utterance, paths relative to ``DIR``:
   ``audio`` (or ``wav``, ``file``), ``video`` (or ``mp4``), ``sentence`` (or ``text``,
   ``transcript``), ``speaker`` (optional), ``name`` (or ``id``, optional).  The manifest
   ``navir corpus export`` writes (``files: {wav, mp4}``) is read too.
2. ``DIR/manifest.csv``: the same columns, with a header row.
3. Otherwise ``<name>.txt`` beside ``<name>.wav`` (and ``<name>.mp4``...), anywhere below
   ``DIR``; a video with a sound track and no audio file beside it gives the audio too.
   A ``<name>.align`` (GRID style, as ``navir corpus export`` writes) adds word timings.

The speaker is the manifest's ``speaker``, else the top-level folder under ``DIR`` the
files sit in (``DIR/alice/001.wav`` is said by ``alice``), else ``speaker=`` (default:
``DIR``'s own name) for files directly in ``DIR``.

Each clip
---------
The transcript is lower-cased, punctuation dropped, and checked against the grammar
(NAVIR by default).  Audio is down-mixed and resampled to the synthetic corpus's rate
(16 kHz); video is brought to its frame rate (25 fps, nearest frame) after checking
that audio and video last the same (within :data:`navir_avsr.model.features.MAX_MISMATCH_S`),
and lips to its lip frame size (44 x 88), so the environment can play the clips.  A face video's lips
are cropped with the GRID reader's detector (:func:`navir_avsr.data.lipcrop.crop_lips`); a video
no larger than twice the lip frame (``video="auto"``), or any video with ``video="lips"``,
is taken as a lip crop already and only resized.

A clip that fails (transcript outside the grammar, unreadable or silent media, audio
and video of different lengths, no face found in at least :data:`MIN_FACE_SHARE` of the
frames searched) is skipped and reported with the reason; ``strict=True`` stops at the
first instead.  The corpus is written by :class:`~navir_avsr.data.folder.FolderCorpusWriter`,
which makes it readable only once every clip is in.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.lang.grammar import NAVIR, Grammar, GrammarError
from navir_avsr.media.clip import Clip, read_align
from navir_avsr.media.io import MediaError, read_any_audio, read_video, resample_frames
from navir_avsr.model.features import MAX_MISMATCH_S, FeatureConfig

from .corpora import CorpusError, jsonl_objects
from .corpus import CorpusSpec

__all__ = ["import_folder", "find_sources", "convert", "SourceClip", "ImportReport", "ClipRejected",
           "AUDIO_EXTS", "VIDEO_EXTS", "VIDEO_KINDS", "MIN_FACE_SHARE", "normalise_transcript"]

AUDIO_EXTS: tuple[str, ...] = (".wav", ".flac", ".ogg", ".mp3", ".m4a", ".aac", ".opus")
VIDEO_EXTS: tuple[str, ...] = (".mp4", ".avi", ".mpg", ".mpeg", ".mov", ".mkv", ".webm")
#: ``auto`` (decide by frame size), ``face`` (always crop the lips), ``lips`` (already a lip crop).
VIDEO_KINDS: tuple[str, ...] = ("auto", "face", "lips")
#: A face video must show a face in at least this share of the frames the detector searched:
#: a crop placed from one or two stray detections would follow the wrong thing.
MIN_FACE_SHARE = 0.5
_MANIFEST_KEYS = {
    "audio": ("audio", "wav", "file", "path"),
    "video": ("video", "mp4"),
    "sentence": ("sentence", "text", "transcript"),
    "speaker": ("speaker", "spk"),
    "name": ("name", "id"),
}


class ClipRejected(CorpusError):
    """A source clip the import skips; the message is the reason."""


@dataclass(frozen=True)
class SourceClip:
    """One utterance found under the input folder.

    Attributes:
        name: how reports call it (its path below the input folder, without extension).
        speaker: who says it.
        sentence: the transcript as found (None: none was found).
        audio: the sound file (a video's own sound track where no audio file is given).
        video: the video, or None.
        align: a GRID-style word alignment, or None.
    """

    name: str
    speaker: str
    sentence: str | None
    audio: Path | None
    video: Path | None = None
    align: Path | None = None


@dataclass
class ImportReport:
    """What an import did: clips written, clips skipped with the reason, speakers."""

    out: Path
    imported: int = 0
    rejected: list[dict[str, str]] = field(default_factory=list)
    speakers: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"corpus": str(self.out), "imported": self.imported, "rejected": len(self.rejected),
                "speakers": self.speakers, "rejected_clips": self.rejected}


def normalise_transcript(text: str) -> str:
    """Lower-case words separated by single spaces; punctuation (``.,!?"-``...) becomes a space."""
    return " ".join(re.sub(r"[^\w\s]|_", " ", text.lower()).split())


# --- finding the utterances ------------------------------------------------------------

def find_sources(src: str | os.PathLike, *, speaker: str | None = None) -> list[SourceClip]:
    """The utterances under ``src`` (see the module docstring), in a fixed order.

    Raises:
        CorpusError: ``src`` is not a folder, or a manifest is unreadable or names no clip.
    """
    root = Path(src)
    if not root.is_dir():
        raise CorpusError(f"{root}: no such folder to import")
    default_speaker = speaker or root.resolve().name or "speaker"
    if (root / "manifest.jsonl").is_file():
        return _from_rows(root, _jsonl_rows(root / "manifest.jsonl"), default_speaker)
    if (root / "manifest.csv").is_file():
        return _from_rows(root, _csv_rows(root / "manifest.csv"), default_speaker)
    return _from_files(root, default_speaker)


def _jsonl_rows(path: Path) -> Iterator[tuple[str, dict]]:
    for n, row in jsonl_objects(path):
        files = row.get("files")
        if isinstance(files, dict):  # navir corpus export's manifest
            row = {**{"audio": files.get("wav"), "video": files.get("mp4")}, **row}
        yield f"{path.name}:{n}", row


def _csv_rows(path: Path) -> Iterator[tuple[str, dict]]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CorpusError(f"{path}: unreadable ({exc})") from exc
    for n, row in enumerate(rows, 2):  # line 1 is the header
        yield f"{path.name}:{n}", {(k or "").strip().lower(): (v or "").strip() for k, v in row.items()}


def _field(row: dict, kind: str) -> Any:
    for key in _MANIFEST_KEYS[kind]:
        value = row.get(key)
        if value not in (None, ""):
            return value
    return None


def _from_rows(root: Path, rows: Iterator[tuple[str, dict]], default_speaker: str) -> list[SourceClip]:
    out = []
    for where, row in rows:
        audio, video = _field(row, "audio"), _field(row, "video")
        if audio is None and video is None:
            raise CorpusError(f"{root / where}: no audio or video file named "
                              f"(columns {', '.join(_MANIFEST_KEYS['audio'])})")
        a = root / str(audio) if audio is not None else None
        v = root / str(video) if video is not None else None
        name = str(_field(row, "name") or Path(str(audio or video)).with_suffix(""))
        align = (a or v).with_suffix(".align")
        sentence = _field(row, "sentence")
        out.append(SourceClip(name, str(_field(row, "speaker") or default_speaker),
                              None if sentence is None else str(sentence), a or v, v,
                              align if align.is_file() else None))
    if not out:
        raise CorpusError(f"{root}: the manifest names no clip")
    return out


def _from_files(root: Path, default_speaker: str) -> list[SourceClip]:
    groups: dict[tuple[str, str], dict[str, Path]] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for fname in sorted(filenames):
            if fname.startswith("."):
                continue
            p = Path(dirpath) / fname
            ext = p.suffix.lower()
            kind = ("audio" if ext in AUDIO_EXTS else "video" if ext in VIDEO_EXTS else
                    "text" if ext == ".txt" else "align" if ext == ".align" else None)
            if kind is not None:
                groups.setdefault((str(p.parent), p.stem), {}).setdefault(kind, p)
    out = []
    for (_, _stem), files in sorted(groups.items()):
        if "audio" not in files and "video" not in files and "text" not in files:
            continue  # a lone .align is no utterance
        anchor = files.get("audio") or files.get("video") or files["text"]
        rel = anchor.relative_to(root)
        speaker = rel.parts[0] if len(rel.parts) > 1 else default_speaker
        sentence = None
        if "text" in files:
            try:
                sentence = files["text"].read_text()
            except (OSError, UnicodeDecodeError) as exc:
                sentence = f"\0unreadable transcript ({exc})"
        out.append(SourceClip(str(rel.with_suffix("")), speaker, sentence, files.get("audio") or files.get("video"),
                              files.get("video"), files.get("align")))
    if not out:
        raise CorpusError(f"{root}: no utterance found (audio or video files with a <name>.txt transcript, "
                          f"or a manifest.jsonl / manifest.csv)")
    return out


# --- one clip -----------------------------------------------------------------------------

def convert(source: SourceClip, grammar: Grammar = NAVIR, *, video: str = "auto",
            spec: CorpusSpec = CorpusSpec(),
            detector: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[Clip, bool]:
    """Read one utterance as a clean :class:`Clip` at the model's rates and lip size.

    Args:
        video: ``auto``, ``face`` or ``lips`` (:data:`VIDEO_KINDS`).
        spec: the sample rate, frame rate and lip frame size clips are brought to (the synthetic
            corpus's, which the environment's observation expects).
        detector: face detector for :func:`navir_avsr.data.lipcrop.crop_lips` (default the Haar cascade).

    Returns:
        the clip (no lip frames when there is no video) and whether it has video.

    Raises:
        ClipRejected: with the reason (see the module docstring).
    """
    from .lipcrop import crop_lips, is_lip_crop

    if video not in VIDEO_KINDS:
        raise ValueError(f"video must be one of {VIDEO_KINDS}, got {video!r}")
    if source.sentence is None:
        raise ClipRejected("no transcript (a <name>.txt beside the audio, or a manifest sentence)")
    if source.sentence.startswith("\0"):
        raise ClipRejected(source.sentence[1:])
    sentence = normalise_transcript(source.sentence)
    try:
        grammar.validate(sentence)
    except GrammarError as exc:
        raise ClipRejected(f"transcript outside the grammar: {exc}") from None
    if source.audio is None:
        raise ClipRejected("no audio file")
    sr, fps, size = spec.sample_rate, float(spec.fps), tuple(spec.frame_size)
    try:
        audio = read_any_audio(source.audio, sr)
    except MediaError as exc:
        raise ClipRejected(str(exc)) from None
    rms = float(np.sqrt(np.mean(np.square(audio, dtype=np.float64))))
    if rms < FeatureConfig.silence_rms:
        raise ClipRejected(f"audio is silent (RMS {rms:.1e}): check the microphone")
    meta: dict[str, Any] = {"source": {"name": source.name, "audio": str(source.audio),
                                       "video": None if source.video is None else str(source.video)}}
    if source.video is None:
        frames = np.zeros((0, *size), np.uint8)
    else:
        try:
            raw, src_fps = read_video(source.video, gray=True)
        except MediaError as exc:
            raise ClipRejected(str(exc)) from None
        a_s, v_s = audio.size / sr, len(raw) / src_fps
        if abs(a_s - v_s) > MAX_MISMATCH_S:
            raise ClipRejected(f"audio lasts {a_s:.2f} s but the video {v_s:.2f} s ({len(raw)} frames at "
                               f"{src_fps:g} fps); they must cover the same utterance")
        raw = resample_frames(raw, src_fps, fps)
        meta.update(source_fps=round(float(src_fps), 3), source_frame_size=[int(raw.shape[1]), int(raw.shape[2])])
        is_lips = video == "lips" or (video == "auto" and is_lip_crop(raw.shape[1:], size))
        if is_lips:
            import cv2

            interp = cv2.INTER_AREA if raw.shape[2] > size[1] else cv2.INTER_LINEAR
            frames = np.stack([cv2.resize(f, (size[1], size[0]), interpolation=interp) for f in raw])
            meta["lip_crop"] = "given"
        else:
            frames, crop = crop_lips(raw, size=size, detector=detector)
            found, searched = (int(x) for x in crop["face_detections"].split("/"))
            if crop["lip_crop"] != "haar" or found < MIN_FACE_SHARE * searched:
                raise ClipRejected(f"face not found: a face in {found} of the {searched} frames searched "
                                   f"(a lip-crop video needs video='lips')")
            meta.update(crop)
    words = ()
    if source.align is not None:
        try:
            words = tuple(read_align(source.align))
        except (MediaError, OSError, UnicodeDecodeError) as exc:
            raise ClipRejected(f"unreadable alignment: {exc}") from None
    clip = Clip(audio=audio, sample_rate=sr, frames=frames, fps=fps, sentence=sentence, words=words,
                speaker=source.speaker, meta=meta)
    return clip, source.video is not None


# --- the whole folder ----------------------------------------------------------------------

def import_folder(src: str | os.PathLike, out: str | os.PathLike, *, grammar: Grammar = NAVIR,
                  strict: bool = False, video: str = "auto", speaker: str | None = None,
                  detector: Callable[[np.ndarray], np.ndarray] | None = None, progress: bool = True,
                  on_reject: Callable[[str, str], None] | None = None) -> ImportReport:
    """Import every utterance under ``src`` into the folder corpus ``out``.

    Args:
        grammar: the language transcripts must belong to.
        strict: stop at the first bad clip (:class:`ClipRejected`) instead of skipping it.
        video: how videos are read (:data:`VIDEO_KINDS`).
        speaker: the speaker of files directly in ``src`` (default: ``src``'s name).
        on_reject: called with ``(clip name, reason)`` for each skipped clip, as it happens.

    Raises:
        CorpusError: ``src`` holds no utterance, ``out`` is something else than a folder corpus,
            no clip was usable, or (``strict``) a clip was bad, as :class:`ClipRejected`
            naming the clip.  Nothing is readable at ``out`` after an error.
    """
    from tqdm.auto import tqdm

    from .folder import FolderCorpusWriter

    if video not in VIDEO_KINDS:
        raise CorpusError(f"video must be one of {VIDEO_KINDS}, got {video!r}")
    src, out = Path(src), Path(out)
    sources = find_sources(src, speaker=speaker)
    if out.resolve() == src.resolve():
        raise CorpusError(f"--out {out} is the input folder; write the corpus somewhere else")
    writer = FolderCorpusWriter(out, grammar)
    report = ImportReport(out)
    for source in tqdm(sources, desc="import", unit="clip", disable=not progress):
        try:
            clip, has_video = convert(source, grammar, video=video, detector=detector)
        except ClipRejected as exc:
            if strict:
                raise ClipRejected(f"{source.name}: {exc}") from None
            report.rejected.append({"clip": source.name, "reason": str(exc)})
            if on_reject is not None:
                on_reject(source.name, str(exc))
            continue
        writer.add(writer.unique_id(source.speaker, Path(source.name).name), clip, has_video=has_video,
                   source=clip.meta.get("source"))
        report.imported += 1
    writer.finish(rejected=report.rejected, info={"source": str(src.resolve())})
    report.speakers = sorted({r["speaker"] for r in writer.rows})
    return report
