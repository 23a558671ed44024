"""Behaviour cloning (+ DAgger) of the scripted expert into a stable-baselines3 SAC actor, on decoded commands.

The issue's faster route to a learned policy when SAC/PPO alone cannot get
there on this machine (SAC trains at ~14 env steps/s here; the env steps at
~550/s):

1. **Expert rollouts.** :class:`~agents.scripted.ScriptedExpert` acts in
   ``NavirCell-v0`` seen through :class:`~navir_env.wrappers.DecodeCommand`
   (the shipped recognizer decodes each episode's noisy clip, default
   training condition: seen speakers, machinery noise drawn from -15..0 dB).
   The expert reads the same observation the policy reads; the decoded
   one-hot is its only source of the command, so when the recognizer is
   wrong the expert does the wrong thing and the policy learns to follow
   what was *decoded*. Each step stores ``(policy_vector(obs), expert
   action)``: 94 floats (robot | objects | decoded one-hot, no clip, no
   ``info``) and 5 floats.
2. **Supervised fit** of the SAC actor: the deterministic action
   ``tanh(mu(x))`` regresses onto the expert action (mean squared error,
   Adam). Only the actor is trained; the critics stay as initialised
   (a BC policy acts through its actor alone).
3. **DAgger iterations.** The learner acts (with probability ``1 - beta``
   per step, ``beta`` = expert share), the expert labels every visited
   state, the data are aggregated and the actor is refit. This is what
   makes a memoryless MLP recover from its own mistakes.
4. **Augmentation** (``augment``, ``--bc-augment``). A goto actor fit to
   ~1000 expert episodes fit them well (MSE ~0.004) but stopped a few cm short
   on new layouts: its held-out label error on x/y was ~100x its training
   error; it had memorised layouts instead of learning which object block the
   command names. Every goto sample is therefore also fit in N copies with
   another sample's objects, relabelled exactly as the expert labels them
   (:func:`augment_goto`), and every pick sample in N copies with another
   sample's *other* objects and containers, label kept
   (:func:`augment_distractors`).

Episode seeds: training episodes are seeded from ``agents.sb3.TRAIN_SEED0``
(10_000_000) + ``seed`` up (:func:`episode_seed0`), disjoint from the
evaluation seeds (``navir eval``'s default 0.., the held-out ``EVAL_SEED0``..).

The expert keeps one piece of state the observation lacks: its model of the
controller's TCP target (``_TargetModel``, integrated from the actions it
emits, up to 4 cm ahead of the TCP). Labels computed against it are not a
function of what the policy sees, and a first version that used them fit the
data well yet stalled a few cm short of goto targets (27-36 % success). The
labeler therefore resets that model to the *measured* TCP before every label
(:class:`ExpertLabeler`), which makes the position labels a function of the
observation; the yaw target stays integrated and follows the executed action
(:meth:`ExpertLabeler.executed`), exactly as the env's controller does.

The result is an ordinary SB3 ``SAC`` zip (``policy.zip``) that
:func:`agents.policy_io.load_sb3` and ``navir eval --policy sb3:...`` load like
any trained SAC policy, with a ``policy.json`` card in the sb3 card format
(``algo: "bc"``, ``sb3_class: "SAC"``). The critics are small (one hidden layer of 32)
and the optimisers are never stepped, so the zip is a few hundred KB.

A run folder ``out_dir`` holds ``dataset.npz`` (obs, act, iteration, episode),
``log.jsonl`` (one line per iteration), ``policy.zip`` and ``policy.json``.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navir_env.robot import EELimits

from .policy_io import ACTION_SIZE, OBS_LAYOUT, OBS_SIZE, policy_space, policy_vector
from .scripted import TCP_SLICE, ScriptedExpert, View

__all__ = ["BCSettings", "ExpertLabeler", "episode_seed0", "collect", "augment_goto", "augment_distractors", "fit_actor", "new_model", "check_bc", "train_bc"]

#: Training episode ``i`` of iteration ``it`` uses seed ``training_seed(seed) + SEED_STRIDE * it + i``
#: (:func:`episode_seed0`): from ``agents.sb3.TRAIN_SEED0`` up, disjoint from every evaluation seed.
SEED_STRIDE = 10_000


def episode_seed0(seed: int, iteration: int) -> int:
    """The seed of episode 0 of DAgger ``iteration`` (0 = the expert rollouts) in a run with ``seed``."""
    from .sb3 import training_seed

    return training_seed(seed) + SEED_STRIDE * int(iteration)


class ExpertLabeler:
    """The scripted expert as a labeler of states a (possibly different) policy visits.

    ``label(obs)`` is the expert's action for ``obs``. Before each label the expert's model
    of the controller's TCP target is set to the measured TCP (clipped to the workspace,
    as the controller's own reset does), so the position part of every label is a function
    of the observation alone: ``clip((waypoint - tcp) / step)``, never of a target the
    policy cannot see. (This expert still succeeds on every goto and pick episode tried.)
    The yaw target stays integrated; call ``executed(obs, a)`` with the action actually sent
    to the env so it follows what the controller really did.
    """

    def __init__(self, limits: EELimits = EELimits()):
        self.expert = ScriptedExpert(limits=limits)
        self.limits = limits

    def reset(self) -> None:
        self.expert.reset()

    def label(self, obs: Mapping[str, Any]) -> np.ndarray:
        ex, m = self.expert, self.expert._model
        if not ex._fresh:  # the first act() syncs the whole model itself
            m.pos = np.clip(View.from_obs(obs).tcp, m.lower, m.upper)
        self._before = (m.pos.copy(), float(m.yaw))
        return np.asarray(ex.act(obs), np.float32)

    def executed(self, obs: Mapping[str, Any], action: np.ndarray) -> None:
        """Re-integrate the expert's controller-target model with the executed ``action`` (as ``EEController``)."""
        m, lim = self.expert._model, self.limits
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        pos, yaw = self._before
        tcp = View.from_obs(obs).tcp
        target = np.clip(pos + a[:3] * lim.step_pos, tcp - lim.lead, tcp + lim.lead)
        m.pos = np.clip(target, m.lower, m.upper)
        m.yaw = float(np.clip(yaw + a[3] * lim.step_yaw, -math.pi, math.pi))


