"""navir_avsr.runtime.backends: every job exactly once, failures as data, dead workers' jobs re-run, Ray = local."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.runtime.backends import (
    MAX_ATTEMPTS,
    WORKER_ENV,
    BackendError,
    JobFailure,
    LocalBackend,
    RayBackend,
    make_backend,
)

_STATE: dict = {}


def square(x: int) -> int:
    if x == 7:
        raise ValueError("seven is not welcome")
    return x * x


def set_offset(offset: int) -> None:
    _STATE["offset"] = offset


def offset_square(x: int) -> tuple[int, int]:
    return x * x + _STATE["offset"], os.getpid()


def thread_settings(_: int) -> dict:
    return {k: os.environ.get(k) for k in WORKER_ENV}


class DieOnce:
    """A job function that kills its worker the first time it meets ``victim`` (a marker file remembers)."""

    def __init__(self, marker: str, victim: int, always: int | None = None) -> None:
        self.marker, self.victim, self.always = marker, victim, always

    def __call__(self, x: int) -> int:
        if x == self.always or (x == self.victim and not os.path.exists(self.marker)):
            Path(self.marker).write_text("died")
            os._exit(3)
        return x * 10


def slow(x: int) -> tuple[int, int]:
    time.sleep(0.15)
    return x, os.getpid()


def outcomes(backend, fn, jobs, **kw) -> dict:
    seen: dict = {}
    for pos, out in backend.imap_unordered(fn, jobs, **kw):
        assert pos not in seen, f"job {pos} came back twice"
        seen[pos] = out
    assert sorted(seen) == list(range(len(jobs))), "a job was lost"
    return seen


# -- local ---------------------------------------------------------------------------------
@pytest.mark.parametrize("workers", [1, 2])
def test_local_returns_every_job_once_and_a_raising_job_as_a_failure(workers):
    with LocalBackend(workers) as b:
        got = outcomes(b, square, list(range(10)))
    assert isinstance(got[7], JobFailure) and not got[7].worker_died and "seven" in got[7].error
    assert {i: v for i, v in got.items() if i != 7} == {i: i * i for i in range(10) if i != 7}
    assert b.runs_here == (workers == 1)


def test_local_initializer_runs_in_every_worker():
    with LocalBackend(2) as b:
        got = outcomes(b, offset_square, list(range(6)), initializer=set_offset, initargs=(100,))
    assert [got[i][0] for i in range(6)] == [i * i + 100 for i in range(6)]
    assert os.getpid() not in {pid for _, pid in got.values()}


def test_local_workers_start_single_threaded_and_this_environment_is_restored(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    with LocalBackend(2) as b:
        got = outcomes(b, thread_settings, [0, 1])
    assert all(v == "1" for out in got.values() for v in out.values())
    assert "OPENBLAS_NUM_THREADS" not in os.environ and os.environ["OMP_NUM_THREADS"] == "7"


@pytest.mark.slow
def test_local_worker_death_costs_only_the_job_that_causes_it(tmp_path):
    fn = DieOnce(str(tmp_path / "m"), victim=-1, always=4)
    with LocalBackend(2) as b:
        got = outcomes(b, fn, list(range(8)))
    assert isinstance(got[4], JobFailure) and got[4].worker_died
    assert {i: v for i, v in got.items() if i != 4} == {i: i * 10 for i in range(8) if i != 4}


def test_make_backend_checks_its_arguments(monkeypatch):
    assert isinstance(make_backend("local", workers=3), LocalBackend) and make_backend("local").workers == 1
    with pytest.raises(ValueError, match="unknown backend"):
        make_backend("dask")
    with pytest.raises(ValueError, match="ray backend"):
        make_backend("local", address="10.0.0.1:6379")
    with pytest.raises(ValueError, match="workers"):
        LocalBackend(0)
    with pytest.raises(ValueError, match="workers"):
        RayBackend(workers=0)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(BackendError, match=r"pip install 'navir\[ray\]'"):
        make_backend("ray")


# -- Ray -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_returns_every_job_once_with_the_initializer_and_failures(ray_cluster):
    with RayBackend(workers=2) as b:
        got = outcomes(b, offset_square, list(range(8)), initializer=set_offset, initargs=(5,))
        assert [got[i][0] for i in range(8)] == [i * i + 5 for i in range(8)]
        assert {pid for _, pid in got.values()} <= set(b.worker_pids()) and len(b.worker_pids()) == 2
        failed = outcomes(b, square, list(range(9)))
        assert isinstance(failed[7], JobFailure) and not failed[7].worker_died
        assert isinstance(failed[7].exception, ValueError)
        assert all(failed[i] == i * i for i in range(9) if i != 7)
        assert outcomes(b, thread_settings, [0]) == {0: WORKER_ENV}


def test_ray_reruns_the_job_of_a_dead_worker_and_gives_up_a_poisonous_one(ray_cluster, tmp_path):
    fn = DieOnce(str(tmp_path / "marker"), victim=3, always=6)
    with RayBackend(workers=2) as b:
        got = outcomes(b, fn, list(range(10)))
        assert len(b.worker_pids()) == 2, "dead workers are replaced"
    assert (tmp_path / "marker").is_file(), "the victim's first run must have killed its worker"
    assert got[3] == 30, "the job whose worker died once is re-run elsewhere"
    assert isinstance(got[6], JobFailure) and got[6].worker_died and "worker process died" in got[6].error
    assert MAX_ATTEMPTS == 2
    assert {i: v for i, v in got.items() if i != 6} == {i: i * 10 for i in range(10) if i != 6}


def test_ray_survives_a_worker_killed_from_outside_mid_run(ray_cluster):
    with RayBackend(workers=2) as b:
        seen: dict = {}
        killed: list[int] = []
        for pos, out in b.imap_unordered(slow, list(range(16))):
            assert pos not in seen
            seen[pos] = out
            if len(seen) == 3 and not killed:
                killed.append(b.worker_pids()[0])
                os.kill(killed[0], signal.SIGKILL)  # a node lost mid-run
        assert sorted(seen) == list(range(16)) and all(not isinstance(v, JobFailure) for v in seen.values())
        assert killed[0] not in b.worker_pids()
    assert [seen[i][0] for i in range(16)] == list(range(16))


def test_ray_keeps_its_workers_across_runs_of_the_same_set_up(ray_cluster):
    with RayBackend(workers=2) as b:
        first = {pid for _, pid in outcomes(b, slow, list(range(4))).values()}
        second = {pid for _, pid in outcomes(b, slow, list(range(4))).values()}
    assert first == second  # a worker's cached env and model serve every run


def test_ray_stopping_early_stops_the_workers(ray_cluster):
    b = RayBackend(workers=2)
    it = b.imap_unordered(slow, list(range(40)))
    next(it)
    pids = b.worker_pids()
    it.close()  # the caller stopped (an exception, SIGTERM)
    assert b.worker_pids() == []
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)
    b.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.is_file() and stat.read_text().split(")")[-1].split()[0] == "Z")


# -- the users: evaluation and corpus builds give the same results on Ray --------------------------
_TIMING = ("wall_s", "env_build_s", "finished_unix", "run")  # "run" names the policy


def _records(path: Path) -> list[dict]:
    import json

    recs = [json.loads(line) for line in path.read_text().splitlines()]
    return sorted(({k: v for k, v in r.items() if k not in _TIMING} for r in recs), key=lambda r: r["index"])


class DieOnBatteryOnce:
    """A policy factory whose policy kills its worker on 'pick up the battery' the first time only."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __call__(self):
        from agents.scripted import ScriptedExpert
        from navir_env.wrappers import command_from_one_hot

        marker = self.marker

        class Policy(ScriptedExpert):
            def act(self, obs):
                c = command_from_one_hot(obs["command"])
                if c.verb == "pick" and c.object == "battery" and not os.path.exists(marker):
                    Path(marker).write_text("died")
                    os._exit(3)
                return super().act(obs)

        return Policy()


