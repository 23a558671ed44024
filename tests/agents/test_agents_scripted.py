"""ScriptedExpert: solves every verb from the decoded command alone, and only from it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import navir_env  # noqa: F401  (registers NavirCell-v0)
from agents.oracle import OracleCommand
from agents.scripted import ScriptedExpert
from navir_avsr.lang.grammar import Command
from navir_env.obs import POSE_POS, TCP_POS, object_row
from navir_env.wrappers import COMMAND_SIZE, DecodeCommand, command_from_one_hot, command_one_hot
from tests.agents_helpers import ONE_PER_VERB


def _run(env, expert, seed, command, max_steps=300, hook=None):
    obs, info = env.reset(seed=seed, options={"command": command})
    expert.reset()
    for t in range(max_steps):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        if hook is not None:
            hook(t, env)
        if terminated or truncated:
            break
    return obs, info


class _Recorder(dict):
    """An observation that remembers which keys were read."""

    def __init__(self, obs):
        super().__init__(obs)
        self.read: set[str] = set()

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)


@pytest.fixture(scope="module")
def oracle_env():
    # real operator speech (espeak, cached under the test NAVIR_CACHE); clean, so resets stay quick
    env = OracleCommand(gym.make("NavirCell-v0"))
    yield env
    env.close()


@pytest.mark.parametrize("command", ONE_PER_VERB, ids=lambda c: c.verb)
def test_solves_each_verb_with_the_oracle(oracle_env, command):
    obs, info = _run(oracle_env, ScriptedExpert(), seed=11, command=command)
    assert info["command"] == command
    assert info["is_success"], info["reason"]  # the env's own success check


def test_oracle_wrapper_matches_decode_command_space(oracle_env):
    obs, info = oracle_env.reset(seed=3, options={"command": Command("pick", "mouse")})
    assert oracle_env.observation_space["command"].shape == (COMMAND_SIZE,)
    assert oracle_env.observation_space.contains(obs)
    assert command_from_one_hot(obs["command"]) == info["command"] == info["decoded_command"]
    assert info["decoded_correct"] is True
    decode = DecodeCommand(gym.make("NavirCell-v0"), recognizer=lambda a, f: "grab the mouse")
    assert decode.observation_space == oracle_env.observation_space


def test_wrong_decode_does_the_wrong_thing():
    """Spoken: pick the blue cube. Decoded: pick the yellow cube. The expert lifts the yellow one."""
    spoken = Command("pick", "blue_cube")
    env = DecodeCommand(gym.make("NavirCell-v0"), recognizer=lambda audio, frames: "grab the yellow cube")
    obs, info = _run(env, ScriptedExpert(), seed=5, command=spoken, max_steps=120)
    assert info["decoded_correct"] is False and info["decoded_command"] == Command("pick", "yellow_cube")
    assert not info["is_success"]
    yellow = obs["objects"][1]
    assert yellow[2] > 0.1, "the decoded (wrong) object was not lifted"
    env.close()


def test_wrong_container_lands_in_the_decoded_one():
    spoken = Command("place", "battery", "box")
    env = DecodeCommand(gym.make("NavirCell-v0"), recognizer=lambda audio, frames: "drop the battery in the bin")
    _, info = _run(env, ScriptedExpert(), seed=8, command=spoken, max_steps=150)
    assert not info["is_success"]
    assert "in the bin" in info["reason"], info["reason"]
    env.close()


def test_reads_only_robot_objects_and_command(oracle_env):
    obs, info = oracle_env.reset(seed=2, options={"command": Command("goto", "white_ball")})
    expert = ScriptedExpert()
    expert.reset()
    for _ in range(5):
        rec = _Recorder(obs)
        action = expert.act(rec)  # obs only: act takes no info, env or task
        assert rec.read <= {"robot", "objects", "command"}
        obs, *_ = oracle_env.step(action)
    # same observation, different one-hot -> different action: the command comes from obs alone
    a = ScriptedExpert()
    b = ScriptedExpert()
    go_ball = a.act(obs)
    other = dict(obs, command=command_one_hot(Command("goto", location="bin")))
    assert not np.allclose(go_ball[:3], b.act(other)[:3])


def test_nothing_decoded_holds_still():
    """All-zero one-hot (an ungrammatical hypothesis) -> hold; a held object stays held."""
    env = DecodeCommand(gym.make("NavirCell-v0"), recognizer=lambda audio, frames: "mumble mumble")
    obs, info = env.reset(seed=4, options={"command": Command("place", "mouse", "bin")})
    assert not obs["command"].any()
    expert = ScriptedExpert()
    expert.reset()
    tcp0 = obs["robot"][TCP_POS].copy()
    mouse0 = obs["objects"][object_row("mouse"), POSE_POS].copy()
    for _ in range(30):
        obs, _, _, _, info = env.step(expert.act(obs))
    assert np.linalg.norm(obs["robot"][TCP_POS] - tcp0) < 0.01
    assert np.linalg.norm(obs["objects"][object_row("mouse"), POSE_POS] - mouse0) < 0.01
    assert not info["is_success"]
    env.close()


def test_refuses_the_raw_clip():
    env = gym.make("NavirCell-v0")
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="DecodeCommand"):
        ScriptedExpert().act(obs)
    env.close()


def test_replans_when_the_target_moves(oracle_env):
    """Goto the blue cube; the cube is moved mid-episode; the expert follows it."""
    command = Command("goto", "blue_cube")

    def shove(t, env):
        if t == 3:
            cell = env.unwrapped.cell
            cell.place_on_table(env.unwrapped.data, "blue_cube", 0.30, -0.20)

    obs, info = _run(oracle_env, ScriptedExpert(), seed=6, command=command, hook=shove)
    assert info["is_success"], info["reason"]
    assert np.allclose(obs["objects"][0, :2], [0.30, -0.20], atol=0.01)



def test_target_model_tracks_the_controllers_target(oracle_env):
    """The expert's copy of the TCP target moves as EEController's own (one shared integrate_target)."""
    obs, _ = oracle_env.reset(seed=5, options={"command": Command("move", "blue_cube", "box")})
    expert = ScriptedExpert()
    expert.reset()
    ctrl = oracle_env.unwrapped.controller
    for _ in range(60):
        obs, *_ = oracle_env.step(expert.act(obs))
        # the expert reads the TCP from the float32 observation, the controller from the simulator
        assert np.allclose(expert._model.pos, ctrl.target_pos, atol=1e-5)
        assert expert._model.yaw == pytest.approx(ctrl.target_yaw, abs=1e-6)
