"""One error base per package, all under :class:`navir_avsr.errors.NavirError`.

The classes are discovered by importing every module of the three packages, so
a new exception class that forgets its package's base fails here.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import navir_avsr
from agents.errors import AgentsError
from navir_avsr.errors import NavirError
from navir_env.errors import EnvError

# navir_avsr's classes derive from NavirError directly; the other packages have their own base.
PACKAGE_BASES: dict[str, type[BaseException]] = {
    "navir_avsr": NavirError,
    "navir_env": EnvError,
    "agents": AgentsError,
}


def _exception_classes() -> list[type[BaseException]]:
    """Every exception class defined (not merely imported) in a module of the three packages.

    Warning categories (e.g. ``GridWarning``) are not errors: nothing raises them, so they are left out.
    Nor are exits (``SystemExit`` subclasses, e.g. ``navir_avsr.runtime.workers.Terminated``): they end the
    program, and an ``except NavirError`` (or ``except Exception``) must never catch them.
    """
    found: dict[str, type[BaseException]] = {}
    for package in PACKAGE_BASES:
        root = importlib.import_module(package)
        modules = [root] + [importlib.import_module(info.name)
                            for info in pkgutil.walk_packages(root.__path__, package + ".")]
        for module in modules:
            for _, obj in inspect.getmembers(module, inspect.isclass):
                if (issubclass(obj, BaseException) and not issubclass(obj, (Warning, SystemExit))
                        and obj.__module__ == module.__name__):
                    found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


CLASSES = _exception_classes()


def test_discovery_finds_the_known_classes():
    names = {c.__name__ for c in CLASSES}
    # A sample from each layer: if discovery silently found nothing, every check below would pass.
    assert {"NavirError", "GrammarError", "MediaError", "ModelFileError", "CorpusError", "ClipRejected",
            "EspeakError", "EnvError", "AgentsError", "ModelUnavailableError", "UserError"} <= names


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: f"{c.__module__}.{c.__qualname__}")
def test_every_exception_has_its_package_base(cls):
    package = cls.__module__.split(".")[0]
    assert issubclass(cls, NavirError)
    assert issubclass(cls, PACKAGE_BASES[package]), f"{cls.__qualname__} must derive from {PACKAGE_BASES[package]}"


@pytest.mark.parametrize("name, builtin", [
    ("GrammarError", ValueError),
    ("MediaError", ValueError),
    ("SynthesisError", RuntimeError),
    ("RoomError", ValueError),
    ("FeatureError", ValueError),
    ("ModelFileError", ValueError),
    ("RecognitionError", ValueError),
    ("AkidaIncompatible", ValueError),
    ("CorpusError", ValueError),
    ("RecordingError", RuntimeError),
    ("GridLayoutError", ValueError),
    ("ModelUnavailableError", RuntimeError),
])
def test_builtin_bases_are_kept(name, builtin):
    # Callers written before the hierarchy catch ValueError / RuntimeError: they must keep working.
    # Looked up by name, so the check survives a class moving to another module.
    (cls,) = [c for c in CLASSES if c.__name__ == name]
    assert issubclass(cls, builtin)


def test_navir_error_is_exported_at_the_top():
    assert navir_avsr.NavirError is NavirError
    assert "NavirError" in navir_avsr.__all__


# --- except NavirError catches a real error from each layer ---------------------------

def test_catches_an_out_of_grammar_sentence():
    from navir_avsr.lang.grammar import parse

    with pytest.raises(NavirError, match="unknown word"):
        parse("fly the drone to the moon")


def test_catches_a_missing_media_file(tmp_path):
    from navir_avsr.media.io import read_audio, read_video

    with pytest.raises(NavirError, match="no such audio file"):
        read_audio(tmp_path / "absent.wav")
    with pytest.raises(NavirError, match="no such video file"):
        read_video(tmp_path / "absent.mp4")


def test_catches_loading_a_non_model_file(tmp_path):
    from navir_avsr.model.recognizer import Recognizer

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(NavirError, match="not a readable navir model file"):
        Recognizer.load(junk)


def test_catches_a_bad_sentence_given_to_the_env():
    # navir_env defines no error of its own: the grammar's error reaches the caller unchanged.
    from navir_env.env import NavirCellEnv

    def no_clip(sentence, rng):
        raise AssertionError("the sentence must be refused before any clip is made")

    env = NavirCellEnv(clip_source=no_clip)
    try:
        with pytest.raises(NavirError, match="unknown word"):
            env.reset(seed=0, options={"sentence": "fly the drone to the moon"})
    finally:
        env.close()


def test_catches_a_cli_user_error(tmp_path):
    from agents.cli import build_parser

    args = build_parser().parse_args(["avsr", "train", "--qat", "--out", str(tmp_path / "never")])
    with pytest.raises(NavirError, match="--init"):
        args.func(args)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("case", ["nan action", "bad layout", "bogus render_mode", "step before reset",
                                  "unknown object"])
def test_the_env_raises_its_own_errors(case):
    """The README's promise: what the env refuses derives from NavirError (via EnvError), builtin base kept."""
    import numpy as np

    from navir_env import obs
    from navir_env.env import NavirCellEnv

    if case == "bogus render_mode":
        with pytest.raises(EnvError) as info:
            NavirCellEnv(render_mode="bogus")
        assert isinstance(info.value, ValueError)
        return
    if case == "unknown object":
        with pytest.raises(EnvError) as info:
            obs.object_row("teapot")
        assert isinstance(info.value, KeyError)
        return
    env = NavirCellEnv()
    try:
        if case == "step before reset":
            with pytest.raises(EnvError) as info:
                env.step(np.zeros(env.action_space.shape))
            assert isinstance(info.value, RuntimeError)
            return
        if case == "bad layout":
            with pytest.raises(EnvError) as info:
                env.reset(seed=0, options={"layout": {"objects": {}, "containers": {}}})
        else:
            env.reset(seed=0)
            with pytest.raises(EnvError) as info:
                env.step(np.array([np.nan, 0, 0, 0, 0]))
        assert isinstance(info.value, ValueError)
    finally:
        env.close()
