"""The fake capture device: a recording played as if a microphone and a camera delivered it.

``navir listen --from FILE`` hears through :class:`FileSource`: a WAV (or anything soundfile
reads) with an optional ``--video`` MP4 beside it, or one video file with a sound track.
Items come in the order a real device would make them available (an audio chunk once its
last sample is recorded, a frame once it is captured) and carry the file's own timestamps
(the audio's sample count, the video's presentation times), so a video that runs at another
rate, drops frames or starts late is placed where it belongs, as camera frames are.

* ``realtime=True`` paces the items on the host clock (a live demo, the operator's key);
* ``realtime=False`` (default) delivers them as fast as they are consumed; each item's ``host``
  is when it was handed over, so latency measured on the host clock still counts all the work
  done after the data was there.

Audio is streamed in ``chunk_s`` blocks (resampled on the fly to the recognizer's rate); a
sound track inside a video file is decoded whole first. Video is decoded frame by frame.
When the video ends before the audio, :class:`~navir_avsr.live.stream.DeviceLost` says so,
as an unplugged camera would; when it ends because the file is damaged, the notice says that
and where (the time decoding stopped, the stream, the byte where the MP4 breaks). A file
FFmpeg cannot open at all is refused when the source is made: corrupt, with where its MP4
box chain breaks (:func:`~navir_avsr.media.damage.mp4_damage`), or no recording.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from navir_avsr.media.damage import mp4_damage
from navir_avsr.media.spec import FPS, SAMPLE_RATE

from .keys import KeyReader
from .segment import FRAME_S
from .stream import AudioChunk, DeviceLost, Item, KeyPress, LiveError, VideoFrame

__all__ = ["FileSource"]


def _has_video(path: Path, role: str) -> bool:
    """Whether FFmpeg finds a picture in ``path``, the ``role`` (``"recording"``, ``"video"``) it plays.

    Raises:
        LiveError: FFmpeg cannot open it, and it is no sound file libsndfile reads either (a recording only): it
            is corrupt (where its MP4 box chain breaks, :func:`~navir_avsr.media.damage.mp4_damage`) or no
            recording at all. Telling that here keeps a damaged file from passing for one without a picture.
    """
    import av

    try:
        with av.open(str(path)) as c:
            return bool(c.streams.video)
    except (av.error.FFmpegError, OSError) as exc:
        reason = exc.strerror or str(exc)  # without the errno and the path, which the message gives once
    if role == "recording":
        import soundfile as sf

        try:
            sf.info(str(path))
            return False  # a sound file FFmpeg does not read: it has no picture
        except Exception:  # noqa: BLE001 - libsndfile's own error types
            pass
    damage = mp4_damage(path)
    if damage is not None:
        raise LiveError(f"{path}: the {role} is corrupt, FFmpeg cannot open it ({reason}): {damage}")
    raise LiveError(f"{path}: not a {role} FFmpeg{' or libsndfile' if role == 'recording' else ''} can read "
                    f"({reason})")


class FileSource:
    """Plays ``path`` (and ``video``) as a live stream; see the module docstring.

    Args:
        path: the sound (WAV, FLAC, ...), or a video file with a sound track.
        video: the video to play beside it (default: ``path`` itself if it has a picture).
        realtime: pace the items on the host clock.
        chunk_s: audio block length (a microphone's block).
        keys: a text stream whose lines are push-to-talk presses (needs ``realtime``).
        key_times: push-to-talk presses at these audio-clock times (a scripted operator).
        clock, sleep: the host clock and its sleep (tests pass fakes).

    Raises:
        LiveError: a missing or unreadable file (one that is corrupt is called so, with where it breaks, never a
            file without a picture), or ``keys`` without ``realtime``.
    """

    def __init__(self, path: str | os.PathLike, video: str | os.PathLike | None = None, *, realtime: bool = False,
                 chunk_s: float = FRAME_S, keys: TextIO | None = None, key_times: Sequence[float] = (),
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LiveError(f"{self.path}: no such file")
        if video is not None and not Path(video).is_file():
            raise LiveError(f"{video}: no such video file")
        if keys is not None and not realtime:
            raise LiveError("push-to-talk keys need a real-time replay (--realtime): the file plays faster than "
                            "anyone can press a key")
        if chunk_s <= 0:
            raise ValueError(f"chunk_s must be positive, got {chunk_s}")
        if video is not None:
            _has_video(Path(video), "video")  # opens, or is refused now rather than at the first frame
        has_own = _has_video(self.path, "recording")
        self.video = Path(video) if video is not None else (self.path if has_own else None)
        self.has_video = self.video is not None
        self.realtime = bool(realtime)
        self.name = str(self.path) + (f" + {self.video}" if self.video not in (None, self.path) else "")
        self.chunk = max(1, int(round(chunk_s * SAMPLE_RATE)))
        self.key_times = sorted(float(t) for t in key_times)
        self.clock, self.sleep = clock, sleep
        self._keys = keys
        self._closers: list[Callable[[], None]] = []
        self._video_damage: str | None = None  # where the picture's decoding failed, once it has

    # -- the streams ---------------------------------------------------------------------
    def _audio_blocks(self) -> Iterator[np.ndarray]:
        import soundfile as sf

        try:
            f = sf.SoundFile(str(self.path))
        except Exception:  # noqa: BLE001 - libsndfile's own error types; FFmpeg may still read it
            yield from self._audio_track()
            return
        self._closers.append(f.close)
        resampler = None
        if f.samplerate != SAMPLE_RATE:
            import soxr

            resampler = soxr.ResampleStream(f.samplerate, SAMPLE_RATE, 1, dtype="float32", quality="HQ")
        step = int(np.ceil(self.chunk * f.samplerate / SAMPLE_RATE))
        pending = np.zeros(0, np.float32)
        with f:
            while True:
                try:
                    block = f.read(step, dtype="float32", always_2d=True)
                except Exception as exc:  # noqa: BLE001
                    raise LiveError(f"{self.path}: unreadable audio ({exc})") from exc
                last = len(block) < step
                x = block.mean(axis=1).astype(np.float32) if len(block) else np.zeros(0, np.float32)
                if resampler is not None:
                    x = resampler.resample_chunk(x, last=last)
                pending = np.concatenate([pending, x])
                while len(pending) >= self.chunk or (last and len(pending)):
                    yield pending[:self.chunk]
                    pending = pending[self.chunk:]
                if last:
                    return

    def _audio_track(self) -> Iterator[np.ndarray]:
        from navir_avsr.media.io import MediaError, read_any_audio

        try:
            audio = read_any_audio(self.path, SAMPLE_RATE)
        except MediaError as exc:
            raise LiveError(str(exc)) from exc
        for i in range(0, len(audio), self.chunk):
            yield audio[i:i + self.chunk]

    def _frames(self) -> Iterator[tuple[float, np.ndarray]]:
        import av

        try:
            container = av.open(str(self.video))
        except (av.error.FFmpegError, OSError) as exc:
            raise LiveError(f"{self.video}: unreadable video ({exc})") from exc
        self._closers.append(container.close)
        with container:
            if not container.streams.video:
                raise LiveError(f"{self.video}: no picture in this file")
            stream = container.streams.video[0]
            # With the sound in the same file, its first sample is time 0; a separate video starts at its own 0.
            zero = 0.0
            if self.video == self.path and container.streams.audio:
                a = container.streams.audio[0]
                zero = float(a.start_time * a.time_base) if a.start_time is not None and a.time_base else 0.0
            rate = float(stream.average_rate or stream.base_rate or 25)
            t, failure = None, None
            try:
                for i, frame in enumerate(container.decode(stream)):
                    t = float(frame.time if frame.time is not None else i / rate) - zero
                    yield t, frame.to_ndarray(format="gray")
            except av.error.FFmpegError as exc:
                failure = exc.strerror or str(exc)  # a damaged tail: what decoded before is kept
            # The picture stops here, as a camera's would; a file that is cut or fails to decode says where, so
            # the notice does not pass a bad copy off as a lost camera.
            damage = mp4_damage(self.video)
            if failure is not None or damage is not None:
                after = f"after {t:.2f} s" if t is not None else "at its first frame"
                how = f"failed {after} ({failure})" if failure is not None else f"ends {after}"
                self._video_damage = (f"the video {self.video} is corrupt: decoding its stream #{stream.index} "
                                      f"({stream.codec_context.name}) {how}" + (f"; {damage}" if damage else ""))

    # -- playing -------------------------------------------------------------------------
    def __iter__(self) -> Iterator[Item]:
        host0 = self.clock()
        reader = KeyReader(self._keys, clock=self.clock) if self._keys is not None else None
        frames = self._frames() if self.has_video else iter(())
        nxt = next(frames, None)
        if self.has_video and nxt is None:
            raise LiveError(self._video_damage or f"{self.video}: no frame could be decoded")
        video_end: float | None = None  # set when the picture has run out
        period = 1.0 / FPS
        keys = list(self.key_times)
        pos = 0

        def at(t: float) -> float:
            if self.realtime:
                wait = host0 + t - self.clock()
                if wait > 0:
                    self.sleep(wait)
            return self.clock()

        for block in self._audio_blocks():
            t, end = pos / SAMPLE_RATE, (pos + len(block)) / SAMPLE_RATE
            while keys and keys[0] < end:
                k = keys.pop(0)
                yield KeyPress(k, at(k))
            while nxt is not None and nxt[0] < end:
                ft, img = nxt
                yield VideoFrame(ft, img, at(max(ft, 0.0)))
                nxt = next(frames, None)
                if nxt is not None:
                    period = max(nxt[0] - ft, 1e-3)
                else:
                    video_end = ft + period
            if video_end is not None and t > video_end + 2 * period:
                # The sound goes on without a picture (a file's last frame ends with its sound otherwise).
                yield DeviceLost("camera", video_end, at(t), self._video_damage
                                 or f"the video {self.video} ends at {video_end:.2f} s")
                video_end = None
            host = at(end)
            if reader is not None:
                for h in reader.poll():
                    yield KeyPress(max(0.0, h - host0), h)
            yield AudioChunk(t, block, host)
            pos += len(block)

    def close(self) -> None:
        for close in self._closers:
            try:
                close()
            except Exception:  # noqa: BLE001 - closing what may be closed already
                pass
        self._closers.clear()
