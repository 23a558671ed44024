"""agents.factory: modality -> wrapped env and recognizer; the one home of the modality, verb and version facts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import bc, factory, sb3
from agents import evaluate as ev
from agents.oracle import OracleCommand
from navir_avsr.lang.grammar import VERBS, check_verbs
from navir_avsr.runtime.versions import AVSR_VERSIONS, versions
from navir_env.wrappers import DecodeCommand
from tests.agents_helpers import SpyClips, always_go_home
from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]


def test_model_modalities_are_the_shipped_models():
    """The factory's modalities are the recognizer's shipped models plus the oracle, in one order everywhere."""
    from navir_avsr.model.recognizer import SHIPPED, models_dir

    assert factory.MODEL_MODALITIES == SHIPPED
    for m in SHIPPED:
        assert factory.shipped_model_file(m) == models_dir() / f"{m}.pt"
    assert factory.MODALITIES == ("oracle", "av", "audio", "video") == ev.MODALITIES
    assert set(sb3.TRAIN_MODALITIES) == set(factory.MODALITIES)


def test_one_modality_check_keeps_each_callers_message(tmp_path):
    with pytest.raises(ValueError) as e:
        ev.evaluate(2, modality="lidar", progress=False)
    assert str(e.value) == "unknown modality 'lidar'; expected one of ('oracle', 'av', 'audio', 'video')"
    train_msg = "unknown modality 'lidar'; expected one of ('av', 'audio', 'video', 'oracle')"
    for call in (lambda: sb3.check_run("sac", ["goto"], 10, 1, tmp_path / "s", modality="lidar"),
                 lambda: sb3.make_env_fn(["goto"], modality="lidar"),
                 lambda: bc.check_bc(["goto"], tmp_path / "b", modality="lidar")):
        with pytest.raises(ValueError) as e:
            call()
        assert str(e.value) == train_msg
    with pytest.raises(ValueError, match="unknown modality"):
        factory.make_env({"clip_source": SpyClips()}, "lidar", always_go_home)


def test_one_verb_check_everywhere(tmp_path):
    msg = f"unknown verbs ['fly']; expected a non-empty subset of {VERBS}"
    assert check_verbs(["goto", "pick"]) == ("goto", "pick")
    for call in (lambda: check_verbs(["goto", "fly"]), lambda: ev.episode_commands(["fly"]),
                 lambda: sb3.make_env_fn(["fly"], modality="oracle"),
                 lambda: sb3.check_run("sac", ["fly"], 10, 1, tmp_path / "s", modality="oracle"),
                 lambda: bc.check_bc(["fly"], tmp_path / "b", modality="oracle")):
        with pytest.raises(ValueError) as e:
            call()
        assert str(e.value) == msg
    with pytest.raises(ValueError, match=r"unknown verbs \[\]; expected a non-empty subset"):
        check_verbs([])


def test_oracle_env_and_recognizer():
    env = factory.make_env({"clip_source": SpyClips()}, "oracle", recognizer=always_go_home)
    try:
        assert isinstance(env, OracleCommand)  # the oracle ignores any recognizer
    finally:
        env.close()
    assert factory.resolve_recognizer("oracle", always_go_home) is None
    assert factory.recognizer_factory("oracle") is None
    assert factory.recognizer_name("oracle", None, None) == "oracle" == factory.model_name("oracle")


def test_a_callable_recognizer_is_used_as_is():
    env = factory.make_env({"clip_source": SpyClips()}, "av", recognizer=always_go_home)
    try:
        assert isinstance(env, DecodeCommand) and env.recognizer is always_go_home
        _, info = env.reset(seed=0)
        assert info["decoded_sentence"] == "go home"
    finally:
        env.close()
    assert factory.recognizer_name("av", always_go_home, always_go_home) == \
        "custom recognizer always_go_home (in place of av)"


def test_oracle_runs_never_import_torch_or_the_model():
    # only the torch-free list of shipped models (navir_avsr.model.shipped) may load
    code = ("import sys; from agents import evaluate, sb3, bc, sweep; from agents.factory import make_env; "
            "from tests.agents_helpers import SpyClips; make_env({'clip_source': SpyClips()}, 'oracle').close(); "
            "bad = sorted(m for m in sys.modules if m.startswith(('torch', 'navir_avsr.model.')) "
            "and m != 'navir_avsr.model.shipped'); "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr


def test_recognizer_by_path_runs_a_real_model(tmp_path):
    from navir_env.operator import Operator
    from tests.avsr_helpers import tiny_model_file

    path = tiny_model_file(tmp_path / "tiny.pt", modality="av")
    env = factory.make_env({"clip_source": Operator(snr_db=-5.0)}, "av", str(path))
    from navir_avsr.lang.grammar import parse
    from navir_env.wrappers import command_one_hot

    obs, info = env.reset(seed=0, options={"sentence": "go home"})
    # An untrained model decodes some grammatical sentence: the wrapper reports it faithfully.
    assert parse(info["decoded_sentence"]) == info["decoded_command"]
    assert np.array_equal(obs["command"], command_one_hot(info["decoded_command"]))
    assert info["decoded_correct"] == (info["decoded_command"] == parse("go home"))
    assert factory.recognizer_name("av", str(path), env.recognizer).startswith("tiny (av, tiny.pt, sha256 ")
    env.close()


def test_bad_recognizers_are_refused(tmp_path):
    from navir_avsr.model.recognizer import ModelFileError

    (tmp_path / "junk.pt").write_bytes(b"not a model")
    for bad in (tmp_path / "junk.pt", str(tmp_path / "missing.pt")):
        with pytest.raises(ModelFileError):
            factory.make_env({"clip_source": SpyClips()}, "av", bad)
        with pytest.raises(ModelFileError):
            factory.load_recognizer(bad)
    with pytest.raises(ValueError, match="recognizer must be a model name, a path or a callable, got int"):
        factory.resolve_recognizer("av", 42)


def test_missing_shipped_model_is_unavailable(tmp_path, monkeypatch):
    monkeypatch.setattr(factory, "shipped_model_file", lambda m: tmp_path / f"{m}.pt")
    for call in (factory.check_model, factory.recognizer_factory, factory.resolve_recognizer):
        with pytest.raises(factory.ModelUnavailableError, match="the shipped video model is not available yet"):
            call("video")
    assert ev.ModelUnavailableError is factory.ModelUnavailableError
    factory.check_model("oracle")


def test_default_recognizer_is_the_shipped_av_model():
    from navir_avsr.lang.grammar import parse
    from navir_avsr.model.recognizer import Recognizer
    from navir_env.wrappers import command_one_hot

    env = factory.make_env({"speakers": "unseen"}, "av")
    assert isinstance(env.recognizer, Recognizer) and env.recognizer.name == "av"
    correct = 0
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        assert parse(info["decoded_sentence"]) == info["decoded_command"]
        assert np.array_equal(obs["command"], command_one_hot(info["decoded_command"]))
        correct += info["decoded_correct"]
    env.close()
    # Clean speech from unseen speakers: the shipped model's card reports well above chance (1/47).
    assert correct >= 3


def test_one_versions_function_records_each_callers_fields():
    import platform

    import mujoco
    import torch

    from navir_avsr import __version__

    assert list(versions()) == list(AVSR_VERSIONS) == ["navir_avsr", "torch", "numpy", "python"]
    assert versions() == {"navir_avsr": __version__, "torch": torch.__version__, "numpy": np.__version__,
                          "python": platform.python_version()}
    assert versions("navir", "mujoco", models={"av": "x"}) == {"navir": __version__, "mujoco": mujoco.__version__,
                                                               "models": {"av": "x"}}
    from agents import runs

    card = runs.card_versions()
    assert list(card) == list(runs.CARD_VERSIONS) == ["navir", "stable_baselines3", "torch", "mujoco",
                                                           "gymnasium", "numpy", "python"]
    json.dumps(card)
    with pytest.raises(ImportError):
        versions("no_such_library_here")


def test_packages_keep_their_public_names_and_import_no_private_ones():
    for mod in (sb3, bc):
        assert all(hasattr(mod, name) for name in mod.__all__), mod.__name__
    for name in ("train", "check_run", "make_training_env", "make_env_fn", "EVAL_SEED0", "TRAIN_SEED0",
                 "training_seed", "DEFAULT_SNR_DB", "TRAIN_MODALITIES", "latest_checkpoint"):
        assert hasattr(sb3, name), name
    for name in ("train_bc", "check_bc", "collect", "ExpertLabeler", "augment_goto", "augment_distractors",
                 "episode_seed0", "SEED_STRIDE", "DISTRACTOR_CLEARANCE", "fit_actor", "new_model"):
        assert hasattr(bc, name), name

    guard = load_script(".ci/private_imports.py", "private_imports")
    files = [ROOT / "agents" / f for f in ("factory.py", "evaluate.py", "timing.py", "seeds.py", "oracle.py")]
    files += sorted((ROOT / "agents" / "sb3").glob("*.py")) + sorted((ROOT / "agents" / "bc").glob("*.py"))
    files += [ROOT / "navir_env" / "wrappers.py"]
    assert [f for p in files for f in guard.findings(p, ROOT)] == []


def test_closed_loop_decodes_quantized_models_on_the_integer_path(tmp_path):
    """The shipped (QAT) models decode in exact integer arithmetic, the same on every CPU; float models on torch."""
    from navir_avsr.model.recognizer import Recognizer
    from tests.avsr_helpers import lips, speechlike, tiny_model_file

    rec = factory.load_recognizer("av")
    assert rec.backend == factory.CLOSED_LOOP_BACKEND == "integer"
    assert "backend integer" in factory.model_name("av", rec)
    audio, frames = speechlike(2.0), lips(2.0)
    reference = Recognizer.load("av", backend="integer")
    assert np.array_equal(rec.logits(audio, 16000, frames), reference.logits(audio, 16000, frames))
    float_rec = factory.load_recognizer(tiny_model_file(tmp_path / "float.pt"))
    assert float_rec.backend == "torch"


def test_load_recognizer_bounds_onednn_primitive_cache_unless_set(monkeypatch):
    monkeypatch.delenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY", raising=False)
    factory.load_recognizer("av")
    assert factory.ONEDNN_PRIMITIVE_CACHE_CAPACITY > 1024  # above oneDNN's default, which evicts for good
    assert int(os.environ["ONEDNN_PRIMITIVE_CACHE_CAPACITY"]) == factory.ONEDNN_PRIMITIVE_CACHE_CAPACITY
    monkeypatch.setenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY", "64")
    factory.load_recognizer("av")
    assert os.environ["ONEDNN_PRIMITIVE_CACHE_CAPACITY"] == "64"  # the caller's own setting kept


_PRIMITIVES_SCRIPT = """
import sys
sys.path[:0] = [{root!r}, {tests!r}]
from agents import factory
from avsr_helpers import lips, speechlike
rec = factory.load_recognizer("av")
for n_pass in (1, 2):
    print("pass", n_pass, flush=True)
    for frames in range(10, 70):  # 60 short clip lengths: ~1300 primitives, more than the default 1024
        rec(speechlike(frames / 25), lips(frames / 25))
"""


@pytest.mark.slow
def test_a_recognizer_loaded_here_keeps_every_onednn_primitive_of_its_clip_lengths():
    """Run twice over the same clip lengths, the second pass makes no primitive: the cache holds them all."""
    env = {k: v for k, v in os.environ.items() if k != "ONEDNN_PRIMITIVE_CACHE_CAPACITY"}
    env["ONEDNN_VERBOSE"] = "profile_create"  # one line per primitive made, cache_miss when it was new
    script = _PRIMITIVES_SCRIPT.format(root=str(Path(__file__).resolve().parents[2]),
                                       tests=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300,
                         check=True).stdout
    first, second = out.split("pass 2")
    misses = [part.count("create:cache_miss") for part in (first, second)]
    assert misses[0] > 1024, misses  # the test is meaningful only past the default capacity
    assert misses[1] == 0, misses
