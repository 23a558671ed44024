"""navir_avsr.live sources: a file played as a live device, and the microphone + camera (through fakes
that keep sounddevice's and cv2.VideoCapture's contracts, tests/record_fakes.py)."""

import io
import sys
import time

import numpy as np
import pytest
import soundfile as sf

from navir_avsr.data.record import RecordingError
from navir_avsr.live import DeviceSource, FileSource, LiveError
from navir_avsr.live.stream import AudioChunk, DeviceBack, DeviceLost, KeyPress, VideoFrame
from navir_avsr.media.io import read_audio, write_video, write_wav
from navir_avsr.media.spec import LIP_SHAPE, SAMPLE_RATE
from tests.fixtures_grid import face_frames
from tests.record_fakes import FakeSoundDevice, FakeVideoCapture


def chirp(seconds: float, rate: int) -> np.ndarray:
    t = np.arange(int(seconds * rate)) / rate
    return (0.3 * np.sin(2 * np.pi * (200 + 300 * t) * t)).astype(np.float32)


def numbered_frames(n: int) -> np.ndarray:
    """Lip-sized frames whose brightness is 8 x their index (so a frame can be told by its picture)."""
    return np.stack([np.full(LIP_SHAPE, 8 * i % 256, np.uint8) for i in range(n)])


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    root = tmp_path_factory.mktemp("live-media")
    write_wav(root / "a.wav", chirp(2.0, SAMPLE_RATE), SAMPLE_RATE)
    sf.write(str(root / "a44.wav"), chirp(2.0, 44100), 44100, subtype="FLOAT")
    write_video(root / "lips.mp4", numbered_frames(50), 25)
    write_video(root / "short.mp4", numbered_frames(25), 25)  # 1 s of picture beside 2 s of sound
    write_video(root / "both.mp4", numbered_frames(50), 25, audio=chirp(2.0, SAMPLE_RATE), sample_rate=SAMPLE_RATE)
    write_video(root / "face.mp4", face_frames(288, 360), 25)
    sf.write(str(root / "mic.wav"), chirp(4.0, 48000), 48000, subtype="FLOAT")
    return root


def test_a_file_plays_as_a_device_would_deliver_it(media):
    items = list(FileSource(media / "a.wav", media / "lips.mp4"))
    chunks = [i for i in items if isinstance(i, AudioChunk)]
    frames = [i for i in items if isinstance(i, VideoFrame)]
    assert all(a.end == pytest.approx(b.t) for a, b in zip(chunks, chunks[1:]))  # the audio clock has no gap
    assert np.array_equal(np.concatenate([c.samples for c in chunks]), read_audio(media / "a.wav"))
    assert [f.t for f in frames] == pytest.approx(np.arange(50) / 25)  # the file's own timestamps
    assert [round(f.image[0, 0] / 8) for f in frames[:30]] == list(range(30))
    for idx, item in enumerate(items):  # a frame comes once it is captured: after the audio before it
        if isinstance(item, VideoFrame):
            before = [c for c in items[:idx] if isinstance(c, AudioChunk)]
            assert not before or before[-1].end <= item.t + 0.01
    assert not any(isinstance(i, DeviceLost) for i in items)
    hosts = [i.host for i in items]
    assert hosts == sorted(hosts)


def test_realtime_replay_paces_each_item_at_its_capture_time(media):
    now = [100.0]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    items = list(FileSource(media / "a.wav", media / "lips.mp4", realtime=True, clock=lambda: now[0], sleep=sleep))
    for i in items:
        due = i.end if isinstance(i, AudioChunk) else i.t
        assert i.host == pytest.approx(100.0 + due)
    assert sum(slept) == pytest.approx(2.0, abs=0.011)


def test_other_sample_rates_are_resampled_on_the_fly(media):
    chunks = [i for i in FileSource(media / "a44.wav") if isinstance(i, AudioChunk)]
    x = np.concatenate([c.samples for c in chunks])
    ref = read_audio(media / "a44.wav", SAMPLE_RATE)
    assert abs(len(x) - len(ref)) <= 160
    n = min(len(x), len(ref))
    assert np.corrcoef(x[:n], ref[:n])[0, 1] > 0.99


