"""navir_avsr.live.segment: the energy VAD, the endpointer's stages and rejections, push-to-talk."""

import numpy as np
import pytest

from navir_avsr.live.segment import FRAME_S, FRAME_SAMPLES, EnergyVad, PushToTalk, Rejected, Utterance, VadSegmenter
from navir_avsr.media.spec import SAMPLE_RATE

SR = SAMPLE_RATE


def floor(seconds: float, level: float = 1e-3, seed: int = 0) -> np.ndarray:
    """A microphone's hiss (-60 dBFS by default)."""
    return (level * np.random.default_rng(seed).standard_normal(int(round(seconds * SR)))).astype(np.float32)


def voice(seconds: float, f0: float = 140.0) -> np.ndarray:
    """A voiced burst: harmonics of ``f0`` at about -20 dBFS, 5 ms fades."""
    t = np.arange(int(round(seconds * SR))) / SR
    x = sum(np.sin(2 * np.pi * f0 * h * t) / h for h in range(1, 8))
    env = np.minimum(1.0, np.minimum(t, t[-1] - t) / 0.005)
    return (0.1 * env * x).astype(np.float32)


def stream(*parts) -> np.ndarray:
    """Voice bursts and gaps over one continuous floor: ``("v", seconds)`` or ``("s", seconds)``."""
    pieces = [voice(d) if kind == "v" else np.zeros(int(round(d * SR)), np.float32) for kind, d in parts]
    x = np.concatenate(pieces)
    return x + floor(len(x) / SR)


def decide(x: np.ndarray, seg=None, keys=(), vad=None) -> list:
    seg = seg or VadSegmenter()
    vad = vad or EnergyVad()
    for k in keys:
        seg.key(k)
    out = []
    n = len(x) // FRAME_SAMPLES
    for j in range(n):
        out += seg.step(vad(x[j * FRAME_SAMPLES:(j + 1) * FRAME_SAMPLES]), (j + 1) * FRAME_S)
    return out + seg.finish(n * FRAME_S)


def test_silence_decides_nothing():
    assert decide(floor(5.0)) == []


def test_one_utterance_offered_at_probe_quiet_and_final_with_its_exact_bounds():
    out = decide(stream(("s", 1.0), ("v", 1.2), ("s", 1.0)))
    assert [d.stage for d in out] == ["probe", "quiet", "final"]
    for d in out:
        assert d.start == pytest.approx(1.0, abs=0.015) and d.end == pytest.approx(2.2, abs=0.015)
        assert d.over == d.end
    probe, quiet, final = out
    assert probe.at == pytest.approx(2.23, abs=0.015) and quiet.at == pytest.approx(2.27, abs=0.015)
    assert final.at == pytest.approx(2.5, abs=0.015)


def test_pauses_inside_a_command_do_not_end_it_and_long_ones_are_kept_for_splitting():
    # 50 ms: a stop consonant (probe, no quiet); 0.2 s: between two commands run together.
    out = decide(stream(("s", 0.5), ("v", 0.5), ("s", 0.05), ("v", 0.4), ("s", 0.2), ("v", 0.6), ("s", 0.5)))
    finals = [d for d in out if d.final]
    assert len(finals) == 1
    assert finals[0].start == pytest.approx(0.5, abs=0.015) and finals[0].end == pytest.approx(2.25, abs=0.015)
    assert finals[0].pauses == (pytest.approx((1.45, 1.65), abs=0.015),)
    stages = [(d.stage, round(d.end, 1)) for d in out]
    assert ("quiet", 1.0) not in stages and ("probe", 1.0) in stages
    assert ("quiet", 1.4) in stages  # 0.2 s of silence reaches "quiet": a sure sentence may end there


def test_a_pause_longer_than_the_hangover_makes_two_utterances():
    out = [d for d in decide(stream(("s", 0.5), ("v", 0.6), ("s", 0.5), ("v", 0.7), ("s", 0.5))) if d.final]
    assert [(round(d.start, 1), round(d.end, 1)) for d in out] == [(0.5, 1.1), (1.6, 2.3)]


