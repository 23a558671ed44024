"""navir_avsr.live.listen: the loop, on files played as live streams, with a stand-in recognizer whose
certainty is known (sure of one whole burst of a known length, unsure of anything else).

The bursts are tones, not speech: the loop hears them with the energy detector and no lip gate
(the trained detector and the gate have their own tests, tests/navir_avsr/test_live_vad.py)."""

from dataclasses import dataclass

import numpy as np
import pytest

from navir_avsr.lang.grammar import parse
from navir_avsr.live import FileSource, Heard, ListenSettings, LiveError, Notice, listen
from navir_avsr.live.stream import AudioChunk, DeviceLost
from navir_avsr.media.io import write_video, write_wav
from navir_avsr.media.spec import FPS, LIP_SHAPE, SAMPLE_RATE
from tests.fixtures_grid import draw_face
from tests.navir_avsr.test_live_segment import floor, voice

SR = SAMPLE_RATE
#: What the stand-in hears in a burst of each length (seconds).
SAID = {0.6: "grab the mouse", 0.9: "go home"}


@dataclass(frozen=True)
class Said:
    """What the stand-in recognizer returns (the fields the loop reads of a Recognition)."""

    sentence: str
    command: object
    score: float
    reliable: bool
    fallback: str | None
    greedy: str
    outside: bool = False


class Bursts:
    """A recognizer that reads the length of the one voiced burst in a clip.

    Sure only of a single burst of a length in :data:`SAID` with at least ``min_tail_s`` of quiet
    after it; ``decode_s`` advances ``clock`` (a fake host clock) per call, as a slow decoder would.
    """

    name, modality, needs_audio = "bursts", "av", True

    def __init__(self, needs_video: bool = True, min_tail_s: float = 0.02, decode_s: float = 0.0, clock=None):
        self.needs_video, self.min_tail_s, self.decode_s, self.clock = needs_video, min_tail_s, decode_s, clock
        self.calls: list[tuple[np.ndarray, np.ndarray | None]] = []

    def recognize(self, audio, sample_rate, frames=None):
        assert sample_rate == SR
        if self.needs_video:  # the loop must hand over lips covering the same time as the audio
            assert frames is not None and abs(len(frames) / FPS - len(audio) / SR) <= 0.5 / FPS + 1e-9
        self.calls.append((audio, frames))
        if self.clock is not None:
            self.clock.t += self.decode_s
        e = np.mean(audio[: len(audio) // 160 * 160].reshape(-1, 160) ** 2, axis=1) > 1e-4
        on = np.flatnonzero(e)
        runs = np.split(on, np.flatnonzero(np.diff(on) > 10) + 1) if on.size else []
        length = (runs[0][-1] - runs[0][0] + 1) / 100 if len(runs) == 1 else 0.0
        said = next((s for d, s in SAID.items() if abs(d - length) < 0.04), None)
        sure = said is not None and (len(e) - 1 - runs[0][-1]) / 100 >= self.min_tail_s
        sentence = said or "go up"
        return Said(sentence, parse(sentence), -1.0, sure, None, sentence if sure else "the")


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def write_stream(path, parts, *, video_s=None, face=False):
    """``parts`` as in test_live_segment.stream, as WAV + MP4; the video is ``video_s`` long (default: all).

    Lip frames show their own time (brightness = 4 x frame index, modulo 256); ``face`` draws a face
    for the first half and an empty picture after (the operator walks away).
    """
    x = np.concatenate([voice(d) if k == "v" else np.zeros(int(round(d * SR)), np.float32) for k, d in parts])
    x = x + floor(len(x) / SR)
    write_wav(path.with_suffix(".wav"), x, SR)
    n = int(round((video_s if video_s is not None else len(x) / SR) * FPS))
    if face:
        frames = np.stack([draw_face(144, 180, 0.5) if i < n // 2 else np.full((144, 180), 90, np.uint8)
                           for i in range(n)])
    else:
        frames = np.stack([np.full(LIP_SHAPE, 4 * i % 256, np.uint8) for i in range(n)])
    write_video(path.with_suffix(".mp4"), frames, FPS)
    return path.with_suffix(".wav"), path.with_suffix(".mp4")


def hear(wav, mp4=None, rec=None, settings=ListenSettings(vad="energy"), **kw):
    rec = rec or Bursts(needs_video=mp4 is not None)
    clock = kw.pop("clock", None)
    extra = {"clock": clock} if clock is not None else {}
    out = list(listen(FileSource(wav, mp4, **kw, **extra), rec, settings, **extra))
    return out, rec


def heard(out):
    return [o for o in out if isinstance(o, Heard)]


def notices(out):
    return [o.event for o in out if isinstance(o, Notice)]


def test_each_command_once_with_its_lips_its_bounds_and_a_short_latency(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0), ("v", 0.9), ("s", 1.0)])
    out, rec = hear(wav, mp4)
    got = heard(out)
    assert [h.sentence for h in got] == ["grab the mouse", "go home"] and not notices(out)
    assert [(round(h.t_start, 2), round(h.t_end, 2)) for h in got] == [(0.5, 1.1), (2.1, 3.0)]
    assert not any(h.confirm for h in got) and all(h.lips == 1.0 for h in got)
    # Decided at "quiet" (70 ms of silence) from a probe decoded at 30 ms: not after the 0.3 s hangover.
    assert all(70 <= h.latency_ms < 95 for h in got)
    audio, frames = rec.calls[0]
    t0 = 0.28  # 0.2 s of pre-roll, moved back to a video frame's instant (7 x 40 ms)
    assert len(audio) / SR == pytest.approx(1.1 + 0.03 - t0, abs=0.011)  # to the probe, 30 ms after the speech
    assert [round(f[0, 0] / 4) for f in frames[:3]] == [round(t0 * FPS) + i for i in range(3)]  # lips of that time
    d = got[0].to_dict()
    assert d["command"] == parse("grab the mouse").to_dict() and d["confirm"] is False and d["why"] == []


