"""Demonstrations as a Minari dataset: the episodes of an evaluation, step by step, as the policy saw them.

:func:`write_demos` runs the episodes :func:`agents.evaluate.evaluate` would run with the same
settings (episode ``i``: seed ``seed + i``, command ``episode_commands(verbs)[i % n]``, the env
drawing phrasing, layout, speaker and noise from the seed) and records each one:

- ``observations``: what the policy was given, step by step (``T + 1`` entries of the
  command-wrapped env's observation dict: robot and object state, and in ``command`` the one-hot
  of the *decoded* command, or of the true one for ``oracle``);
- ``actions`` (``T`` rows), ``rewards``, ``terminations``, ``truncations``;
- ``infos``: ``is_success`` per step (``T + 1``, the reset's first). Nothing that names the spoken
  command (its words, its one-hot, whether it was decoded right) is kept, so a learner cannot
  read the answer from the data.

The folder is a Minari dataset (HDF5): ``minari.MinariDataset(OUT / "data")`` reads it, as does
``minari.load_dataset(OUT.name)`` with ``MINARI_DATASETS_PATH`` set to ``OUT``'s parent, offline;
``dataset.recover_environment()`` rebuilds the env, command wrapper and recognizer included
(:func:`agents.factory.command_env`). Its metadata (``dataset.storage.metadata["navir"]``) holds
the settings, each episode's seed and command index, the recognizer's name and hash, and the
versions of navir, mujoco, gymnasium and Minari.

With ``keep_clips``, each episode's noisy clip (the audio and lip frames the recognizer heard,
unpadded) is written to ``OUT/clips/episode_<id>.npz`` for learners that start from the clip.

Nothing half-written: finished episodes go, one file each, into ``OUT.partial/``; the dataset is
assembled there and renamed onto ``OUT`` once every episode is in. A killed run leaves no ``OUT``
(only ``OUT.partial``, which ``resume=True`` continues from); so does a run whose disk fills up or
whose folder cannot be written (:class:`~navir_avsr.errors.WriteError`), even while the dataset is
being assembled.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import shutil
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.runtime.atomic import WriteError, atomic_write, remove_stale_temporaries, writing
from navir_avsr.runtime.backends import Backend, JobFailure, LocalBackend, environment

from .errors import AgentsError
from .factory import ModelUnavailableError, check_modality, model_name, resolve_recognizer

__all__ = ["DemosError", "DEMO_INFO_KEYS", "ModelUnavailableError", "write_demos", "partial_dir", "check_new_dataset"]

#: The per-step info keys a dataset keeps (see the module docstring).
DEMO_INFO_KEYS: tuple[str, ...] = ("is_success",)
_FORMAT = 1  # of the files in OUT.partial/episodes
# The ids Minari 0.5 parses back (minari.dataset.minari_dataset.DATASET_ID_RE, without a namespace, since
# the id is one folder name): its own pattern makes the version optional, then fails on a missing one.
_DATASET_ID = re.compile(r"[-_\w]+?-v\d+")


class DemosError(AgentsError, ValueError):
    """Bad settings for a demonstration dataset: an existing dataset, a partial run of other settings, ..."""


def check_new_dataset(out: str | os.PathLike) -> None:
    """Refuse ``out`` when it cannot become a new dataset folder: checked before any episode runs.

    ``out``'s name is the dataset's Minari id (``minari.load_dataset(out.name)``), so it must be
    one Minari reads back: a name of letters, digits, ``_`` and ``-``, then ``-v`` and a version
    number (``navir-av-v0``). Something already at ``out`` is refused (a dataset is written once),
    as is a parent path that runs through a file.

    Raises:
        DemosError: one of those, the message saying the rule.
    """
    out = Path(out)
    if not _DATASET_ID.fullmatch(out.name):
        stem = re.sub(r"-v\d*$", "", re.sub(r"[^-\w]+", "-", out.name)).strip("-") or "demos"
        raise DemosError(f"{out}: the folder's name is the dataset's Minari id, which must be NAME-vVERSION "
                         f"(NAME of letters, digits, '_' and '-'), e.g. {out.parent / (stem + '-v0')}")
    if out.exists():
        raise DemosError(f"{out} exists; a dataset is written once: choose another folder, or delete it")
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise DemosError(f"{out}: {parent} is a file, so the folder cannot be created")


def partial_dir(out: str | os.PathLike) -> Path:
    """Where a run writing the dataset ``out`` keeps its finished episodes until the dataset is complete."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


