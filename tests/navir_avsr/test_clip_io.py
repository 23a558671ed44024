"""Clip save/load and media reading: round trips, resampling, down-mixing, bad files."""

import json

import numpy as np
import pytest
import soundfile as sf

from navir_avsr.media.clip import Clip, WordSpan, read_align, write_align
from navir_avsr.media.io import MediaError, read_audio, read_video, write_video


def _clip(n_frames=30, seconds=1.2, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(16000 * seconds)) / 16000
    audio = (0.3 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
    # Smooth frames (H.264 keeps them close), with a moving bright bar.
    frames = np.full((n_frames, 44, 88), 90, np.uint8)
    for k in range(n_frames):
        frames[k, 10:30, 5 + 2 * k : 15 + 2 * k] = 200
    words = (WordSpan("grab", 0.10, 0.42), WordSpan("the", 0.42, 0.55), WordSpan("mouse", 0.55, 1.0))
    return Clip(audio, 16000, frames, 25.0, "grab the mouse", words, speaker="spk", meta={"seed": int(rng.integers(9))})


def test_clip_round_trip(tmp_path):
    clip = _clip()
    paths = clip.save(tmp_path, "c0")
    assert sorted(p.suffix for p in paths.values()) == [".align", ".json", ".mp4", ".wav"]
    back = Clip.load(tmp_path, "c0")
    assert back.sentence == clip.sentence and back.speaker == "spk"
    assert back.words == clip.words
    assert back.audio.shape == clip.audio.shape
    assert np.max(np.abs(back.audio - clip.audio)) < 1e-3  # 16-bit PCM
    assert back.frames.shape == clip.frames.shape
    # H.264 is lossy; the picture must still be the same picture.
    assert np.mean(np.abs(back.frames.astype(int) - clip.frames)) < 3.0
    assert json.loads(paths["json"].read_text())["n_frames"] == 30


def test_align_uses_grid_units(tmp_path):
    clip = _clip()
    write_align(tmp_path / "a.align", clip.words, clip.duration)
    lines = (tmp_path / "a.align").read_text().split("\n")
    assert lines[0] == "0 2500 sil"  # 0.1 s = 2500 units of 1/25000 s
    assert lines[1] == "2500 10500 grab"
    assert lines[-2].endswith("sil") and lines[-2].split()[1] == str(int(1.2 * 25000))
    assert read_align(tmp_path / "a.align") == list(clip.words)


def test_bad_align_line(tmp_path):
    (tmp_path / "x.align").write_text("0 100 sil\n100 oops bin\n")
    with pytest.raises(MediaError, match="x.align:2"):
        read_align(tmp_path / "x.align")


def test_read_audio_resamples_and_downmixes(tmp_path):
    t = np.arange(44100) / 44100
    left = 0.5 * np.sin(2 * np.pi * 440 * t)
    sf.write(tmp_path / "st.wav", np.stack([left, left], 1), 44100)
    a = read_audio(tmp_path / "st.wav", sample_rate=16000)
    assert a.dtype == np.float32 and a.ndim == 1
    assert abs(len(a) - 16000) <= 1
    assert abs(np.sqrt(np.mean(a[1000:-1000] ** 2)) - 0.5 / np.sqrt(2)) < 0.01
    # Dominant frequency survives resampling.
    spec = np.abs(np.fft.rfft(a))
    assert abs(np.argmax(spec) * 16000 / len(a) - 440) < 2


def test_read_audio_errors(tmp_path):
    with pytest.raises(MediaError, match="no such audio file"):
        read_audio(tmp_path / "missing.wav")
    (tmp_path / "junk.wav").write_bytes(b"RIFF\x00\x00\x00\x00WAVEjunk")
    with pytest.raises(MediaError, match="unreadable"):
        read_audio(tmp_path / "junk.wav")
    sf.write(tmp_path / "nan.wav", np.array([0.0, np.nan, 0.1], np.float32), 16000, subtype="FLOAT")
    with pytest.raises(MediaError, match="NaN"):
        read_audio(tmp_path / "nan.wav")
    sf.write(tmp_path / "empty.wav", np.zeros(0, np.float32), 16000)
    with pytest.raises(MediaError, match="no samples"):
        read_audio(tmp_path / "empty.wav")


def test_truncated_wav_gives_clear_error_or_prefix(tmp_path):
    sf.write(tmp_path / "full.wav", np.zeros(16000, np.float32) + 0.1, 16000)
    data = (tmp_path / "full.wav").read_bytes()
    (tmp_path / "cut.wav").write_bytes(data[:30])  # header cut short
    with pytest.raises(MediaError):
        read_audio(tmp_path / "cut.wav")


@pytest.mark.parametrize("subtype, keep", [("PCM_16", 0.5), ("PCM_16", -1), ("FLOAT", 0.5), ("PCM_24", 0.9)])
def test_a_wav_cut_inside_its_data_is_refused_naming_the_file(tmp_path, subtype, keep):
    from navir_avsr.media.io import read_any_audio

    sf.write(tmp_path / "full.wav", 0.1 * np.sin(np.arange(16000) / 3.0), 16000, subtype=subtype)
    data = (tmp_path / "full.wav").read_bytes()
    cut = data[: int(len(data) * keep)] if keep > 0 else data[:keep]  # half, one byte short, ...
    (tmp_path / "cut.wav").write_bytes(cut)
    for read in (read_audio, read_any_audio):  # nor does the FFmpeg fallback decode it
        with pytest.raises(MediaError, match="truncated") as err:
            read(tmp_path / "cut.wav")
        assert "cut.wav" in str(err.value)
    assert read_audio(tmp_path / "full.wav").size == 16000
    # A streamed WAV whose header never got its data size (0 or 0xFFFFFFFF) is not a cut one.
    for size in (b"\x00\x00\x00\x00", b"\xff\xff\xff\xff"):
        at = data.index(b"data") + 4
        (tmp_path / "streamed.wav").write_bytes(data[:at] + size + data[at + 4:])
        try:
            read_audio(tmp_path / "streamed.wav")
        except MediaError as exc:
            assert "truncated" not in str(exc)


def _mp3(path, audio, rate):
    import av

    with av.open(str(path), "w", format="mp3") as c:
        stream = c.add_stream("libmp3lame", rate=rate)
        stream.layout = "mono"
        frame = av.AudioFrame.from_ndarray(audio[None, :].astype(np.float32), format="flt", layout="mono")
        frame.sample_rate = rate
        for packet in [*stream.encode(frame), *stream.encode(None)]:
            c.mux(packet)


@pytest.mark.parametrize("kind", ["flac", "mp3"])
def test_a_flac_or_mp3_cut_short_is_refused_and_a_whole_one_read(tmp_path, kind):
    from navir_avsr.media.io import read_any_audio

    audio = (0.3 * np.sin(np.arange(3 * 16000) * 2 * np.pi * 440 / 16000)).astype(np.float32)
    whole = tmp_path / f"whole.{kind}"
    if kind == "flac":
        sf.write(whole, audio, 16000)
    else:
        _mp3(whole, audio, 16000)
    data = whole.read_bytes()
    (tmp_path / f"cut.{kind}").write_bytes(data[: len(data) // 2])
    assert abs(read_any_audio(whole).size / 16000 - 3.0) < 0.1
    with pytest.raises(MediaError, match="truncated") as err:
        read_any_audio(tmp_path / f"cut.{kind}")
    assert f"cut.{kind}" in str(err.value) and "3.00 s its header declares" in str(err.value)


def test_video_errors(tmp_path):
    with pytest.raises(MediaError, match="no such video"):
        read_video(tmp_path / "none.mp4")
    (tmp_path / "bad.mp4").write_bytes(b"not a video at all" * 10)
    with pytest.raises(MediaError, match="unreadable|no frames"):
        read_video(tmp_path / "bad.mp4")
    with pytest.raises(MediaError, match="uint8"):
        write_video(tmp_path / "f.mp4", np.zeros((3, 8, 8), np.float32), 25)


def test_odd_frame_sizes_are_padded_and_cropped(tmp_path):
    frames = np.full((5, 21, 33), 128, np.uint8)
    write_video(tmp_path / "odd.mp4", frames, 25)
    back, fps = read_video(tmp_path / "odd.mp4", size=(21, 33))
    assert back.shape == (5, 21, 33) and fps == 25


def test_clip_validates_arrays():
    with pytest.raises(ValueError, match="float32"):
        Clip(np.zeros(10), 16000, np.zeros((1, 4, 4), np.uint8), 25.0, "go up")
    with pytest.raises(ValueError, match="uint8"):
        Clip(np.zeros(10, np.float32), 16000, np.zeros((1, 4, 4)), 25.0, "go up")
    c = _clip()
    with pytest.raises(ValueError, match="shape"):
        c.with_audio(np.zeros(5, np.float32))
    assert c.with_audio(c.audio * 0.5, noise="drilling", snr_db=-5.0).snr_db == -5.0


def test_load_missing_or_corrupt_record(tmp_path):
    with pytest.raises(MediaError, match="no such clip"):
        Clip.load(tmp_path, "nope")
    _clip().save(tmp_path, "c1")
    (tmp_path / "c1.json").write_text("{not json")
    with pytest.raises(MediaError, match="corrupt"):
        Clip.load(tmp_path, "c1")
