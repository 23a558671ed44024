"""NavirCell-v0 through gym.make: the spoken clip, keyword arguments, the step limit, vector envs."""

import gymnasium as gym
import numpy as np
import pytest

import navir_env  # noqa: F401  (registers NavirCell-v0)
from navir_avsr.lang.grammar import parse
from navir_env.operator import MAX_AUDIO_SAMPLES, MAX_VIDEO_FRAMES


def test_make_gives_a_spoken_noisy_clip():
    env = gym.make("NavirCell-v0", snr_db=-10.0, noise="drilling", speakers="unseen")
    obs, info = env.reset(seed=3, options={"sentence": "grab the mouse"})
    cmd = obs["command"]
    n, t = int(cmd["audio_length"][0]), int(cmd["video_length"][0])
    assert cmd["audio"].shape == (MAX_AUDIO_SAMPLES,) and cmd["video"].shape[0] == MAX_VIDEO_FRAMES
    assert 16000 * 0.5 < n <= MAX_AUDIO_SAMPLES and abs(t - n / 16000 * 25) <= 1
    assert np.all(cmd["audio"][n:] == 0) and np.all(cmd["video"][t:] == 0)
    assert cmd["video"][:t].std() > 5  # real lip frames, not a blank stand-in
    assert info["sentence"] == "grab the mouse" and info["command"] == parse("grab the mouse")
    assert info["noise"] == "drilling" and info["snr_db"] == -10.0
    assert info["speaker"].startswith("unseen")
    assert env.spec.max_episode_steps == navir_env.MAX_EPISODE_STEPS
    env.close()


def test_clean_and_noisy_clips_share_speech_but_differ_by_the_noise():
    clean = gym.make("NavirCell-v0")
    noisy = gym.make("NavirCell-v0", snr_db=0.0)
    a, ia = clean.reset(seed=5)
    b, ib = noisy.reset(seed=5)
    assert ia["sentence"] == ib["sentence"] and ia["speaker"] == ib["speaker"] and ia["snr_db"] is None
    n = int(a["command"]["audio_length"][0])
    x, y = a["command"]["audio"][:n], b["command"]["audio"][:n]
    assert np.array_equal(a["command"]["video"], b["command"]["video"])
    # At 0 dB the added noise carries about as much power as the speech.
    residual = np.mean((y - x) ** 2) / np.mean(x**2)
    assert 0.3 < residual < 3.0


def test_same_seed_same_episode_different_seed_different_clip():
    env = gym.make("NavirCell-v0", snr_db=-5.0, speakers="seen")
    o1, i1 = env.reset(seed=11)
    o2, i2 = env.reset(seed=11)
    assert i1["sentence"] == i2["sentence"] and i1["speaker"] == i2["speaker"]
    assert np.array_equal(o1["command"]["audio"], o2["command"]["audio"])
    assert np.array_equal(o1["objects"], o2["objects"])
    assert i1["speaker"].startswith("train")
    clips = {env.reset(seed=s)[0]["command"]["audio"].tobytes() for s in range(4)}
    assert len(clips) == 4


@pytest.mark.parametrize("kwargs, match", [
    ({"speakers": "everyone"}, "everyone"),
    ({"snr_db": 0.0, "noise": "no-such-noise"}, "no-such-noise"),
    ({"snr_db": "loud"}, "loud"),
    ({"snr_db": (5.0, -5.0)}, "SNR"),
    ({"snr_db": float("nan")}, "SNR"),
    ({"noise": "factory"}, "unknown noise 'factory'"),  # checked even when no noise is mixed (snr_db=None)
    ({"width": -5}, "width must be a positive int"),
    ({"height": 0}, "height must be a positive int"),
    ({"width": 4.5}, "width must be a positive int"),
    ({"height": "tall"}, "height must be a positive int"),
])
def test_bad_keywords_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("NavirCell-v0", **kwargs)


def test_a_bad_noise_gets_one_message_whatever_the_snr():
    messages = []
    for snr_db in (None, -5.0):
        with pytest.raises(ValueError) as err:
            gym.make("NavirCell-v0", noise="factory", snr_db=snr_db)
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    env = gym.make("NavirCell-v0", width=64.0, height=48, render_mode="rgb_array")  # a whole float is a size
    assert env.unwrapped.width == 64 and isinstance(env.unwrapped.width, int)
    with pytest.raises(ValueError, match="width must be a positive int"):
        env.unwrapped.render_camera("front", width=-1)


def test_snr_range_is_drawn_per_episode():
    env = gym.make("NavirCell-v0", snr_db=(-15.0, 0.0))
    snrs = [env.reset(seed=s)[1]["snr_db"] for s in range(6)]
    assert all(-15.0 <= s <= 0.0 for s in snrs) and len(set(snrs)) == 6


def test_step_limit_truncates():
    env = gym.make("NavirCell-v0", max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(2):
        assert not env.step(np.zeros(5, np.float32))[3]
    assert env.step(np.zeros(5, np.float32))[3]


@pytest.mark.slow
def test_async_vector_env_is_seeded():
    def run():
        envs = gym.make_vec("NavirCell-v0", num_envs=2, vectorization_mode="async", vector_kwargs={"context": "spawn"})
        obs, info = envs.reset(seed=7)
        for _ in range(3):
            obs, *_ = envs.step(envs.action_space.sample() * 0)
        envs.close()
        return obs, list(info["sentence"])

    (a, sa), (b, sb) = run(), run()
    assert sa == sb
    assert np.array_equal(a["robot"], b["robot"]) and np.array_equal(a["command"]["audio"], b["command"]["audio"])
    assert not np.array_equal(a["command"]["audio"][0], a["command"]["audio"][1])