def test_the_latency_counts_a_decode_slower_than_the_silence(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0)])
    clock = FakeClock()
    out, _ = hear(wav, mp4, Bursts(decode_s=0.1, clock=clock), clock=clock)
    (h,) = heard(out)
    # The probe at 30 ms took 100 ms to decode: printed at 130 ms, though "quiet" came at 70 ms.
    assert h.latency_ms == pytest.approx(130, abs=10.5)


def test_an_unsure_command_is_announced_for_confirmation_not_passed_as_sure(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.75), ("s", 1.0)])
    out, _ = hear(wav, mp4)
    (h,) = heard(out)
    assert h.confirm and not h.reliable and "unsure" in h.why[0] and "'the'" in h.why[0]
    assert h.latency_ms >= 290  # it waited for the whole hangover: a probe is only taken when sure
    assert h.to_dict()["confirm"] is True


class Outside(Bursts):
    """A stand-in trained on chatter: a burst of 0.75 s is words outside the commands (the filler heard)."""

    def recognize(self, audio, sample_rate, frames=None):
        r = super().recognize(audio, sample_rate, frames)
        on = np.flatnonzero(np.mean(audio[: len(audio) // 160 * 160].reshape(-1, 160) ** 2, axis=1) > 1e-4)
        if on.size and abs((on[-1] - on[0] + 1) / 100 - 0.75) < 0.04:
            return Said("grab the mouse", parse("grab the mouse"), -1.0, False, None, "<other> grab the mouse",
                        outside=True)
        return r


def test_words_outside_the_commands_are_rejected_and_never_heard_as_one(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.75), ("s", 1.0), ("v", 0.9), ("s", 1.0)])
    out, _ = hear(wav, mp4, Outside())
    assert [h.sentence for h in heard(out)] == ["go home"]  # the command after it is heard as ever
    (n,) = [o for o in out if isinstance(o, Notice)]
    assert n.event == "rejected" and n.t == pytest.approx(0.5, abs=0.03)
    assert "<other> grab the mouse" in n.detail and "'grab the mouse', is not taken" in n.detail


def test_two_commands_run_together_are_split_at_their_pause(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 0.22), ("v", 0.9), ("s", 1.0)])
    # A decoder that needs 0.1 s of quiet is never sure at the probe: the split of the whole must do it.
    out, rec = hear(wav, mp4, Bursts(min_tail_s=0.1))
    got = heard(out)
    assert [h.sentence for h in got] == ["grab the mouse", "go home"] and not any(h.confirm for h in got)
    assert got[0].t_end == pytest.approx(1.1, abs=0.015) and got[1].t_start == pytest.approx(1.32, abs=0.015)
    # Without a pause between them, nothing sure can be made of it: one command, to be confirmed.
    wav, mp4 = write_stream(tmp_path / "t", [("s", 0.5), ("v", 0.6), ("v", 0.9), ("s", 1.0)])
    got = heard(hear(wav, mp4)[0])
    assert len(got) == 1 and got[0].confirm


