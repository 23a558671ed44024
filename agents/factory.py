"""From a modality to the command-wrapped env and its recognizer: the one place agents builds either.

A *modality* says how a policy hears the operator:

- ``oracle``: the true command (:class:`~agents.oracle.OracleCommand`), a
  control-side reference upper bound; no recognizer.
- ``av``, ``audio``, ``video`` (:data:`MODEL_MODALITIES`): the shipped model of
  that name decodes the noisy clip (:class:`~navir_env.wrappers.DecodeCommand`);
  while it is not shipped, :class:`ModelUnavailableError` ("the shipped
  <modality> model is not available yet") is raised before any work starts.

A caller may put its own recognizer in place of the shipped one: a model's
name or path (loaded by :func:`load_recognizer`, the one place agents loads a
model) or any :class:`~navir_env.wrappers.Recognize` callable
``(audio, frames) -> sentence``.

torch is imported only when a model is loaded, so ``oracle`` runs never pay for it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents.errors import AgentsError
from navir_avsr.model.shipped import ONEDNN_PRIMITIVE_CACHE_CAPACITY, SHIPPED, shipped_file
from navir_env.wrappers import DecodeCommand, Recognize

from .oracle import OracleCommand

__all__ = [
    "ORACLE",
    "ONEDNN_PRIMITIVE_CACHE_CAPACITY",
    "MODEL_MODALITIES",
    "MODALITIES",
    "RecognizerSpec",
    "ModelUnavailableError",
    "check_modality",
    "shipped_model_file",
    "check_model",
    "load_recognizer",
    "recognizer_factory",
    "resolve_recognizer",
    "make_env",
    "command_env",
    "command_env_spec",
    "model_name",
    "recognizer_name",
    "CLOSED_LOOP_BACKEND",
]

#: The modality whose policy is given the true command (no recognizer; a reference only).
ORACLE = "oracle"
#: The modalities that decode with a shipped model (:data:`navir_avsr.model.shipped.SHIPPED`).
MODEL_MODALITIES: tuple[str, ...] = SHIPPED
#: Every modality, in the order messages list them.
MODALITIES: tuple[str, ...] = (ORACLE, *MODEL_MODALITIES)

#: A recognizer in place of a modality's shipped model: a model name or path, a callable, or None (the shipped one).
RecognizerSpec = Recognize | str | os.PathLike | None



class ModelUnavailableError(AgentsError, RuntimeError):
    """A modality whose recognizer model cannot be loaded (not shipped yet, or missing)."""


def check_modality(modality: str, expected: Sequence[str] = MODALITIES) -> None:
    """The one check of a modality name.

    Args:
        expected: the modalities the caller takes, in the order its message lists them.

    Raises:
        ValueError: ``unknown modality 'x'; expected one of (...)``.
    """
    if modality not in expected:
        raise ValueError(f"unknown modality {modality!r}; expected one of {tuple(expected)}")


def shipped_model_file(modality: str) -> Path:
    """The ``.pt`` of a model modality's shipped model, found without importing torch."""
    return shipped_file(modality)


def check_model(modality: str) -> None:
    """Fail fast, without loading torch, when a model modality's shipped model file is missing.

    A cheap pre-flight check for command lines; :func:`recognizer_factory` still
    decides whether the file loads.

    Raises:
        ValueError: an unknown modality.
        ModelUnavailableError: the model file of ``av`` / ``audio`` / ``video`` does not exist.
    """
    check_modality(modality)
    if modality != ORACLE and not shipped_model_file(modality).is_file():
        raise ModelUnavailableError(f"the shipped {modality} model is not available yet "
                                    f"({shipped_model_file(modality)} is missing)")


#: What runs a quantized model's network in closed loop: the integer path (the Akida arithmetic).
#: Its integers are exact, so a decode is the same on every CPU; torch's float kernels sum in an
#: order that depends on the CPU, and a near tie between two sentences could go either way.
CLOSED_LOOP_BACKEND = "integer"


def load_recognizer(name_or_path: str | os.PathLike, *, threads: int | None = 1) -> Recognize:
    """A navir recognizer (``navir_avsr.Recognizer``) from a shipped model's name or a model file.

    The one place agents loads a model. A quantized (QAT) model, every shipped one, runs on
    :data:`CLOSED_LOOP_BACKEND`; a float model on torch. ``threads``: torch threads of this
    process (default 1, since evaluation and training parallelise over processes; None leaves
    torch's setting alone). Loading bounds oneDNN's primitive cache of the process
    (:data:`navir_avsr.model.recognizer.ONEDNN_PRIMITIVE_CACHE_CAPACITY`).

    Raises:
        navir_avsr.model.recognizer.ModelFileError: unknown name, missing, corrupt or foreign file.
    """
    import dataclasses

    from navir_avsr.model.recognizer import Recognizer

    rec = Recognizer.load(name_or_path, threads=threads)
    return dataclasses.replace(rec, backend=CLOSED_LOOP_BACKEND) if rec.quantized else rec


