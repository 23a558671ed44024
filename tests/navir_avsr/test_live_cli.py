"""``navir listen``: the command line on exported clips played as one stream (the shipped model), on fake
devices, and without devices; and the scoring of bench/listen.py."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main as navir
from navir_avsr.data.corpus import Corpus, CorpusSpec
from navir_avsr.data.export import export_split
from navir_avsr.model.recognizer import shipped_models
from tests.record_fakes import FakeSoundDevice, FakeVideoCapture
from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]
needs_av = pytest.mark.skipif("av" not in shipped_models(), reason="the av model is not shipped here")


@pytest.fixture(scope="module")
def bench():
    """bench/listen.py as a module (bench/ is not a package)."""
    module = load_script("bench/listen.py", "bench_listen")
    return module


@pytest.fixture(scope="module")
def stream(tmp_path_factory, bench):
    """Three unseen-speaker clips, exported (``navir corpus export``'s writer) and joined into one stream."""
    root = tmp_path_factory.mktemp("listen")
    corpus = Corpus(CorpusSpec(), cache_dir=root / "cache")
    export_split(corpus, "test", 3, root / "clips", seed=3, progress=False, sheet=False)
    joined = bench.ls.join(bench.ls.read_exported(root / "clips"), np.random.default_rng(0), (0.8, 0.8))
    bench.ls.save(root, joined.audio, joined.frames)
    return root, joined.truth


def lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.strip()]


@needs_av
def test_listen_from_a_stream_of_exported_clips_finds_each_command(stream, bench, capsys):
    root, truth = stream
    assert navir(["listen", "--from", str(root / "stream.wav"), "--video", str(root / "stream.mp4")]) == 0
    cap = capsys.readouterr()
    out = lines(cap.out)
    heard = [d for d in out if "sentence" in d]
    score = bench.match(truth, heard)
    assert score["found"] == 3 and score["false_alarms"] == 0 and score["command_accuracy"] == 1.0
    for d, t in zip(heard, truth):
        assert set(d) == {"sentence", "command", "score", "reliable", "confirm", "why", "latency_ms", "t_start",
                          "t_end", "lips"}
        assert t["speech_start"] - 0.1 < d["t_start"] and d["t_end"] < t["speech_end"] + 0.1
        assert d["confirm"] is (not d["reliable"]) and d["lips"] == 1.0
    assert "listening to" in cap.err and "3 commands heard" in cap.err


def test_the_bench_scores_missed_doubled_and_stray_commands(bench):
    truth = [{"clip_start": 0.0, "clip_end": 2.0, "speech_end": 1.8, "command": {"verb": "a"}},
             {"clip_start": 3.0, "clip_end": 5.0, "speech_end": 4.6, "command": {"verb": "b"}},
             {"clip_start": 6.0, "clip_end": 8.0, "speech_end": 7.5, "command": {"verb": "c"}}]

    def h(t0, t1, verb, latency=70.0):
        return {"t_start": t0, "t_end": t1, "command": {"verb": verb}, "latency_ms": latency, "confirm": False}

    s = bench.match(truth, [h(0.2, 1.81, "a"), h(3.2, 4.0, "b"), h(4.1, 4.6, "x"), h(9.0, 9.5, "c")])
    assert (s["found"], s["missed"], s["split_into_several"], s["false_alarms"]) == (1, 1, 1, 1)
    assert s["command_accuracy"] == pytest.approx(1 / 3, abs=1e-4)
    assert s["latency_ms"]["median"] == pytest.approx(80.0)  # 70 ms after the listener's end, 10 ms after the truth


