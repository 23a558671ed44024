"""DecodeCommand: the decoded command replaces the clip; errors cost the spoken task."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from navir_avsr.lang.grammar import COMMANDS, SENTENCES, Command, parse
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


def test_recognizer_by_path_runs_a_real_model(tmp_path):
    from tests.avsr_helpers import tiny_model_file

    path = tiny_model_file(tmp_path / "tiny.pt", modality="av")
    from navir_env.operator import Operator

    env = DecodeCommand(NavirCellEnv(clip_source=Operator(snr_db=-5.0)), recognizer=str(path))
    obs, info = env.reset(seed=0, options={"sentence": "go home"})
    # An untrained model decodes some grammatical sentence: the wrapper reports it faithfully.
    assert parse(info["decoded_sentence"]) == info["decoded_command"]
    assert np.array_equal(obs["command"], command_one_hot(info["decoded_command"]))
    assert info["decoded_correct"] == (info["decoded_command"] == parse("go home"))


def test_bad_recognizers_are_refused(tmp_path):
    from navir_avsr.model.recognizer import ModelFileError

    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ModelFileError):
        DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=str(tmp_path / "junk.pt"))
    with pytest.raises(ModelFileError):
        DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="callable"):
        DecodeCommand(NavirCellEnv(clip_source=coded_clip), recognizer=42)


def test_default_recognizer_is_the_shipped_av_model():
    from navir_avsr.model.recognizer import Recognizer

    env = DecodeCommand(NavirCellEnv(speakers="unseen"))
    assert isinstance(env.recognizer, Recognizer) and env.recognizer.name == "av"
    correct = 0
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        assert parse(info["decoded_sentence"]) == info["decoded_command"]
        assert np.array_equal(obs["command"], command_one_hot(info["decoded_command"]))
        correct += info["decoded_correct"]
    # Clean speech from unseen speakers: the shipped model's card reports well above chance (1/47).
    assert correct >= 3