def test_a_video_that_ends_early_is_a_lost_camera_and_a_sound_track_is_read(media):
    lost = [i for i in FileSource(media / "a.wav", media / "short.mp4") if isinstance(i, DeviceLost)]
    assert len(lost) == 1 and lost[0].device == "camera" and lost[0].t == pytest.approx(1.0)
    src = FileSource(media / "both.mp4")
    items = list(src)
    assert src.has_video and sum(isinstance(i, VideoFrame) for i in items) == 50
    audio = np.concatenate([i.samples for i in items if isinstance(i, AudioChunk)])
    assert len(audio) / SAMPLE_RATE == pytest.approx(2.0, abs=0.15)  # AAC's priming and padding
    assert not FileSource(media / "a.wav").has_video


def test_scripted_key_presses_arrive_in_their_place(media):
    items = list(FileSource(media / "a.wav", key_times=[1.5, 0.5]))
    keys = [i for i, x in enumerate(items) if isinstance(x, KeyPress)]
    assert [items[i].t for i in keys] == [0.5, 1.5]
    for i in keys:  # before the chunk that holds the press, after the one before
        assert items[i + 1].t <= items[i].t < items[i + 1].end


def test_bad_files_and_keys_without_realtime_are_refused(media, tmp_path):
    with pytest.raises(LiveError, match="no such file"):
        FileSource(tmp_path / "nope.wav")
    with pytest.raises(LiveError, match="no such video"):
        FileSource(media / "a.wav", tmp_path / "nope.mp4")
    with pytest.raises(LiveError, match="--realtime"):
        FileSource(media / "a.wav", keys=io.StringIO("\n"))
    (tmp_path / "junk.wav").write_bytes(b"not a sound file at all")
    with pytest.raises(LiveError):
        list(FileSource(tmp_path / "junk.wav"))


