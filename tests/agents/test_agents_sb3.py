"""agents.sb3 / policy_io / train_policy_cli: tiny SAC and PPO runs end to end, what the policy sees, loading.

Runs are a few hundred steps with short episodes, a fake clip source (no speech
synthesis) and, where a recognizer is needed, a fake one that always "hears" the
same wrong sentence, so no shipped model is needed and nothing here is slow.
"""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agents import evaluate as ev
from agents import factory, policy_io, sb3
from agents.policy_io import OBS_SIZE, PolicyObservation, load_sb3
from navir_avsr.lang.grammar import COMMANDS, parse
from navir_env.obs import OBJECTS_SHAPE, ROBOT_SIZE
from navir_env.wrappers import COMMAND_SIZE, command_one_hot
from tests.agents_helpers import HEARD, SpyClips, always_go_home

TINY_SAC = dict(learning_starts=40, batch_size=32, buffer_size=2000, policy_kwargs={"net_arch": [32, 32]})
TINY_PPO = dict(n_steps=64, batch_size=64, n_epochs=2, policy_kwargs={"net_arch": [32, 32]})
RUN = dict(eval_freq=100, eval_episodes=2, checkpoint_freq=100, log_freq=100, max_episode_steps=25, progress=False,
           vec="dummy")


def _events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """200 SAC steps in 2 envs on goto with the always-'go home' recognizer, then resumed to 300."""
    out = tmp_path_factory.mktemp("sac") / "run"
    clips = SpyClips()
    kw = dict(modality="av", recognizer=always_go_home, env_kwargs={"clip_source": clips}, algo_kwargs=TINY_SAC,
              **RUN)
    first = sb3.train("sac", ["goto"], 200, 2, out, **kw)
    second = sb3.train("sac", ["goto"], 300, 2, out, resume=True, **kw)
    return out, first, second, clips


def test_sac_run_saves_checkpoints_logs_and_a_card(sac_run):
    out, first, _, _ = sac_run
    assert first["timesteps"] == 200 and first["algo"] == "sac" and first["modality"] == "av"
    assert "custom recognizer always_go_home" in first["recognizer"]
    for key in ("command", "wall_s_total", "success", "versions", "decode_timing_last_run", "hyperparameters"):
        assert key in first, key
    assert set(first["versions"]) >= {"stable_baselines3", "torch", "mujoco", "navir"}
    # the card's fields, in order
    assert list(first["versions"]) == ["navir", "stable_baselines3", "torch", "mujoco", "gymnasium", "numpy", "python"]
    assert first["success"]["episodes"] == 2 and first["success"]["seed0"] == sb3.EVAL_SEED0
    timing = first["decode_timing_last_run"]
    assert timing["decode_calls"] == timing["resets"] >= 8  # once per episode, at reset (25-step episodes)
    assert 0.0 <= timing["decode_share_of_wall"] <= 1.0
    events = {e["event"] for e in _events(out)}
    assert {"start", "progress", "eval", "checkpoint", "resume", "end"} <= events
    assert (out / "sb3" / "progress.csv").is_file() and (out / "best.zip").is_file()


def test_resume_continues_timesteps_and_replay_buffer(sac_run):
    out, _, second, _ = sac_run
    assert second["timesteps"] == 300
    assert [(r["from_timesteps"], r["to_timesteps"]) for r in second["runs"]] == [(0, 200), (200, 300)]
    (resume,) = [e for e in _events(out) if e["event"] == "resume"]
    assert resume["timesteps"] == 200 and resume["replay_buffer"].endswith("ckpt_replay_buffer_200_steps.pkl")
    with open(out / "checkpoints" / "ckpt_replay_buffer_300_steps.pkl", "rb") as f:
        buf = pickle.load(f)
    assert buf.size() * buf.n_envs == 300  # the first run's 200 transitions came back with the checkpoint
    assert sorted(p.name for p in (out / "checkpoints").glob("*.pkl")) == ["ckpt_replay_buffer_300_steps.pkl"]


