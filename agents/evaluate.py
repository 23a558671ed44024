"""Closed-loop evaluation: spoken command -> (decoded command) -> policy -> physical success.

:func:`evaluate` runs seeded episodes of ``NavirCell-v0`` with a policy that
sees the command through one *modality*:

- ``oracle``: the true command (:class:`~agents.oracle.OracleCommand`), a
  reference upper bound for the control side; command accuracy is 1.0 by
  construction.
- ``av``, ``audio``, ``video``: a recognizer decodes the noisy clip
  (:class:`~navir_env.wrappers.DecodeCommand`);
  :func:`agents.factory.recognizer_factory` loads the shipped model of that
  name (``navir_avsr.Recognizer``) in every process; while a model is not
  shipped it raises :class:`ModelUnavailableError` ("the shipped <modality>
  model is not available yet") before any work starts.

The env of a modality is built by :func:`agents.factory.make_env` (re-exported
here with the modality names and checks, which live in :mod:`agents.factory`).

Coverage: episode ``i`` uses seed ``seed + i`` and the command
``commands[i % len(commands)]``, round-robin over
:data:`navir_avsr.lang.grammar.COMMANDS` (restricted to ``verbs``, verbs interleaved
so short runs cover every verb), passed as
``options={"command": ...}``; the env then draws the phrasing, layout,
speaker and noise from the seed. So every command (every sentence family) is
covered once ``n_episodes >= len(commands)``, in the env's own proportions
(uniform over commands).

Episodes run on a backend (:mod:`navir_avsr.runtime.backends`): spawn-safe worker processes of this
machine (``workers > 1``), this process (``workers == 1``), or the actors of a Ray cluster
(``backend=RayBackend(...)``); the records are the same on every backend. Each finished
episode is appended to ``out_jsonl`` as one JSON line at once, so a crash loses nothing
already computed, and ``resume=True`` runs only the episodes the file lacks; local workers die with this process
(:mod:`navir_avsr.runtime.workers`). An episode that raises is recorded as a
failed episode (``error`` holds the reason) and the run goes on; when a worker
process dies, the episodes it took down are re-run, so only the episode that
kills its worker is recorded as failed.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from navir_avsr.lang.grammar import COMMANDS, VERBS, Command, check_verbs
from navir_avsr.runtime.atomic import JsonlAppender, atomic_write, writing
from navir_avsr.runtime.backends import Backend, JobFailure, LocalBackend
from navir_avsr.runtime.workers import trim_heap
from navir_env.wrappers import Recognize

from .factory import (
    MODALITIES,
    ModelUnavailableError,
    check_modality,
    check_model,
    make_env,
    model_name,
    recognizer_factory,
    resolve_recognizer,
)
from .policy_io import SB3_PREFIX  # "sb3:NAME_OR_PATH" names a saved stable-baselines3 policy
from .reactive import ReactiveExpert
from .scripted import ScriptedExpert

__all__ = [
    "MODALITIES",
    "POLICIES",
    "SB3_PREFIX",
    "ModelUnavailableError",
    "check_model",
    "resolve_policy",
    "recognizer_factory",
    "model_name",
    "make_env",
    "episode_commands",
    "episode_env",
    "drop_episode_env",
    "episode_actor",
    "run_episode",
    "evaluate",
    "run_settings",
    "summarize",
]

#: Policy name -> zero-argument factory of an object with ``reset()`` and ``act(obs)``.
POLICIES: dict[str, Callable[[], Any]] = {"scripted": ScriptedExpert, "reactive": ReactiveExpert}
ORACLE_NOTE = "oracle: the policy is given the true command, so command_accuracy is 1.0 by construction"

PolicySpec = str | Callable[[], Any]


def episode_commands(verbs: Sequence[str] | None = None) -> tuple[Command, ...]:
    """The round-robin command list: :data:`COMMANDS` of the given verbs, verbs interleaved.

    Consecutive entries cycle through the verbs (move, pick, place, goto, rotate,
    move, ...), so even a short run covers every verb; a run of ``len(commands)``
    episodes still covers every command exactly once.
    """
    verbs = check_verbs(VERBS if verbs is None else verbs)
    per_verb = [[c for c in COMMANDS if c.verb == v] for v in VERBS if v in verbs]
    longest = max(len(cs) for cs in per_verb)
    return tuple(cs[i] for i in range(longest) for cs in per_verb if i < len(cs))


# -- one episode ---------------------------------------------------------------------
# Each process keeps its env (model compile, clip cache, recognizer) across episodes.
_ENV_CACHE: dict[str, gym.Env] = {}


def _env_key(env_kwargs: Mapping[str, Any], modality: str) -> str:
    return repr((modality, sorted((k, repr(v)) for k, v in env_kwargs.items())))


def episode_env(env_kwargs: Mapping[str, Any], modality: str, recognizer: Recognize | None = None) -> gym.Env:
    """This process's command-wrapped env for ``env_kwargs`` and ``modality``, built once and kept.

    What every episode of this process runs in (:func:`run_episode`, and :mod:`agents.demos`): the
    env, its clip cache and its recognizer are built at the first call and reused after.
    ``recognizer`` is used only when the env is built (default: the modality's shipped model).
    """
    key = _env_key(env_kwargs, modality)
    env = _ENV_CACHE.get(key)
    if env is None:
        env = _ENV_CACHE[key] = make_env(env_kwargs, modality, recognizer)
    return env


def drop_episode_env(env_kwargs: Mapping[str, Any], modality: str) -> None:
    """Close and forget the env :func:`episode_env` keeps for these settings (when the episodes run elsewhere)."""
    env = _ENV_CACHE.pop(_env_key(env_kwargs, modality), None)
    if env is not None:
        try:
            env.close()
        except Exception:  # noqa: BLE001 - a broken env is being thrown away anyway
            pass


def resolve_policy(policy: PolicySpec) -> Callable[[], Any]:
    """The zero-argument factory of a policy name in :data:`POLICIES`, of ``sb3:NAME_OR_PATH``
    (a saved SB3 zip or a shipped ``agents/policies/<name>.zip``, see :mod:`agents.policy_io`),
    or the factory itself.

    Raises:
        ValueError: an unknown name, a missing or unloadable SB3 zip, or a non-callable.
    """
    if isinstance(policy, str):
        if policy.startswith(SB3_PREFIX):
            # A saved stable-baselines3 zip; loaded once per process, torch imported only here.
            from .policy_io import SB3PolicyFactory

            return SB3PolicyFactory(policy)
        if policy not in POLICIES:
            raise ValueError(f"unknown policy {policy!r}; expected one of {tuple(POLICIES)} "
                             f"or {SB3_PREFIX}NAME_OR_PATH")
        return POLICIES[policy]
    if callable(policy):
        return policy
    raise ValueError(f"policy must be a name in {tuple(POLICIES)} or a zero-argument factory, got {policy!r}")


def episode_actor(factory: Callable[[], Any]) -> Callable[[Any], Any]:
    """A fresh policy from ``factory`` (of :func:`resolve_policy`), reset for a new episode, as ``obs -> action``."""
    agent = factory()
    if hasattr(agent, "reset"):
        agent.reset()
    return getattr(agent, "act", agent)


def _command_dict(c: Command | None) -> dict | None:
    return c.to_dict() if c is not None else None


def run_episode(env_factory_kwargs: Mapping[str, Any], seed: int, policy: PolicySpec = "scripted", *,
                command: Command | None = None, modality: str = "oracle", index: int | None = None) -> dict:
    """Run one seeded episode to its end and return its record (never raises for an episode fault).

    Args:
        env_factory_kwargs: keyword arguments of ``gym.make("NavirCell-v0", ...)``.
        seed: the reset seed (layout, phrasing, speaker, noise).
        policy: a name in :data:`POLICIES` or a zero-argument factory of a policy
            with ``reset()`` and ``act(obs)`` (a plain ``obs -> action`` callable also works).
        command: the spoken command (``options={"command": ...}``); None lets the env draw one.
        modality: see :data:`MODALITIES`.
        index: the episode's position in a run, copied into the record.

    Returns:
        A JSON-serialisable dict: ``index``, ``seed``, ``command``, ``verb``,
        ``sentence``, ``decoded_sentence``, ``decoded_command``,
        ``decoded_correct``, ``success``, ``steps``, ``terminated``, ``truncated``,
        ``reason``, ``physics_fault``, ``disturbed``, ``speaker``, ``noise``,
        ``snr_db``, ``reverb``, ``video_degrade``, ``wall_s`` (reset + decoding + control, without ``env_build_s``, the
        one-off env construction of a fresh process) and ``error`` (None, or ``"Type: message"`` when the
        episode raised; it then counts as failed).
    """
    t0 = time.perf_counter()
    record: dict[str, Any] = {"index": index, "seed": int(seed), "command": _command_dict(command),
                              "verb": command.verb if command is not None else None,
                              "success": False, "decoded_correct": None, "error": None, "env_build_s": 0.0}
    try:
        factory = resolve_policy(policy)
        env = episode_env(env_factory_kwargs, modality)
        # A worker's first episode builds its env (model compile, imports): timed apart, so
        # wall_s is the episode itself (reset with the clip, decoding, control).
        record["env_build_s"] = round(time.perf_counter() - t0, 4)
        t0 = time.perf_counter()
        act = episode_actor(factory)
        options = {"command": command} if command is not None else None
        obs, info = env.reset(seed=int(seed), options=options)
        spoken: Command = info["command"]
        record.update(command=_command_dict(spoken), verb=spoken.verb, sentence=info.get("sentence"),
                      decoded_sentence=info.get("decoded_sentence"),
                      decoded_command=_command_dict(info.get("decoded_command")),
                      decoded_correct=bool(info.get("decoded_correct")),
                      speaker=info.get("speaker"), noise=info.get("noise"), snr_db=info.get("snr_db"),
                      reverb=info.get("reverb"), video_degrade=info.get("video_degrade"))
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
        record.update(success=bool(info.get("is_success")) and bool(terminated), steps=steps,
                      terminated=bool(terminated), truncated=bool(truncated), reason=info.get("reason", ""),
                      physics_fault=bool(info.get("physics_fault", False)),
                      disturbed=list(info.get("disturbed", ())))
    except Exception as exc:  # noqa: BLE001 - an episode fault is data, not a reason to stop the run
        record.update(success=False, error=f"{type(exc).__name__}: {exc}",
                      reason=f"crashed: {type(exc).__name__}: {exc}",
                      traceback=traceback.format_exc(limit=6))
        drop_episode_env(env_factory_kwargs, modality)  # its state may be half-stepped
    record["wall_s"] = round(time.perf_counter() - t0, 4)
    record["finished_unix"] = round(time.time(), 3)  # lets a reader measure a run's steady throughput
    _count_episode()
    return record


#: Episodes between two :func:`~navir_avsr.runtime.workers.trim_heap` calls in one process.
TRIM_EVERY = 50
_episodes_run = 0


def _count_episode() -> None:
    # Freed clip and noise buffers stay inside glibc's heap; trimming keeps RSS flat over long runs.
    global _episodes_run
    _episodes_run += 1
    if _episodes_run % TRIM_EVERY == 0:
        trim_heap()


def _run_job(job: tuple) -> dict:
    env_kwargs, seed, policy, command, modality, index = job
    return run_episode(env_kwargs, seed, policy, command=command, modality=modality, index=index)


# -- a run ------------------------------------------------------------------------------
def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def evaluate(n_episodes: int, *, modality: str = "oracle", snr_db: float | tuple[float, float] | None = None,
             noise: str = "machinery", speakers: str = "unseen", verbs: Sequence[str] | None = None,
             workers: int = 1, seed: int = 0, progress: bool = True, out_jsonl: str | os.PathLike | None = None,
             policy: PolicySpec = "scripted", env_kwargs: Mapping[str, Any] | None = None,
             reverb: float | None = None, video_degrade: str | None = None, resume: bool = False,
             log: Callable[[str], None] | None = None, backend: Backend | None = None) -> dict:
    """Run ``n_episodes`` seeded episodes and summarise them (see the module docstring).

    Args:
        n_episodes: number of episodes (>= 1).
        modality: ``oracle`` (reference upper bound), ``av``, ``audio`` or ``video``.
        snr_db, noise, speakers, reverb, video_degrade: the operator's noise, speaker pool, room
            RT60 and camera fault (see ``NavirCellEnv``).
        verbs: restrict the round-robin commands to these verbs (default: all).
        workers: worker processes of this machine (1 = in this process); ignored when ``backend`` is given.
        seed: episode ``i`` uses ``seed + i``.
        progress: show a tqdm progress bar.
        out_jsonl: append each episode record as a JSON line as it completes (the file is truncated first,
            unless ``resume``). Each line also carries ``run``: the settings that decide the episodes'
            results (:func:`run_settings`), which ``resume`` checks.
        policy: a name in :data:`POLICIES`, ``sb3:NAME_OR_PATH`` or a picklable zero-argument policy factory.
        env_kwargs: extra ``gym.make`` keyword arguments (must be picklable for ``workers > 1``; not part of
            ``run``, so ``resume`` cannot check them).
        resume: keep the episodes already in ``out_jsonl`` (its complete JSON lines; a line cut by a crash
            is dropped) and run only the others. Episode ``i`` depends only on ``seed + i`` and the settings,
            so the summary equals that of an uninterrupted run (timings aside). A missing file starts afresh.
        log: a callable taking one line of progress text (e.g. ``print`` to stderr), or None.
        backend: where the episodes run (:mod:`navir_avsr.runtime.backends`), e.g. a ``RayBackend``; the
            caller keeps it open (and closes it), so one backend's workers can serve several runs.
            None: a :class:`~navir_avsr.runtime.backends.LocalBackend` of ``workers`` processes.

    Returns:
        The summary of :func:`summarize` plus the run's settings (``workers`` and ``backend``: where it ran).

    Raises:
        ValueError: bad names, counts, verbs, noise, speakers, RT60 or camera fault, before any episode runs;
            with ``resume``, an ``out_jsonl`` written with other settings (:func:`run_settings`), or
            ``resume`` without ``out_jsonl``.
        ModelUnavailableError: the modality's model cannot be loaded, before any episode runs.
        WriteError: ``out_jsonl`` cannot be written (a read-only folder: before any episode runs; a full
            disk: its lines so far are whole, the one that did not fit is not there, so ``resume`` continues).
    """
    n = _check_count("n_episodes", n_episodes)
    workers = _check_count("workers", workers)
    if backend is None:
        backend = LocalBackend(workers)
    check_modality(modality)
    resolve_policy(policy)
    commands = episode_commands(verbs)
    recognizer = resolve_recognizer(modality)  # a missing model fails here, not in every worker
    model = model_name(modality, recognizer)
    kwargs = {"snr_db": snr_db, "noise": noise, "speakers": speakers, **dict(env_kwargs or {})}
    # Only when set, so an env_kwargs clip_source (tests, custom speech) still works without them.
    kwargs.update({k: v for k, v in (("reverb", reverb), ("video_degrade", video_degrade)) if v is not None})
    # Building the env here checks the noise path, speakers, SNR, RT60 and fault before any work;
    # with one worker this env is the one the episodes use.
    episode_env(kwargs, modality, recognizer)
    if not backend.runs_here:
        drop_episode_env(kwargs, modality)

    settings = run_settings(n, seed=seed, modality=modality, model=model, policy=policy, snr_db=snr_db, noise=noise,
                            speakers=speakers, verbs=commands, reverb=reverb, video_degrade=video_degrade)
    records: list[dict] = []
    if resume:
        if out_jsonl is None:
            raise ValueError("resume needs out_jsonl, the file of the run to resume")
        records = _resume_from(Path(out_jsonl), settings, commands)
        if log is not None and records:
            log(f"eval: {len(records)} of {n} episodes kept from {out_jsonl}; running the other {n - len(records)}")
    finished = {r["index"] for r in records}
    jobs = [(kwargs, seed + i, policy, commands[i % len(commands)], modality, i) for i in range(n)
            if i not in finished]
    sink = None
    if out_jsonl is not None:
        path = Path(out_jsonl)
        with writing(path):
            path.parent.mkdir(parents=True, exist_ok=True)
        sink = JsonlAppender(path, truncate=not resume)

    from tqdm import tqdm

    bar = tqdm(total=n, initial=len(records), desc=f"eval {modality}", unit="ep", disable=not progress,
               dynamic_ncols=True)
    t0 = time.perf_counter()

    def done(rec: dict) -> None:
        records.append(rec)
        if sink is not None:
            # One whole line, even under SIGKILL; on a full disk none at all.
            kept = len(records) - 1
            with writing(sink.path, hint=f"the {kept} episodes written before are whole lines in it (--resume "
                                         f"continues)" if kept else ""):
                sink.append({**rec, "run": settings})
        bar.update(1)
        bar.set_postfix(success=f"{sum(r['success'] for r in records) / len(records):.3f}", refresh=False)

    try:
        for pos, rec in backend.imap_unordered(_run_job, jobs):
            done(_failed(jobs[pos], rec) if isinstance(rec, JobFailure) else rec)
    finally:
        bar.close()
        if sink is not None:
            sink.close()

    summary = summarize(records)
    summary.update(
        policy=_policy_name(policy),
        modality=modality, model=model, snr_db=snr_db, noise=noise, speakers=speakers, reverb=reverb,
        video_degrade=video_degrade,
        verbs=sorted({c.verb for c in commands}, key=VERBS.index), seed=seed, workers=backend.workers,
        backend=backend.name,
        coverage=f"round-robin over {len(commands)} commands (verbs interleaved), phrasing drawn by the env",
        total_wall_s=round(time.perf_counter() - t0, 3), mujoco_version=mujoco.__version__,
        jsonl=str(out_jsonl) if out_jsonl is not None else None,
    )
    if modality == "oracle":
        summary["command_accuracy_note"] = ORACLE_NOTE
    return summary


def _policy_name(policy: PolicySpec) -> str:
    return policy if isinstance(policy, str) else getattr(policy, "__qualname__", repr(policy))


def run_settings(n_episodes: int, *, seed: int, modality: str, model: str, policy: PolicySpec,
                 snr_db: float | tuple[float, float] | None, noise: str, speakers: str,
                 verbs: Sequence[Command], reverb: float | None, video_degrade: str | None) -> dict:
    """The ``run`` field of every line :func:`evaluate` writes: what decides its episodes' results.

    ``{"episodes", "seed", "modality", "model", "policy", "snr_db", "noise", "speakers", "verbs",
    "reverb", "video_degrade"}`` as JSON reads them back (``verbs`` the sorted verbs of the
    round-robin ``verbs`` commands, ``policy`` a name). ``workers`` is not in it: it changes no
    result, so a run may be resumed with another worker count.
    """
    d = {"episodes": int(n_episodes), "seed": int(seed), "modality": modality, "model": model,
         "policy": _policy_name(policy), "snr_db": snr_db, "noise": noise, "speakers": speakers,
         "verbs": sorted({c.verb for c in verbs}, key=VERBS.index), "reverb": reverb, "video_degrade": video_degrade}
    return json.loads(json.dumps(d, default=str))  # tuples as lists, as a resumed file holds them


def _resume_from(path: Path, settings: dict, commands: Sequence[Command]) -> list[dict]:
    """The records of ``path`` that a resumed run keeps; ``path`` is rewritten (atomically) to hold just those.

    Kept: each line that parses as a record of episode ``0 <= index < episodes`` with this run's
    seed, command and settings, once per index. Dropped: a line cut by a kill (only the last line can
    be: lines are written whole, one at a time) and anything else that does not parse.

    Raises:
        ValueError: a record written with other settings (or by a version that did not record them).
    """
    if not path.is_file():
        return []
    kept: dict[int, tuple[dict, bytes]] = {}
    data = path.read_bytes()
    for raw in data.splitlines(keepends=True):
        try:
            rec = json.loads(raw)
        except ValueError:
            continue  # the torn last line of a killed run
        if not isinstance(rec, dict):
            continue
        theirs = rec.get("run")
        if not isinstance(theirs, dict):
            raise ValueError(f"cannot resume from {path}: its episodes do not record their run's settings "
                             f"(written by another program or an older navir); write to another file")
        for key, ours in settings.items():
            if theirs.get(key) != ours:
                raise ValueError(f"cannot resume from {path}: it holds episodes of a run with {key} "
                                 f"{theirs.get(key)!r}, not {ours!r}; write to another file, or start afresh "
                                 f"without resume")
        i = rec.get("index")
        if not isinstance(i, int) or not 0 <= i < settings["episodes"] or i in kept:
            continue
        command = commands[i % len(commands)]
        if rec.get("seed") != settings["seed"] + i or rec.get("command") != command.to_dict():
            raise ValueError(f"cannot resume from {path}: its episode {i} is not episode {i} of this run "
                             f"(seed {rec.get('seed')!r}, command {rec.get('command')!r})")
        kept[i] = (rec, raw if raw.endswith(b"\n") else raw + b"\n")
    blob = b"".join(raw for _, raw in kept.values())
    if blob != data:  # drop the torn line (and any duplicate) before appending after the kept ones
        atomic_write(path, lambda p: Path(p).write_bytes(blob))
    return [rec for rec, _ in kept.values()]


def _failed(job: tuple, failure: JobFailure) -> dict:
    _, seed, _, command, _, index = job
    reason = failure.error
    return {"index": index, "seed": seed, "command": _command_dict(command), "verb": command.verb,
            "success": False, "decoded_correct": None, "error": reason, "reason": f"crashed: {reason}",
            "wall_s": None}


# -- summary ------------------------------------------------------------------------------
def _rate(num: int, den: int) -> float | None:
    return round(num / den, 6) if den else None


def _rates(records: Sequence[dict]) -> dict:
    decoded = [r for r in records if r.get("decoded_correct") is not None]
    correct = [r for r in decoded if r["decoded_correct"]]
    wrong = [r for r in decoded if not r["decoded_correct"]]
    return {
        "episodes": len(records),
        "successes": sum(bool(r["success"]) for r in records),
        "success_rate": _rate(sum(bool(r["success"]) for r in records), len(records)),
        "command_accuracy": _rate(len(correct), len(decoded)),
        "success_given_correct_decode": _rate(sum(bool(r["success"]) for r in correct), len(correct)),
        "success_given_wrong_decode": _rate(sum(bool(r["success"]) for r in wrong), len(wrong)),
    }


def summarize(records: Iterable[dict]) -> dict:
    """Aggregate episode records (from :func:`run_episode`) into the run summary.

    Definitions: ``success_rate`` = successes / all episodes (a crashed episode
    is a failure); ``errors`` = crashed episodes (the episode raised, or killed its
    worker), ``crash_rate`` = errors / all episodes; ``command_accuracy`` = decoded
    command == spoken command over episodes that got as far as decoding; ``success_given_correct_decode`` =
    successes among correctly decoded episodes (None when there are none).
    Per-verb figures group by the spoken verb.
    """
    records = sorted(records, key=lambda r: (r.get("index") is None, r.get("index") or 0, r["seed"]))
    walls = [r["wall_s"] for r in records if r.get("wall_s") is not None and not r.get("error")]
    out: dict[str, Any] = _rates(records)
    out["errors"] = sum(bool(r.get("error")) for r in records)
    out["crash_rate"] = _rate(out["errors"], len(records))
    out["per_verb"] = {v: _rates([r for r in records if r.get("verb") == v])
                       for v in VERBS if any(r.get("verb") == v for r in records)}
    out["failures"] = [{k: r.get(k) for k in ("index", "seed", "command", "sentence", "decoded_command",
                                                "reason", "error", "steps")}
                       for r in records if not r["success"]]
    out["mean_episode_wall_s"] = round(float(np.mean(walls)), 4) if walls else None
    out["p95_episode_wall_s"] = round(float(np.percentile(walls, 95)), 4) if walls else None
    out["max_episode_wall_s"] = round(float(np.max(walls)), 4) if walls else None
    steps = [r["steps"] for r in records if r.get("steps") is not None]
    out["mean_steps"] = round(float(np.mean(steps)), 2) if steps else None
    return out