def recognizer_factory(modality: str) -> Recognize | None:
    """The shipped recognizer ``(audio, frames) -> sentence`` of a modality; ``None`` for ``oracle``.

    The one place decoded modalities plug in: ``av``, ``audio`` and ``video`` load the
    shipped model of that name (:func:`load_recognizer`, one torch thread per process).

    Raises:
        ValueError: an unknown modality.
        ModelUnavailableError: the modality's shipped model is missing or cannot be loaded.
    """
    check_model(modality)
    if modality == ORACLE:
        return None
    from navir_avsr.model.recognizer import ModelFileError

    try:
        return load_recognizer(modality)
    except ModelFileError as exc:
        raise ModelUnavailableError(f"the shipped {modality} model cannot be loaded: {exc}") from None


def resolve_recognizer(modality: str, recognizer: RecognizerSpec = None) -> Recognize | None:
    """The recognizer a modality's env decodes with in this process (None for ``oracle``).

    ``recognizer`` None: the modality's shipped model (:func:`recognizer_factory`); a
    model name or path: that model (:func:`load_recognizer`); a callable: itself.
    ``oracle`` ignores ``recognizer``.

    Raises:
        ValueError: an unknown modality, or a ``recognizer`` that is none of the above.
        ModelUnavailableError: the shipped model is missing or cannot be loaded.
        navir_avsr.model.recognizer.ModelFileError: the named model or file cannot be loaded.
    """
    check_modality(modality)
    if modality == ORACLE:
        return None
    if recognizer is None:
        return recognizer_factory(modality)
    if isinstance(recognizer, (str, os.PathLike)):
        return load_recognizer(recognizer)
    if not callable(recognizer):
        raise ValueError(f"recognizer must be a model name, a path or a callable, got {type(recognizer).__name__}")
    return recognizer


def make_env(env_kwargs: Mapping[str, Any], modality: str = ORACLE, recognizer: RecognizerSpec = None) -> gym.Env:
    """``gym.make("NavirCell-v0", **env_kwargs)`` seen through the modality's command wrapper.

    ``oracle``: :class:`~agents.oracle.OracleCommand`; a model modality:
    :class:`~navir_env.wrappers.DecodeCommand` with :func:`resolve_recognizer`'s
    recognizer (the wrapper's ``recognizer`` attribute).

    Raises:
        ValueError, ModelUnavailableError, ModelFileError: see :func:`resolve_recognizer`; and
            ``NavirCellEnv``'s own ValueErrors for bad ``env_kwargs``.
    """
    import navir_env  # noqa: F401  (registers NavirCell-v0)

    env = gym.make("NavirCell-v0", **dict(env_kwargs))
    try:
        decoder = resolve_recognizer(modality, recognizer)
    except BaseException:
        env.close()
        raise
    return OracleCommand(env) if decoder is None else DecodeCommand(env, recognizer=decoder)


def command_env(modality: str = ORACLE, **env_kwargs: Any) -> gym.Env:
    """:func:`make_env` as a Gymnasium entry point (``"agents.factory:command_env"``), the modality a keyword.

    What a dataset's env spec names (:func:`command_env_spec`), so ``gym.make(spec)`` (Minari's
    ``recover_environment``) rebuilds the env a policy saw: ``NavirCell-v0`` with its command
    wrapper and the modality's shipped recognizer.
    """
    return make_env(env_kwargs, modality)


def command_env_spec(env_kwargs: Mapping[str, Any], modality: str = ORACLE) -> gym.envs.registration.EnvSpec:
    """The Gymnasium spec of :func:`command_env` with these settings (JSON-serialisable ``env_kwargs``)."""
    check_modality(modality)
    return gym.envs.registration.EnvSpec(id=f"navir/NavirCell-{modality}-v0", entry_point="agents.factory:command_env",
                                         kwargs={"modality": modality, **dict(env_kwargs)})


def model_name(modality: str, recognizer: Recognize | None = None) -> str:
    """What produced the decoded commands, for a summary: ``oracle`` or the model's name, file and hash."""
    check_modality(modality)
    if modality == ORACLE:
        return ORACLE
    info = getattr(recognizer, "info", None)
    if not callable(info):
        return f"{modality}: {type(recognizer).__name__}"
    d = info()
    path = d.get("path")
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12] if path and Path(path).is_file() else "?"
    return f"{d.get('name', modality)} ({d.get('modality', modality)}, {Path(path).name if path else '-'}, " \
           f"sha256 {digest}, quant {d.get('quant')}, backend {d.get('backend')})"


def recognizer_name(modality: str, given: RecognizerSpec, loaded: Recognize | None) -> str:
    """What decoded a training run's commands, for its card.

    Args:
        given: the ``recognizer`` the run was given (None: the shipped model).
        loaded: what :func:`resolve_recognizer` made of it.

    Returns:
        ``oracle``; :func:`model_name` of a navir model (the shipped one, or one given by
        name or path); else ``custom recognizer <qualname> (in place of <modality>)``.
    """
    if modality == ORACLE:
        return ORACLE
    if given is None or isinstance(given, (str, os.PathLike)):
        return model_name(modality, loaded)  # name, file and hash of the navir model
    return f"custom recognizer {getattr(given, '__qualname__', type(given).__name__)} (in place of {modality})"
