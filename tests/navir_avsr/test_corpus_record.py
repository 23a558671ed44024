"""``navir corpus record``: a guided session on a fake camera and microphone fed from files."""

import json
import sys
import time

import numpy as np
import pytest
import soundfile as sf

from agents.cli import main as navir
from navir_avsr.data import record
from navir_avsr.data.folder import FolderCorpus
from navir_avsr.data.importer import import_folder
from navir_avsr.data.record import Microphone, RecordingError, open_devices, prompts, record_session
from navir_avsr.lang.grammar import GRID, NAVIR
from navir_avsr.media.io import read_video, write_video
from tests.fixtures_grid import face_frames
from tests.record_fakes import FakeSoundDevice, FakeVideoCapture


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    root = tmp_path_factory.mktemp("devices")
    rng = np.random.default_rng(0)
    rate = 44100
    t = np.arange(4 * rate) / rate
    # A chirp with noise: every stretch of it is unique, so a recording can be found in it.
    voice = 0.3 * np.sin(2 * np.pi * (150 + 60 * t) * t) + 0.02 * rng.standard_normal(t.size)
    sf.write(str(root / "mic.wav"), voice.astype(np.float32), rate, subtype="FLOAT")
    write_video(root / "cam.mp4", face_frames(288, 360), 25)
    return root / "mic.wav", root / "cam.mp4"


def devices(media, **kw):
    wav, mp4 = media
    return open_devices(camera=0, sounddevice=FakeSoundDevice(wav), capture_class=FakeVideoCapture.factory(mp4), **kw)


def answers(*replies):
    it = iter(replies)
    asked = []

    def ask(prompt):
        asked.append(prompt)
        return next(it)

    return ask, asked


def test_prompts_are_a_seeded_sample_of_the_grammar():
    a = prompts(NAVIR, 20, seed=3)
    assert a == prompts(NAVIR, 20, seed=3) and a != prompts(NAVIR, 20, seed=4)
    assert len(set(a)) == 20 and all(NAVIR.is_complete(s.split()) for s in a)
    assert len(prompts(NAVIR, 500)) == len(NAVIR)
    assert all(GRID.is_complete(s.split()) for s in prompts(GRID, 5))