@pytest.mark.slow
def test_ray_evaluation_equals_local_even_when_a_worker_dies(ray_cluster, tmp_path):
    from agents import evaluate as ev

    kw = dict(verbs=("pick", "goto"), seed=0, progress=False)
    ev.evaluate(12, workers=1, out_jsonl=tmp_path / "local.jsonl", **kw)
    with RayBackend(workers=2) as b:
        s = ev.evaluate(12, backend=b, out_jsonl=tmp_path / "ray.jsonl",
                        policy=DieOnBatteryOnce(str(tmp_path / "b")), **kw)
    assert (tmp_path / "b").is_file(), "episode 10 must have killed a Ray worker"
    assert s["backend"] == "ray" and s["workers"] == 2 and s["errors"] == 0 and s["episodes"] == 12
    assert _records(tmp_path / "ray.jsonl") == _records(tmp_path / "local.jsonl")


@pytest.mark.slow
def test_ray_corpus_build_writes_the_clips_a_local_build_writes(ray_cluster, tmp_path):
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    spec = CorpusSpec(train_speakers=1, unseen_speakers=1)
    local, remote = Corpus(spec, cache_dir=tmp_path / "local"), Corpus(spec, cache_dir=tmp_path / "ray")
    items = local.all_items()[::15]
    assert local.build(items, workers=2, progress=False) == len(items)
    with RayBackend(workers=2) as b:
        assert remote.build(items, backend=b, progress=False) == len(items)
        assert remote.build(items, backend=b, progress=False) == 0  # resumes: nothing left to do
    for it in items:
        a, r = local.load(it), remote.load(it)
        assert np.array_equal(a.audio, r.audio) and np.array_equal(a.frames, r.frames) and a.record() == r.record()


