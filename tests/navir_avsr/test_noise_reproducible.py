"""Every noise kind, reverb and every camera fault give the same bytes in every fresh process.

A seeded export must not depend on the process that makes it: which second it started in, what it
spoke before, what the C libraries' random generators hold.  Babble broke this (issue 24, fault 6):
espeak-ng seeds its breath-noise generator from the clock, and the babble talkers with a breath
variant (sandro, f3, f5) came out different in every run, so 3 of 5 exported WAVs did too.

The processes run one after another, never side by side: started in the same second, the clock
seed would agree and hide the fault.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.speech.camera import DEGRADATIONS

ROOT = Path(__file__).resolve().parents[2]

# One export per noise kind (the clean clips synthesised afresh: each process has its own cache),
# reverberated, then every camera fault on a reverberated, noisy clip; prints {file: sha256}.
_EXPORT = """
import hashlib, json, sys
from pathlib import Path
import numpy as np
from navir_avsr.data.corpus import Corpus, CorpusSpec
from navir_avsr.data.export import export_split
from navir_avsr.speech.camera import DEGRADATIONS, degrade_clip
from navir_avsr.speech.noise import add_noise, noise_source
from navir_avsr.speech.room import add_reverb

work, wavs = Path(sys.argv[1]), sys.argv[2]
out = work / "out"
corpus = Corpus(CorpusSpec(train_speakers=1, unseen_speakers=1), cache_dir=work / "cache")
for k, noise in enumerate(("machinery", "babble", "white", "pink", wavs)):
    export_split(corpus, "test", 2, out / f"noise{k}", snr_db=-5.0, noise=noise, seed=3 + k, reverb=0.4,
                 progress=False, sheet=False)
items = corpus.items("test")
babble = noise_source("babble", split="test")
for k, kind in enumerate(DEGRADATIONS):
    rng = np.random.default_rng([11, k])
    clip = add_noise(add_reverb(corpus.load(items[k]), 0.3, rng, split="test"), babble, 0.0, rng)
    degrade_clip(clip, kind, rng).save(out / "camera", kind)
print(json.dumps({str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
                  for p in sorted(out.rglob("*")) if p.is_file()}))
"""


def _noise_folder(path: Path) -> Path:
    """Two seeded WAVs of different rates and lengths (a user's folder of recordings)."""
    import soundfile as sf

    path.mkdir()
    rng = np.random.default_rng(7)
    sf.write(path / "fan.wav", (0.1 * rng.standard_normal(22050)).astype(np.float32), 22050)
    sf.write(path / "press.wav", (0.2 * rng.standard_normal(3 * 8000)).astype(np.float32), 8000)
    return path


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("flite") is None, reason="babble speaks with flite voices too (apt-get install flite)")
def test_an_export_with_every_noise_reverb_and_camera_fault_is_byte_identical_in_three_fresh_processes(tmp_path):
    wavs = _noise_folder(tmp_path / "wavs")
    runs = []
    for i in range(3):
        work = tmp_path / f"run{i}"
        done = subprocess.run([sys.executable, "-c", _EXPORT, str(work), str(wavs)], capture_output=True, text=True,
                              cwd=ROOT, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    names = set(runs[0])
    # 5 noise kinds x 2 clips and a clip per camera fault, each clip as wav, mp4, align and json
    assert len(names) == 4 * (5 * 2 + len(DEGRADATIONS)) + 5, sorted(names)  # + a manifest per export
    for i, run in enumerate(runs[1:], 1):
        assert set(run) == names
        differing = sorted(n for n in names if run[n] != runs[0][n])
        assert not differing, f"run {i} differs from run 0 in {len(differing)} files: {differing}"
    wav_hashes = [h for n, h in runs[0].items() if n.endswith(".wav")]
    assert len(set(wav_hashes)) == len(wav_hashes)  # every clip its own noise: nothing constant passed
