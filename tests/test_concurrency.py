"""Commands sharing one clip cache at the same time never break each other's writes.

``navir corpus build`` is started, killed (SIGKILL) and started again in a loop, and each start removes the
stale temporaries of the clip folder, while ``navir eval --modality oracle`` (whose env speaks every command
from the corpus cache, ``$NAVIR_CACHE``) and ``navir corpus export`` synthesise and cache clips of the same
corpus. Removing a live writer's temporary would crash an episode (its rename fails) or the export.

A build cleans up once per start, a handful of times here, and a clip's temporary lives for milliseconds;
so a thread of this test also runs a build's clean-up (``Corpus.build([])``) every few milliseconds, to
meet writes in flight. (With a clean-up that removed every temporary, the builds or the eval crashed in
each of three tries.)
"""

from __future__ import annotations

import json
import os
import random
import signal
import threading
import time

import numpy as np
import pytest

if os.name != "posix":
    pytest.skip("POSIX signals and process trees", allow_module_level=True)

from .process_helpers import CAN_LIST_CHILDREN, complete_lines, start, stop  # noqa: E402

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CAN_LIST_CHILDREN, reason="needs psutil or /proc to list child processes")]


def test_builds_in_a_loop_beside_eval_and_export_on_one_cache(tmp_path):
    cache = tmp_path / "shared"
    env = {"NAVIR_CACHE": str(cache)}  # what the eval's env reads; build and export read it too (no --cache)
    episodes, clips = tmp_path / "eps.jsonl", tmp_path / "export"
    others = {
        "eval": start(["eval", "--modality", "oracle", "--episodes", "16", "--workers", "2", "--seed", "9", "--json",
                       "--no-progress", "--out", str(episodes)], tmp_path, name="eval", env=env),
        # the test split of the default corpus: the unseen speakers the eval's env speaks with
        "export": start(["corpus", "export", "--count", "12", "--snr-db", "5", "--out", str(clips)], tmp_path,
                        name="export", env=env),
    }
    from navir_avsr.data.corpus import Corpus

    corpus = Corpus(cache_dir=cache)  # the default spec, which the eval's env and the export use
    done, failed = threading.Event(), []

    def clean_up_often() -> None:
        try:
            while not done.is_set():
                corpus.build([], workers=1, progress=False)  # nothing to build: the clean-up alone
                time.sleep(0.002)
        except Exception as exc:  # noqa: BLE001 - reported by the test, not lost in a thread
            failed.append(exc)

    cleaner = threading.Thread(target=clean_up_often, daemon=True)
    cleaner.start()
    rng = random.Random(6)
    builds = 0
    try:
        while any(p.poll() is None for p in others.values()) or builds < 2:
            build = start(["corpus", "build", "--split", "test", "--workers", "1"], tmp_path, name=f"build{builds}",
                          env=env)
            builds += 1
            deadline = time.time() + rng.uniform(1.5, 3.5)  # past its start-up and clean-up, into its writes
            while time.time() < deadline and build.poll() is None:
                time.sleep(0.05)
            if build.poll() is None:
                stop(build, signal.SIGKILL if builds % 2 else signal.SIGTERM)
            else:
                assert build.returncode == 0, build.stderr_path.read_text()[-2000:]
        for name, proc in others.items():
            assert proc.wait(timeout=120) == 0, f"{name}: {proc.stderr_path.read_text()[-3000:]}"
    finally:
        done.set()
        cleaner.join(10)
        for proc in others.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    summary = json.loads(others["eval"].stdout_path.read_text())
    assert (summary["episodes"], summary["errors"]) == (16, 0), summary["failures"]
    assert sorted(r["index"] for r in complete_lines(episodes)) == list(range(16))
    manifest = complete_lines(clips / "manifest.jsonl")
    assert len(manifest) == 12 and all((clips / f).is_file() for m in manifest for f in m["files"].values())
    assert (clips / "contact_sheet.png").is_file()

    assert not failed, failed
    assert list((cache / "corpus").iterdir()) == [corpus.root]  # the eval's env, the export, the builds: one corpus
    files = sorted(corpus.clip_dir.glob("[!.]*.npz"))
    assert len(files) >= 12
    for p in files:  # every clip of the shared cache is complete
        with np.load(p, allow_pickle=False) as z:
            assert z["frames"].ndim == 3 and z["audio"].size > 0
    corpus.build([], workers=1, progress=False)  # the killed builds' temporaries, if a kill caught a write
    assert sorted(p.name for p in corpus.clip_dir.glob(".*.tmp")) == []  # all were dead writers'