def test_silence_a_cough_and_endless_noise_decode_nothing(tmp_path):
    wav, mp4 = write_stream(tmp_path / "a", [("s", 3.0)])
    out, rec = hear(wav, mp4)
    assert notices(out) == ["no speech"] and not rec.calls
    wav, mp4 = write_stream(tmp_path / "b", [("s", 0.5), ("v", 0.15), ("s", 1.0)])
    out, rec = hear(wav, mp4)
    assert notices(out) == ["too short"] and not heard(out) and not rec.calls
    wav, mp4 = write_stream(tmp_path / "c", [("s", 0.5), ("v", 3.5), ("s", 0.5), ("v", 0.6), ("s", 1.0)])
    out, rec = hear(wav, mp4, settings=ListenSettings(vad="energy", max_speech_s=3.0,
                                                                horizon_s=10.0))
    assert notices(out) == ["too long"] and [h.sentence for h in heard(out)] == ["grab the mouse"]
    assert all(len(a) / SR < 3.0 for a, _ in rec.calls)  # the endless sound itself was never decoded


def test_a_camera_lost_mid_stream_is_reported_and_its_commands_are_not_guessed(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.5), ("v", 0.9), ("s", 1.0)],
                            video_s=2.0)
    out, rec = hear(wav, mp4)
    assert [h.sentence for h in heard(out)] == ["grab the mouse"]
    events = [(o.event, round(o.t, 1)) for o in out if isinstance(o, Notice)]
    assert events[0] == ("camera lost", 2.0) and events[1][0] == "not decoded"
    assert "lips" in next(o.detail for o in out if isinstance(o, Notice) and o.event == "not decoded")
    # An audio model needs no camera: the same stream gives both commands.
    out, _ = hear(wav, mp4, Bursts(needs_video=False))
    assert [h.sentence for h in heard(out)] == ["grab the mouse", "go home"] and "camera lost" not in notices(out)


def test_a_frozen_camera_is_reported_its_picture_is_not_read_and_it_comes_back(tmp_path):
    wav, _ = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0), ("s", 2.5), ("v", 0.9), ("s", 2.0)])
    # The picture stops changing at 2.0 s (a hung driver repeats its last frame) and moves again at 5.5 s.
    n = int(round(7.5 * FPS))
    frames = np.stack([np.full(LIP_SHAPE, 200 if 50 <= i < 137 else 4 * i % 256, np.uint8) for i in range(n)])
    write_video(tmp_path / "s.mp4", frames, FPS)
    out, _ = hear(wav, tmp_path / "s.mp4")
    events = [(o.event, round(o.t, 1)) for o in out if isinstance(o, Notice)]
    frozen = [t for e, t in events if e == "camera frozen"]
    back = [t for e, t in events if e == "camera back"]
    assert frozen and 3.9 <= frozen[0] <= 4.2 and back == [5.5] and "camera lost" not in notices(out)
    # The command said while it was frozen is not read from a still picture; the first one is heard.
    assert [h.sentence for h in heard(out)] == ["grab the mouse"]
    assert "not decoded" in notices(out)


def test_a_microphone_giving_exact_zeros_is_reported_and_then_its_return(tmp_path):
    x = np.concatenate([voice(0.6), np.zeros(int(1.5 * SR), np.float32), voice(0.9)])
    x = x + np.concatenate([floor(0.6), np.zeros(int(1.5 * SR), np.float32), floor(0.9)])
    x = np.concatenate([floor(0.5), x, floor(1.0)])
    write_wav(tmp_path / "z.wav", x, SR)
    out, _ = hear(tmp_path / "z.wav")
    events = [(o.event, round(o.t, 1)) for o in out if isinstance(o, Notice)]
    assert ("microphone silent", 2.1) in events and ("microphone back", 2.6) in events
    assert [h.sentence for h in heard(out)] == ["grab the mouse", "go home"]  # the loop went on


