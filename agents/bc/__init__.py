"""Behaviour cloning (+ DAgger) of the expert into a stable-baselines3 SAC actor, on decoded commands.

The faster route to a learned policy when SAC/PPO alone cannot get there on
this machine (SAC trains at about 60 env steps/s on 2 cores; the env steps at
about 800/s):

1. **Expert rollouts.** :class:`~agents.reactive.ReactiveExpert` (the scripted
   expert's plans as a feedback law on the observation) acts in
   ``NavirCell-v0`` seen through :class:`~navir_env.wrappers.DecodeCommand`
   (the shipped recognizer decodes each episode's noisy clip, default
   training condition: seen speakers, machinery noise drawn from -15..0 dB).
   The expert reads the same observation the policy reads; the decoded
   one-hot is its only source of the command, so when the recognizer is
   wrong the expert does the wrong thing and the policy learns to follow
   what was *decoded*. Each step stores ``(policy_vector(obs), expert
   action)``: :data:`~agents.policy_io.OBS_SIZE` floats (robot | objects |
   decoded one-hot | focus; no clip, no ``info``) and 5 floats.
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

Episode seeds: training episodes are seeded from ``agents.seeds.TRAIN_SEED0``
(10_000_000) + ``seed`` up (:func:`episode_seed0`), disjoint from the
evaluation seeds (``navir eval``'s default 0.., the held-out ``EVAL_SEED0``..).

The labels are a function of the observation (:class:`ExpertLabeler`): the
observation shows the controller's targets and every object's accumulated turn,
and the reactive expert keeps no phase, counter or time-out. Cloning the
generator-based :class:`~agents.scripted.ScriptedExpert`, whose waiting states
are hidden, stalled (pick up: 1 %); ``docs/baselines/README.md`` has the
measurements.

The result is an ordinary SB3 ``SAC`` zip (``policy.zip``) that
:func:`agents.policy_io.load_sb3` and ``navir eval --policy sb3:...`` load like
any trained SAC policy, with a ``policy.json`` card in the sb3 card format
(``algo: "bc"``, ``sb3_class: "SAC"``). The critics are small (one hidden layer of 32)
and the optimisers are never stepped, so the zip is a few hundred KB.

A run folder ``out_dir`` holds ``dataset.npz`` (obs, act, iteration, episode),
``log.jsonl`` (one line per iteration), ``policy.zip`` and ``policy.json``; while the run is
going, ``checkpoint/`` holds the state after the last finished iteration, which ``resume=True``
(``navir train-policy --algo bc --resume``) continues (:mod:`.checkpoint`).

Modules, one job each: :mod:`.labeler` (the expert as a labeler),
:mod:`.rollouts` (labelled rollouts), :mod:`.augment` (relabelled copies),
:mod:`.fit` (the SAC actor's supervised fit), :mod:`.checkpoint` (resuming a cut run),
:mod:`.settings` (settings, seeds, checks), :mod:`.card` (``policy.json``), :mod:`.trainer` (``train_bc``); the
public names are re-exported here.
"""

from __future__ import annotations

from .augment import DISTRACTOR_CLEARANCE, augment_distractors, augment_goto, goto_position_labels
from .checkpoint import has_checkpoint
from .fit import IGNORED_INPUTS, QF_ARCH, SPREAD_FLOOR, deterministic_actor, fit_actor, new_model
from .labeler import ExpertLabeler
from .rollouts import collect
from .settings import SEED_STRIDE, BCSettings, check_bc, episode_seed0
from .trainer import train_bc

__all__ = ["BCSettings", "ExpertLabeler", "SEED_STRIDE", "episode_seed0", "collect", "augment_goto",
           "augment_distractors", "goto_position_labels", "DISTRACTOR_CLEARANCE", "fit_actor", "new_model",
           "deterministic_actor", "IGNORED_INPUTS", "SPREAD_FLOOR", "QF_ARCH", "check_bc", "train_bc", "has_checkpoint"]