def test_replay_buffer_holds_the_decoded_command_not_the_spoken_one(sac_run):
    out, _, _, clips = sac_run
    with open(out / "checkpoints" / "ckpt_replay_buffer_300_steps.pkl", "rb") as f:
        buf = pickle.load(f)
    n = buf.size()
    obs = buf.observations[:n].reshape(-1, buf.observations.shape[-1])
    # robot, objects, one-hots: no clip
    raw = ROBOT_SIZE + int(np.prod(OBJECTS_SHAPE)) + COMMAND_SIZE
    assert obs.shape[1] == OBS_SIZE == raw + policy_io.FOCUS_SIZE
    assert obs.dtype == np.float32
    heard = command_one_hot(parse(HEARD))
    assert np.array_equal(obs[:, policy_io.COMMAND_SLICE], np.broadcast_to(heard, (len(obs), COMMAND_SIZE)))
    spoken = {parse(s) for s in clips.spoken}
    assert len(spoken) > 1 and any(c != parse(HEARD) for c in spoken)  # other commands were spoken
    # the one-hot of what was really spoken never shows up in a stored observation
    for c in spoken - {parse(HEARD)}:
        assert not (obs[:, policy_io.COMMAND_SLICE] == command_one_hot(c)).all(axis=1).any()


def test_saved_policy_evaluates_through_agents_evaluate(sac_run):
    out, *_ = sac_run
    clips = SpyClips()
    s = ev.evaluate(2, modality="oracle", verbs=("goto",), seed=5, progress=False, policy=f"sb3:{out / 'policy.zip'}",
                    env_kwargs={"max_episode_steps": 25, "clip_source": clips})
    assert s["episodes"] == 2 and s["errors"] == 0 and s["policy"] == f"sb3:{out / 'policy.zip'}"
    assert s["mean_steps"] == 25 or s["successes"] > 0
    model, path, card = load_sb3(out / "policy.zip")
    assert type(model).__name__ == "SAC" and card["algo"] == "sac" and card["timesteps"] == 300
    assert model.observation_space.shape == (OBS_SIZE,)


def test_card_success_is_what_agents_evaluate_reports(sac_run, monkeypatch):
    """The card's held-out figure uses evaluate's episode recipe: same seeds and commands give the same outcome."""
    out, _, second, _ = sac_run
    n = second["success"]["episodes"]
    monkeypatch.setattr(factory, "recognizer_factory", lambda modality: always_go_home)  # what training decoded with
    ev._ENV_CACHE.clear()
    s = ev.evaluate(n, modality="av", verbs=("goto",), seed=sb3.EVAL_SEED0, snr_db=-10.0, speakers="unseen",
                    progress=False, policy=f"sb3:{out / 'policy.zip'}",
                    env_kwargs={"max_episode_steps": 25, "clip_source": SpyClips()})
    ev._ENV_CACHE.clear()
    assert s["command_accuracy"] == second["success"]["command_accuracy"]
    assert s["mean_steps"] == second["success"]["mean_steps"]
    assert s["success_rate"] == second["success"]["success_rate"]


def test_tiny_ppo_run_oracle_reloads(tmp_path):
    out = tmp_path / "ppo"
    card = sb3.train("ppo", ["goto", "pick"], 128, 1, out, modality="oracle", algo_kwargs=TINY_PPO,
                     env_kwargs={"clip_source": SpyClips()}, **{**RUN, "eval_freq": 0})
    assert card["timesteps"] == 128 and card["modality"] == "oracle" and "TRUE command" in card["note"]
    model, _, _ = load_sb3(f"sb3:{out / 'policy'}")  # .zip may be left off
    assert type(model).__name__ == "PPO"
    policy = policy_io.SB3PolicyFactory(f"sb3:{out / 'policy.zip'}")()
    obs = {"robot": np.zeros(ROBOT_SIZE), "objects": np.zeros(OBJECTS_SHAPE), "command": command_one_hot(COMMANDS[0])}
    a = policy.act(obs)
    assert a.shape == (5,) and np.all(np.abs(a) <= 1.0)
    with pytest.raises(ValueError, match="command"):
        policy.act({**obs, "command": {"audio": np.zeros(100)}})  # a clip is not a policy input