def _first_half(src, dst):
    data = src.read_bytes()
    dst.write_bytes(data[:len(data) // 2])
    return len(data) // 2


def test_a_cut_recording_is_called_corrupt_and_where_not_a_file_without_video(media, tmp_path, capsys):
    # navir's own writer (H.264 + AAC, the index written after the media), cut in half as a copy that stopped
    size = _first_half(media / "both.mp4", tmp_path / "trunc.mp4")
    for args in ((tmp_path / "trunc.mp4",), (media / "a.wav", tmp_path / "trunc.mp4")):
        with pytest.raises(LiveError) as info:
            FileSource(*args)
        msg = str(info.value)
        assert "trunc.mp4: the " in msg and " is corrupt" in msg and "no video" not in msg
        assert "the 'mdat' box (the media) at byte 40 runs to byte" in msg and f"ends at byte {size}" in msg
        assert "no 'moov' box" in msg
    from agents.cli import main as navir

    assert navir(["listen", "--from", str(tmp_path / "trunc.mp4")]) == 2
    err = capsys.readouterr().err
    assert "trunc.mp4: the recording is corrupt" in err and "has no video" not in err


def test_a_video_cut_after_its_index_says_where_its_decoding_failed(media, tmp_path):
    from navir_avsr.media.mp4 import Mp4Writer

    with Mp4Writer(tmp_path / "fast.mp4", 96, 96, 25, faststart=True) as w:  # the index first: the start plays
        for i in range(50):
            w.write_frame(np.random.default_rng(i).integers(0, 256, (96, 96, 3), dtype=np.uint8))
    _first_half(tmp_path / "fast.mp4", tmp_path / "cut.mp4")
    items = list(FileSource(media / "a.wav", tmp_path / "cut.mp4"))
    frames = [i for i in items if isinstance(i, VideoFrame)]
    (lost,) = [i for i in items if isinstance(i, DeviceLost)]
    assert 0 < len(frames) < 50 and lost.device == "camera"
    assert f"cut.mp4 is corrupt: decoding its stream #0 (h264) failed after {frames[-1].t:.2f} s" in lost.detail
    assert "'mdat' box (the media)" in lost.detail


# -- the devices -------------------------------------------------------------------------------------------

def take(source, seconds: float, limit_s: float = 20.0, until=None) -> list:
    """Items of ``source`` until its audio clock reaches ``seconds`` (or ``until(items)``, or it ends)."""
    out, deadline = [], time.monotonic() + limit_s
    for item in source:
        out.append(item)
        done = until(out) if until else isinstance(item, AudioChunk) and item.end >= seconds
        if done or time.monotonic() > deadline:
            break
    return out


def test_missing_devices_say_what_is_missing(media, monkeypatch):
    with pytest.raises(RecordingError, match="no microphone found"):
        DeviceSource(sounddevice=FakeSoundDevice(None), camera=None)
    sd = FakeSoundDevice(media / "mic.wav")
    with pytest.raises(RecordingError, match="no camera at 1"):
        DeviceSource(sounddevice=sd, camera=1, capture_class=FakeVideoCapture.factory(media / "face.mp4"))
    assert sd.streams[-1].closed  # the microphone opened first is closed again
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    with pytest.raises(RecordingError, match=r'no microphone found: .*pip install "navir\[record\]"'):
        DeviceSource(camera=None)


def test_microphone_and_camera_on_one_audio_clock(media):
    # The fakes run about 20 times faster than real time, each at its own pace (their sleeps overshoot by
    # different shares): the two devices drift apart, as real ones do. Frames must be placed at the audio
    # time of their capture: their host spacing times the audio clock's rate against the host clock.
    sd = FakeSoundDevice(media / "mic.wav", rates=(48000,))  # a card that refuses 16 kHz
    src = DeviceSource(sounddevice=sd, camera=0, capture_class=FakeVideoCapture.factory(media / "face.mp4"))
    try:
        items = take(src, 3.0)
    finally:
        src.close()
    assert src.rate == 48000 and sd.streams[0].closed
    chunks = [i for i in items if isinstance(i, AudioChunk)]
    assert all(a.end == pytest.approx(b.t) for a, b in zip(chunks, chunks[1:]))
    audio = np.concatenate([c.samples for c in chunks])
    ref = sd.source_at(SAMPLE_RATE)[: len(audio)]
    assert np.corrcoef(audio[1000:], ref[1000:len(audio)])[0, 1] > 0.99  # resampled to 16 kHz, nothing lost
    rate = (chunks[-1].end - chunks[10].end) / (chunks[-1].host - chunks[10].host)
    assert rate > 5  # audio seconds per host second: the fake runs fast
    video = [f for f in items if isinstance(f, VideoFrame)]
    assert len(video) > 20
    span, host_span = video[-1].t - video[5].t, video[-1].host - video[5].host
    assert span == pytest.approx(rate * host_span, rel=0.1)  # host time used as audio time would be 1/rate
    assert chunks[0].t <= video[0].t and video[-1].t <= chunks[-1].end + 0.05


class UnpluggedCapture(FakeVideoCapture):
    """A camera unplugged after ``reads`` frames: read() fails from then on (as cv2 does), until reopened."""

    made = 0

    def __init__(self, index, *, video, reads: int = 10, **kw):
        super().__init__(index, video=video, **kw)
        UnpluggedCapture.made += 1
        self.limit = reads if UnpluggedCapture.made == 1 else 10**9

    def read(self, image=None):
        if self.reads >= self.limit:
            return False, None
        return super().read(image)


def test_a_camera_unplugged_mid_stream_is_reported_and_reopened(media):
    UnpluggedCapture.made = 0
    src = DeviceSource(sounddevice=FakeSoundDevice(media / "mic.wav"), camera=0, reopen_s=0.05,
                       capture_class=lambda i: UnpluggedCapture(i, video=media / "face.mp4"))
    def back_with_frames(items):
        kinds = [type(i).__name__ for i in items]
        return "DeviceBack" in kinds and kinds[kinds.index("DeviceBack"):].count("VideoFrame") >= 3

    try:
        items = take(src, 0, until=back_with_frames)
    finally:
        src.close()
    kinds = [type(i).__name__ for i in items if not isinstance(i, AudioChunk)]
    lost = kinds.index("DeviceLost")
    assert kinds[:lost] == ["VideoFrame"] * lost and lost <= 10
    assert "DeviceBack" in kinds[lost:] and kinds[-1] == "VideoFrame"
    event = next(i for i in items if isinstance(i, DeviceLost))
    assert event.device == "camera" and "stopped delivering" in event.detail
    assert any(isinstance(i, DeviceBack) for i in items)


def test_a_microphone_that_goes_silent_ends_the_stream(media):
    sd = FakeSoundDevice(media / "mic.wav")
    src = DeviceSource(sounddevice=sd, camera=None, mic_timeout_s=0.2, keys=io.StringIO("\n\n"))
    items = []
    try:
        for item in src:
            items.append(item)
            if isinstance(item, AudioChunk) and item.end > 1.0 and sd.streams[0].active:
                sd.streams[0].stop()  # the device is gone: no more callbacks
    finally:
        src.close()
    assert isinstance(items[-1], DeviceLost) and items[-1].device == "microphone"
    keys = [i for i in items if isinstance(i, KeyPress)]
    assert len(keys) == 2 and all(0 <= k.t <= 1.5 for k in keys)