def test_ray_backend_reports_where_it_ran(ray_cluster):
    with RayBackend(workers=1) as b:
        assert b.describe() == {"backend": "ray", "workers": 1, "address": "the Ray of this process"}


# -- the command line ------------------------------------------------------------------------
def test_navir_eval_backend_ray_joins_this_process_ray_and_records_where_it_ran(ray_cluster, tmp_path, capsys):
    import json

    from agents.cli import main

    out = tmp_path / "eps.jsonl"
    rc = main(["eval", "--modality", "oracle", "--episodes", "4", "--verbs", "goto", "--backend", "ray",
               "--workers", "2", "--out", str(out), "--json", "--no-progress"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["backend"] == "ray" and summary["workers"] == 2 and summary["episodes"] == 4
    assert sorted(r["index"] for r in map(json.loads, out.read_text().splitlines())) == [0, 1, 2, 3]


def test_navir_refuses_an_address_without_the_ray_backend_and_ray_when_absent(monkeypatch, capsys):
    from agents.cli import main

    assert main(["eval", "--modality", "oracle", "--episodes", "2", "--address", "1.2.3.4:6379"]) == 2
    assert "address needs the ray backend" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["corpus", "build", "--train-speakers", "1", "--unseen-speakers", "1", "--backend", "ray"]) == 2
    assert "pip install 'navir[ray]'" in capsys.readouterr().err


# What a fresh machine runs: private clusters, then a join by address with no token (Ray >= 2.61 has
# token authentication on by default, and `ray start` refuses to start without a token).
_FRESH_MACHINE = """
import json, math, os, subprocess, sys
import ray
from navir_avsr.runtime.backends import JobFailure, RayBackend

JOIN = "from navir_avsr.runtime.backends import RayBackend\\nRayBackend(%r, workers=1).start()"
runs = []
for _ in range(2):  # a second private cluster in the same process, as bench/backends.py makes
    with RayBackend(workers=2) as b:
        got = dict(b.imap_unordered(math.sqrt, [4, 9, -1, 16]))
        runs.append({str(i): (v.error if isinstance(v, JobFailure) else v) for i, v in got.items()})
        address = ray.get_runtime_context().gcs_address
        stranger = subprocess.run([sys.executable, "-c", JOIN % address], capture_output=True, text=True,
                                  env={**os.environ, "HOME": sys.argv[1]}, timeout=60)
print(json.dumps({"runs": runs, "stranger_rc": stranger.returncode, "stranger_err": stranger.stderr}))
"""


@pytest.mark.slow
def test_a_private_ray_cluster_starts_on_a_fresh_machine_and_a_join_without_its_token_says_what_to_set(tmp_path):
    pytest.importorskip("ray")
    import json
    import subprocess
    import tempfile

    home, stranger_home = tmp_path / "home", tmp_path / "stranger"
    home.mkdir()
    stranger_home.mkdir()
    tmp = Path(tempfile.mkdtemp(prefix="nr"))  # short: Ray's socket paths under it have a length limit
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), TMPDIR=str(tmp))
    try:
        proc = subprocess.run([sys.executable, "-c", _FRESH_MACHINE, str(stranger_home)], capture_output=True,
                              text=True, env=env, timeout=180)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out = json.loads(proc.stdout.splitlines()[-1])
        for run in out["runs"]:
            assert run == {"0": 2.0, "1": 3.0, "2": "ValueError: math domain error", "3": 4.0}
        # The private cluster's token went with it: nothing in ~/.ray, nothing left in the temporary folder.
        assert list(home.iterdir()) == [] and list(tmp.iterdir()) == []
        assert out["stranger_rc"] == 1
        error = out["stranger_err"].strip().splitlines()[-1]
        assert error.startswith("navir_avsr.runtime.backends.BackendError: cannot join the Ray cluster at "), error
        assert "no token" in error and "~/.ray/auth_token" in error and "RAY_AUTH_TOKEN_PATH" in error
    finally:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_navir_eval_on_a_private_ray_cluster_leaves_no_process_behind(tmp_path, sig):
    pytest.importorskip("ray")
    from tests.process_helpers import complete_lines, start, stop, wait_for

    out = tmp_path / "eps.jsonl"
    proc = start(["eval", "--modality", "oracle", "--episodes", "300", "--workers", "2", "--verbs", "goto",
                  "--backend", "ray", "--no-progress", "--out", str(out)], tmp_path)
    wait_for(proc, lambda: out.is_file() and out.read_bytes().count(b"\n") >= 3, "three episodes", timeout=120)
    kids, rc, err = stop(proc, sig)
    assert len(kids) >= 5, "the private cluster (ray start, gcs, raylet, two actors) runs below navir"
    records = complete_lines(out)
    assert 3 <= len(records) < 300 and len({r["index"] for r in records}) == len(records)
    if sig == signal.SIGTERM:
        assert rc == 143, err


