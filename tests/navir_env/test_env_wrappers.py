"""DecodeCommand: the decoded command replaces the clip; errors cost the spoken task."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from navir_avsr.lang.grammar import COMMANDS, SENTENCES, Command
from navir_avsr.media.spec import LIP_SHAPE
from navir_env.env import NavirCellEnv
from navir_env.wrappers import COMMAND_SIZE, DecodeCommand, command_from_one_hot, command_one_hot


def coded_clip(sentence, rng):
    """A clip whose audio length encodes the sentence, so a test recognizer can 'hear' it."""
    n = 1000 + SENTENCES.index(sentence)
    return np.full(n, 0.01, np.float32), np.zeros((8,) + LIP_SHAPE, np.uint8)


def oracle(audio, frames):
    return SENTENCES[len(audio) - 1000]


def test_one_hot_round_trip():
    for c in COMMANDS:
        v = command_one_hot(c)
        assert v.shape == (COMMAND_SIZE,) and v.sum() == 3
        assert command_from_one_hot(v) == c
    assert command_from_one_hot(command_one_hot(None)) is None
    assert len({command_one_hot(c).tobytes() for c in COMMANDS}) == len(COMMANDS)


def test_correct_decoding_reports_match():
    env = DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=oracle)
    obs, info = env.reset(seed=0, options={"sentence": "drop the white ball in the bin"})
    assert info["decoded_correct"] and info["decoded_command"] == Command("place", "white_ball", "bin")
    assert command_from_one_hot(obs["command"]) == info["command"]
    obs, _, _, _, info = env.step(np.zeros(5, np.float32))
    assert command_from_one_hot(obs["command"]) == Command("place", "white_ball", "bin") and info["decoded_correct"]


def test_wrong_decoding_keeps_spoken_ground_truth():
    env = DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=lambda a, f: "go home")
    obs, info = env.reset(seed=0, options={"sentence": "grab the mouse"})
    assert not info["decoded_correct"]
    assert info["command"] == Command("pick", "mouse")  # success is still judged on what was spoken
    assert command_from_one_hot(obs["command"]) == Command("goto", location="home")


def test_ungrammatical_hypothesis_is_no_command():
    env = DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=lambda a, f: "grab the the")
    obs, info = env.reset(seed=0)
    assert info["decoded_command"] is None and not obs["command"].any() and not info["decoded_correct"]


def test_wrapped_env_passes_checkers():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=oracle), skip_render_check=True)
        sb3_check_env(DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=oracle), warn=True)


def test_the_wrapper_takes_only_a_callable():
    """Loading a model by name or path is agents' job (agents.factory); navir_env never imports the model."""
    for bad in (42, "av", None):
        with pytest.raises(ValueError, match="callable"):
            DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=bad)


def test_navir_env_never_imports_the_recognizer_model():
    import subprocess
    import sys

    code = ("import sys, navir_env, navir_env.env, navir_env.wrappers, navir_env.operator; "
            "bad = sorted(m for m in sys.modules if m.startswith(('navir_avsr.model', 'navir_avsr.training', "
            "'torch'))); "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