def collect(env: gym.Env, commands: Sequence, episodes: int, seed0: int, *, actor: Callable | None = None,
            beta: float = 1.0, rng: np.random.Generator | None = None, max_steps: int | None = None,
            noise: float = 0.0) -> dict:
    """Roll out ``episodes`` episodes and label every visited state with the expert.

    Args:
        env: a decoded-command env (``DecodeCommand`` or, for a reference, ``OracleCommand``).
        commands: episode ``i`` is told ``commands[i % len(commands)]``.
        seed0: episode ``i`` uses seed ``seed0 + i``.
        actor: the learner, ``(N, 94) float32 -> (N, 5)``; None = the expert acts throughout.
        beta: per step, the expert's action is executed with probability ``beta``, else the learner's.
        max_steps: cut collection episodes short (default: the env's time limit).
        noise: when the expert's action is executed, Gaussian noise of this spread is added to it
            (DART: the expert's labels then cover states just off its own path).

    Returns:
        ``obs`` (N, 94) float32, ``act`` (N, 5) float32 expert labels, ``episode`` (N,) int, and
        per-episode lists ``success`` / ``decoded_correct`` / ``steps`` (statistics only; not training input).
    """
    rng = rng or np.random.default_rng(seed0)
    labeler = ExpertLabeler()
    xs, ys, ep_idx, success, correct, lengths = [], [], [], [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed0 + i, options={"command": commands[i % len(commands)]})
        labeler.reset()
        correct.append(bool(info.get("decoded_correct")))
        steps, done, ok = 0, False, False
        while not done:
            x = policy_vector(obs)
            y = labeler.label(obs)
            if actor is not None and rng.random() >= beta:
                a = np.asarray(actor(x[None])[0], np.float32)
                labeler.executed(obs, a)
            elif noise > 0:
                a = np.clip(y + rng.normal(0.0, noise, ACTION_SIZE), -1.0, 1.0).astype(np.float32)
                labeler.executed(obs, a)
            else:
                a = y
            xs.append(x)
            ys.append(y)
            ep_idx.append(i)
            obs, _, terminated, truncated, info = env.step(a)
            steps += 1
            ok = bool(terminated and info.get("is_success"))
            done = terminated or truncated or (max_steps is not None and steps >= max_steps)
        success.append(ok)
        lengths.append(steps)
    return {"obs": np.asarray(xs, np.float32).reshape(-1, OBS_SIZE),
            "act": np.asarray(ys, np.float32).reshape(-1, ACTION_SIZE),
            "episode": np.asarray(ep_idx, np.int32), "success": success, "decoded_correct": correct,
            "steps": lengths}


