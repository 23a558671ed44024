"""The BC learner: an SB3 SAC whose actor is fit to the expert's labels by supervised regression."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navir_env.api import JOINT_STATE

from ..policy_io import ACTION_SIZE, policy_space

__all__ = ["QF_ARCH", "IGNORED_INPUTS", "SPREAD_FLOOR", "new_model", "deterministic_actor", "fit_actor"]


class _SpacesEnv(gym.Env):
    """Only the policy's spaces: what SB3 needs to build a SAC model that is then fit offline."""

    observation_space = policy_space()
    action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)

    def reset(self, *, seed=None, options=None):  # pragma: no cover - never stepped
        raise RuntimeError("a BC model is fit offline; this env only carries the spaces")

    def step(self, action):  # pragma: no cover
        raise RuntimeError("a BC model is fit offline; this env only carries the spaces")


#: The critics' hidden layers: small, since BC never trains them (a BC policy acts through its actor alone).
QF_ARCH: tuple[int, ...] = (32,)


def new_model(net_arch: Sequence[int], seed: int, qf_arch: Sequence[int] = QF_ARCH):
    """A fresh SB3 SAC (MlpPolicy) over the policy spaces; the actor is what BC trains."""
    from stable_baselines3 import SAC

    return SAC("MlpPolicy", _SpacesEnv(), seed=seed, device="cpu", verbose=0, buffer_size=1, learning_starts=0,
               policy_kwargs={"net_arch": {"pi": list(net_arch), "qf": list(qf_arch)}})


def deterministic_actor(model) -> Callable[[np.ndarray], np.ndarray]:
    """The SAC actor's deterministic action ``tanh(mu(x))`` as a batch function ``(N, obs) -> (N, 5)``."""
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
IGNORED_INPUTS = JOINT_STATE  # robot[JOINT_STATE]: the robot block leads the policy vector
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