@pytest.mark.slow
def test_a_sweep_on_ray_equals_a_local_sweep(ray_cluster, tmp_path):
    import json

    from agents.sweep import run_sweep

    kw = dict(verbs=("goto",), seed=2, progress=False)
    run_sweep(tmp_path / "local", [-10.0, 0.0], ["oracle"], 4, workers=1, **kw)
    with RayBackend(workers=2) as b:
        res = run_sweep(tmp_path / "ray", [-10.0, 0.0], ["oracle"], 4, backend=b, **kw)
        pids = set(b.worker_pids())
    assert [c["status"] for c in res["cells"]] == ["ok", "ok"] and res["errors"] == 0
    for cell in ("oracle_snrm10", "oracle_snrp0"):
        assert _records(tmp_path / "ray" / "episodes" / f"{cell}.jsonl") == \
            _records(tmp_path / "local" / "episodes" / f"{cell}.jsonl")
    assert len(pids) == 2  # the same two actors served both cells (test_ray_keeps_its_workers_...)
    settings = json.loads((tmp_path / "ray" / "versions.json").read_text())["settings"]
    assert settings["backend"] == "ray" and settings["workers"] == 2


@pytest.mark.slow
def test_demos_on_ray_equal_local_demos(ray_cluster, tmp_path):
    pytest.importorskip("minari")
    import minari

    from agents.demos import write_demos

    kw = dict(modality="oracle", verbs=("goto",), seed=3, progress=False)
    write_demos(tmp_path / "local-v0", 3, **kw)
    with RayBackend(workers=2) as b:
        write_demos(tmp_path / "ray-v0", 3, backend=b, **kw)
    local, remote = (list(minari.MinariDataset(tmp_path / name / "data").iterate_episodes())
                     for name in ("local-v0", "ray-v0"))
    for x, y in zip(local, remote, strict=True):
        assert x.id == y.id and np.array_equal(x.actions, y.actions)
        assert all(np.array_equal(x.observations[k], y.observations[k]) for k in x.observations)
