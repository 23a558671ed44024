"""The one MP4 writer (navir_avsr.media.mp4) and write_video on it: same input, same bytes; atomic; its errors.

tests/data/mp4/ holds files this writer wrote from the inputs below, with the PyAV version that
wrote them (reference.json): with that PyAV it must reproduce them byte for byte.
tests/data/mp4/previous_writer/ holds what the writer wrote before its encoding was made
deterministic (libswscale's conversion, x264's mbtree, threads from the CPU count): the files
of today must decode at least as close to the input frames.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.media.io import MediaError, read_any_audio, read_video, write_video
from navir_avsr.media.mp4 import AUDIO_FRAME, Mp4Writer

REFERENCE = Path(__file__).parents[1] / "data" / "mp4"
PREVIOUS = REFERENCE / "previous_writer"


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

    The inputs of ``previous_writer/`` too (so the two can be compared pixel by pixel).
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


# What each reference case holds: (file, the frames written, decode as gray, crop to (H, W)).
CASES = {
    "clip_gray_odd.mp4": (lambda: frames(6, 21, 127, rgb=False), True, (21, 127)),
    "clip_rgb_audio.mp4": (lambda: frames(5, 16, 128, seed=2), False, None),
    "episode.mp4": (lambda: frames(8, 32, 128, seed=4), False, None),
    "episode_silent.mp4": (lambda: frames(4, 16, 128, seed=5), False, None),
}


def test_same_input_gives_the_reference_bytes(tmp_path):
    import av

    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        write_cases(write_video, Mp4Writer, d)
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(CASES)
    for name in names:  # deterministic: twice the same input, twice the same file
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ref = json.loads((REFERENCE / "reference.json").read_text())
    if av.__version__ != ref["av"]:
        pytest.skip(f"references written with PyAV {ref['av']}, this is {av.__version__} (another FFmpeg)")
    for name in names:  # whatever the CPU count: the thread count is fixed
        assert (a / name).read_bytes() == (REFERENCE / name).read_bytes(), name


def test_decoded_pixels_are_within_the_previous_writers_error(tmp_path):
    """Deterministic encoding changed the bytes, not the pictures: each case decodes at least as close
    to its input frames as the previous writer's file did (mean and peak error), and the sound is the same."""
    write_cases(write_video, Mp4Writer, tmp_path)
    for name, (make, gray, size) in CASES.items():
        src = make().astype(int)
        now = read_video(tmp_path / name, gray=gray, size=size)[0].astype(int)
        before = read_video(PREVIOUS / name, gray=gray, size=size)[0].astype(int)
        assert now.shape == before.shape == src.shape, name
        err_now, err_before = np.abs(now - src), np.abs(before - src)
        assert err_now.mean() <= err_before.mean(), (name, err_now.mean(), err_before.mean())
        assert err_now.max() <= err_before.max() + 8, (name, err_now.max(), err_before.max())
        assert np.abs(now - before).mean() <= 2 * err_before.mean()  # the same picture
        if name in ("clip_rgb_audio.mp4", "episode.mp4"):
            np.testing.assert_array_equal(read_any_audio(tmp_path / name), read_any_audio(PREVIOUS / name))


def _dirty_heap(seed: int) -> None:
    """Allocate and free buffers full of random bytes, so memory a library leaves uninitialised holds
    something else at each call (an encoder that read such memory would then encode differently)."""
    rng = np.random.default_rng(seed)
    junk = [rng.integers(0, 256, int(n), dtype=np.uint8) for n in rng.integers(64, 1 << 16, 300)]
    del junk


# (height, width, gray) of the frames: widths whose yuv420p lines FFmpeg pads (24, 30, 33 -> 34),
# the lip clip (44 x 88 gray), and an episode frame (360 x 480 RGB).
DETERMINISM_SIZES = [(24, 24, True), (30, 30, True), (33, 33, True), (44, 88, True), (360, 480, False)]


def test_the_same_frames_give_the_same_bytes_every_time(tmp_path):
    for h, w, gray in DETERMINISM_SIZES:
        clip = frames(10, h, w, rgb=not gray)
        seen = set()
        for k in range(6):
            _dirty_heap(k)
            p = tmp_path / f"{h}x{w}.mp4"
            if gray:
                write_video(p, clip, 25)
            else:  # the episode writer, with a sound track
                with Mp4Writer(p, w, h, 25, audio_rate=16000) as writer:
                    writer.write_audio(tone(8000, seed=h))
                    for f in clip:
                        writer.write_frame(f)
            seen.add(p.read_bytes())
        assert len(seen) == 1, f"{h}x{w}: {len(seen)} different files from 6 encodings of the same frames"
    for threads in (2, 3):  # any fixed thread count is as repeatable
        outs = set()
        for k in range(3):
            _dirty_heap(k)
            with Mp4Writer(tmp_path / "t.mp4", 480, 360, 25, threads=threads) as writer:
                for f in frames(6, 360, 480, seed=threads):
                    writer.write_frame(f)
            outs.add((tmp_path / "t.mp4").read_bytes())
        assert len(outs) == 1, threads


_ENCODE = """
import os, sys
import numpy as np
from navir_avsr.media.io import write_video
from navir_avsr.media.mp4 import Mp4Writer
if sys.argv[2] == "one":
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
out = sys.argv[1]
rng = np.random.default_rng(7)
base = rng.integers(0, 255, (360, 480, 3), dtype=np.uint8)
with Mp4Writer(os.path.join(out, "episode.mp4"), 480, 360, 25) as w:
    for k in range(8):
        w.write_frame(np.roll(base, 3 * k, axis=1))
write_video(os.path.join(out, "lips.mp4"), rng.integers(0, 255, (10, 44, 88), dtype=np.uint8), 25)
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs at least two CPUs to compare one against all")
def test_the_bytes_do_not_depend_on_the_cpu_count(tmp_path):
    import subprocess
    import sys

    for cpus in ("one", "all"):
        (tmp_path / cpus).mkdir()
        subprocess.run([sys.executable, "-c", _ENCODE, str(tmp_path / cpus), cpus], check=True, timeout=300)
    for name in ("episode.mp4", "lips.mp4"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "all" / name).read_bytes(), name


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
    for threads in (0, None, 1.5):
        with pytest.raises(ValueError, match="threads"):
            Mp4Writer(tmp_path / "bad.mp4", 32, 32, 25, threads=threads)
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
