"""The shipped ``av`` model in the listening loop on what is not a command: speech outside the grammar,
a cough, silence. With the cross-check nothing of it may come out as a command safe to execute.

(Without it, "open the door please" is heard as a sure "go above the bin" here: the decoder can be
sure and wrong, which is what the cross-check is for; docs/listen.md has the figures.)"""

import numpy as np
import pytest

from navir_avsr.lang.grammar import Grammar
from navir_avsr.live import FileSource, Heard, ListenSettings, Notice, listen
from navir_avsr.media.io import write_video, write_wav
from navir_avsr.media.spec import FPS, SAMPLE_RATE
from navir_avsr.model.recognizer import shipped_models

pytestmark = pytest.mark.skipif("av" not in shipped_models(), reason="the av model is not shipped here")

OUTSIDE = ("hello there how are you", "open the door please", "what time is it")


def cough(seconds: float = 0.35, seed: int = 0) -> np.ndarray:
    """A burst of noise with a sharp attack and a fast decay."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    return (0.3 * np.exp(-t / 0.08) * np.minimum(1, t / 0.005) * rng.standard_normal(t.size)).astype(np.float32)


@pytest.fixture(scope="module")
def recognizer():
    import torch

    from navir_avsr import Recognizer

    torch.set_num_threads(1)
    return Recognizer.load("av")


def test_outside_the_grammar_a_cough_and_silence_are_never_a_sure_command_when_cross_checked(tmp_path, recognizer):
    from navir_avsr.speech.speakers import speaker_pool
    from navir_avsr.speech.synth import speak

    speakers = speaker_pool("unseen", 3)
    grammar = Grammar("outside", OUTSIDE)
    clips = [speak(s, speakers[i], grammar=grammar, seed=i) for i, s in enumerate(OUTSIDE)]
    rest = clips[0].frames[:1]  # a still mouth between the utterances
    spf = int(SAMPLE_RATE / FPS)
    audio, frames = [], []

    def add(a: np.ndarray, f: np.ndarray) -> None:
        n = len(f) * spf
        hiss = 1e-3 * np.random.default_rng(len(audio)).standard_normal(n)
        audio.append(np.pad(a, (0, max(0, n - len(a))))[:n] + hiss)
        frames.append(f)

    for c in clips:
        add(np.zeros(0, np.float32), np.repeat(rest, 25, axis=0))  # 1 s of room
        add(c.audio, c.frames)
    add(np.zeros(0, np.float32), np.repeat(rest, 25, axis=0))
    add(cough(), np.repeat(rest, 10, axis=0))
    add(np.zeros(0, np.float32), np.repeat(rest, 50, axis=0))
    write_wav(tmp_path / "s.wav", np.concatenate(audio).astype(np.float32), SAMPLE_RATE)
    write_video(tmp_path / "s.mp4", np.concatenate(frames), FPS)

    source = FileSource(tmp_path / "s.wav", tmp_path / "s.mp4")
    out = list(listen(source, recognizer, ListenSettings(cross_check=True, vad="energy")))
    heard = [o for o in out if isinstance(o, Heard)]
    assert heard  # the speech was heard, and decoded ...
    assert all(h.confirm and h.why for h in heard)  # ... but never as a sure command
    assert any(h.reliable and "cross-check" in h.why[0] for h in heard)  # one the decoder alone was sure of
    cough_at = sum(len(a) for a in audio[:-2]) / SAMPLE_RATE
    at_cough = [o for o in out if abs((o.t_start if isinstance(o, Heard) else o.t) - cough_at) < 0.2]
    assert at_cough and all(isinstance(o, Notice) and o.event == "too short" or o.confirm for o in at_cough)
    # The trained detector does not take the cough for speech at all, and the lips did not move.
    out = list(listen(FileSource(tmp_path / "s.wav", tmp_path / "s.mp4"), recognizer, ListenSettings(cross_check=True)))
    assert not [o for o in out if abs((o.t_start if isinstance(o, Heard) else o.t) - cough_at) < 0.2]
    assert [o for o in out if isinstance(o, Heard)] and all(o.confirm for o in out if isinstance(o, Heard))

    # Silence alone: one notice, nothing decoded.
    write_wav(tmp_path / "q.wav", 1e-3 * np.random.default_rng(9).standard_normal(3 * SAMPLE_RATE), SAMPLE_RATE)
    write_video(tmp_path / "q.mp4", np.repeat(rest, 75, axis=0), FPS)
    assert [o.to_dict()["event"] for o in listen(FileSource(tmp_path / "q.wav", tmp_path / "q.mp4"), recognizer)] \
        == ["no speech"]