def test_a_face_that_leaves_makes_its_command_need_confirmation(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.5), ("v", 0.9), ("s", 1.0)], face=True)
    out, _ = hear(wav, mp4, settings=ListenSettings(vad="energy", crop="face"))
    first, second = heard(out)
    assert not first.confirm and first.lips == 1.0
    assert second.confirm and second.reliable and second.lips < 0.5 and "face" in second.why[0]
    assert "no face" in notices(out)


def test_a_video_on_its_own_clock_is_placed_by_its_timestamps(tmp_path):
    # A 30 fps camera whose frames show their capture time: the 25 fps lips handed to the recognizer must
    # show the time they stand for (counting frames would drift by a sixth of the elapsed time).
    wav, _ = write_stream(tmp_path / "s", [("s", 4.0), ("v", 0.6), ("s", 1.0)])
    n = int(5.6 * 30)
    write_video(tmp_path / "cam.mp4", np.stack([np.full(LIP_SHAPE, i, np.uint8) for i in range(n)]), 30)
    out, rec = hear(wav, tmp_path / "cam.mp4")
    assert [h.sentence for h in heard(out)] == ["grab the mouse"]
    audio, frames = rec.calls[0]
    t0 = 4.0 - 0.2
    shown = np.array([float(f.mean()) for f in frames]) / 30.0  # the capture time each lip frame shows
    # Within half a camera frame, and the one grey level H.264 may change (1/30 s here).
    assert np.abs(shown - (t0 + np.arange(len(frames)) / FPS)).max() <= 1.5 / 30 + 1e-6


def test_push_to_talk_takes_the_command_between_the_presses(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.9), ("s", 1.0), ("s", 1.0)])
    out, rec = hear(wav, mp4, settings=ListenSettings(mode="push-to-talk"), key_times=[0.3, 1.6, 2.2, 2.9])
    (h,) = heard(out)
    assert h.sentence == "go home" and notices(out) == ["no speech"]
    assert h.latency_ms < 20  # from the key release: nothing to wait for but the decoder
    audio, _ = rec.calls[0]
    # Trimmed to the voice with its margins, inside the presses: from the first frame instant after the
    # press (0.32 s) to 0.2 s after the voice (1.6 s, the release).
    assert len(audio) / SR == pytest.approx(1.6 - 0.32, abs=0.001)


def test_a_lost_microphone_stops_the_loop_safely():
    class Items:
        has_video, realtime, name = False, True, "fake"
        closed = False

        def __iter__(self):
            yield AudioChunk(0.0, floor(0.5), 0.0)
            yield DeviceLost("microphone", 0.5, 0.5, "gone")
            raise AssertionError("the loop went on reading after the microphone was lost")

        def close(self):
            Items.closed = True

    out = list(listen(Items(), Bursts(needs_video=False)))
    assert [o.event for o in out] == ["microphone lost"] and Items.closed


def test_a_lip_model_without_video_is_refused_at_once(tmp_path):
    wav, _ = write_stream(tmp_path / "s", [("s", 0.5)])
    src = FileSource(wav)
    closed = []
    src.close = lambda: closed.append(True)
    with pytest.raises(LiveError, match="reads lips"):
        listen(src, Bursts(needs_video=True))
    assert closed
    with pytest.raises(ValueError, match="mode"):
        ListenSettings(mode="clap")


