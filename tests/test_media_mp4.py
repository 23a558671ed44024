"""The one MP4 writer (navir_avsr.media.mp4) and write_video on it: same input, same bytes; atomic; its errors.

tests/data/mp4/ holds files written by the two writers this one replaced (agents.mp4.Mp4Writer
and the old body of write_video) from the inputs below, with the PyAV version that wrote them
(reference.json): with that PyAV the new writer must reproduce them byte for byte.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.media.io import MediaError, read_any_audio, read_video, write_video
from navir_avsr.media.mp4 import AUDIO_FRAME, Mp4Writer

REFERENCE = Path(__file__).parent / "data" / "mp4"


def frames(t: int, h: int, w: int, rgb: bool = True, seed: int = 0) -> np.ndarray:
    """A textured image scrolling one pixel a frame (so the encoder has motion to code)."""
    base = np.random.default_rng(seed).integers(0, 255, (h, w, 3) if rgb else (h, w), dtype=np.uint8)
    return np.stack([np.roll(base, k, axis=1) for k in range(t)])


def tone(n: int, seed: int = 1) -> np.ndarray:
    t = np.arange(n) / 16000
    return (0.3 * np.sin(2 * np.pi * 440 * t)
            + 0.05 * np.random.default_rng(seed).standard_normal(n)).astype(np.float32)


def write_cases(write_video, writer_cls, out: Path) -> None:
    """Every reference case, written with the given write_video and streaming writer class.

    Frames are 128 px wide (odd ones padded to it): then no plane of the yuv420p picture has
    padding bytes, which FFmpeg leaves uninitialised and x264 may read (narrower frames can then
    encode differently from one call to the next, with the old writers as with this one).
    """
    write_video(out / "clip_gray_odd.mp4", frames(6, 21, 127, rgb=False), 25)
    write_video(out / "clip_rgb_audio.mp4", frames(5, 16, 128, seed=2), 25, audio=tone(3000), sample_rate=16000)
    with writer_cls(out / "episode.mp4", 128, 32, 25, audio_rate=16000) as w:
        w.write_audio(tone(2000, seed=3))
        for f in frames(8, 32, 128, seed=4):
            w.write_frame(f)
    w = writer_cls(out / "episode_silent.mp4", 128, 16, 30)
    for f in frames(4, 16, 128, seed=5):
        w.write_frame(f)
    w.finish()


def test_same_input_gives_the_same_bytes_as_the_writers_it_replaced(tmp_path):
    import av

    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        write_cases(write_video, Mp4Writer, d)
    names = sorted(p.name for p in a.iterdir())
    assert names == ["clip_gray_odd.mp4", "clip_rgb_audio.mp4", "episode.mp4", "episode_silent.mp4"]
    for name in names:  # deterministic: twice the same input, twice the same file
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ref = json.loads((REFERENCE / "reference.json").read_text())
    if av.__version__ != ref["av"]:
        pytest.skip(f"references written with PyAV {ref['av']}, this is {av.__version__} (another FFmpeg)")
    for name in names:
        # The episode writer lets x264 pick its thread count from the CPUs, which changes its bytes.
        if name.startswith("episode") and os.cpu_count() != ref["cpu_count"]:
            continue
        assert (a / name).read_bytes() == (REFERENCE / name).read_bytes(), name


def test_write_video_round_trip_and_sound_track(tmp_path):
    p = tmp_path / "c.mp4"
    write_video(p, frames(5, 16, 128, seed=2), 25, audio=tone(3000), sample_rate=16000)
    back, fps = read_video(p, gray=False)
    assert back.shape == (5, 16, 128, 3) and fps == 25
    assert read_any_audio(p).size >= 3000
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.mp4"]  # written under a temporary name, renamed
    with pytest.raises(MediaError, match="sample_rate"):
        write_video(tmp_path / "d.mp4", frames(2, 16, 16), 25, audio=tone(100))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.mp4"]


def test_episode_writer_is_atomic_and_checks_its_input(tmp_path):
    p = tmp_path / "sub" / "ep.mp4"
    w = Mp4Writer(p, 32, 32, 25, audio_rate=16000)
    assert w.tmp_path.parent == p.parent and w.tmp_path.name.startswith(".ep.mp4.") and w.tmp_path.name.endswith(".tmp")
    with pytest.raises(ValueError, match="uint8"):
        w.write_frame(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(ValueError, match="delay"):
        w.write_audio(tone(100), delay=-1)
    w.write_audio(tone(2000))
    with pytest.raises(RuntimeError, match="once"):
        w.write_audio(tone(10))
    for f in frames(3, 32, 32):
        w.write_frame(f)
    assert not p.exists() and w.tmp_path.exists()  # nothing under the target name until finish()
    assert w.finish() == p and w.closed and not w.tmp_path.exists()
    assert read_video(p, gray=False)[0].shape == (3, 32, 32, 3)
    assert w.frames == 3 and w.audio_samples == 2000

    with pytest.raises(RuntimeError, match="user code"):
        with Mp4Writer(tmp_path / "gone.mp4", 32, 32, 25) as w2:
            w2.write_frame(frames(1, 32, 32)[0])
            raise RuntimeError("user code failed")
    with pytest.raises(RuntimeError, match="no video frames"):
        Mp4Writer(tmp_path / "empty.mp4", 32, 32, 25).finish()
    with pytest.raises(RuntimeError, match="without audio"):
        with Mp4Writer(tmp_path / "silent.mp4", 32, 32, 25) as w3:
            w3.write_audio(tone(10))
    for bad in ((31, 32, 25), (32, 0, 25), (32, 32, 0)):
        with pytest.raises(ValueError):
            Mp4Writer(tmp_path / "bad.mp4", *bad)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["sub"]  # no video, no temporary file left behind


def test_sound_after_the_picture_and_a_delayed_track(tmp_path):
    """end_video() then write_audio(): the order write_video uses; ``delay`` starts the sound later."""
    p = tmp_path / "late.mp4"
    with Mp4Writer(p, 32, 32, 25, audio_rate=16000) as w:
        for f in frames(10, 32, 32):
            w.write_frame(f)
        w.end_video()
        with pytest.raises(RuntimeError, match="ended"):
            w.write_frame(frames(1, 32, 32)[0])
        w.write_audio(tone(4000), delay=AUDIO_FRAME)
    import av

    with av.open(str(p)) as c:
        first = next(c.demux(c.streams.audio[0]))
        assert first.pts == 0  # the encoder's priming frame now starts at t = 0: the sound is a frame late
    with Mp4Writer(tmp_path / "sync.mp4", 32, 32, 25, audio_rate=16000) as w:
        w.write_audio(tone(4000))
        for f in frames(10, 32, 32):
            w.write_frame(f)
    with av.open(str(tmp_path / "sync.mp4")) as c:
        assert next(c.demux(c.streams.audio[0])).pts == -AUDIO_FRAME  # priming before t = 0: in sync
