"""The recordings ``bench/listen.py`` plays to ``navir listen``: how each is built (its docstring says why).

* :func:`read_exported` / :func:`speak_chatter`: the utterances (exported command clips; chatter
  spoken by the unseen speakers), each as a :class:`Piece`;
* :func:`join`: utterances back to back from t = 0, seeded pauses of room tone and still lips;
* :func:`add_noise`: one noise track through a whole stream, at an SNR over the utterances;
* :func:`noise_alone`: noise and a still face, no speech;
* :func:`save` / :func:`load` / :func:`cut`: the stream's files, and an utterance cut back out of them.

Times are kept on the 25 fps frame grid: every piece spans whole frames (640 samples each), so a
clip's place in the stream is exact in both samples and frames.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navir_avsr.media.spec import FPS, SAMPLE_RATE

__all__ = ["SPF", "Piece", "Stream", "read_exported", "speak_chatter", "join", "speech_power", "add_noise",
           "noise_alone", "save", "load", "cut"]

#: Audio samples per video frame.
SPF = int(round(SAMPLE_RATE / FPS))


@dataclass
class Piece:
    """One utterance: audio (float32, 16 kHz), lip frames (uint8, T x H x W), word timings, what it is."""

    audio: np.ndarray
    frames: np.ndarray
    words: list[tuple[str, float, float]]
    record: dict


@dataclass
class Stream:
    """A joined recording and where each utterance lies in it (``truth``: times in s, frame indices)."""

    audio: np.ndarray
    frames: np.ndarray
    truth: list[dict]
    pauses_s: list[float] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        return len(self.frames) / FPS

    def spans(self) -> list[tuple[int, int]]:
        """Each utterance's sample range."""
        return [(t["frame_start"] * SPF, t["frame_end"] * SPF) for t in self.truth]


def salt(name: str) -> int:
    """A stable integer for a name (seeds one random stream per purpose)."""
    return zlib.crc32(name.encode())


def read_exported(clips_dir: Path) -> list[Piece]:
    """The clips of a ``navir corpus export`` folder, in manifest order."""
    from navir_avsr.media.io import read_audio, read_video

    lines = [json.loads(line) for line in (clips_dir / "manifest.jsonl").read_text().splitlines() if line.strip()]
    pieces = []
    for m in lines:
        audio = read_audio(clips_dir / m["files"]["wav"], SAMPLE_RATE)
        frames, _ = read_video(clips_dir / m["files"]["mp4"], gray=True)
        words = [tuple(w) for w in json.loads((clips_dir / m["files"]["json"]).read_text())["words"]]
        pieces.append(Piece(audio, frames, words, {"id": m["id"], "sentence": m["sentence"], "command": m["command"],
                                                   "speaker": m["speaker"]}))
    return pieces


def speak_chatter(seconds: float, seed: int, speakers: int = 8, mean_pause_s: float = 0.95) -> list[Piece]:
    """Chatter (:func:`navir_avsr.lang.chatter.chatter`, test split) spoken, lips and all, by the ``speakers``
    unseen speakers of ``navir corpus export --split test`` (its corpus defaults: 8, corpus seed 0), in turn,
    until the utterances and ``mean_pause_s`` after each fill ``seconds``."""
    from navir_avsr.lang.chatter import chatter, chatter_grammar
    from navir_avsr.speech.speakers import speaker_pool
    from navir_avsr.speech.synth import speak

    pool = chatter("test", seed=seed)
    grammar = chatter_grammar(pool)
    voices = speaker_pool("unseen", speakers, seed=0)
    pieces: list[Piece] = []
    total = 0.0
    while total < seconds:
        i = len(pieces)
        sentence, speaker = pool[i % len(pool)], voices[i % len(voices)]
        clip = speak(sentence, speaker, seed=seed * 100000 + i, grammar=grammar)
        words = [(w.word, w.start, w.end) for w in clip.words]
        pieces.append(Piece(clip.audio, clip.frames, words, {"id": f"chatter-{i:04d}", "sentence": sentence,
                                                             "command": None, "speaker": speaker.id}))
        total += clip.duration + mean_pause_s
    return pieces