def test_sigterm_saves_a_checkpoint_that_resume_continues(tmp_path):
    """SIGTERM (``navir``'s exit_on_sigterm) long before the first periodic checkpoint: the run saves one and
    records itself before it unwinds, so ``--resume`` goes on from there."""
    import os
    import signal

    from navir_avsr.runtime.workers import Terminated, exit_on_sigterm

    heard = []

    def hears_then_sigterm(audio, frames):
        heard.append(audio.size)
        if len(heard) == 3:  # the third episode's reset, well inside learning
            os.kill(os.getpid(), signal.SIGTERM)
        return always_go_home(audio, frames)

    out = tmp_path / "ppo"
    kw = dict(modality="av", env_kwargs={"clip_source": SpyClips()}, algo_kwargs=TINY_PPO,
              **{**RUN, "eval_freq": 0, "checkpoint_freq": 10 ** 6})
    with exit_on_sigterm(), pytest.raises(Terminated):
        sb3.train("ppo", ["goto"], 256, 1, out, recognizer=hears_then_sigterm, **kw)
    ckpt = sb3.latest_checkpoint(out)
    assert ckpt is not None and 0 < ckpt[2] < 256
    assert _events(out)[-1]["event"] == "interrupted" and _events(out)[-1]["by"] == "SIGTERM"
    card = sb3.train("ppo", ["goto"], 256, 1, out, resume=True, recognizer=always_go_home, **kw)
    assert card["timesteps"] >= 256
    assert [e for e in _events(out) if e["event"] == "resume"][0]["timesteps"] == ckpt[2]


def test_training_env_seeds_never_overlap_evaluation_seeds(monkeypatch, tmp_path):
    """sb3 training envs (first run and resumed runs) are seeded from TRAIN_SEED0 up, above every eval seed."""
    span = 1_000_000  # evaluations of up to a million episodes from navir eval's default 0 and from EVAL_SEED0
    got = []

    class Stop(Exception):
        pass

    def spy(verbs, *, seed, n_envs, **kw):
        got.append((seed, n_envs))
        raise Stop

    monkeypatch.setattr(sb3.trainer, "make_training_env", spy)
    with pytest.raises(Stop):
        sb3.train("sac", ["goto"], 100, 3, tmp_path / "run", modality="oracle", algo_kwargs=TINY_SAC, **RUN)
    (seed, n), = got
    assert seed >= sb3.TRAIN_SEED0 and seed == sb3.training_seed(0)
    for lo in (0, sb3.EVAL_SEED0):
        assert not set(range(seed, seed + n)) & set(range(lo, lo + span))
    assert sb3.training_seed(0) > sb3.EVAL_SEED0 + span
    with pytest.raises(ValueError, match="seed"):
        sb3.check_run("sac", ["goto"], 100, 1, tmp_path / "neg", modality="oracle", seed=-1)


def test_policy_observation_refuses_the_raw_clip():
    import gymnasium as gym

    import navir_env  # noqa: F401

    env = gym.make("NavirCell-v0", clip_source=SpyClips())
    with pytest.raises(ValueError, match="decoded first"):
        PolicyObservation(env)
    venv = sb3.make_training_env(["goto"], modality="av", recognizer=always_go_home, vec="dummy", n_envs=2,
                                 env_kwargs={"clip_source": SpyClips()})
    try:
        assert venv.observation_space.shape == (OBS_SIZE,) and venv.num_envs == 2
        obs = venv.reset()
        assert obs.shape == (2, OBS_SIZE)
        assert np.array_equal(obs[:, policy_io.COMMAND_SLICE], np.stack([command_one_hot(parse(HEARD))] * 2))
    finally:
        venv.close()


