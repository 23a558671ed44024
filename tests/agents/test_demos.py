"""agents.demos / navir demos: Minari datasets of the episodes navir eval runs, replayable, never half-written."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("minari")

from agents import demos  # noqa: E402
from agents import evaluate as ev  # noqa: E402

KW = dict(modality="oracle", verbs=("goto", "pick"), seed=5, progress=False)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "navir-oracle-v0"
    summary = demos.write_demos(out, 4, keep_clips=True, **KW)
    return out, summary


def _episodes(out):
    import minari

    return list(minari.MinariDataset(out / "data").iterate_episodes())


def test_the_dataset_holds_the_episodes_navir_eval_runs(dataset):
    out, summary = dataset
    eps = _episodes(out)
    assert [e.id for e in eps] == [0, 1, 2, 3] and summary["episodes"] == 4 and summary["kept"] == 0
    records = {r["index"]: r for r in _eval_records(4)}
    for e in eps:
        assert len(e.actions) == records[e.id]["steps"]  # the same episode, step for step
        assert len(e.observations["robot"]) == len(e.actions) + 1 == len(e.infos["is_success"])
        assert bool(e.infos["is_success"][-1]) == records[e.id]["success"]
        assert set(e.infos) == set(demos.DEMO_INFO_KEYS)  # nothing that names the spoken command
    assert summary["steps"] == sum(len(e.actions) for e in eps)
    assert not demos.partial_dir(out).exists()


def _eval_records(n):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        ev.evaluate(n, out_jsonl=Path(d) / "e.jsonl", **KW)
        return [json.loads(line) for line in (Path(d) / "e.jsonl").read_text().splitlines()]


def test_the_recovered_env_replays_the_recorded_actions_to_the_recorded_observations(dataset):
    import minari

    out, _ = dataset
    ds = minari.MinariDataset(out / "data")
    meta = json.loads(ds.storage.metadata["navir"])
    assert meta["seeds"] == [5, 6, 7, 8] and meta["settings"]["modality"] == "oracle"
    assert set(meta["versions"]) == {"navir", "mujoco", "gymnasium", "minari"}
    env = ds.recover_environment()
    commands = ev.episode_commands(("goto", "pick"))
    for e in list(ds.iterate_episodes())[:2]:
        obs, _ = env.reset(seed=meta["seeds"][e.id], options={"command": commands[e.id % len(commands)]})
        for key in obs:
            assert np.array_equal(obs[key], e.observations[key][0]), key
        for t, action in enumerate(e.actions):
            obs, *_ = env.step(action)
        for key in obs:
            assert np.allclose(obs[key], e.observations[key][t + 1], atol=1e-6), key
    env.close()


def test_kept_clips_are_the_unpadded_noisy_clips(dataset):
    out, _ = dataset
    for i in range(4):
        with np.load(out / "clips" / f"episode_{i}.npz") as z:
            assert z["audio"].ndim == 1 and z["audio"].size > 8000 and z["frames"].ndim == 3
            assert np.abs(z["audio"][-50:]).max() > 0 or z["audio"].size < 16000 * 6  # no zero padding kept


class RaiseOnEpisode:
    """A policy factory whose third episode's policy raises while ``marker`` exists (runs in this process)."""

    def __init__(self, marker: str) -> None:
        self.marker, self.episodes = marker, 0

    def __call__(self):
        from pathlib import Path

        from agents.scripted import ScriptedExpert

        self.episodes += 1
        doomed = self.episodes == 3 and Path(self.marker).exists()

        class Policy(ScriptedExpert):
            def act(self, obs):
                if doomed:
                    raise RuntimeError("the policy crashed")
                return super().act(obs)

        return Policy()