# Sizes of the robot and objects blocks of a policy vector, and the TCP's columns in it.
_ROBOT, _OBJECTS = (int(np.prod(shape)) for _, shape in OBS_LAYOUT[:2])
_TCP = TCP_SLICE  # the robot block comes first in the vector


def augment_goto(obs: np.ndarray, act: np.ndarray, copies: int, rng: np.random.Generator,
                 donors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` relabelled copies of every goto-decoded sample, each with the objects of another sample.

    A goto label's position part is a function of the observation alone (``ExpertLabeler``:
    ``clip((target - tcp) / step)``, the target read off the objects block and the decoded
    command), so a state with the robot and command of one sample and the object/container
    poses of another (drawn at random from the data) is labelled exactly as the expert would
    label it; the yaw and gripper labels (which depend on the expert's integrated yaw target
    and the hand) are kept. This shows the actor many more layouts per command than episodes
    were run, which is what a goto actor fit to ~1000 layouts lacked (it stopped a few cm
    short on new ones). Samples decoded as another verb are not copied (their labels depend
    on the plan's progress, not on the observation alone). ``donors``: the samples whose objects
    are drawn (default ``obs``).

    Returns:
        ``(obs, act)`` of the new samples only (``copies * n_goto`` rows).
    """
    rows = np.flatnonzero(_decoded_verb(obs, "goto"))
    if copies < 1 or rows.size == 0:
        return obs[:0], act[:0]
    pool = obs if donors is None else donors
    src = np.repeat(rows, copies)
    x = obs[src].copy()
    x[:, _ROBOT:_ROBOT + _OBJECTS] = pool[rng.integers(0, len(pool), src.size), _ROBOT:_ROBOT + _OBJECTS]
    y = act[src].copy()
    y[:, :3] = goto_position_labels(x)
    return x, y


def _decoded_verb(obs: np.ndarray, verb: str) -> np.ndarray:
    """Rows of policy vectors whose decoded verb is ``verb`` (verb one-hot, first block of the command)."""
    from navir_avsr.lang.grammar import VERBS

    return obs[:, _ROBOT + _OBJECTS + VERBS.index(verb)] > 0.5


#: A copy whose swapped-in object lies this close (horizontally) to the hand or the named object is not made.
DISTRACTOR_CLEARANCE = 0.08


def augment_distractors(obs: np.ndarray, act: np.ndarray, copies: int, rng: np.random.Generator,
                        donors: np.ndarray | None = None, verb: str = "pick") -> tuple[np.ndarray, np.ndarray]:
    """``copies`` copies of every ``verb``-decoded sample with the *other* objects and the containers of another.

    For ``pick`` the expert's action depends on the robot, the named object and how far its
    plan has come, never on where the other objects and the containers stand (unless one is
    in the hand), so a copy that keeps the robot state, the command and the named object's
    pose and takes every other row of the objects block from a random donor sample keeps its
    label. Copies where a swapped-in object would lie within :data:`DISTRACTOR_CLEARANCE`
    (horizontally) of the TCP or of the named object are dropped. This teaches the actor which
    object the command names instead of memorising layouts.

    Returns:
        ``(obs, act)`` of the new samples only.
    """
    from navir_avsr.lang.grammar import OBJECTS, VERBS

    c0 = _ROBOT + _OBJECTS + len(VERBS)
    rows = np.flatnonzero(_decoded_verb(obs, verb) & (obs[:, c0:c0 + len(OBJECTS) + 1].argmax(axis=1) < len(OBJECTS)))
    if copies < 1 or rows.size == 0:
        return obs[:0], act[:0]
    pool = obs if donors is None else donors
    src = np.repeat(rows, copies)
    x = obs[src].copy()
    named = x[:, c0:c0 + len(OBJECTS)].argmax(axis=1)
    block = x[:, _ROBOT:_ROBOT + _OBJECTS].reshape(-1, 8, 7)
    donor = pool[rng.integers(0, len(pool), src.size), _ROBOT:_ROBOT + _OBJECTS].reshape(-1, 8, 7)
    keep = np.zeros((len(x), 8), bool)
    keep[np.arange(len(x)), named] = True
    new = np.where(keep[:, :, None], block, donor)
    target_xy = block[np.arange(len(x)), named, :2]
    others = new[:, :, :2][~keep].reshape(len(x), 7, 2)
    near = lambda p: (np.linalg.norm(others - p[:, None, :], axis=2) < DISTRACTOR_CLEARANCE).any(axis=1)  # noqa: E731
    ok = ~near(target_xy) & ~near(x[:, _TCP][:, :2])
    x[:, _ROBOT:_ROBOT + _OBJECTS] = new.reshape(len(x), -1)
    return x[ok], act[src][ok].copy()


def goto_position_labels(x: np.ndarray, limits: EELimits = EELimits()) -> np.ndarray:
    """The expert's goto position labels (N, 3) for policy vectors decoded as goto, vectorised.

    Exactly what :class:`ExpertLabeler` gives for them (the tests check it):
    ``clip((clip(target) - clip(tcp)) / step_pos, -1, 1)`` with both points clipped to the
    workspace and the target that of ``ScriptedExpert._goto`` (object + clearance, container
    rim + clearance, or the named pose's TCP).
    """
    from navir_avsr.lang.grammar import CONTAINERS, LOCATIONS, OBJECTS, VERBS
    from navir_env.robot import pose_tcp
    from navir_env.scene import CONTAINER_SPECS
    from navir_env.tasks import GOTO_CLEARANCE

    n_obj, c0 = len(OBJECTS), _ROBOT + _OBJECTS + len(VERBS)
    obj = x[:, c0:c0 + n_obj + 1].argmax(axis=1)
    loc = x[:, c0 + n_obj + 1:c0 + n_obj + 1 + len(LOCATIONS) + 1].argmax(axis=1)
    poses = x[:, _ROBOT:_ROBOT + _OBJECTS].reshape(-1, 8, 7).astype(np.float64)
    target = np.full((len(x), 3), np.nan)
    is_obj = obj < n_obj
    target[is_obj] = poses[np.flatnonzero(is_obj), obj[is_obj], :3] + [0.0, 0.0, GOTO_CLEARANCE]
    for j, name in enumerate(LOCATIONS):
        m = ~is_obj & (loc == j)
        if not m.any():
            continue
        if name in CONTAINERS:
            k = n_obj + CONTAINERS.index(name)
            target[m] = poses[m, k, :3] + [0.0, 0.0, CONTAINER_SPECS[name].height + GOTO_CLEARANCE]
        else:
            target[m] = pose_tcp(name)
    if np.isnan(target).any():
        raise ValueError("a goto policy vector names neither an object nor a location")
    lo, hi = np.array(limits.lower), np.array(limits.upper)
    tcp = np.clip(x[:, _TCP].astype(np.float64), lo, hi)
    return np.clip((np.clip(target, lo, hi) - tcp) / limits.step_pos, -1.0, 1.0).astype(np.float32)


class _SpacesEnv(gym.Env):
    """Only the policy's spaces: what SB3 needs to build a SAC model that is then fit offline."""

    observation_space = policy_space()
    action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)

    def reset(self, *, seed=None, options=None):  # pragma: no cover - never stepped
        raise RuntimeError("a BC model is fit offline; this env only carries the spaces")

    def step(self, action):  # pragma: no cover
        raise RuntimeError("a BC model is fit offline; this env only carries the spaces")


def new_model(net_arch: Sequence[int], seed: int, qf_arch: Sequence[int] = (32,)):
    """A fresh SB3 SAC (MlpPolicy) over the policy spaces; the actor is what BC trains."""
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", _SpacesEnv(), seed=seed, device="cpu", verbose=0, buffer_size=1, learning_starts=0,
               policy_kwargs={"net_arch": {"pi": list(net_arch), "qf": list(qf_arch)}})


def _deterministic(model) -> Callable[[np.ndarray], np.ndarray]:
    import torch

    def act(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            mean, _, _ = model.actor.get_action_dist_params(torch.as_tensor(x, dtype=torch.float32))
            return torch.tanh(mean).numpy()

    return act


def _first_linear(actor):
    import torch

    layer = next(m for m in actor.latent_pi if isinstance(m, torch.nn.Linear))
    return layer


#: Inputs the BC actor ignores: the arm's joint angles and velocities (robot[0:12]). The TCP pose and the
#: gripper opening (robot[12:20]) say where the hand is; the joints only add room for spurious fits.
IGNORED_INPUTS = slice(0, 12)
#: Smallest per-feature spread the fit standardises with.
SPREAD_FLOOR = 0.05


def fit_actor(model, obs: np.ndarray, act: np.ndarray, *, steps: int, batch_size: int = 256, lr: float = 1e-3,
              seed: int = 0, ignore=IGNORED_INPUTS) -> dict:
    """Regress ``tanh(mu(obs))`` of the SAC actor onto ``act`` (MSE, Adam, ``steps`` minibatches).

    Inputs are standardised during the fit (per-feature mean and spread of ``obs``) and the
    standardisation is then folded exactly into the first layer (``W x + b`` with
    ``W = W' / s``, ``b = b' - W m``), so the saved actor is a plain SB3 MLP on raw inputs.
    Warm-starts from the actor's current weights (the previous DAgger iteration). Inputs in
    ``ignore`` are zeroed during the fit and their first-layer weights are zero in the result.
    """
    import torch

    actor = model.actor
    first = _first_linear(actor)
    m = obs.mean(axis=0).astype(np.float64)
    sd = obs.std(axis=0).astype(np.float64)
    # A floor on the spread: a feature that barely varies in the data (an object's height or tilt,
    # a container's pose) must not be blown up into a huge input when it does vary (a first version
    # with a 1e-3 floor drove whole layers dead and the arm stalled); 0.05 is 5 cm for positions.
    sd = np.maximum(sd, SPREAD_FLOOR)
    keep = torch.ones(obs.shape[1])
    if ignore is not None:
        keep[ignore] = 0.0
        m[ignore] = 0.0
    m_t, s_t = torch.as_tensor(m, dtype=torch.float32), torch.as_tensor(sd, dtype=torch.float32)
    with torch.no_grad():  # to standardised-input parameters: W' = W diag(s), b' = b + W m
        first.bias += first.weight @ m_t
        first.weight *= s_t
    actor.set_training_mode(True)
    opt = torch.optim.Adam(actor.parameters(), lr=lr)  # not the model's optimiser: the zip stays small
    x = (torch.as_tensor(obs, dtype=torch.float32) - m_t) / s_t * keep
    y = torch.as_tensor(act, dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, steps))
    n, recent = len(x), []
    for _ in range(steps):
        idx = torch.randint(n, (min(batch_size, n),), generator=gen)
        mean, _, _ = actor.get_action_dist_params(x[idx])
        loss = torch.mean((torch.tanh(mean) - y[idx]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        recent.append(loss.item())
        recent = recent[-100:]
    actor.set_training_mode(False)
    with torch.no_grad():  # fold back: W = W' / s, b = b' - W m
        first.weight *= keep
        first.weight /= s_t
        first.bias -= first.weight @ m_t
        raw = torch.as_tensor(obs[:20_000], dtype=torch.float32)
        mean, _, _ = actor.get_action_dist_params(raw)
        per_dim = torch.mean((torch.tanh(mean) - y[:20_000]) ** 2, dim=0)
    return {"train_mse": round(float(np.mean(recent)), 6), "mse_per_dim": [round(float(v), 6) for v in per_dim]}


# -- settings and checks ---------------------------------------------------------------------


@dataclass
class BCSettings:
    verbs: tuple[str, ...]
    modality: str
    snr_db: Any
    noise: str
    speakers: str
    seed: int
    episodes: int
    dagger_iters: int
    dagger_episodes: int
    beta: float
    steps: int
    net_arch: tuple[int, ...]
    batch_size: int
    lr: float
    max_steps: int | None
    action_noise: float = 0.0
    augment: int = 0

    def to_json(self) -> dict:
        d = asdict(self)
        d["verbs"], d["net_arch"] = list(self.verbs), list(self.net_arch)
        d["snr_db"] = list(self.snr_db) if isinstance(self.snr_db, (tuple, list)) else self.snr_db
        return d


def check_bc(verbs: Sequence[str], out_dir: str | os.PathLike, *, modality: str = "av", episodes: int = 200,
             dagger_iters: int = 4, dagger_episodes: int = 200, beta: float = 0.0, steps: int = 4000,
             net_arch: Sequence[int] = (256, 256), batch_size: int = 256, lr: float = 1e-3,
             eval_episodes: int = 100, snr_db=(-15.0, 0.0), noise: str = "machinery", speakers: str = "seen",
             seed: int = 0, max_steps: int | None = None, action_noise: float = 0.3, augment: int = 0) -> BCSettings:
    """Every check :func:`train_bc` makes before doing any work; returns the settings.

    Raises:
        ValueError: bad verbs, modality, counts, or an occupied ``out_dir``.
    """
    from .sb3 import _check_modality, _check_verbs

    _check_modality(modality)
    _check_verbs(verbs)
    for name, value, low in (("episodes", episodes, 1), ("dagger_iters", dagger_iters, 0),
                             ("dagger_episodes", dagger_episodes, 1), ("steps", steps, 1),
                             ("batch_size", batch_size, 1), ("eval_episodes", eval_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    from .sb3 import training_seed

    training_seed(seed)  # a seed >= 0
    if max(episodes, dagger_episodes) >= SEED_STRIDE:
        raise ValueError(f"at most {SEED_STRIDE - 1} episodes per iteration")
    if not 0.0 <= float(beta) <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta!r}")
    if not net_arch or any(int(h) < 1 for h in net_arch):
        raise ValueError(f"net_arch must be positive layer widths, got {net_arch!r}")
    if isinstance(augment, bool) or not isinstance(augment, int) or not 0 <= augment <= 100:
        raise ValueError(f"augment must be an integer in [0, 100], got {augment!r}")
    if not 0.0 <= float(action_noise) <= 2.0:
        raise ValueError(f"action_noise must be in [0, 2], got {action_noise!r}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file; the output of a training run is a folder")
    if (out / "policy.zip").exists() or (out / "dataset.npz").exists():
        raise ValueError(f"{out} already holds a BC run; choose another output folder")
    return BCSettings(tuple(verbs), modality, snr_db, noise, speakers, int(seed), episodes, dagger_iters,
                      dagger_episodes, float(beta), steps, tuple(int(h) for h in net_arch), batch_size, float(lr),
                      max_steps, float(action_noise), int(augment))


# -- the run ---------------------------------------------------------------------------------
def train_bc(verbs: Sequence[str], out_dir: str | os.PathLike, *, modality: str = "av", episodes: int = 200,
             dagger_iters: int = 4, dagger_episodes: int = 200, beta: float = 0.0, steps: int = 4000,
             net_arch: Sequence[int] = (256, 256), batch_size: int = 256, lr: float = 1e-3,
             eval_episodes: int = 100, eval_snr_db: float | None = -10.0, eval_speakers: str = "unseen",
             snr_db=(-15.0, 0.0), noise: str = "machinery", speakers: str = "seen", seed: int = 0,
             max_steps: int | None = None, action_noise: float = 0.3, augment: int = 0, recognizer=None,
             env_kwargs: Mapping[str, Any] | None = None,
             progress: bool = True, torch_threads: int = 1, command: str | None = None) -> dict:
    """Behaviour-clone the scripted expert (+ DAgger) into a SAC actor; returns the card.

    Args:
        verbs: verbs trained on (round-robin over their commands).
        out_dir: the run folder (see the module docstring); must not hold a BC run already.
        modality: ``av`` / ``audio`` / ``video`` (shipped recognizer) or ``oracle`` (reference).
        episodes: expert episodes of iteration 0.
        dagger_iters, dagger_episodes, beta: DAgger iterations, their episodes, expert share per step.
        steps, net_arch, batch_size, lr: the supervised fit (gradient steps per iteration, on all data so far).
        eval_episodes, eval_snr_db, eval_speakers: the final held-out evaluation through
            :func:`agents.evaluate.evaluate` (seeds from ``agents.sb3.EVAL_SEED0``); 0 skips it.
        snr_db, noise, speakers, seed, recognizer, env_kwargs: the training condition, as in
            :func:`agents.sb3.make_training_env`.
        max_steps: cut collection episodes after this many steps (default: the env's limit).
        action_noise: Gaussian action noise on the expert's executed actions in iteration 0 (DART).
        augment: this many copies of each new goto-decoded sample, relabelled, with another
            sample's objects (:func:`augment_goto`), and of each pick-decoded sample with another
            sample's other objects (:func:`augment_distractors`); they join the fit, not ``dataset.npz``.
        progress: print one line per iteration to stderr.
        command: the command line for the card (default ``sys.argv``).
    """
    import torch

    from . import evaluate as ev
    from .sb3 import EVAL_SEED0, _env_kwargs, _load_recognizer, _recognizer_name, _versions
    from .sb3_callbacks import JsonlLog

    settings = check_bc(verbs, out_dir, modality=modality, episodes=episodes, dagger_iters=dagger_iters,
                        dagger_episodes=dagger_episodes, beta=beta, steps=steps, net_arch=net_arch,
                        batch_size=batch_size, lr=lr, eval_episodes=eval_episodes, snr_db=snr_db, noise=noise,
                        speakers=speakers, seed=seed, max_steps=max_steps, action_noise=action_noise,
                        augment=augment)
    if recognizer is None:
        ev.check_model(modality)
    torch.set_num_threads(torch_threads)
    torch.manual_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = JsonlLog(out / "log.jsonl")
    rec = _load_recognizer(modality, recognizer)
    kw = _env_kwargs(verbs, snr_db, noise, speakers, "dense", None, env_kwargs)
    env = ev.make_env(kw, modality, rec)
    commands = ev.episode_commands(verbs)
    rng = np.random.default_rng(seed)
    model = new_model(settings.net_arch, seed)
    log.write("start", settings=settings.to_json())
    t0 = time.perf_counter()
    data: dict[str, list] = {"obs": [], "act": [], "iteration": [], "episode": [], "aug_obs": [], "aug_act": []}
    iterations = []
    collect_s = fit_s = 0.0
    try:
        for it in range(dagger_iters + 1):
            n = episodes if it == 0 else dagger_episodes
            t = time.perf_counter()
            # iteration 0: the expert acts throughout; then the learner (expert with probability beta)
            off = (it * 7) % len(commands)  # each iteration starts the round-robin elsewhere
            cmds = commands[off:] + commands[:off]
            got = collect(env, cmds, n, episode_seed0(seed, it), actor=None if it == 0 else _deterministic(model),
                          beta=1.0 if it == 0 else beta, rng=rng, max_steps=max_steps,
                          noise=action_noise if it == 0 else 0.0)
            c_s = time.perf_counter() - t
            collect_s += c_s
            for k in ("obs", "act"):
                data[k].append(got[k])
            data["iteration"].append(np.full(len(got["obs"]), it, np.int16))
            data["episode"].append(got["episode"])
            x, y = np.concatenate(data["obs"]), np.concatenate(data["act"])
            t = time.perf_counter()
            n_aug = 0
            if augment:
                gx, gy = augment_goto(got["obs"], got["act"], augment, rng, donors=x)
                px, py = augment_distractors(got["obs"], got["act"], augment, rng, donors=x)
                ax, ay = np.concatenate([gx, px]), np.concatenate([gy, py])
                data["aug_obs"].append(ax)
                data["aug_act"].append(ay)
                n_aug = len(ax)
                x, y = np.concatenate([x, *data["aug_obs"]]), np.concatenate([y, *data["aug_act"]])
            fit = fit_actor(model, x, y, steps=steps, batch_size=batch_size, lr=lr, seed=seed + it)
            f_s = time.perf_counter() - t
            fit_s += f_s
            row = {"iteration": it, "actor": f"expert (+ action noise {action_noise})" if it == 0 else f"learner (expert share {beta})",
                   "episodes": n, "transitions": int(len(got["obs"])), "augmented": n_aug, "dataset": int(len(x)),
                   "rollout_success_rate": round(float(np.mean(got["success"])), 4),
                   "decoded_correct_rate": round(float(np.mean(got["decoded_correct"])), 4),
                   "mean_steps": round(float(np.mean(got["steps"])), 2),
                   "collect_s": round(c_s, 3), "env_steps_per_s": round(len(got["obs"]) / c_s, 1) if c_s else None,
                   "fit_s": round(f_s, 3), **fit}
            iterations.append(row)
            log.write("iteration", **row)
            if progress:
                print(f"bc iteration {it}: {row['actor']}, {n} episodes, success {row['rollout_success_rate']:.3f}, "
                      f"dataset {row['dataset']}, mse {fit['train_mse']:.4f}, collect {c_s:.1f} s, fit {f_s:.1f} s",
                      file=sys.stderr, flush=True)
    finally:
        env.close()
    np.savez_compressed(out / "dataset.npz", obs=np.concatenate(data["obs"]), act=np.concatenate(data["act"]),
                        iteration=np.concatenate(data["iteration"]), episode=np.concatenate(data["episode"]))
    model.save(out / "policy.zip")
    train_wall = time.perf_counter() - t0

    final = None
    if eval_episodes:
        t = time.perf_counter()
        s = ev.evaluate(eval_episodes, modality=modality, snr_db=eval_snr_db, noise=noise, speakers=eval_speakers,
                        verbs=verbs, seed=EVAL_SEED0, progress=False, policy=f"sb3:{out / 'policy.zip'}",
                        env_kwargs={k: v for k, v in (env_kwargs or {}).items()})
        final = {"episodes": s["episodes"], "successes": s["successes"], "success_rate": s["success_rate"],
                 "command_accuracy": s["command_accuracy"], "mean_steps": s["mean_steps"], "seed0": EVAL_SEED0,
                 "wall_s": round(time.perf_counter() - t, 3),
                 "success_given_correct_decode": s.get("success_given_correct_decode"),
                 "success_given_wrong_decode": s.get("success_given_wrong_decode")}
        log.write("eval", **final)
    recognizer_name = _recognizer_name(modality, recognizer, rec, ev.model_name)
    card = _card(settings, iterations, train_wall, collect_s, fit_s, final, recognizer_name, command, eval_snr_db,
                 eval_speakers, out, _versions(), model)
    (out / "policy.json").write_text(json.dumps(card, indent=2, default=str) + "\n", encoding="utf-8")
    log.write("end", wall_s=round(train_wall, 3), policy=str(out / "policy.zip"),
              success_rate=final["success_rate"] if final else None)
    return card


def _card(settings: BCSettings, iterations: list[dict], wall: float, collect_s: float, fit_s: float,
          final: dict | None, recognizer_name: str, command: str | None, eval_snr_db, eval_speakers: str, out: Path,
          versions: dict, model) -> dict:
    from .policy_io import OBS_LAYOUT
    from .sb3 import ORACLE_NOTE

    snr = "clean" if eval_snr_db is None else eval_snr_db
    n_eval = final["episodes"] if final else 100
    from .sb3 import EVAL_SEED0

    eval_cmd = (f"navir eval --policy sb3:{out / 'policy.zip'} --modality {settings.modality} --snr-db {snr} "
                f"--noise {settings.noise} --speakers {eval_speakers} --verbs {','.join(settings.verbs)} "
                f"--episodes {n_eval} --seed {EVAL_SEED0}")
    transitions = int(sum(r["transitions"] for r in iterations))
    return {
        "format": "navir-sb3-policy", "format_version": 1,
        "algo": "bc", "sb3_class": "SAC",
        "method": ("behaviour cloning of agents.scripted.ScriptedExpert acting on the decoded command "
                   f"(iteration 0: {settings.episodes} expert episodes, executed with N(0, {settings.action_noise}) action noise), "
                   f"then {settings.dagger_iters} DAgger "
                   f"iterations of {settings.dagger_episodes} learner episodes labelled by the expert; the SAC "
                   "actor's tanh(mu) fit by MSE; critics untrained"
                   + (f"; each goto sample also fit in {settings.augment} copies with another sample's objects, "
                      "relabelled by the expert, each pick sample with another sample's other objects"
                      if settings.augment else "")),
        "verbs": list(settings.verbs), "modality": settings.modality,
        "recognizer": recognizer_name, "note": ORACLE_NOTE if settings.modality == "oracle" else None,
        "command": command if command is not None else shlex.join(sys.argv),
        "timesteps": transitions,
        "wall_s_total": round(wall, 3),
        "wall_s_collect": round(collect_s, 3), "wall_s_fit": round(fit_s, 3),
        "iterations": iterations,
        "success": None if final is None else {
            **final, "condition": {"snr_db": eval_snr_db, "noise": settings.noise, "speakers": eval_speakers,
                                   "modality": settings.modality},
            "equivalent_eval_command": eval_cmd},
        "training_env": {k: v for k, v in settings.to_json().items()
                         if k in ("verbs", "modality", "snr_db", "noise", "speakers", "seed", "max_steps", "action_noise")}
        | {"episode_seeds": f"iteration k, episode i: {episode_seed0(settings.seed, 0)} + {SEED_STRIDE} k + i"},
        "hyperparameters": {k: v for k, v in settings.to_json().items()
                            if k in ("episodes", "dagger_iters", "dagger_episodes", "beta", "steps", "net_arch",
                                     "batch_size", "lr", "augment")} | {"qf_arch": [32], "ignored_inputs": "robot[0:12] (joint angles, joint velocities)"},
        "observation": {"layout": [[k, list(s)] for k, s in OBS_LAYOUT], "action": "ee (dx, dy, dz, dyaw, gripper)"},
        "versions": versions,
        "created_unix": round(time.time(), 3),
    }
