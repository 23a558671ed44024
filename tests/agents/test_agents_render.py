"""``navir render`` and ``RecordEpisode``: sound track, picture size and length, the lip inset, atomic files."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import navir_env  # noqa: F401  (registers NavirCell-v0)
from agents.oracle import OracleCommand
from agents.recording import RecordEpisode
from agents.render import render_episode
from agents.scripted import ScriptedExpert
from navir_avsr.lang.grammar import COMMANDS
from navir_avsr.media.spec import FPS as LIP_FPS
from navir_avsr.media.spec import SAMPLE_RATE
from navir_env.rendering import make_renderer
from navir_env.wrappers import COMMAND_SIZE
from tests.agents.test_agents_cli import navir

av = pytest.importorskip("av")

SEED = 30  # COMMANDS[30] is "go above the blue cube": a short episode
ENV = {"snr_db": -10.0, "noise": "machinery", "speakers": "unseen"}


@pytest.fixture(scope="module", autouse=True)
def gl():
    try:
        renderer, _ = make_renderer(mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>"), 32, 32)
    except Exception as exc:  # noqa: BLE001 - no GL backend: nothing here can run
        pytest.skip(f"no offscreen GL backend: {exc}")
    renderer.close()


@pytest.fixture(scope="module")
def clip():
    """The noisy clip of the rendered episode, as the env gives it (same seed and command)."""
    env = gym.make("NavirCell-v0", **ENV)
    obs, _ = env.reset(seed=SEED, options={"command": COMMANDS[SEED]})
    env.close()
    n, t = int(obs["command"]["audio_length"][0]), int(obs["command"]["video_length"][0])
    return obs["command"]["audio"][:n].copy(), obs["command"]["video"][:t].copy()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "episode.mp4"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = navir("render", "--out", str(out), "--seed", str(SEED), "--snr-db", "-10", "--noise", "machinery",
                   "--camera", "front", "--modality", "oracle", "--policy", "scripted")
    assert rc == 0
    return out, json.loads(buf.getvalue())


def _decode(path):
    with av.open(str(path)) as c:
        a, v = c.streams.audio[0], c.streams.video[0]
        info = {"audio_rate": a.codec_context.sample_rate, "audio_codec": a.codec_context.name,
                "audio_stated_s": float(a.duration * a.time_base), "video_codec": v.codec_context.name,
                "fps": float(v.average_rate), "size": (v.codec_context.height, v.codec_context.width)}
        chunks = []
        for f in c.decode(audio=0):
            chunks.append((int(f.pts), f.to_ndarray().reshape(-1)))
    with av.open(str(path)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return info, chunks, frames


def test_render_audio_is_the_noisy_clip(rendered, clip):
    path, facts = rendered
    audio, _ = clip
    info, chunks, _ = _decode(path)
    assert info["audio_codec"] == "aac" and info["audio_rate"] == SAMPLE_RATE
    assert facts["audio_samples"] == len(audio)
    # AAC codes whole 1024-sample frames; the MP4 edit list states where the sound ends and
    # players stop there, so the decoded track is read up to that stated end.
    stated = round(info["audio_stated_s"] * SAMPLE_RATE)
    decoded = np.concatenate([x[:max(0, stated - pts)] for pts, x in chunks])
    assert abs(len(decoded) - len(audio)) <= 0.01 * len(audio)
    assert sum(len(x) for _, x in chunks) <= len(audio) + 2 * 1024  # at most the last frame's padding beyond
    m = min(len(decoded), len(audio))
    ref = audio / max(1.0, float(np.abs(audio).max()))
    assert np.corrcoef(decoded[:m], ref[:m])[0, 1] > 0.8  # the same waveform, in time with the video


def test_render_video_size_length_and_captions(rendered, clip):
    path, facts = rendered
    audio, _ = clip
    info, _, frames = _decode(path)
    assert info["video_codec"] == "h264" and info["size"] == (480, 480)
    assert frames[0].shape == (480, 480, 3) and len(frames) == facts["frames"]
    assert len(frames) / info["fps"] >= len(audio) / SAMPLE_RATE
    assert facts["speaking_frames"] >= len(audio) / SAMPLE_RATE * info["fps"]
    assert facts["sentence"] == "go above the blue cube" or facts["command"]["verb"] == "goto"
    assert facts["decoded_correct"] is True and facts["modality"] == "oracle"
    # captions: the top and bottom strips are darkened relative to the bare scene's mid-band
    top, bottom = frames[-1][:40].mean(), frames[-1][-20:].mean()
    assert top < frames[-1][200:300].mean() and bottom < frames[-1][200:300].mean()


def test_first_frames_show_the_lip_clip(rendered, clip, tmp_path):
    import cv2

    path, _ = rendered
    _, lips = clip
    info, _, frames = _decode(path)
    # The same episode without the inset, recorded only through its first frames.
    bare_path = tmp_path / "bare.mp4"
    env = RecordEpisode(OracleCommand(gym.make("NavirCell-v0", **ENV)), bare_path, pip=False, label="oracle")
    env.reset(seed=SEED, options={"command": COMMANDS[SEED]})
    env.close()  # writes the episode as far as it got: the speaking phase and the first state
    _, _, bare = _decode(bare_path)
    for k in (0, 10):
        diff = np.abs(frames[k].astype(int) - bare[k].astype(int)).max(axis=2) > 40
        ys, xs = np.nonzero(diff)
        assert len(ys) > 5000, k  # a large inset, not compression noise
        y0, y1, x0, x1 = ys.min(), ys.max(), xs.min(), xs.max()
        assert x0 > 200 and y1 < 240, (k, y0, y1, x0, x1)  # in the top-right corner
        # and it shows the lip frame of its timestamp
        inset = frames[k][y0 + 4:y1 - 24, x0 + 4:x1 - 4].mean(axis=2)  # less the border and the label
        lip = lips[min(int(k / info["fps"] * LIP_FPS), len(lips) - 1)]
        want = cv2.resize(lip, (inset.shape[1], inset.shape[0])).astype(float)
        assert np.corrcoef(inset.reshape(-1), want.reshape(-1))[0, 1] > 0.6
    # once the robot acts, the inset is gone
    k = len(bare) - 1
    assert (np.abs(frames[k].astype(int) - bare[k].astype(int)).max(axis=2) > 40).sum() < 3000


def test_policy_sees_only_the_decoded_command(tmp_path):
    seen = []

    class Spy(ScriptedExpert):
        def act(self, obs):
            seen.append({k: np.shape(v) for k, v in obs.items()})
            return super().act(obs)

    facts = render_episode(tmp_path / "spy.mp4", seed=SEED, modality="oracle", policy=Spy, width=128, height=128)
    assert seen and all(s["command"] == (COMMAND_SIZE,) for s in seen)
    assert facts["steps"] == len(seen) and (tmp_path / "spy.mp4").is_file()


class _Interrupt(gym.Wrapper):
    """Raises KeyboardInterrupt on step ``at`` (as Ctrl-C inside a user's loop would)."""

    def __init__(self, env, at):
        super().__init__(env)
        self.at, self.n = at, 0

    def step(self, action):
        self.n += 1
        if self.n == self.at:
            raise KeyboardInterrupt
        return self.env.step(action)


def _run(env, seed=SEED):
    agent = ScriptedExpert()
    agent.reset()
    obs, _ = env.reset(seed=seed, options={"command": COMMANDS[seed]})
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(agent.act(obs))
        done = term or trunc


def test_record_episode_writes_on_episode_end(tmp_path):
    path = tmp_path / "ep-{episode}.mp4"
    raw = gym.make("NavirCell-v0", **ENV)
    env = OracleCommand(RecordEpisode(raw, path, width=160, height=128, tail_s=0.5))  # below the decoder: raw clip
    _run(env)
    rec = env.env
    assert [p.name for p in rec.paths] == ["ep-0.mp4"] and rec.last["success"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep-0.mp4"]  # no temporary file left
    _, chunks, frames = _decode(tmp_path / "ep-0.mp4")
    assert len(frames) == rec.last["frames"] == rec.last["speaking_frames"] + rec.last["steps"] + 1 + 10
    assert frames[0].shape == (128, 160, 3) and chunks
    env.close()


def test_record_episode_leaves_nothing_when_interrupted(tmp_path):
    path = tmp_path / "ep.mp4"
    env = RecordEpisode(_Interrupt(OracleCommand(gym.make("NavirCell-v0", **ENV)), at=5), path, width=128,
                        height=128)
    with pytest.raises(KeyboardInterrupt):
        _run(env)
    assert list(tmp_path.iterdir()) == []  # neither the video nor its temporary file
    env.close()
    assert list(tmp_path.iterdir()) == []

    # an exception leaving a with-block drops the recording too
    with pytest.raises(RuntimeError, match="user code"):
        with RecordEpisode(OracleCommand(gym.make("NavirCell-v0", **ENV)), path, width=128, height=128) as env2:
            env2.reset(seed=SEED, options={"command": COMMANDS[SEED]})
            assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())  # being written, under a temp name
            raise RuntimeError("user code failed")
    assert list(tmp_path.iterdir()) == []


def test_eval_video_records_an_episode_of_the_run(tmp_path, capsys):
    video = tmp_path / "run.mp4"
    assert navir("eval", "--modality", "oracle", "--episodes", "1", "--seed", str(SEED), "--verbs", "goto",
                 "--video", str(video), "--json", "--no-progress") == 0
    s = json.loads(capsys.readouterr().out)
    v = s["video"]
    assert v["path"] == str(video) and video.is_file() and v["seed"] == SEED
    assert v["command"]["verb"] == "goto" and v["success"] == (s["success_rate"] == 1.0)


class _PublicOnly(gym.Env):
    """Only the public NavirCell API RecordEpisode may use: dt, command_clip, render_camera, render_backend."""

    observation_space = gym.spaces.Dict({"command": gym.spaces.Box(0, 1, (COMMAND_SIZE,), np.float32)})
    action_space = gym.spaces.Box(-1, 1, (5,), np.float32)
    dt = 0.05
    render_backend = "stub"

    def __init__(self):
        self.rendered = []
        self.n = 0

    @property
    def command_clip(self):
        audio = np.zeros(8000, np.float32)
        audio[:4000] = 0.1 * np.sin(np.arange(4000) / 5.0)
        video = np.zeros((50, 44, 88), np.uint8)
        video[:10] = 128
        return {"audio": audio, "audio_length": np.array([4000]), "video": video, "video_length": np.array([10])}

    def render_camera(self, camera, width=None, height=None):
        self.rendered.append((camera, width, height))
        return np.full((height, width, 3), 90, np.uint8)

    def reset(self, *, seed=None, options=None):
        self.n = 0
        return {"command": np.zeros(COMMAND_SIZE, np.float32)}, {"sentence": "grab the mouse"}

    def step(self, action):
        self.n += 1
        done = self.n == 3
        return ({"command": np.zeros(COMMAND_SIZE, np.float32)}, 0.0, done, False,
                {"sentence": "grab the mouse", "is_success": done, "reason": ""})


def test_record_episode_uses_only_the_public_env_api(tmp_path):
    base = _PublicOnly()
    env = RecordEpisode(base, tmp_path / "ep.mp4", camera="wrist", width=96, height=64, tail_s=0.1)
    assert env.dt == 0.05 and env.fps == 20.0
    env.reset()
    for _ in range(3):
        env.step(np.zeros(5, np.float32))
    env.close()
    last = env.last
    assert last["success"] is True and last["steps"] == 3 and last["render_backend"] == "stub"
    assert last["audio_samples"] == 4000 and last["speaking_frames"] == math.ceil(4000 / SAMPLE_RATE * 20)
    assert base.rendered and set(base.rendered) == {("wrist", 96, 64)}
    _, chunks, frames = _decode(tmp_path / "ep.mp4")
    assert frames[0].shape == (64, 96, 3) and len(frames) == last["frames"] and chunks


def test_record_episode_refuses_other_envs(tmp_path):
    with pytest.raises(ValueError, match="needs a NavirCell env"):
        RecordEpisode(gym.make("CartPole-v1"), tmp_path / "x.mp4")
