"""ReactiveExpert: the scripted plans as a feedback law; every action is a function of the observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import navir_env  # noqa: F401  (registers NavirCell-v0)
from agents.oracle import OracleCommand
from agents.reactive import ReactiveExpert
from agents.scripted import ScriptedExpert
from tests.agents_helpers import ONE_PER_VERB, SpyClips


@pytest.fixture(scope="module")
def env():
    e = OracleCommand(gym.make("NavirCell-v0", clip_source=SpyClips()))
    yield e
    e.close()


@pytest.mark.parametrize("command", ONE_PER_VERB, ids=lambda c: c.verb)
def test_solves_each_verb(env, command):
    obs, info = env.reset(seed=3, options={"command": command})
    expert = ReactiveExpert()
    for _ in range(300):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        if terminated or truncated:
            break
    assert terminated and info["is_success"], (expert.phase, info.get("reason"))


@pytest.mark.parametrize("command", ONE_PER_VERB[:2] + ONE_PER_VERB[4:], ids=lambda c: c.verb)
def test_every_action_is_a_function_of_the_observation_whoever_acted_before(env, command):
    """A fresh expert at every step acts exactly as one that saw the whole episode, with a random
    learner acting half the steps: no phase, counter or memory behind the action. The generator-based
    ScriptedExpert fails this (it is why its clones stalled)."""
    obs, _ = env.reset(seed=8, options={"command": command})
    rng = np.random.default_rng(0)
    kept, scripted, differs = ReactiveExpert(), ScriptedExpert(), 0
    for t in range(120):
        a = kept.act(obs)
        assert np.array_equal(a, ReactiveExpert().act(obs)), (t, kept.phase)
        s = scripted.act(obs)
        fresh = ScriptedExpert()
        differs += not np.array_equal(s, fresh.act(obs))
        step = a if t % 2 == 0 else rng.uniform(-1, 1, 5).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(step)
        if terminated or truncated:
            break
    assert differs > 0  # the contrast: the scripted expert's action depends on its past