class Flipping(Bursts):
    """Sure of the burst, but of another sentence when less than 0.1 s of quiet follows it."""

    def recognize(self, audio, sample_rate, frames=None):
        r = super().recognize(audio, sample_rate, frames)
        e = np.mean(audio[: len(audio) // 160 * 160].reshape(-1, 160) ** 2, axis=1) > 1e-4
        tail = (len(e) - 1 - np.flatnonzero(e)[-1]) / 100
        return r if tail >= 0.1 else Said("go up", parse("go up"), -1.0, True, None, "go up")


def test_the_cross_check_trusts_only_what_two_cuts_agree_on(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0)])
    checked = ListenSettings(vad="energy", cross_check=True)
    (h,) = heard(hear(wav, mp4, settings=checked)[0])
    assert h.sentence == "grab the mouse" and not h.confirm
    assert h.latency_ms >= 290  # no early answer: it waits for the hangover
    (h,) = heard(hear(wav, mp4, Flipping(), settings=checked)[0])
    assert h.sentence == "grab the mouse" and h.reliable and h.confirm and "'go up'" in h.why[0]
    (h,) = heard(hear(wav, mp4, Flipping(min_tail_s=0.0))[0])  # unchecked, the early answer is taken as it is
    assert h.sentence == "go up" and not h.confirm


class FusedBursts(Bursts):
    """The stand-in with a fusion head: it can be told to read its audio head alone."""

    fused = True

    class features:  # noqa: N801 - the attribute the loop reads for the frame size
        frame_size = (32, 64)
        streams = False

    def __init__(self, **kw):
        super().__init__(**kw)
        self.uses = []

    def recognize(self, audio, sample_rate, frames=None, use=None):
        self.uses.append(use)
        return super().recognize(audio, sample_rate, frames)


def test_a_fusion_model_hears_a_command_whose_face_left_with_its_audio_head(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.5), ("v", 0.9), ("s", 1.0)], face=True)
    rec = FusedBursts()
    out, _ = hear(wav, mp4, rec, settings=ListenSettings(vad="energy", crop="face"))
    first, second = heard(out)
    assert not first.confirm and rec.uses[0] is None  # the face was there: the gate's mixture
    assert rec.uses[-1] == "audio" and second.lips < 0.5
    assert not second.confirm and second.reliable and not second.why  # the lips were not needed
    assert "no face" in notices(out)


def test_a_fusion_model_decodes_from_the_audio_when_the_camera_gives_nothing(tmp_path):
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0)], video_s=0.2)
    rec = FusedBursts()
    out, _ = hear(wav, mp4, rec)
    (h,) = heard(out)
    assert h.sentence == "grab the mouse" and rec.uses[-1] == "audio"
    audio, frames = rec.calls[-1]
    assert frames is not None and abs(len(frames) / 25 - len(audio) / 16000) <= 0.5 / 25 + 1e-9


class JumpySource:
    """A stream whose video timestamps jump (a capture clock that was reset or skipped), as a Source gives it.

    The audio is ``wav``'s, in 10 ms chunks; the video frames are one per 40 ms of it, stamped with
    their true time plus ``jump(t)``; items come in timestamp order.
    """

    has_video, realtime, name = True, False, "jumpy"

    def __init__(self, x, jump):
        self.x, self.jump, self.closed = x, jump, False

    def __iter__(self):
        from navir_avsr.live.stream import VideoFrame

        n = len(self.x) // 160
        for j in range(n):
            t = j * 0.01
            yield AudioChunk(t, self.x[j * 160:(j + 1) * 160], 0.0)
            if j % 4 == 0:
                yield VideoFrame(max(0.0, t + self.jump(t)), np.full(LIP_SHAPE, 4 * j % 256, np.uint8), 0.0)

    def close(self):
        self.closed = True


@pytest.mark.parametrize("jump", [lambda t: 1.0 if t >= 2.0 else 0.0, lambda t: -0.7 if t >= 2.0 else 0.0])
def test_video_timestamps_that_jump_are_placed_as_they_say_and_the_loop_goes_on(jump):
    x = np.concatenate([voice(d) if k == "v" else np.zeros(int(round(d * SR)), np.float32)
                        for k, d in [("s", 0.5), ("v", 0.6), ("s", 1.5), ("v", 0.9), ("s", 1.5)]])
    x = x + floor(len(x) / SR)
    src = JumpySource(x, jump)
    out = list(listen(src, Bursts(), ListenSettings(vad="energy")))
    # The loop cannot know a stamp is wrong: frames are placed where they say (a frame stamped before its
    # predecessor counts as simultaneous), instants with no frame are missing, and the commands still come.
    assert src.closed and [h.sentence for h in heard(out)] == ["grab the mouse", "go home"]