def test_session_writes_what_import_reads(media, tmp_path):
    mic, cam = devices(media)
    sentences = ["grab the mouse", "go home", "spin the battery clockwise"]
    ask, asked = answers("", "s", "")
    lines = []
    try:
        summary = record_session(tmp_path / "rec", sentences, speaker="ann", microphone=mic, camera=cam, seconds=1.0,
                                 ask=ask, say=lines.append)
    finally:
        mic.close(), cam.close()
    assert summary["recorded"] == 2 and summary["skipped"] == 1 and len(asked) == 3
    assert any('Say: "go home"' in line for line in lines)
    folder = tmp_path / "rec" / "ann"
    assert sorted(p.name for p in folder.iterdir()) == ["ann-000.mp4", "ann-000.txt", "ann-000.wav",
                                                        "ann-002.mp4", "ann-002.txt", "ann-002.wav"]
    assert (folder / "ann-002.txt").read_text().strip() == "spin the battery clockwise"

    # The audio is exactly 1 s and a contiguous stretch of what the microphone played (blocks copied, in order).
    rec, rate = sf.read(str(folder / "ann-000.wav"), dtype="float32")
    assert rate == 16000 and rec.shape == (16000,)
    played = FakeSoundDevice(media[0]).source_at(16000)
    played = np.clip(np.concatenate([played, played]), -1, 1)
    q = np.round(played * 32767) / 32767  # the WAV is 16-bit
    starts = np.flatnonzero(np.abs(q[: len(q) // 2] - rec[0]) < 1e-4)
    assert any(np.allclose(q[s:s + rec.size], rec, atol=2e-4) for s in starts)

    # The video covers the same second: frames / duration is the camera's rate.
    frames, fps = read_video(folder / "ann-000.mp4", gray=True)
    assert abs(len(frames) / fps - 1.0) < 0.2 and 20 <= fps <= 30

    report = import_folder(tmp_path / "rec", tmp_path / "corpus", progress=False)
    assert report.imported == 2 and not report.rejected
    clips = [FolderCorpus(tmp_path / "corpus").load(it) for it in FolderCorpus(tmp_path / "corpus").items("all")]
    assert all(c.meta["lip_crop"] == "haar" and c.speaker == "ann" and c.frames.shape[1:] == (44, 88) for c in clips)


def test_a_second_run_goes_on_where_the_first_stopped(media, tmp_path):
    sentences = ["grab the mouse", "go home", "go up"]
    mic, cam = devices(media)
    try:
        ask, _ = answers("", "q")
        first = record_session(tmp_path, sentences, speaker="bo", microphone=mic, camera=cam, seconds=0.5, ask=ask,
                               say=lambda s: None)
        ask, asked = answers("", "")
        second = record_session(tmp_path, sentences, speaker="bo", microphone=mic, camera=cam, seconds=0.5, ask=ask,
                                say=lambda s: None)
    finally:
        mic.close(), cam.close()
    assert first["recorded"] == 1 and second["already_recorded"] == 1 and second["recorded"] == 2 and len(asked) == 2
    assert len(list((tmp_path / "bo").glob("*.txt"))) == 3


def test_audio_only_session(media, tmp_path):
    mic = Microphone(16000, sounddevice=FakeSoundDevice(media[0]))
    try:
        s = record_session(tmp_path, ["go home"], speaker="cy", microphone=mic, camera=None, seconds=0.5,
                           ask=lambda p: "", say=lambda s: None)
    finally:
        mic.close()
    assert s["recorded"] == 1 and sorted(p.suffix for p in (tmp_path / "cy").iterdir()) == [".txt", ".wav"]


def test_no_devices_say_so(media, tmp_path, monkeypatch):
    wav, mp4 = media
    with pytest.raises(RecordingError, match="no usable microphone"):
        Microphone(16000, sounddevice=FakeSoundDevice(None))
    with pytest.raises(RecordingError, match="no usable microphone.*Invalid sample rate"):
        Microphone(8000, sounddevice=FakeSoundDevice(wav))
    sd = FakeSoundDevice(wav)
    with pytest.raises(RecordingError, match="no camera at 1"):
        open_devices(camera=1, sounddevice=sd, capture_class=FakeVideoCapture.factory(mp4))
    assert sd.streams[0].closed  # the microphone opened first is closed again
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    with pytest.raises(RecordingError, match=r'pip install "navir\[record\]"'):
        record.import_sounddevice()
    assert navir(["corpus", "record", "--out", str(tmp_path), "--speaker", "x", "--count", "2"]) == 2


def test_the_fakes_fail_like_the_real_apis(media):
    """Misuse the real sounddevice and cv2 would punish is punished here too (so the tests above mean something)."""
    wav, mp4 = media
    sd = FakeSoundDevice(wav)
    kept = []
    stream = sd.InputStream(samplerate=16000, channels=1, dtype="float32",
                            callback=lambda indata, frames, t, status: kept.append(indata))  # no copy
    stream.start()
    deadline = time.monotonic() + 10
    while len(kept) < 3 and time.monotonic() < deadline:
        time.sleep(0.001)
    stream.close()
    assert len(kept) >= 3
    assert all(np.isnan(k).all() for k in kept)  # the reused buffer, overwritten
    with pytest.raises(sd.PortAudioError, match="callback stream"):
        stream.read(256)
    with pytest.raises(sd.PortAudioError, match="Invalid stream pointer"):
        stream.start()
    with pytest.raises(sd.PortAudioError, match="channels"):
        sd.InputStream(samplerate=16000, channels=2, dtype="float32", callback=lambda *a: None)
    cap = FakeVideoCapture(0, video=mp4)
    ok, frame = cap.read()
    assert ok and frame.dtype == np.uint8 and frame.shape == (288, 360, 3)
    cap.release()
    assert cap.read() == (False, None)
    assert FakeVideoCapture(3, video=mp4).read() == (False, None)


def test_cli_record_with_fake_devices(media, tmp_path, monkeypatch, capsys):
    wav, mp4 = media
    monkeypatch.setattr(record, "import_sounddevice", lambda: FakeSoundDevice(wav))
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", FakeVideoCapture.factory(mp4))
    monkeypatch.setattr("builtins.input", lambda prompt: "")
    assert navir(["corpus", "record", "--out", str(tmp_path), "--speaker", "dee", "--count", "2",
                  "--seconds", "0.5"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["recorded"] == 2 and len(list((tmp_path / "dee").glob("*.mp4"))) == 2