def test_a_cough_is_too_short_and_a_click_is_nothing():
    out = decide(stream(("s", 0.5), ("v", 0.15), ("s", 0.6), ("v", 0.02), ("s", 0.6)))
    assert len(out) == 1 and isinstance(out[0], Rejected) and out[0].reason == "too short"
    assert out[0].start == pytest.approx(0.5, abs=0.015)


def test_endless_sound_is_too_long_and_speech_after_it_is_heard_again():
    seg = VadSegmenter(max_speech_s=3.0)
    out = decide(stream(("s", 0.5), ("v", 4.0), ("s", 0.5), ("v", 0.8), ("s", 0.5)), seg)
    assert isinstance(out[0], Rejected) and out[0].reason == "too long"
    assert out[0].at == pytest.approx(3.51, abs=0.02)  # said as soon as it is too long, not at its end
    rest = [d for d in out[1:] if isinstance(d, Utterance)]
    assert rest and all(d.start == pytest.approx(5.0, abs=0.015) for d in rest)
    assert not any(isinstance(d, Rejected) for d in out[1:])


def test_a_machine_that_starts_running_becomes_the_floor():
    # A machine's steady noise 20 dB above the hiss from 1 s on; a voice 20 dB above it from 8 s to 9 s.
    x = floor(12.0)
    x[SR:] += floor(11.0, level=0.01, seed=1)
    x[8 * SR:9 * SR] += 10 * voice(1.0)
    vad = EnergyVad()
    voiced = np.array([vad(x[j * FRAME_SAMPLES:(j + 1) * FRAME_SAMPLES]) for j in range(len(x) // FRAME_SAMPLES)])
    assert voiced[100:390].all()  # the hum starts: loud against the old floor ...
    assert not voiced[420:795].any()  # ... until the floor window (3 s) has only the hum in it
    assert voiced[805:895].all()  # the voice on the hum is heard
    finals = [(round(d.start, 1), round(d.end, 1)) for d in decide(x) if d.final]
    assert finals[-1] == (8.0, 9.0)


def test_push_to_talk_takes_what_lies_between_the_presses_trimmed_to_the_voice():
    x = stream(("s", 1.0), ("v", 1.0), ("s", 1.5), ("s", 1.0), ("v", 0.1), ("s", 1.0))
    vad = EnergyVad()
    out = decide(x, PushToTalk(vad), keys=(0.6, 2.6, 2.9, 3.4, 4.1, 5.0), vad=vad)
    u, quiet, cough = out
    assert isinstance(u, Utterance) and u.final
    assert (u.lo, u.hi, u.over) == (0.6, 2.6, 2.6)  # the margins stay inside the presses; latency from the release
    assert u.start == pytest.approx(1.0, abs=0.015) and u.end == pytest.approx(2.0, abs=0.015)
    assert u.at == pytest.approx(2.6, abs=0.011)  # decided as soon as the audio reaches the release
    assert isinstance(quiet, Rejected) and quiet.reason == "no speech" and (quiet.start, quiet.end) == (2.9, 3.4)
    assert isinstance(cough, Rejected) and cough.reason == "too short"


def test_push_to_talk_held_to_the_end_counts_as_released_there():
    vad = EnergyVad()
    out = decide(stream(("s", 0.5), ("v", 0.6), ("s", 0.3)), PushToTalk(vad), keys=(0.2,), vad=vad)
    assert len(out) == 1 and out[0].hi == pytest.approx(1.4) and out[0].duration == pytest.approx(0.6, abs=0.02)


def test_push_to_talk_over_loud_noise_takes_the_whole_press():
    # Noise 20 dB louder than the voice: the detector hears nothing it can tell; the key decides.
    x = stream(("s", 0.5), ("v", 1.0), ("s", 0.5)) + floor(2.0, level=1.0, seed=3)
    vad = EnergyVad()
    out = decide(x, PushToTalk(vad), keys=(0.3, 1.8), vad=vad)
    assert len(out) == 1 and isinstance(out[0], Utterance)
    assert (out[0].start, out[0].end, out[0].lo, out[0].hi) == (0.3, 1.8, 0.3, 1.8)
    assert vad.floor_db > -50


def test_settings_that_cannot_work_are_refused():
    with pytest.raises(ValueError):
        VadSegmenter(probe_s=0.1, quiet_s=0.05)
    with pytest.raises(ValueError):
        VadSegmenter(quiet_s=0.3, hangover_s=0.3)
    with pytest.raises(ValueError):
        EnergyVad(on_db=3, off_db=6)


def test_a_settled_silence_brings_the_probe_and_quiet_sooner_and_an_unsettled_one_does_not():
    def run(settled_after: int | None) -> list:
        """1 s of speech, then silence the slower detector confirms ``settled_after`` frames in (None: never)."""
        seg = VadSegmenter(settled_probe_s=0.01, settled_quiet_s=0.02)
        out, j = [], 0
        for voiced in [True] * 100 + [False] * 40:
            j += 1
            quiet = j - 100
            out += seg.step(voiced, j * FRAME_S, settled_after is not None and quiet > settled_after)
        return out

    plain = run(None)
    assert [d.stage for d in plain] == ["probe", "quiet", "final"]
    assert [round(d.at, 2) for d in plain[:2]] == [1.03, 1.07]  # probe_s and quiet_s of silence
    fast = run(0)
    assert [d.stage for d in fast] == ["probe", "quiet", "final"]
    assert [round(d.at, 2) for d in fast[:2]] == [1.01, 1.02]
    # The slower detector lets go 4 frames in: each stage comes at whichever count is reached first, once.
    late = run(4)
    assert [d.stage for d in late] == ["probe", "quiet", "final"]
    assert [round(d.at, 2) for d in late[:2]] == [1.03, 1.06]
    with pytest.raises(ValueError):
        VadSegmenter(settled_probe_s=0.05, settled_quiet_s=0.02)


def test_an_onset_starts_where_the_faster_detector_heard_it_within_the_backdate():
    from navir_avsr.live.segment import MAX_BACKDATE_S

    def start(since):
        seg = VadSegmenter()
        out, j = [], 0
        for voiced in [False] * 100 + [True] * 100 + [False] * 40:
            j += 1
            out += seg.step(voiced, j * FRAME_S, since=since if voiced else None)
        return out[-1].start

    assert start(None) == pytest.approx(1.0)
    assert start(0.95) == pytest.approx(0.95)  # 50 ms before the onset the slower detector gave
    assert start(1.0 - MAX_BACKDATE_S - 0.1) == pytest.approx(1.0)  # too far back to be this voice


def test_a_silence_settled_all_along_ends_the_utterance_after_its_own_hangover():
    def final_at(settled: bool, hangover_s: float | None) -> float:
        seg = VadSegmenter(settled_probe_s=0.01, settled_quiet_s=0.02, settled_hangover_s=hangover_s)
        out, j = [], 0
        for voiced in [True] * 100 + [False] * 100:
            j += 1
            out += seg.step(voiced, j * FRAME_S, settled and not voiced)
        return next(d.at for d in out if d.stage == "final")

    assert final_at(False, 0.6) == pytest.approx(1.3)  # the energy detector's silence: hangover_s
    assert final_at(True, 0.6) == pytest.approx(1.6)  # the trained detector's alone: settled_hangover_s
    assert final_at(True, None) == pytest.approx(1.3)
    with pytest.raises(ValueError):
        VadSegmenter(settled_hangover_s=0.05)


def test_the_energy_detector_says_where_its_voiced_run_began():
    vad = EnergyVad()
    x = stream(("s", 1.0), ("v", 0.5), ("s", 0.5))
    onsets = []
    for j in range(len(x) // FRAME_SAMPLES):
        vad(x[j * FRAME_SAMPLES:(j + 1) * FRAME_SAMPLES])
        onsets.append(vad.onset_s)
    voiced = [o for o in onsets if o is not None]
    assert voiced and set(voiced) == {voiced[0]} and voiced[0] == pytest.approx(1.0, abs=0.015)
    assert onsets[-1] is None  # silent again
