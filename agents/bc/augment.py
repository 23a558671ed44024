"""Augmentation of BC data: more layouts per command than episodes were run, labels kept exact."""

from __future__ import annotations

import numpy as np

from navir_env.api import OBJECTS_SHAPE, POSE_POS, TARGET_POS, TCP_POS, EELimits
from navir_env.wrappers import COMMAND_LOCATION, COMMAND_OBJECT, COMMAND_VERB

from ..policy_io import COMMAND_SLICE, OBS_LAYOUT, refresh_focus

__all__ = ["augment_goto", "augment_distractors", "goto_position_labels", "DISTRACTOR_CLEARANCE"]

# Sizes of the robot and objects blocks of a policy vector; the robot block comes first, so its
# named indices (TCP_POS, TARGET_POS) index the vector too.
_ROBOT, _OBJECTS = (int(np.prod(shape)) for _, shape in OBS_LAYOUT[:2])
_ROWS = OBJECTS_SHAPE[0]


def _objects(x: np.ndarray) -> np.ndarray:
    """The objects block of policy vectors ``x`` (N, ...) as (N, *OBJECTS_SHAPE)."""
    return x[:, _ROBOT:_ROBOT + _OBJECTS].reshape((-1,) + OBJECTS_SHAPE)


def _one_hot(x: np.ndarray, block: slice) -> np.ndarray:
    """One one-hot (``COMMAND_VERB``, ``COMMAND_OBJECT`` or ``COMMAND_LOCATION``) of policy vectors ``x``."""
    return x[:, COMMAND_SLICE][:, block]


def augment_goto(obs: np.ndarray, act: np.ndarray, copies: int, rng: np.random.Generator,
                 donors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` relabelled copies of every goto-decoded sample, each with the objects of another sample.

    A goto label's position part is a function of the observation alone
    (``clip((goal - controller target) / step)``, the goal read off the objects block and the
    decoded command), so a state with the robot and command of one sample and the
    object/container poses of another (drawn at random from the data) is labelled exactly as
    the expert would label it; the yaw and gripper labels (which depend on the robot block
    only) are kept. This shows the actor many more layouts per command than episodes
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
    refresh_focus(x)
    y = act[src].copy()
    y[:, :3] = goto_position_labels(x)
    return x, y


def _decoded_verb(obs: np.ndarray, verb: str) -> np.ndarray:
    """Rows of policy vectors whose decoded verb is ``verb`` (verb one-hot, first block of the command)."""
    from navir_avsr.lang.grammar import VERBS

    return _one_hot(obs, COMMAND_VERB)[:, VERBS.index(verb)] > 0.5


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
    from navir_avsr.lang.grammar import OBJECTS

    rows = np.flatnonzero(_decoded_verb(obs, verb) & (_one_hot(obs, COMMAND_OBJECT).argmax(axis=1) < len(OBJECTS)))
    if copies < 1 or rows.size == 0:
        return obs[:0], act[:0]
    pool = obs if donors is None else donors
    src = np.repeat(rows, copies)
    x = obs[src].copy()
    named = _one_hot(x, COMMAND_OBJECT).argmax(axis=1)
    block = _objects(x)
    donor = _objects(pool[rng.integers(0, len(pool), src.size)])
    keep = np.zeros((len(x), _ROWS), bool)
    keep[np.arange(len(x)), named] = True
    new = np.where(keep[:, :, None], block, donor)
    target_xy = block[np.arange(len(x)), named, :2]
    others = new[:, :, :2][~keep].reshape(len(x), _ROWS - 1, 2)
    near = lambda p: (np.linalg.norm(others - p[:, None, :], axis=2) < DISTRACTOR_CLEARANCE).any(axis=1)  # noqa: E731
    ok = ~near(target_xy) & ~near(x[:, TCP_POS][:, :2])
    x[:, _ROBOT:_ROBOT + _OBJECTS] = new.reshape(len(x), -1)
    refresh_focus(x)
    return x[ok], act[src][ok].copy()


def goto_position_labels(x: np.ndarray, limits: EELimits = EELimits()) -> np.ndarray:
    """The expert's goto position labels (N, 3) for policy vectors decoded as goto, vectorised.

    Exactly what :class:`ExpertLabeler` gives for them (the tests check it):
    ``clip((clip(goal) - target) / step_pos, -1, 1)`` with the goal clipped to the workspace,
    ``target`` the controller's TCP target in the vector (``TARGET_POS``) and the goal that of
    ``ScriptedExpert._goto`` (object + clearance, container rim + clearance, or the named pose's TCP).
    """
    from navir_avsr.lang.grammar import CONTAINERS, LOCATIONS, OBJECTS
    from navir_env.api import CONTAINER_SPECS, pose_tcp
    from navir_env.tasks import GOTO_CLEARANCE

    n_obj = len(OBJECTS)
    obj = _one_hot(x, COMMAND_OBJECT).argmax(axis=1)
    loc = _one_hot(x, COMMAND_LOCATION).argmax(axis=1)
    poses = _objects(x).astype(np.float64)
    target = np.full((len(x), 3), np.nan)
    is_obj = obj < n_obj
    target[is_obj] = poses[np.flatnonzero(is_obj), obj[is_obj], POSE_POS] + [0.0, 0.0, GOTO_CLEARANCE]
    for j, name in enumerate(LOCATIONS):
        m = ~is_obj & (loc == j)
        if not m.any():
            continue
        if name in CONTAINERS:
            k = n_obj + CONTAINERS.index(name)
            target[m] = poses[m, k, POSE_POS] + [0.0, 0.0, CONTAINER_SPECS[name].height + GOTO_CLEARANCE]
        else:
            target[m] = pose_tcp(name)
    if np.isnan(target).any():
        raise ValueError("a goto policy vector names neither an object nor a location")
    lo, hi = np.array(limits.lower), np.array(limits.upper)
    here = x[:, TARGET_POS].astype(np.float64)
    return np.clip((np.clip(target, lo, hi) - here) / limits.step_pos, -1.0, 1.0).astype(np.float32)
