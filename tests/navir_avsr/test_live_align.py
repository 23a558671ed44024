"""navir_avsr.live.align and .timeline: streams placed on the audio clock by timestamps, cut out by time."""

import numpy as np
import pytest

from navir_avsr.live.align import ClockMap, FrameGrid
from navir_avsr.live.timeline import AudioTimeline, LipTimeline
from navir_avsr.media.spec import LIP_SHAPE


def test_clock_map_follows_a_drifting_sound_card_through_jitter():
    # A sound card whose crystal runs 0.5 % fast, blocks of 10 ms whose callbacks arrive 1-4 ms late.
    rng = np.random.default_rng(0)
    cm = ClockMap(window_s=5.0)
    rate, start = 1.005, 1000.0
    worst = 0.0
    for i in range(1, 6001):  # 60 s
        audio_end = i * 0.01
        host_end = start + audio_end / rate
        cm.add(host_end + rng.uniform(0.001, 0.004), audio_end)
        if i % 100 == 0 and i > 200:
            h = host_end - 0.005  # a frame captured between two blocks
            worst = max(worst, abs(cm.to_audio(h) - (h - start) * rate))
    assert cm.rate == pytest.approx(rate, abs=5e-4)
    # An offset-only map would be 0.3 s off after a minute; the mean callback delay (2.5 ms) stays.
    assert worst < 0.006


def test_clock_map_refuses_to_guess_before_any_block():
    cm = ClockMap()
    assert not cm.ready and cm.rate == 1.0
    with pytest.raises(ValueError, match="no observation"):
        cm.to_audio(5.0)
    cm.add(10.0, 0.01)
    assert cm.to_audio(10.5) == pytest.approx(0.51)  # one pair: the offset, rate 1


def _placed(grid: FrameGrid, times):
    out = []
    for i, t in enumerate(times):
        out += grid.push(t, i)
    return out


def test_frame_grid_takes_the_nearest_frame_for_each_instant_of_a_30_fps_camera():
    rng = np.random.default_rng(1)
    times = np.arange(300) / 30.0 + rng.uniform(-0.004, 0.004, 300)  # 10 s of a jittery 30 fps webcam
    out = _placed(FrameGrid(), times)
    ks = [k for k, _ in out]
    assert ks == list(range(ks[0], ks[0] + len(ks)))  # every instant once, in order
    assert len(ks) >= 245  # 25 fps over ~10 s (counting frames would give 300 "instants")
    for k, i in out:
        assert abs(times[i] - k / 25.0) == pytest.approx(np.min(np.abs(times - k / 25.0)))


def test_frame_grid_repeats_for_a_slow_camera_and_marks_a_stall_missing():
    times = list(np.arange(50) / 20.0)  # 20 fps for 2.5 s ...
    times += list(2.5 + 0.6 + np.arange(10) / 20.0)  # ... a 0.6 s stall, then frames again
    out = dict(_placed(FrameGrid(max_hold_s=0.2), times))
    assert sum(v is None for v in out.values()) == pytest.approx(5, abs=1)  # the stall's middle 0.2 s
    counts = np.bincount([v for v in out.values() if v is not None])
    assert counts[:49].max() == 2 and counts[:49].min() == 1  # 25 instants a second from 20 frames
    with_frame = [k for k, v in out.items() if v is not None and k / 25 > 2.5]
    assert all(abs(times[out[k]] - k / 25) <= 0.2 + 1e-9 for k in with_frame)


def test_audio_timeline_cuts_by_time_and_forgets_beyond_its_horizon():
    tl = AudioTimeline(horizon_s=2.0, sample_rate=100)
    x = np.arange(1000, dtype=np.float32)  # 10 s at 100 Hz, in chunks of 7
    for i in range(0, 1000, 7):
        tl.append(x[i:i + 7])
    assert tl.end == pytest.approx(10.0)
    assert np.array_equal(tl.slice(8.5, 9.0), x[850:900])
    assert 6.0 - 0.07 <= tl.first <= 8.0  # at least the horizon is kept, at most twice it (and a chunk)
    assert tl.slice(1.0, 2.0).size == 0


def test_lip_timeline_pads_missing_instants_and_says_how_much_was_seen():
    lt = LipTimeline()
    crop = np.zeros(LIP_SHAPE, np.uint8)
    for k in range(25, 50):  # 1 s .. 2 s, with instants 30-34 missing and 40-44 seen without a face
        img = crop + k
        lt.put(k, None if 30 <= k < 35 else img, not 40 <= k < 45)
    s = lt.slice(1.0, 2.0)
    assert s.frames.shape == (25, *LIP_SHAPE)
    assert s.seen == pytest.approx(20 / 25) and s.face == pytest.approx(15 / 25)
    assert [int(f[0, 0]) for f in s.frames[4:11]] == [29, 29, 29, 29, 35, 35, 35]  # the nearest seen crop
    tail = lt.slice(1.8, 2.4)  # the camera lags: instants after the newest repeat it, unseen
    assert tail.frames.shape[0] == 15 and int(tail.frames[-1][0, 0]) == 49 and tail.seen == pytest.approx(5 / 15)
    assert lt.slice(3.0, 4.0).frames is None
    with pytest.raises(ValueError, match="arrived after"):
        lt.put(40, crop, True)