def _demo_episode(job: tuple) -> dict:
    """Run one episode in a worker and return its step arrays (see the module docstring)."""
    from . import evaluate as ev

    env_kwargs, seed, policy, command, modality, index, keep_clip = job
    env = ev.episode_env(env_kwargs, modality)
    act = ev.episode_actor(ev.resolve_policy(policy))
    obs, info = env.reset(seed=int(seed), options={"command": command})
    observations, actions, rewards, terms, truncs = [obs], [], [], [], []
    infos = {k: [bool(info.get(k, False))] for k in DEMO_INFO_KEYS}
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.asarray(act(obs), np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(float(reward))
        terms.append(bool(terminated))
        truncs.append(bool(truncated))
        for k in DEMO_INFO_KEYS:
            infos[k].append(bool(info.get(k, False)))
    out = {"index": index, "seed": int(seed),
           "observations": {k: np.stack([o[k] for o in observations]) for k in observations[0]},
           "actions": np.stack(actions), "rewards": np.asarray(rewards, np.float64),
           "terminations": np.asarray(terms), "truncations": np.asarray(truncs),
           "infos": {k: np.asarray(v) for k, v in infos.items()},
           "success": infos["is_success"][-1] and bool(terminated)}
    if keep_clip:
        clip = env.unwrapped.command_clip
        n_audio, n_video = (int(np.asarray(clip[k]).reshape(-1)[0]) for k in ("audio_length", "video_length"))
        out["clip"] = {"audio": clip["audio"][:n_audio], "frames": clip["video"][:n_video]}
    return out


def _save_episode(path: Path, ep: Mapping[str, Any]) -> None:
    arrays = {f"obs.{k}": v for k, v in ep["observations"].items()}
    arrays.update(actions=ep["actions"], rewards=ep["rewards"], terminations=ep["terminations"],
                  truncations=ep["truncations"], **ep["infos"])
    if "clip" in ep:
        arrays.update({"clip.audio": ep["clip"]["audio"], "clip.frames": ep["clip"]["frames"]})
    meta = {"format": _FORMAT, "index": ep["index"], "seed": ep["seed"], "success": ep["success"]}

    def write(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)

    atomic_write(path, write)


@contextmanager
def _hdf5_errors(path: Path) -> Iterator[None]:
    """Raise the write failures of h5py, which come as RuntimeError ("... errno = 28 ..."), as WriteError."""
    try:
        yield
    except RuntimeError as exc:
        m = re.search(r"errno = (\d+)", str(exc))
        if m is None:
            raise
        code = int(m[1])
        raise WriteError(code, os.strerror(code), str(path)) from exc


def _load_episode(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        ep = {**meta, "observations": {k[4:]: z[k] for k in z.files if k.startswith("obs.")}}
        for k in ("actions", "rewards", "terminations", "truncations"):
            ep[k] = z[k]
        ep["infos"] = {k: z[k] for k in DEMO_INFO_KEYS}
        if "clip.audio" in z.files:
            ep["clip"] = {"audio": z["clip.audio"], "frames": z["clip.frames"]}
    return ep


def write_demos(out: str | os.PathLike, n_episodes: int, *, policy: str | Callable[[], Any] = "scripted",
                modality: str = "av", snr_db: float | None = -10.0, noise: str = "machinery",
                speakers: str = "unseen", verbs: Sequence[str] | None = None, seed: int = 0,
                keep_clips: bool = False, resume: bool = False, backend: Backend | None = None,
                progress: bool = True, log: Callable[[str], None] | None = None) -> dict:
    """Record ``n_episodes`` episodes into the Minari dataset folder ``out`` (see the module docstring).

    Args:
        out: the dataset folder to create (it must not exist).
        n_episodes: episodes (>= 1).
        policy, modality, snr_db, noise, speakers, verbs, seed: as in :func:`agents.evaluate.evaluate`.
        keep_clips: also write each episode's noisy clip to ``out/clips/``.
        resume: continue the run whose finished episodes are in :func:`partial_dir` (it must have been
            started with the same settings); without it an existing partial folder is refused.
        backend: where the episodes run (default: this process).
        progress: a tqdm bar.
        log: a callable taking one line of progress text, or None.

    Returns:
        ``{"out", "episodes", "steps", "successes", "success_rate", "kept", "seconds", "settings"}``
        (``kept``: episodes taken from the partial folder).

    Raises:
        DemosError: ``out`` exists or its name is no dataset id (:func:`check_new_dataset`); a partial
            folder without ``resume``, or of other settings; bad names: all before any episode runs.
        ModelUnavailableError: the modality's model cannot be loaded, before any episode runs.
        WriteError: a file cannot be written (a full disk, a read-only folder); the episodes finished
            are kept in :func:`partial_dir`, and no ``out`` is left.
    """
    from . import evaluate as ev

    out = Path(out)
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise DemosError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    check_new_dataset(out)
    try:
        check_modality(modality)
        ev.resolve_policy(policy)
        commands = ev.episode_commands(verbs)
    except ValueError as exc:
        raise DemosError(str(exc)) from None
    recognizer = resolve_recognizer(modality)
    model = model_name(modality, recognizer)
    env_kwargs = {"snr_db": snr_db, "noise": noise, "speakers": speakers}
    try:
        probe = ev.episode_env(env_kwargs, modality, recognizer)  # checks noise, speakers, SNR before any episode
    except ValueError as exc:
        raise DemosError(str(exc)) from None
    settings = ev.run_settings(n_episodes, seed=seed, modality=modality, model=model, policy=policy, snr_db=snr_db,
                               noise=noise, speakers=speakers, verbs=commands, reverb=None, video_degrade=None)
    settings["keep_clips"] = bool(keep_clips)

    work = partial_dir(out)
    if work.exists():
        if not resume:
            raise DemosError(f"{work} holds a partial run; pass resume to continue it, or delete it")
        theirs = json.loads((work / "settings.json").read_text()) if (work / "settings.json").is_file() else None
        if theirs != settings:
            raise DemosError(f"{work} holds a run with other settings ({theirs}); delete it, or write elsewhere")
    try:
        return _record(out, work, n_episodes, settings, env_kwargs, probe, commands, policy=policy, modality=modality,
                       seed=seed, keep_clips=keep_clips, backend=backend, progress=progress, log=log)
    except WriteError as exc:
        finished = len(list((work / "episodes").glob("[0-9]*.npz")))
        if finished and not exc.hint:
            exc.hint = f"the {finished} finished episodes are kept in {work} (--resume continues)"
        raise


def _record(out: Path, work: Path, n_episodes: int, settings: dict, env_kwargs: Mapping[str, Any], probe,
            commands: Sequence, *, policy, modality: str, seed: int, keep_clips: bool, backend: Backend | None,
            progress: bool, log: Callable[[str], None] | None) -> dict:
    """The part of :func:`write_demos` that writes: the episodes missing from ``work``, then the dataset."""
    from . import evaluate as ev

    episodes_dir = work / "episodes"
    with writing(episodes_dir):
        episodes_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(episodes_dir)  # what a killed run was writing
    blob = (json.dumps(settings, indent=2) + "\n").encode()
    atomic_write(work / "settings.json", lambda p: Path(p).write_bytes(blob))

    done = {int(p.stem) for p in episodes_dir.glob("[0-9]*.npz")}
    jobs = [(env_kwargs, seed + i, policy, commands[i % len(commands)], modality, i, bool(keep_clips))
            for i in range(n_episodes) if i not in done]
    if log is not None and done:
        log(f"demos: {len(done)} of {n_episodes} episodes kept from {work}; running the other {len(jobs)}")
    backend = backend or LocalBackend(1)
    if not backend.runs_here:
        ev.drop_episode_env(env_kwargs, modality)
    from tqdm import tqdm

    t0 = time.perf_counter()
    with tqdm(total=n_episodes, initial=len(done), desc="demos", unit="ep", disable=not progress) as bar:
        for pos, ep in backend.imap_unordered(_demo_episode, jobs):
            if isinstance(ep, JobFailure):
                raise RuntimeError(f"demos: episode {jobs[pos][5]} (seed {jobs[pos][1]}) failed: {ep.error}; "
                                   f"the {bar.n - len(done)} finished this run are kept in {work} (resume)")
            _save_episode(episodes_dir / f"{ep['index']:06d}.npz", ep)
            bar.update(1)

    summary = _assemble(out, work, n_episodes, settings, env_kwargs, probe)
    summary.update(kept=len(done), seconds=round(time.perf_counter() - t0, 2), settings=settings)
    return summary


def _assemble(out: Path, work: Path, n: int, settings: dict, env_kwargs: Mapping[str, Any], env) -> dict:
    """Build the Minari dataset from the finished episodes in ``work`` and rename it onto ``out``.

    The HDF5 file is written by a child process (:func:`_build`): h5py ends its process with a
    segmentation fault when a write fails (a full disk, ``ulimit -f``), so only the child is lost, its
    output (h5py's tracebacks) goes to a log instead of the terminal, and this process reports the
    failure as :class:`WriteError` naming ``out``. Any failure leaves ``work`` as it was, the staging
    folder removed, for a resumed run to assemble again.
    """
    from concurrent.futures.process import BrokenProcessPool

    from navir_avsr.runtime.workers import worker_pool

    staging = work / "dataset"
    shutil.rmtree(staging, ignore_errors=True)
    log = work / "assemble.log"
    try:
        with worker_pool(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            summary = pool.submit(_build, out, work, staging, n, settings, dict(env_kwargs),
                                  env.observation_space, env.action_space, log).result()
        with writing(out):
            os.replace(staging / out.name, out)
    except BrokenProcessPool:
        shutil.rmtree(staging, ignore_errors=True)  # what a full disk needs back; the episodes stay
        raise _crash_error(out, work, log) from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shutil.rmtree(work)
    return summary


def _crash_error(out: Path, work: Path, log: Path) -> Exception:
    """What to raise when the child building the dataset died: the write error h5py logged, else a RuntimeError."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        text = ""
    m = re.search(r"errno = (\d+)", text)  # h5py's "file write failed: ..., errno = 28, error message = ..."
    if m is not None:
        code = int(m[1])
        return WriteError(code, os.strerror(code), str(out))
    last = text.strip().splitlines()[-1] if text.strip() else "no output"
    return RuntimeError(f"demos: the process assembling {out} died ({last}); the episodes are kept in {work} "
                        f"(resume)")


def _build(out: Path, work: Path, staging: Path, n: int, settings: dict, env_kwargs: Mapping[str, Any],
           observation_space, action_space, log: Path) -> dict:
    """Write the Minari dataset of ``work``'s episodes as ``staging/<out.name>`` (in :func:`_assemble`'s child).

    Its stderr goes to ``log``. Returns the summary's counts; a failed write raises :class:`WriteError`
    naming ``out``.
    """
    try:
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    except OSError:  # a full disk may not even take the log
        fd = os.open(os.devnull, os.O_WRONLY)
    os.dup2(fd, 2)
    os.close(fd)

    import minari
    from minari.data_collector import EpisodeBuffer

    from navir_avsr.runtime.versions import versions

    from .factory import command_env_spec

    with writing(out):
        staging.mkdir()
    spec = command_env_spec(env_kwargs, settings["modality"])
    buffers, seeds, steps, successes = [], [], 0, 0
    for i in range(n):
        ep = _load_episode(work / "episodes" / f"{i:06d}.npz")
        buffers.append(EpisodeBuffer(
            id=i, seed=ep["seed"], observations=ep["observations"], actions=ep["actions"],
            rewards=list(ep["rewards"]), terminations=list(ep["terminations"]),
            truncations=list(ep["truncations"]), infos=ep["infos"]))
        steps += len(ep["actions"])
        successes += bool(ep["success"])
        seeds.append(ep["seed"])
        if "clip" in ep:
            clips = staging / "clips"
            with writing(out):
                clips.mkdir(parents=True, exist_ok=True)
                with open(clips / f"episode_{i}.npz", "wb") as f:
                    np.savez_compressed(f, audio=ep["clip"]["audio"], frames=ep["clip"]["frames"])
    description = (f"{n} NavirCell-v0 episodes of the {settings['policy']} policy hearing the command through "
                   f"{settings['modality']} ({settings['model']}) at {settings['snr_db']} dB {settings['noise']} "
                   f"noise, {settings['speakers']} speakers; written by navir demos")
    software = versions("navir", "mujoco", "gymnasium", "minari")
    # Minari writes under $MINARI_DATASETS_PATH/<dataset id>: point it at the staging folder meanwhile,
    # absolute, since Minari joins a relative one to itself (rel/x/data/rel/x/data/main_data.hdf5).
    with environment({"MINARI_DATASETS_PATH": str(staging.absolute())}), warnings.catch_warnings(), \
            writing(out), _hdf5_errors(out):
        # Minari's advice to name a code permalink, an author e-mail and an evaluation env: none apply.
        warnings.filterwarnings("ignore", category=UserWarning, module="minari.utils")
        dataset = minari.create_dataset_from_buffers(
            out.name, buffers, env=spec, observation_space=observation_space, action_space=action_space,
            algorithm_name=f"navir {settings['policy']} policy", author="navir", description=description,
            data_format="hdf5", requirements=[f"{k}=={software[k]}" for k in ("mujoco", "minari")])
        dataset.storage.update_metadata({"navir": json.dumps({
            "settings": settings, "seeds": seeds, "model": settings["model"], "versions": software})})
    if (staging / "clips").is_dir():
        with writing(out):
            os.replace(staging / "clips", staging / out.name / "clips")
    return {"out": str(out), "episodes": n, "steps": steps, "successes": successes,
            "success_rate": round(successes / n, 6)}
