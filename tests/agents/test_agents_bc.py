"""agents.bc and ``navir train-policy --algo bc``: behaviour cloning of the scripted expert on decoded commands.

Tiny runs use a fake clip source (no speech synthesis) and a fake recognizer
that always "hears" the same sentence, so the tests are fast and need no
shipped recognizer; the shipped-policy tests at the end use what ships.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents import bc, policy_io
from agents import evaluate as ev
from agents.cli import main as _main
from agents.policy_io import OBS_SIZE, load_sb3
from navir_avsr.lang.grammar import COMMANDS, parse
from navir_env.obs import GRIPPER, OBJECTS_SHAPE, POSE_POS, ROBOT_SIZE, TARGET_POS, TCP_POS, TCP_QUAT
from navir_env.wrappers import COMMAND_SIZE, command_one_hot
from tests.agents_helpers import HEARD, SpyClips, always_go_home


def navir(*argv: str) -> int:
    return _main(list(argv))


# The policy vector's blocks (agents.policy_io.OBS_LAYOUT): robot | objects | command.
R, NOBJ = ROBOT_SIZE, int(np.prod(OBJECTS_SHAPE))
ROBOT, OBJS, CMD = slice(0, R), slice(R, R + NOBJ), slice(R + NOBJ, R + NOBJ + COMMAND_SIZE)

TINY = dict(episodes=6, dagger_iters=1, dagger_episodes=3, steps=20, net_arch=(32, 32), max_steps=30,
            progress=False)


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bc") / "run"
    clips = SpyClips()
    card = bc.train_bc(["goto", "pick"], out, modality="av", recognizer=always_go_home, eval_episodes=2,
                       env_kwargs={"clip_source": clips}, augment=1, **TINY)
    return out, card, clips


def test_bc_run_saves_a_dataset_a_policy_and_a_card(bc_run):
    out, card, _ = bc_run
    assert card["format"] == "navir-sb3-policy" and card["algo"] == "bc" and card["sb3_class"] == "SAC"
    assert "custom recognizer always_go_home" in card["recognizer"]
    assert [r["iteration"] for r in card["iterations"]] == [0, 1]
    assert card["iterations"][0]["actor"].startswith("expert") and card["iterations"][1]["actor"].startswith("learner")
    assert card["timesteps"] == sum(r["transitions"] for r in card["iterations"]) > 0
    # every sample decoded as a goto ("go home") got one relabelled copy; copies are fit, not saved
    assert [r["augmented"] for r in card["iterations"]] == [r["transitions"] for r in card["iterations"]]
    assert card["hyperparameters"]["augment"] == 1
    assert card["success"]["episodes"] == 2 and card["success"]["condition"]["speakers"] == "unseen"
    assert set(card["versions"]) >= {"stable_baselines3", "torch", "mujoco", "navir"}
    # the sb3 card's fields, in order
    assert list(card["versions"]) == ["navir", "stable_baselines3", "torch", "mujoco", "gymnasium", "numpy", "python"]
    with np.load(out / "dataset.npz") as d:
        assert d["obs"].shape == (card["timesteps"], OBS_SIZE) and d["act"].shape == (card["timesteps"], 5)
        assert set(np.unique(d["iteration"])) == {0, 1}
        assert np.all(np.abs(d["act"]) <= 1.0)
    events = [json.loads(line)["event"] for line in (out / "log.jsonl").read_text().splitlines()]
    assert events[0] == "start" and events.count("iteration") == 2 and events[-1] == "end"


def test_bc_dataset_holds_the_decoded_command_never_the_spoken_one(bc_run):
    out, _, clips = bc_run
    with np.load(out / "dataset.npz") as d:
        cmd = d["obs"][:, CMD]
    heard = command_one_hot(parse(HEARD))
    assert np.array_equal(cmd, np.broadcast_to(heard, cmd.shape))  # the decoded one-hot, on every row
    spoken = {parse(s) for s in clips.spoken}
    assert any(c.verb == "pick" for c in spoken)  # pick commands were spoken ...
    for c in spoken - {parse(HEARD)}:  # ... and their one-hot never reached the data
        assert not (cmd == command_one_hot(c)).all(axis=1).any()


def test_bc_policy_reloads_and_evaluates_like_any_sb3_policy(bc_run):
    out, card, _ = bc_run
    model, path, loaded_card = load_sb3(f"sb3:{out / 'policy.zip'}")
    assert type(model).__name__ == "SAC" and loaded_card["algo"] == "bc"
    assert (out / "policy.zip").stat().st_size < 200_000  # small nets, no optimiser state
    s = ev.evaluate(2, modality="oracle", verbs=("goto",), seed=3, progress=False, policy=f"sb3:{out / 'policy.zip'}",
                    env_kwargs={"max_episode_steps": 20, "clip_source": SpyClips()})
    assert s["episodes"] == 2 and s["errors"] == 0
    x = np.zeros((1, OBS_SIZE), np.float32)
    x[0, policy_io.COMMAND_SLICE] = command_one_hot(COMMANDS[0])
    a, _ = model.predict(x[0], deterministic=True)
    assert a.shape == (5,) and np.all(np.abs(a) <= 1.0)
    # the zip holds the actor bc fitted: its deterministic action is tanh(mu)
    import torch

    with torch.no_grad():
        mean, _, _ = model.actor.get_action_dist_params(torch.as_tensor(x))
    assert np.allclose(a, torch.tanh(mean).numpy()[0], atol=1e-6)


def _labels(perturb: bool) -> list:
    import navir_env  # noqa: F401
    from agents.oracle import OracleCommand

    env = OracleCommand(gym.make("NavirCell-v0", clip_source=SpyClips(), verbs=("pick",)))
    obs, _ = env.reset(seed=4)
    labeler = bc.ExpertLabeler()
    labeler.reset()
    rng, hidden = np.random.default_rng(0), np.random.default_rng(1)
    labels = []
    for t in range(25):
        if perturb and t > 0:  # whatever the expert last believed about the controller's target ...
            labeler.expert._model.pos = labeler.expert._model.pos + hidden.uniform(-0.04, 0.04, 3)
            labeler.expert._model.yaw += hidden.uniform(-0.3, 0.3)
        y = labeler.label(obs)
        labels.append(y)
        a = y if t % 3 == 0 else rng.uniform(-1, 1, 5).astype(np.float32)  # a learner acting most steps
        obs, *_ = env.step(a)
    env.close()
    return labels


def test_labels_are_a_function_of_the_observation_even_when_a_learner_acts():
    plain = _labels(False)
    perturbed = _labels(True)
    assert all(y.shape == (5,) and np.all(np.abs(y) <= 1.0) for y in plain)
    # ... the labels are the same: the expert reads the controller's target from the observation
    assert np.array_equal(np.array(plain), np.array(perturbed))
    assert len({tuple(np.round(y[:3], 3)) for y in plain}) > 3  # not a constant labeler


#: Evaluations of up to this many episodes: ``navir eval``'s default seeds 0.. and the held-out EVAL_SEED0..
EVAL_SPAN = 1_000_000


def test_training_episode_seeds_never_overlap_evaluation_seeds(monkeypatch, tmp_path):
    """bc rollouts are seeded from TRAIN_SEED0 up: a default ``navir eval`` (seeds 0..) never replays them."""
    from agents import sb3

    evals = [range(0, EVAL_SPAN), range(sb3.EVAL_SEED0, sb3.EVAL_SEED0 + EVAL_SPAN)]
    seeds, real = [], bc.collect

    def spy(env, commands, episodes, seed0, **kw):
        seeds.append(range(seed0, seed0 + episodes))
        return real(env, commands, episodes, seed0, **kw)

    monkeypatch.setattr(bc.trainer, "collect", spy)
    bc.train_bc(["goto"], tmp_path / "run", modality="oracle", eval_episodes=0, seed=3,
                env_kwargs={"clip_source": SpyClips()}, **TINY)
    assert len(seeds) == TINY["dagger_iters"] + 1
    for r in seeds + [range(bc.episode_seed0(0, 0), bc.episode_seed0(0, 0) + bc.SEED_STRIDE)]:
        assert r.start >= sb3.TRAIN_SEED0
        for e in evals:
            assert max(r.start, e.start) >= min(r.stop, e.stop), (r, e)  # disjoint
    assert len({s for r in seeds for s in r}) == sum(len(r) for r in seeds)  # no episode seed twice
    with pytest.raises(ValueError, match="seed"):
        bc.check_bc(["goto"], tmp_path / "neg", seed=-sb3.TRAIN_SEED0)


def test_goto_augmentation_relabels_copies_with_the_donor_objects_target():
    """An augmented copy keeps its robot state and command, takes another sample's objects, and its position
    label is the expert's step towards the target among those objects; other verbs are not copied."""
    from navir_avsr.lang.grammar import OBJECTS, Command
    from navir_env.robot import EELimits
    from navir_env.tasks import GOTO_CLEARANCE

    rng = np.random.default_rng(0)
    n = 40
    obs = np.zeros((n, OBS_SIZE), np.float32)
    obs[:, TCP_POS] = rng.uniform([0.25, -0.3, 0.1], [0.55, 0.3, 0.4], (n, 3))
    obs[:, TARGET_POS] = obs[:, TCP_POS] + rng.uniform(-0.04, 0.04, (n, 3))  # the controller's target leads
    obs[:, TCP_QUAT.start] = 1.0  # TCP quaternion (w)
    obs[:, GRIPPER] = 0.08  # open hand
    lo, hi = np.zeros(OBJECTS_SHAPE[1]), np.zeros(OBJECTS_SHAPE[1])
    lo[:4], hi[:4] = [0.25, -0.3, 0.03, 1], [0.55, 0.3, 0.03, 1]  # position, quaternion w; no turn
    objects = rng.uniform(lo, hi, (n,) + OBJECTS_SHAPE).astype(np.float32)
    obs[:, OBJS] = objects.reshape(n, -1)
    goto, pick = Command("goto", object="mouse"), Command("pick", object="mouse")
    obs[:, CMD] = command_one_hot(goto)
    obs[: n // 4, CMD] = command_one_hot(pick)
    act = rng.uniform(-1, 1, (n, 5)).astype(np.float32)
    x, y = bc.augment_goto(obs, act, 3, np.random.default_rng(1))
    assert len(x) == 3 * (n - n // 4)
    assert np.all(x[:, CMD] == command_one_hot(goto))  # only goto-decoded rows are copied
    lim, m = EELimits(), OBJECTS.index("mouse")
    for xi, yi in zip(x, y):
        src = np.flatnonzero((obs[:, ROBOT] == xi[ROBOT]).all(axis=1))[0]
        assert np.array_equal(yi[3:], act[src, 3:])  # yaw and gripper labels kept
        donor = xi[OBJS].reshape(OBJECTS_SHAPE)
        assert any(np.array_equal(donor, o) for o in objects)
        target = donor[m, POSE_POS] + [0.0, 0.0, GOTO_CLEARANCE]
        want = np.clip((target - xi[TARGET_POS]) / lim.step_pos, -1, 1)  # a step of the controller's target
        assert np.allclose(yi[:3], want, atol=1e-5)
    labeler = bc.ExpertLabeler()  # the vectorised labels are the expert's own
    for xi, yi in zip(x[:10], y[:10]):
        labeler.reset()
        got = labeler.label({"robot": xi[ROBOT], "objects": xi[OBJS].reshape(OBJECTS_SHAPE), "command": xi[CMD]})
        assert np.allclose(got[:3], yi[:3], atol=1e-6)


def test_pick_augmentation_swaps_only_the_other_objects_and_keeps_the_label():
    from navir_avsr.lang.grammar import OBJECTS, Command

    rng = np.random.default_rng(2)
    n = 60
    obs = np.zeros((n, OBS_SIZE), np.float32)
    obs[:, TCP_POS] = rng.uniform([0.25, -0.3, 0.1], [0.55, 0.3, 0.4], (n, 3))
    obs[:, OBJS] = rng.uniform(-0.4, 0.6, (n, NOBJ))
    obs[:, CMD] = command_one_hot(Command("pick", object="battery"))
    obs[: n // 3, CMD] = command_one_hot(Command("goto", object="battery"))
    act = rng.uniform(-1, 1, (n, 5)).astype(np.float32)
    x, y = bc.augment_distractors(obs, act, 4, np.random.default_rng(3))
    assert 0 < len(x) <= 4 * (n - n // 3)
    assert np.all(x[:, CMD] == command_one_hot(Command("pick", object="battery")))
    b = OBJECTS.index("battery")
    for xi, yi in zip(x, y):
        src = np.flatnonzero((obs[:, ROBOT] == xi[ROBOT]).all(axis=1))[0]
        assert np.array_equal(yi, act[src])  # the label is kept
        mine, theirs = xi[OBJS].reshape(OBJECTS_SHAPE), obs[src, OBJS].reshape(OBJECTS_SHAPE)
        assert np.array_equal(mine[b], theirs[b])  # the named object stays where it was
        others = np.delete(mine, b, axis=0)
        assert np.all(np.linalg.norm(others[:, :2] - mine[b, :2], axis=1) >= bc.DISTRACTOR_CLEARANCE)
        assert np.all(np.linalg.norm(others[:, :2] - xi[TCP_POS][:2], axis=1) >= bc.DISTRACTOR_CLEARANCE)


def test_bc_checks_reject_bad_input_before_any_work(tmp_path):
    for kwargs, needle in ((dict(verbs=["dance"]), "verbs"), (dict(episodes=0), "episodes"),
                           (dict(beta=1.5), "beta"), (dict(net_arch=()), "net_arch"),
                           (dict(modality="telepathy"), "modality")):
        args = {"verbs": ["goto"], **kwargs}
        with pytest.raises(ValueError, match=needle):
            bc.check_bc(args.pop("verbs"), tmp_path / "x", **args)
    assert not (tmp_path / "x").exists()


def test_train_policy_cli_bc_runs_and_eval_takes_its_policy(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    real = bc.train_bc
    monkeypatch.setattr(bc, "train_bc", lambda *a, **k: real(*a, **{**k, "max_steps": 20},
                                                              env_kwargs={"clip_source": SpyClips()}))
    assert navir("train-policy", "--algo", "bc", "--verbs", "goto", "--modality", "oracle", "--bc-episodes", "3",
                 "--dagger-iters", "1", "--dagger-episodes", "2", "--bc-steps", "5", "--bc-net", "16,16",
                 "--bc-augment", "2", "--eval-episodes", "1", "--out", str(out), "--no-progress", "--json") == 0
    card = json.loads(capsys.readouterr().out)
    assert card["algo"] == "bc" and card["command"].startswith("navir train-policy --algo bc")
    assert "--bc-episodes 3" in card["command"] and card["hyperparameters"]["net_arch"] == [16, 16]
    assert "--bc-augment 2" in card["command"] and card["hyperparameters"]["augment"] == 2
    # the same folder again is refused, and sac/ppo still need --timesteps
    assert navir("train-policy", "--algo", "bc", "--verbs", "goto", "--modality", "oracle", "--out", str(out)) == 2
    assert "already holds" in capsys.readouterr().err
    assert navir("train-policy", "--algo", "sac", "--verbs", "goto", "--modality", "oracle",
                 "--out", str(tmp_path / "s")) == 2
    assert "--timesteps" in capsys.readouterr().err
    assert navir("train-policy", "--algo", "bc", "--verbs", "goto", "--bc-net", "wide", "--modality", "oracle",
                 "--out", str(tmp_path / "b")) == 2
    assert "--bc-net" in capsys.readouterr().err


# -- what ships ------------------------------------------------------------------------------
SHIPPED = sorted(p.stem for p in policy_io.shipped_policies_dir().glob("*.zip"))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_loads_acts_and_has_a_card(name):
    model, path, card = load_sb3(f"sb3:{name}")
    assert path.parent == policy_io.shipped_policies_dir() and path.stat().st_size < 600_000
    for key in ("algo", "verbs", "modality", "recognizer", "command", "wall_s_total", "success", "versions"):
        assert key in card, key
    assert card["modality"] != "oracle" and card["success"]["condition"]["snr_db"] == -10.0
    policy = policy_io.SB3PolicyFactory(f"sb3:{name}")()
    rng = np.random.default_rng(0)
    for c in [c for c in COMMANDS if c.verb in card["verbs"]][:5]:
        obs = {"robot": rng.normal(size=R), "objects": rng.normal(size=OBJECTS_SHAPE), "command": command_one_hot(c)}
        a = policy.act(obs)
        assert a.shape == (5,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)


@pytest.mark.skipif("navir" not in SHIPPED, reason="no shipped multi-task policy")
def test_shipped_navir_policy_does_what_the_recognizer_decoded_for_every_verb():
    """One seeded episode per verb, the shipped av recognizer decoding real (synthesised) clips:
    every correct decode succeeds."""
    from agents.factory import make_env

    env = make_env({"speakers": "seen", "snr_db": None}, "av")
    policy = policy_io.SB3PolicyFactory("sb3:navir")()
    commands = [parse(s) for s in ("put the mouse in the bin", "grab the green cube", "go to home",
                                   "move the battery into the box", "rotate the blue cube clockwise")]
    correct = 0
    try:
        for i, c in enumerate(commands):
            obs, info = env.reset(seed=21 + i, options={"command": c})
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(policy.act(obs))
                done = terminated or truncated
            if info["decoded_correct"]:
                correct += 1
                assert terminated and info["is_success"], (c, info.get("reason"))
    finally:
        env.close()
    assert correct >= 4


def test_a_cut_bc_run_resumes_to_the_same_data_and_policy(tmp_path, monkeypatch):
    """Killed during DAgger iteration 2, a run keeps iteration 1's checkpoint; --resume ends where an
    uninterrupted run ends (same data, same weights). Resuming with other settings, or a cut folder
    without --resume, is refused before any work."""
    import torch

    kw = dict(modality="oracle", eval_episodes=0, seed=2, env_kwargs={"clip_source": SpyClips()},
              augment=1, **{**TINY, "dagger_iters": 2})
    bc.train_bc(["goto", "pick"], tmp_path / "whole", **kw)
    real, calls = bc.trainer.collect, []

    def killed_in_iteration_2(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(bc.trainer, "collect", killed_in_iteration_2)
    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        bc.train_bc(["goto", "pick"], cut, **kw)
    monkeypatch.setattr(bc.trainer, "collect", real)
    assert bc.has_checkpoint(cut) and not (cut / "policy.zip").exists()
    with pytest.raises(ValueError, match="--resume"):
        bc.train_bc(["goto", "pick"], cut, **kw)
    with pytest.raises(ValueError, match=r"other settings \(seed\)"):
        bc.train_bc(["goto", "pick"], cut, resume=True, **{**kw, "seed": 3})
    with pytest.raises(ValueError, match="no cut BC run"):
        bc.train_bc(["goto", "pick"], tmp_path / "empty", resume=True, **kw)
    card = bc.train_bc(["goto", "pick"], cut, resume=True, **kw)
    assert [r["iteration"] for r in card["iterations"]] == [0, 1, 2] and not bc.has_checkpoint(cut)
    with np.load(tmp_path / "whole" / "dataset.npz") as a, np.load(cut / "dataset.npz") as b:
        for key in ("obs", "act", "iteration", "episode"):
            assert np.array_equal(a[key], b[key]), key
    wa, wb = (load_sb3(p / "policy.zip")[0].actor.state_dict() for p in (tmp_path / "whole", cut))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    events = [json.loads(line)["event"] for line in (cut / "log.jsonl").read_text().splitlines()]
    assert events.count("resume") == 1 and events.count("iteration") == 3