def test_a_run_that_fails_keeps_its_finished_episodes_and_resumes_to_the_same_dataset(dataset, tmp_path):
    out_full, _ = dataset
    out = tmp_path / "navir-oracle-v0"
    marker = tmp_path / "crash"
    marker.write_text("1")
    policy = RaiseOnEpisode(str(marker))
    with pytest.raises(RuntimeError, match="kept in"):
        demos.write_demos(out, 4, policy=policy, keep_clips=True, **KW)
    assert not out.exists() and demos.partial_dir(out).is_dir()  # nothing half-written at OUT
    with pytest.raises(demos.DemosError, match="resume"):
        demos.write_demos(out, 4, policy=policy, keep_clips=True, **KW)
    with pytest.raises(demos.DemosError, match="other settings"):
        demos.write_demos(out, 5, policy=policy, keep_clips=True, resume=True, **KW)
    assert len(list((demos.partial_dir(out) / "episodes").glob("*.npz"))) == 2
    marker.unlink()
    s = demos.write_demos(out, 4, policy=policy, keep_clips=True, resume=True, **KW)
    assert s["kept"] == 2 and not demos.partial_dir(out).exists()
    a, b = _episodes(out), _episodes(out_full)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.actions, y.actions) and np.array_equal(x.rewards, y.rewards)
        for key in x.observations:
            assert np.array_equal(x.observations[key], y.observations[key])


def test_bad_input_is_refused_before_any_episode(dataset, tmp_path):
    out, _ = dataset
    with pytest.raises(demos.DemosError, match="exists"):
        demos.write_demos(out, 2, **KW)
    with pytest.raises(demos.DemosError, match="verb"):
        demos.write_demos(tmp_path / "x-v0", 2, **{**KW, "verbs": ("dance",)})
    with pytest.raises(demos.DemosError, match="n_episodes"):
        demos.write_demos(tmp_path / "x-v0", 0, **KW)
    assert not (tmp_path / "x-v0").exists() and not demos.partial_dir(tmp_path / "x-v0").exists()


def test_navir_demos_command(tmp_path, capsys):
    from agents.cli import main

    out = tmp_path / "d-v0"
    argv = ["demos", "--episodes", "2", "--modality", "oracle", "--verbs", "goto", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and (out / "data" / "main_data.hdf5").is_file()
    assert main(argv) == 2 and "exists" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["mydemos", "navir-av-v", "navir av-v0", "-v0", ".navir-v0"])
def test_an_out_name_that_is_no_minari_id_is_refused_before_any_episode(tmp_path, capsys, monkeypatch, name):
    from agents.cli import main

    monkeypatch.setattr(demos, "write_demos", None)  # it must not be reached: no episode runs
    out = tmp_path / name
    assert main(["demos", "--episodes", "2", "--modality", "oracle", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "NAME-vVERSION" in err and "-v0" in err, err
    assert not out.exists() and not demos.partial_dir(out).exists()


def test_the_dataset_id_rule_is_minaris():
    from minari.dataset.minari_dataset import parse_dataset_id

    for good in ("navir-av-v0", "a_b-c-v12", "x-v0"):
        demos.check_new_dataset(good)  # no error
        assert parse_dataset_id(good)[1:] == (good.rsplit("-v", 1)[0], int(good.rsplit("-v", 1)[1]))
    with pytest.raises(demos.DemosError, match="mydemos-v0"):  # the message names a valid form
        demos.check_new_dataset("somewhere/mydemos")


def test_a_relative_out_as_the_readme_writes_it(tmp_path, capsys, monkeypatch):
    import minari

    from agents.cli import main

    monkeypatch.chdir(tmp_path)
    argv = ["demos", "--episodes", "2", "--modality", "oracle", "--verbs", "goto", "--out", "demos/navir-av-v0",
            "--no-progress"]
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["out"] == "demos/navir-av-v0"
    monkeypatch.setenv("MINARI_DATASETS_PATH", "demos")  # the README's load
    assert minari.load_dataset("navir-av-v0").total_episodes == 2
    assert sorted(p.name for p in (tmp_path / "demos").iterdir()) == ["navir-av-v0"]  # no partial folder left


def test_a_policy_zip_of_another_observation_size_is_refused_before_any_episode(tmp_path):
    import zipfile

    from agents.bc import new_model

    right = tmp_path / "right.zip"
    new_model((8,), 0).save(right)  # a policy zip of this navir's layout, then one of another size
    wrong = tmp_path / "wrong.zip"
    with zipfile.ZipFile(right) as zin, zipfile.ZipFile(wrong, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "data":
                d = json.loads(data)
                d["observation_space"]["_shape"] = [d["observation_space"]["_shape"][0] + 1]
                data = json.dumps(d).encode()
            zout.writestr(item, data)
    out = tmp_path / "d-v0"
    with pytest.raises(demos.DemosError, match="observation_space"):
        demos.write_demos(out, 2, **{**KW, "policy": f"sb3:{wrong}"})
    assert not out.exists() and not demos.partial_dir(out).exists()