def _room_tone(lead: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    # The background before the first word, mirrored end to end (no clicks) and started at random.
    loop = np.concatenate([lead, lead[::-1]])
    start = int(rng.integers(len(loop)))
    return np.resize(np.roll(loop, -start), n).astype(np.float32)


def _rest_lips(frames: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    # The face between words: the clip's own frames before its first word (or after its last), mirrored
    # end to end and started at random. The head keeps swaying and the camera's grain keeps changing, as
    # on a real face that says nothing; a frozen frame would make the mouth trivially still.
    loop = np.concatenate([frames, frames[::-1]]) if len(frames) > 1 else frames
    start = int(rng.integers(len(loop)))
    return np.resize(np.roll(loop, -start, axis=0), (n, *frames.shape[1:]))


def quiet_frames(p: Piece, before: bool) -> np.ndarray:
    # The lip frames wholly before the first word (before) or after the last (not before), at least one.
    if before:
        k = max(1, int(p.words[0][1] * FPS) - 1)
        return p.frames[:k]
    k = min(len(p.frames) - 1, int(math.ceil(p.words[-1][2] * FPS)) + 1)
    return p.frames[k:] if k < len(p.frames) else p.frames[-1:]


def _lead(p: Piece) -> np.ndarray:
    # The clip's own lead-in, up to a frame before its first word.
    return p.audio[: max(SPF, int(p.words[0][1] * SAMPLE_RATE) - SPF)]


def join(pieces: list[Piece], rng: np.random.Generator, pause_range: tuple[float, float] = (0.4, 1.5),
         tail_s: float = 1.5) -> Stream:
    """The pieces back to back, the first at t = 0 (only its own lead-in before its first word).

    After each piece a pause drawn uniformly from ``pause_range`` (rounded to whole frames), after the last
    ``tail_s``: room tone from the next piece's lead-in (the last piece's for the tail), and the lips of the
    next speaker's face before they speak (of the last piece's face after it spoke, for the tail), looped.
    """
    audio_parts, frame_parts, truth, pauses = [], [], [], []
    n = 0  # frames so far
    for i, p in enumerate(pieces):
        need = len(p.frames) * SPF  # the clip's audio made exactly as long as its frames
        audio = p.audio
        if len(audio) < need:
            audio = np.concatenate([audio, np.resize(audio[-SPF:][::-1], need - len(audio))])
        audio_parts.append(audio[:need].astype(np.float32))
        frame_parts.append(p.frames)
        t0 = n / FPS
        truth.append({**p.record, "clip_start": t0, "speech_start": t0 + p.words[0][1],
                      "speech_end": t0 + p.words[-1][2], "clip_end": t0 + len(p.frames) / FPS,
                      "frame_start": n, "frame_end": n + len(p.frames)})
        n += len(p.frames)
        last = i == len(pieces) - 1
        pause_s = tail_s if last else float(rng.uniform(*pause_range))
        k = max(1, int(round(pause_s * FPS)))
        nxt = p if last else pieces[i + 1]
        audio_parts.append(_room_tone(_lead(nxt), k * SPF, rng))
        frame_parts.append(_rest_lips(quiet_frames(nxt, before=not last), k, rng))
        pauses.append(k / FPS)
        n += k
    return Stream(np.concatenate(audio_parts), np.concatenate(frame_parts), truth, pauses[:-1])


def speech_power(stream: Stream) -> float:
    """Mean square of the stream's audio over its utterances' spans (the pauses left out)."""
    total, count = 0.0, 0
    for a, b in stream.spans():
        x = stream.audio[a:b].astype(np.float64)
        total += float(np.dot(x, x))
        count += b - a
    return total / count


def _draw(kind: str, n: int, seed: list[int]) -> tuple[np.ndarray, str | None]:
    """One ``kind`` track of ``n`` samples from generator ``seed``, and for ``machinery`` the class it drew
    (``MachineryNoise`` picks one class per draw: a whole stream hears one machine)."""
    from navir_avsr.speech.noise import MachineryNoise, noise_source

    source = noise_source(kind, split="test")
    machine = source.class_of(np.random.default_rng(seed)) if isinstance(source, MachineryNoise) else None
    track = source.sample(n, SAMPLE_RATE, np.random.default_rng(seed))
    return track.astype(np.float64), machine


def add_noise(stream: Stream, kind: str, snr_db: float, seed: int) -> tuple[np.ndarray, dict]:
    """The stream's audio with one ``kind`` noise track (test split) through all of it, and how it was mixed.

    As :func:`navir_avsr.speech.noise.mixing.mix_parts` does per clip, with the speech power taken over the
    utterances' spans: the noise scaled to that power over ``10**(snr_db/10)``, and speech and noise scaled
    down together (peak :data:`~navir_avsr.speech.noise.mixing.PEAK`) if the sum leaves [-1, 1]. The noise is
    drawn from ``seed`` and the kind alone, so the conditions of one kind share one realisation.
    """
    from navir_avsr.speech.noise.mixing import headroom

    s = stream.audio.astype(np.float64)
    noise, machine = _draw(kind, s.size, [seed, salt(kind)])
    ps = speech_power(stream)
    gain = math.sqrt(ps / (float(np.mean(noise * noise)) * 10.0 ** (snr_db / 10.0)))
    noise *= gain
    mixed = s + noise
    k = headroom(mixed)
    energies = [(float(np.dot(s[a:b], s[a:b])), float(np.dot(noise[a:b], noise[a:b]))) for a, b in stream.spans()]
    sp, npow = sum(e for e, _ in energies), sum(e for _, e in energies)
    per_clip = [10 * math.log10(es / en) for es, en in energies]
    info = {"noise": kind, "machine": machine, "snr_db": snr_db,
            "noise_rms": round(math.sqrt(float(np.mean(noise * noise))) * k, 5),
            "headroom_scale": round(k, 4),
            "snr_db_over_clips": round(10 * math.log10(sp / npow), 2),
            "snr_db_per_clip": {"min": round(min(per_clip), 2), "median": round(float(np.median(per_clip)), 2),
                                "max": round(max(per_clip), 2)}}
    return (mixed * k).astype(np.float32), info


def noise_alone(kind: str, power: float, seconds: float, face: np.ndarray, seed: int) -> tuple[Stream, dict]:
    """``seconds`` of ``kind`` noise at mean square ``power`` (headroom as :func:`add_noise`), and ``face``
    (lip frames of a face saying nothing, :func:`quiet_frames`) looped as between commands."""
    from navir_avsr.speech.noise.mixing import headroom

    n_frames = int(round(seconds * FPS))
    noise, machine = _draw(kind, n_frames * SPF, [seed, salt(f"{kind} alone")])
    noise *= math.sqrt(power / float(np.mean(noise * noise)))
    k = headroom(noise)
    info = {"noise": kind, "machine": machine, "power": round(power, 6), "noise_rms": round(math.sqrt(power) * k, 5),
            "headroom_scale": round(k, 4)}
    lips = _rest_lips(face, n_frames, np.random.default_rng([seed, salt("face alone")]))
    return Stream((noise * k).astype(np.float32), lips, []), info


def save(folder: Path, audio: np.ndarray | None = None, frames: np.ndarray | None = None) -> None:
    """``folder/stream.wav`` and/or ``folder/stream.mp4``."""
    from navir_avsr.media.io import write_video, write_wav

    folder.mkdir(parents=True, exist_ok=True)
    if audio is not None:
        write_wav(folder / "stream.wav", audio, SAMPLE_RATE)
    if frames is not None:
        write_video(folder / "stream.mp4", frames, FPS)


def load(wav: Path | None = None, mp4: Path | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A stream's files read back as the listener reads them (16-bit PCM, H.264)."""
    from navir_avsr.media.io import read_audio, read_video

    return (None if wav is None else read_audio(wav, SAMPLE_RATE),
            None if mp4 is None else read_video(mp4, gray=True)[0])


def cut(audio: np.ndarray, frames: np.ndarray, t: dict) -> tuple[np.ndarray, np.ndarray]:
    """The utterance ``t`` (a truth record) cut back out of a stream: [clip_start, clip_end] of both."""
    return audio[t["frame_start"] * SPF: t["frame_end"] * SPF], frames[t["frame_start"]: t["frame_end"]]