def test_no_microphone_says_so_and_how_to_go_on(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    assert navir(["listen"]) == 2
    err = capsys.readouterr().err
    assert "no microphone found" in err and 'pip install "navir[record]"' in err and "--from" in err
    monkeypatch.setitem(sys.modules, "sounddevice", FakeSoundDevice(None))  # PortAudio, but no input device
    assert navir(["listen", "--model", "audio"]) == 2
    assert "no microphone found" in capsys.readouterr().err


def test_bad_combinations_are_refused_before_any_work(stream, capsys):
    root, _ = stream
    wav = str(root / "stream.wav")
    assert navir(["listen", "--from", wav]) == 2  # the av model reads lips; a WAV has none
    assert "reads lips" in capsys.readouterr().err
    assert navir(["listen", "--from", wav, "--model", "audio", "--push-to-talk"]) == 2
    assert "--realtime" in capsys.readouterr().err
    assert navir(["listen", "--video", str(root / "stream.mp4")]) == 2
    assert "--from" in capsys.readouterr().err
    assert navir(["listen", "--from", str(root / "nope.wav"), "--model", "audio"]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.skipif("video" not in shipped_models(), reason="the video model is not shipped here")
def test_nothing_is_said_to_the_operator_before_the_recording_proves_readable(tmp_path, capsys):
    """A recording that opens but whose sound cannot be read (a video without a sound track) is refused
    before "speak a command" is said: the error is the only line."""
    import numpy as np

    from navir_avsr.media.io import write_video

    silent = tmp_path / "silent.mp4"
    write_video(silent, np.full((25, 44, 88), 120, np.uint8), 25)
    assert navir(["listen", "--from", str(silent), "--model", "video"]) == 2
    err = capsys.readouterr().err
    assert "no sound track" in err and "listening to" not in err and "speak a command" not in err


def test_listen_on_fake_devices_until_the_time_is_up(stream, monkeypatch, capsys):
    """The microphone and camera path end to end: sounddevice and cv2 replaced by fakes of their APIs."""
    root, truth = stream
    sd = FakeSoundDevice(root / "stream.wav", rates=(44100, 48000))  # a card that refuses 16 kHz
    monkeypatch.setitem(sys.modules, "sounddevice", sd)
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", FakeVideoCapture.factory(root / "stream.mp4"))
    seconds = truth[-1]["clip_end"] + 0.8
    assert navir(["listen", "--model", "audio", "--seconds", f"{seconds:.2f}"]) == 0
    out = lines(capsys.readouterr().out)
    assert [d["sentence"] for d in out if "sentence" in d]  # heard through the fake microphone
    assert sd.streams and all(s.closed for s in sd.streams)  # and the device released
    assert navir(["listen", "--seconds", "2", "--camera", "3"]) == 2  # the av model needs a camera that is there
    assert "no camera at 3" in capsys.readouterr().err


def test_open_source_says_what_is_missing(stream, monkeypatch):
    """navir_avsr.live.open_source, which both listening commands open their stream with."""
    from navir_avsr.errors import NavirError
    from navir_avsr.live import DeviceSource, FileSource, LiveError, SourceError, device_spec, open_source

    root, _ = stream
    src = open_source(root / "stream.wav", root / "stream.mp4")
    assert isinstance(src, FileSource) and src.has_video and not src.realtime
    for kwargs, missing, needle in [
        ({"path": root / "nope.wav"}, None, "no such file"),
        ({"path": root / "stream.wav", "keys": sys.stdin}, None, "--realtime"),
        ({"video": root / "stream.mp4"}, None, "go with a recording"),
    ]:
        with pytest.raises(SourceError, match=needle) as info:
            open_source(**kwargs)
        assert info.value.missing is missing and isinstance(info.value, LiveError) and isinstance(info.value,
                                                                                                  NavirError)
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # not installed
    with pytest.raises(SourceError, match=r'no microphone found: .*pip install "navir\[record\]"') as info:
        open_source(camera=None)
    assert info.value.missing == "sounddevice"
    monkeypatch.setitem(sys.modules, "sounddevice", FakeSoundDevice(None))  # PortAudio, but no input device
    with pytest.raises(SourceError, match="no microphone found") as info:
        open_source(camera=None)
    assert info.value.missing == "microphone"
    sd = FakeSoundDevice(root / "stream.wav")
    monkeypatch.setitem(sys.modules, "sounddevice", sd)
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", FakeVideoCapture.factory(root / "stream.mp4"))
    with pytest.raises(SourceError, match="no camera at 3") as info:
        open_source(camera="3")  # typed as text: an index
    assert info.value.missing == "camera" and sd.streams[-1].closed
    src = open_source(device="0", camera="0")
    try:
        assert isinstance(src, DeviceSource) and src.has_video and src.camera_index == 0
    finally:
        src.close()
    assert [device_spec(t) for t in ("2", " -1 ", "USB mic", "/dev/video2", None, 4)] == \
        [2, -1, "USB mic", "/dev/video2", None, 4]
