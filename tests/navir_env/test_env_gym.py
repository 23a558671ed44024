"""NavirCellEnv as a Gymnasium environment: API checks, seeding, options, faults, clips."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from navir_avsr.lang.grammar import Command, GrammarError
from navir_avsr.media.spec import LIP_SHAPE
from navir_env.env import NavirCellEnv


def fixed_clip(sentence, rng):
    """The same clip for every sentence, so observations can be compared across commands."""
    return np.full(1600, 0.01, np.float32), np.zeros((10,) + LIP_SHAPE, np.uint8)


def tagged_clip(sentence, rng):
    n = 1000 + int(rng.integers(500))
    audio = rng.standard_normal(n).astype(np.float32) * 0.01
    frames = np.full((len(sentence.split()) * 5,) + LIP_SHAPE, 200, np.uint8)
    return audio, frames, {"speaker": "test-speaker", "snr_db": -5.0}


@pytest.fixture(scope="module")
def env():
    e = NavirCellEnv(clip_source=tagged_clip)
    yield e
    e.close()


@pytest.mark.parametrize("control", ["ee", "joint"])
def test_gymnasium_check_env(control):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite Box bounds are intentional
        check_env(NavirCellEnv(control=control), skip_render_check=True)


def test_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3 warns about the nested command Dict
        sb3_check_env(NavirCellEnv(), warn=True)


def _rollout(env, seed, n=15):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    traj = [obs]
    for _ in range(n):
        obs, *_ = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
        traj.append(obs)
    return info, traj


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def test_same_seed_same_layout_clip_and_trajectory(env):
    info1, t1 = _rollout(env, 5)
    info2, t2 = _rollout(env, 5)
    assert info1["sentence"] == info2["sentence"]
    assert all(_same(a, b) for a, b in zip(t1, t2))
    _, t3 = _rollout(env, 6)
    assert not _same(t1[0]["objects"], t3[0]["objects"])


def test_observation_carries_no_ground_truth():
    """Two different commands with the same seed and the same clip give identical observations."""
    e = NavirCellEnv(clip_source=fixed_clip)
    o1, i1 = e.reset(seed=3, options={"command": Command("pick", "mouse")})
    o2, i2 = e.reset(seed=3, options={"command": Command("rotate", "battery")})
    assert i1["command"] != i2["command"]
    assert _same(o1, o2)


def test_options_command_and_sentence(env):
    _, info = env.reset(seed=0, options={"sentence": "Spin the  battery clockwise"})
    assert info["command"] == Command("rotate", "battery") and info["sentence"] == "spin the battery clockwise"
    _, info = env.reset(seed=0, options={"command": {"verb": "move", "object": "mouse", "location": "bin"}})
    assert info["command"] == Command("move", "mouse", "bin")
    assert "mouse" in info["sentence"] and "bin" in info["sentence"]
    with pytest.raises(GrammarError, match="banana"):
        env.reset(options={"sentence": "grab the banana"})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"sentence": "go home", "command": Command("goto", location="home")})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"weather": 1})


def test_info_reports_command_speaker_and_outcome(env):
    obs, info = env.reset(seed=2)
    for key in ("sentence", "command", "is_success", "reason", "disturbed", "speaker", "snr_db"):
        assert key in info
    assert info["speaker"] == "test-speaker" and info["is_success"] is False and info["reason"]
    n = int(obs["command"]["audio_length"][0])
    assert 1000 <= n < 1500 and not obs["command"]["audio"][n:].any()
    t = int(obs["command"]["video_length"][0])
    assert t == 5 * len(info["sentence"].split()) and (obs["command"]["video"][:t] == 200).all()
    assert not obs["command"]["video"][t:].any()


@pytest.mark.parametrize("kwargs", [{"control": "torque"}, {"camera": "side"}, {"reward_type": "shaped"},
                                    {"verbs": ("dance",)}, {"render_mode": "movie"}, {"control_hz": 0}])
def test_unknown_keyword_values_are_named(kwargs):
    key, value = next(iter(kwargs.items()))
    with pytest.raises(ValueError, match=key.split("_")[0]):
        NavirCellEnv(**kwargs)


def test_bad_actions_raise_clear_errors(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.array([0, 0, np.inf, 0, 0]))
    with pytest.raises(RuntimeError, match="reset"):
        NavirCellEnv().step(np.zeros(5))


def test_clip_over_the_limit_is_an_error():
    e = NavirCellEnv(clip_source=lambda s, r: (np.zeros(10, np.float32), np.zeros((200,) + LIP_SHAPE, np.uint8)))
    with pytest.raises(ValueError, match="max_video_frames"):
        e.reset(seed=0)
    e = NavirCellEnv(clip_source=lambda s, r: (np.zeros(10, np.float32), np.zeros((4, 32, 32), np.uint8)))
    with pytest.raises(ValueError, match="frames"):
        e.reset(seed=0)


def test_physics_blow_up_truncates_with_reason(env):
    env.reset(seed=0)
    env.data.qvel[:] = 1e12  # a state no integrator survives
    obs, reward, terminated, truncated, info = env.step(np.zeros(5, np.float32))
    assert truncated and not terminated and "blow-up" in info["reason"] and not info["is_success"]
    assert all(np.all(np.isfinite(obs[k])) for k in ("robot", "objects"))
    env.reset(seed=0)  # and the env is usable again


def test_success_terminates_with_reward(env):
    env.reset(seed=1, options={"command": Command("goto", location="up")})
    env.arm.set_pose(env.data, "up")
    mujoco.mj_forward(env.model, env.data)
    env.controller.reset(env.data)
    _, reward, terminated, truncated, info = env.step(np.array([0, 0, 0, 0, 1], np.float32))
    assert info["is_success"] and terminated and not truncated and reward == 1.0


def test_dense_reward_is_shaped():
    e = NavirCellEnv(reward_type="dense", clip_source=fixed_clip)
    e.reset(seed=0, options={"command": Command("goto", "blue_cube")})
    _, reward, *_ = e.step(np.zeros(5, np.float32))
    assert -1.0 < reward < 0.0


def test_sync_vector_env_is_seeded():
    def make():
        return NavirCellEnv(clip_source=fixed_clip)

    v1 = gym.vector.SyncVectorEnv([make, make])
    v2 = gym.vector.SyncVectorEnv([make, make])
    o1, _ = v1.reset(seed=7)
    o2, _ = v2.reset(seed=7)
    assert _same(o1, o2)
    assert not np.array_equal(o1["objects"][0], o1["objects"][1])  # sub-envs get different seeds
    v1.close()
    v2.close()


def test_render_rgb_array():
    e = NavirCellEnv(render_mode="rgb_array", width=96, height=64, camera="overhead")
    e.reset(seed=0)
    img = e.render()
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8 and img.std() > 5
    e.close()


def test_dt_is_seconds_per_step():
    e = NavirCellEnv(clip_source=fixed_clip, control_hz=10.0)
    assert e.dt == pytest.approx(0.1) and e.dt == e.n_substeps * e.model.opt.timestep
    assert e.metadata["render_fps"] == 10
    e.reset(seed=0)
    t0 = e.data.time
    e.step(np.zeros(5, np.float32))
    assert e.data.time - t0 == pytest.approx(e.dt)
    e.close()


def test_command_clip_is_the_episodes_clip(env):
    fresh = NavirCellEnv(clip_source=tagged_clip)
    assert fresh.command_clip is None  # before the first reset
    fresh.close()
    obs, _ = env.reset(seed=8)
    clip = env.command_clip
    assert set(clip) == set(obs["command"])
    assert all(np.array_equal(clip[k], obs["command"][k]) for k in clip)
    clip["audio"][:] = 1.0  # a copy: changing it changes nothing in the env
    assert not np.array_equal(env.command_clip["audio"], clip["audio"])
    env.step(np.zeros(5, np.float32))
    assert np.array_equal(env.command_clip["video"], obs["command"]["video"])  # fixed for the episode


def test_command_clip_above_a_decoder():
    from navir_env.wrappers import DecodeCommand

    e = DecodeCommand(NavirCellEnv(clip_source=tagged_clip), recognizer=lambda a, f: "grab the mouse")
    obs, _ = e.reset(seed=1)
    clip = e.unwrapped.command_clip
    assert obs["command"].ndim == 1 and clip["video"].shape[1:] == LIP_SHAPE
    assert clip["audio_length"][0] >= 1000  # tagged_clip's audio
    e.close()


def test_render_camera_any_camera_and_size():
    e = NavirCellEnv(clip_source=fixed_clip, render_mode="rgb_array", width=96, height=64, camera="overhead")
    e.reset(seed=0)
    with pytest.raises(ValueError, match="unknown camera"):
        e.render_camera("ceiling")
    assert e.render_backend is None
    img = e.render_camera("overhead")
    assert e.render_backend in ("egl", "osmesa")
    assert np.array_equal(img, e.render())  # render() is render_camera of the env's camera and size
    front = e.render_camera("front", 80, 48)
    assert front.shape == (48, 80, 3) and front.dtype == np.uint8 and not np.array_equal(front[:, :80], img[:48, :80])
    e.close()
    assert np.array_equal(e.render_camera("front", 80, 48), front)  # close() frees; a later call makes anew
    e.close()


def test_render_camera_without_render_mode():
    e = NavirCellEnv(clip_source=fixed_clip)
    e.reset(seed=0)
    assert e.render() is None and e.render_camera("wrist", 64, 64).shape == (64, 64, 3)
    e.close()