# -- loading is safe ----------------------------------------------------------------------------
class _Touch:
    """Unpickling this creates a marker file: proof that pickled code ran."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def _with_data(src: Path, dst: Path, edit) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "data":
                d = json.loads(data)
                edit(d)
                data = json.dumps(d).encode()
            zout.writestr(item, data)
    return dst


def _payload(marker: Path) -> dict:
    import cloudpickle

    return {":type:": "<class 'x'>", ":serialized:": base64.b64encode(cloudpickle.dumps(_Touch(marker))).decode()}


def test_loader_unpickles_nothing(sac_run, tmp_path):
    out, *_ = sac_run
    marker = tmp_path / "pwned"
    # a payload under a key the loader supplies itself is never unpickled; the policy still loads
    known = _with_data(out / "policy.zip", tmp_path / "known.zip", lambda d: d.update(lr_schedule=_payload(marker)))
    load_sb3(known)
    assert not marker.exists()
    # a pickled key the loader does not know is refused, not unpickled
    odd = _with_data(out / "policy.zip", tmp_path / "odd.zip", lambda d: d.update(surprise=_payload(marker)))
    with pytest.raises(ValueError, match="refusing to unpickle"):
        load_sb3(odd)
    assert not marker.exists()
    # another layout is refused with the reason
    wrong = _with_data(out / "policy.zip", tmp_path / "wrong.zip",
                       lambda d: d["observation_space"].update(_shape=[95]))
    with pytest.raises(ValueError, match="observation_space"):
        load_sb3(wrong)
    with pytest.raises(ValueError, match="shipped: none yet|shipped: "):
        load_sb3("sb3:no-such-policy")
    (tmp_path / "notzip.zip").write_text("hello")
    with pytest.raises(ValueError, match="not a stable-baselines3 zip"):
        load_sb3(tmp_path / "notzip.zip")


# -- command lines ------------------------------------------------------------------------------
def navir(*argv: str) -> int:
    """``navir ARGV`` as the console command runs it: its exit code (2 for bad input)."""
    from agents.cli import main

    try:
        return main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


def test_train_policy_rejects_bad_input_before_any_work(monkeypatch, tmp_path, capsys, sac_run):
    def forbidden(*a, **k):
        raise AssertionError("work started despite bad input")

    monkeypatch.setattr(sb3, "train", forbidden)
    monkeypatch.setattr(sb3.trainer, "make_training_env", forbidden)
    real = factory.shipped_model_file  # the av model is missing, whatever is shipped by the time the tests run
    monkeypatch.setattr(factory, "shipped_model_file",
                        lambda m: tmp_path / "no-model" / f"{m}.pt" if m == "av" else real(m))
    occupied, *_ = sac_run
    afile = tmp_path / "a-file"
    afile.write_text("x")
    base = ["train-policy", "--algo", "sac", "--verbs", "goto", "--timesteps", "100", "--modality", "oracle",
            "--no-progress", "--out", str(tmp_path / "fresh")]
    cases = [
        (["--algo", "dqn"], "unknown algorithm 'dqn'"),
        (["--verbs", "goto,fly"], "fly"),
        (["--verbs", ","], "--verbs"),
        (["--timesteps", "0"], "at least 1"),
        (["--envs", "0"], "at least 1"),
        (["--envs", "500"], "at most"),
        (["--modality", "smell"], "unknown modality 'smell'"),
        (["--modality", "av"], "av model is not available"),
        (["--snr-db", "0,-15"], "LO is above HI"),
        (["--snr-db", "loud"], "--snr-db"),
        (["--snr-db", "-15,0,5"], "LO,HI"),
        (["--eval-snr-db", "x"], "--snr-db"),
        (["--noise", "thunder"], "unknown noise 'thunder'"),
        (["--out", str(afile)], "is a file"),
        (["--out", str(occupied)], "pass resume=True"),
        (["--resume"], "nothing to resume"),
        (["--out", str(occupied), "--resume", "--algo", "ppo"], "algo was 'sac'"),
    ]
    for argv, needle in cases:
        assert navir(*base, *argv) == 2, argv
        err = capsys.readouterr().err
        assert needle in err, (argv, err)


def test_train_policy_cli_runs_and_eval_takes_its_policy(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    real = sb3.train
    monkeypatch.setattr(sb3, "train", lambda *a, **k: real(*a, **k, algo_kwargs=TINY_PPO, max_episode_steps=20,
                                                        env_kwargs={"clip_source": SpyClips()}))
    assert navir("train-policy", "--algo", "ppo", "--verbs", "goto", "--timesteps", "64", "--modality", "oracle",
                 "--out", str(out), "--eval-freq", "0", "--eval-episodes", "1", "--no-progress", "--json") == 0
    card = json.loads(capsys.readouterr().out)
    assert card["timesteps"] == 64 and card["command"].startswith("navir train-policy --algo ppo")
    assert navir("eval", "--policy", "sb3:/no/such.zip", "--modality", "oracle", "--episodes", "1") == 2
    assert "no SB3 policy" in capsys.readouterr().err
    assert navir("eval", "--policy", "dancing", "--modality", "oracle", "--episodes", "1") == 2
    assert "sb3:NAME_OR_PATH" in capsys.readouterr().err
