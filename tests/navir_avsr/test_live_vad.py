"""navir_avsr.live.vad: the trained voice detector through machinery noise, and the lips as a gate."""

import numpy as np
import pytest

from navir_avsr.lang.grammar import NAVIR
from navir_avsr.live import vad as vad_mod
from navir_avsr.live.segment import FRAME_S, FRAME_SAMPLES
from navir_avsr.live.stream import LiveError
from navir_avsr.live.vad import LipActivity, SileroVad, silero_available
from navir_avsr.media.spec import FPS, SAMPLE_RATE
from navir_avsr.speech.lips import render_lips
from navir_avsr.speech.noise import noise_source
from navir_avsr.speech.speakers import speaker_pool
from navir_avsr.speech.synth import speak

needs_silero = pytest.mark.skipif(not silero_available(), reason="silero-vad is not installed")


@pytest.fixture(scope="module")
def clips():
    speakers = speaker_pool("unseen", 4, seed=11)
    return [speak(NAVIR.sentences[7 * i], s, seed=i) for i, s in enumerate(speakers)]


def frames_of(x: np.ndarray) -> list[np.ndarray]:
    return [x[i * FRAME_SAMPLES:(i + 1) * FRAME_SAMPLES] for i in range(len(x) // FRAME_SAMPLES)]


def speech_mask(clip, n: int) -> np.ndarray:
    t = (np.arange(n) + 1) * FRAME_S
    return (t > clip.words[0].start + 0.1) & (t < clip.words[-1].end - 0.1)


@needs_silero
def test_silero_hears_the_words_and_not_the_machinery_at_0_db(clips):
    noise = noise_source("machinery", "test").sample(4 * SAMPLE_RATE, SAMPLE_RATE, np.random.default_rng(0))
    for clip in clips:
        speech = clip.audio.astype(np.float64)
        n = noise[: speech.size] * np.sqrt(np.mean(speech ** 2) / np.mean(noise[: speech.size] ** 2))
        x = (speech + n) / max(1.0, np.abs(speech + n).max())
        v = SileroVad()
        said = np.array([v(f) for f in frames_of(x.astype(np.float32))])
        assert said[speech_mask(clip, said.size)].mean() > 0.6
    v = SileroVad()
    alone = np.array([v(f) for f in frames_of((0.3 * noise / np.abs(noise).max()).astype(np.float32))])
    assert alone.mean() < 0.05  # the machine alone is not speech


@needs_silero
def test_silero_decides_per_chunk_whatever_the_frame_size(clips):
    x = clips[0].audio
    a, b = SileroVad(), SileroVad()
    per_frame = [a(f) for f in frames_of(x)]
    # The same samples in 25 ms pieces: the decisions at the same sample counts are the same.
    got = {}
    for i in range(0, len(x) - 400, 400):
        got[i + 400] = b(x[i:i + 400])
    same = [got[k] == per_frame[k // FRAME_SAMPLES - 1] for k in got if k % FRAME_SAMPLES == 0]
    assert same and all(same)


def test_a_missing_silero_is_a_clear_live_error(monkeypatch):
    monkeypatch.setattr(vad_mod, "_silero_file", lambda: None)
    assert not vad_mod.silero_available()
    with pytest.raises(LiveError, match="pip install silero-vad"):
        SileroVad()


def test_the_lips_move_while_speaking_and_not_while_still(clips):
    idle_moving = []
    for i, clip in enumerate(clips):
        lips = LipActivity(FPS)
        moved = []
        for k, crop in enumerate(clip.frames):
            lips.put(k, crop)
            moved.append(lips.moving(k / FPS))
        t = np.arange(len(moved)) / FPS
        during = (t > clip.words[0].start + 0.2) & (t < clip.words[-1].end)
        assert np.mean(np.asarray(moved)[during]) > 0.9
        face = speaker_pool("unseen", 4, seed=11)[i].face
        idle = render_lips([], 400, face, np.random.default_rng(i))  # 16 s of a face that says nothing
        still = LipActivity(FPS)
        moving = []
        for k, crop in enumerate(idle):
            still.put(k, crop)
            moving.append(still.moving(k / FPS))
        idle_moving.append(np.mean(moving[150:]))  # once the face's own floor is known (6 s)
    assert np.mean(idle_moving) < 0.15  # a head that sways a lot can look like speech now and then


def test_a_gap_in_the_camera_restarts_the_lips_measure():
    def mouth(k: int) -> np.ndarray:  # a mouth that opens on even frames and shuts on odd ones
        crop = np.full((44, 88), 160, np.uint8)
        if k % 2 == 0:
            crop[15:30, 30:60] = 20
        return crop

    lips = LipActivity(FPS)
    for k in range(4):
        lips.put(k, mouth(k))
    lips.put(10, None)  # the camera gave nothing: the four frames before do not count
    for k in range(11, 15):
        lips.put(k, mouth(k))
    assert lips.last_moved is None  # four frames since the gap are not a window yet
    lips.put(15, mouth(15))
    assert lips.last_moved == 15 / FPS and lips.moving(15 / FPS + 0.2) and not lips.moving(15 / FPS + 0.5)
    with pytest.raises(ValueError):
        LipActivity(FPS, threshold=0)


@needs_silero
def test_in_a_loud_room_the_loop_hears_the_command_the_energy_detector_cannot(tmp_path, clips):
    import torch

    from navir_avsr import Recognizer
    from navir_avsr.live import FileSource, Heard, ListenSettings, listen
    from navir_avsr.media.io import write_wav
    from navir_avsr.model.recognizer import shipped_models

    if "audio" not in shipped_models():
        pytest.skip("the audio model is not shipped here")
    torch.set_num_threads(1)
    clip = clips[1]
    spf = SAMPLE_RATE // int(FPS)
    lead = np.zeros(int(FPS) * spf, np.float32)  # 1 s before and after the command
    speech = np.concatenate([lead, clip.audio[: len(clip.frames) * spf], lead]).astype(np.float64)
    noise = noise_source("machinery", "test").sample(speech.size, SAMPLE_RATE, np.random.default_rng(3))
    inside = slice(lead.size, lead.size + clip.audio.size)
    k = np.sqrt(np.mean(speech[inside] ** 2) / (np.mean(noise ** 2) * 10 ** 0.5))  # -5 dB over the command
    x = speech + k * noise
    write_wav(tmp_path / "loud.wav", (x / max(1.0, np.abs(x).max())).astype(np.float32), SAMPLE_RATE)
    rec = Recognizer.load("audio")

    def heard(vad: str) -> list:
        return [o for o in listen(FileSource(tmp_path / "loud.wav"), rec, ListenSettings(vad=vad))
                if isinstance(o, Heard)]

    got = heard("silero")
    assert len(got) == 1 and 0.8 < got[0].t_start < 1.0 + clip.words[0].start + 0.2
    assert not heard("energy")  # the machine is the energy detector's floor: it hears no command
