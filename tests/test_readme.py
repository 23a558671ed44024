"""README.md's code blocks, as a reader would run them (issue 24).

Every fenced ```python and ```bash block of README.md is read here:

* a ``python`` block runs (``exec``, in a scratch folder), each on its own: a block must define what it uses.
  The datasets a reader brings (:data:`USER_DATA`: GRID, UrbanSound8K) are replaced by small fixtures in
  their real layout;
* a ``bash`` line is split as the shell splits it (``&&`` chains, ``VAR=value`` prefixes, ``#`` comments,
  ``\\`` continuations), and each command is checked by kind:

  - ``navir ...`` is parsed by the real parser (``agents.cli.build_parser``), so a flag or a choice that
    does not exist fails; then it runs, in README order in one scratch folder, with its sizes cut
    (:data:`SHRINK`), unless :func:`parse_only` says why it cannot run in a test (training, a whole corpus
    or sweep, a microphone, a real arm): a command may use only what an earlier command made;
  - ``python bench/X.py ...`` is parsed by the script's own argparse, and stopped there;
  - ``python -c ...`` runs (after the commands before it);
  - ``bash recipes/X.sh`` exists and passes ``bash -n``;
  - ``pip install ...`` names only extras that pyproject.toml declares;
  - ``python -m pytest`` is this suite.

The commands that run are the README's own lines, shrunk; the long ones are covered elsewhere in the suite
with small sizes (corpus builds, training runs, sweeps, reports).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import runpy
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Datasets a reader brings, named in the README by these paths: each is replaced by a fixture of that layout.
USER_DATA = ("/data/GRID", "/path/to/UrbanSound8K")

#: The options whose values are cut when a README command runs here (a count of clips or episodes, and one
#: process: the README's sizes are for a reader's machine, the suite checks the lines work).
SHRINK = {"--count": 1, "--episodes": 1, "--workers": 1}


# -- reading README.md ---------------------------------------------------------------------------------
@dataclass
class Command:
    """One command of a bash block: its words (``argv``), its ``VAR=value`` prefixes, its README line."""

    argv: list[str]
    env: dict[str, str]
    line: int

    @property
    def text(self) -> str:
        return shlex.join(self.argv)


@dataclass
class Block:
    lang: str
    code: str
    line: int  # of the opening fence
    commands: list[Command] = field(default_factory=list)

    @property
    def id(self) -> str:
        return f"{self.lang}@{self.line}"


def shell_commands(code: str, first_line: int) -> list[Command]:
    """The commands of a bash block, split as the shell does (continuations, comments, quotes, ``&&``)."""
    out: list[Command] = []
    logical, start = "", None
    for n, raw in enumerate(code.splitlines(), start=first_line):
        if start is None:
            start = n
        if raw.endswith("\\"):
            logical += raw[:-1] + " "
            continue
        logical += raw
        words = shlex.split(logical, comments=True)
        logical, line = "", start
        start = None
        while words:
            cut = words.index("&&") if "&&" in words else len(words)
            part, words = words[:cut], words[cut + 1:]
            env = {}
            while part and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", part[0]):
                key, _, value = part.pop(0).partition("=")
                env[key] = value
            if part:
                out.append(Command(part, env, line))
    return out


def readme_blocks() -> list[Block]:
    """README.md's ```python and ```bash blocks, in order."""
    blocks, lines = [], README.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = re.fullmatch(r"```(python|bash)\s*", lines[i])
        if m is None:
            i += 1
            continue
        end = lines.index("```", i + 1)
        block = Block(m.group(1), "\n".join(lines[i + 1:end]), i + 1)
        if block.lang == "bash":
            block.commands = shell_commands(block.code, i + 2)
        blocks.append(block)
        i = end + 1
    return blocks


BLOCKS = readme_blocks()
COMMANDS = [c for b in BLOCKS for c in b.commands]
NAVIR = [c for c in COMMANDS if c.argv[0] == "navir"]
BENCH = [c for c in COMMANDS if c.argv[:1] == ["python"] and c.argv[1].startswith("bench/")]


def _ids(commands: list[Command]) -> list[str]:
    return [f"L{c.line}:{' '.join(c.argv[:3])}" for c in commands]


def parse_only(argv: list[str]) -> str | None:
    """Why a README ``navir`` command is only parsed here, not run (None: it runs, shrunk)."""
    words = set(argv)
    sub = tuple(argv[1:3])
    if sub == ("corpus", "build"):
        return "synthesises a whole corpus (tests/navir_avsr/test_corpus.py builds small ones)"
    if argv[1] == "train-policy" or sub in (("avsr", "train"), ("avsr", "finetune")):
        return "trains a model (tests/agents/test_agents_sb3.py, test_avsr_train.py, test_avsr_finetune.py: tiny runs)"
    if sub in (("avsr", "report"), ("avsr", "energy")):
        return "evaluates every slot on hundreds of clips (tests/agents/test_avsr_cli.py: a small report)"
    if "--sweep" in words:
        return "a sweep of SNRs x modalities (tests/agents/test_agents_sweep.py: a small one)"
    if argv[1] == "render":
        return "renders a whole episode offscreen with sound, about 10 s (tests/agents/test_agents_render.py)"
    if "babble" in words:
        return "babble: several synthetic talkers per clip, seconds each (tests/agents/test_conditions_cli.py)"
    if argv[1] == "listen" and "--from" not in words:
        return "needs a microphone and a webcam (tests/navir_avsr/test_live_cli.py: fakes)"
    if argv[1] == "run" and ("--listen" in words or ("--execute" in words and not any(
            a.startswith("xarm:fake") for a in argv))):
        return "needs a real xArm or a microphone (tests/agents/test_arm_cli.py: the fake arm)"
    if "akida" in words or sub == ("avsr", "export-akida"):
        return "BrainChip's engine, per layer (tests/navir_avsr/test_akida_engine.py, which skips without the extra)"
    return None


def shrunk(argv: list[str]) -> list[str]:
    """``argv`` with the :data:`SHRINK` options' values cut."""
    out = list(argv)
    for i, word in enumerate(out[:-1]):
        if word in SHRINK and out[i + 1].isdigit():
            out[i + 1] = str(min(int(out[i + 1]), SHRINK[word]))
    return out


# -- fixtures: the data a reader brings, the devices a reader has ---------------------------------------
def _grid(root: Path) -> Path:
    from .fixtures_grid import write_grid_fixture

    write_grid_fixture(root, speakers=("s1",))  # the speaker the README's snippet reads
    return root


def _us8k(root: Path) -> Path:
    """An UrbanSound8K folder in its real layout: metadata CSV and fold folders, a few machinery tones."""
    import soundfile as sf

    rows = [(1, "jackhammer", 7, 550), (1, "drilling", 4, 660), (2, "engine_idling", 5, 770)]
    lines = ["slice_file_name,fsID,start,end,salience,fold,classID,class"]
    for i, (fold, cls, class_id, hz) in enumerate(rows):
        name = f"{1000 + i}-{class_id}-0-0.wav"
        lines.append(f"{name},{1000 + i},0.0,2.0,1,{fold},{class_id},{cls}")
        t = np.arange(2 * 22050) / 22050
        path = root / "audio" / f"fold{fold}" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        sf.write(str(path), (0.3 * np.sin(2 * np.pi * hz * t)).astype(np.float32), 22050)
    (root / "metadata").mkdir(parents=True)
    (root / "metadata" / "UrbanSound8K.csv").write_text("\n".join(lines) + "\n")
    return root


@contextlib.contextmanager
def fake_devices(work: Path):
    """``navir corpus record``'s microphone and webcam: fakes playing the README's exported clip (its sound)
    and a drawn face (tests/record_fakes.py), the operator pressing Enter at every prompt."""
    import cv2

    from navir_avsr.data import record
    from navir_avsr.media.io import write_video

    from .fixtures_grid import face_frames
    from .record_fakes import FakeSoundDevice, FakeVideoCapture

    wav = next((work / "out" / "export").glob("*.wav"))  # the recognizer block's export, an earlier command
    cam = work / ".devices" / "cam.mp4"
    cam.parent.mkdir(exist_ok=True)
    write_video(cam, face_frames(288, 360), 25)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(record, "import_sounddevice", lambda: FakeSoundDevice(wav))
        mp.setattr(cv2, "VideoCapture", FakeVideoCapture.factory(cam))
        mp.setattr("builtins.input", lambda prompt="": "")
        yield


# -- running --------------------------------------------------------------------------------------------
class Session:
    """The README run top to bottom in one scratch folder: ``through(i)`` runs blocks 0..i once each."""

    def __init__(self, work: Path, data: dict[str, Path]) -> None:
        self.work, self.data = work, data
        self.failures: dict[int, str] = {}
        self.done = -1

    def through(self, index: int) -> None:
        while self.done < index:
            self.done += 1
            block = BLOCKS[self.done]
            try:
                with self._here():
                    self._run(block)
            except Exception as exc:  # noqa: BLE001 - recorded for the block's own test, and said by the later ones
                self.failures[self.done] = f"{type(exc).__name__}: {exc}"

    @contextlib.contextmanager
    def _here(self):
        old = Path.cwd()
        os.chdir(self.work)
        try:
            yield
        finally:
            os.chdir(old)

    def _with_data(self, text: str) -> str:
        for placeholder, path in self.data.items():
            text = text.replace(placeholder, str(path))
        return text

    def _run(self, block: Block) -> None:
        if block.lang == "python":
            code = self._with_data(block.code)
            exec(compile(code, f"README.md:{block.line}", "exec"), {"__name__": "__readme__"})
            return
        for c in block.commands:
            if c.argv[0] == "navir" and parse_only(c.argv) is None:
                argv = [self._with_data(a) for a in shrunk(c.argv)]
                devices = fake_devices(self.work) if c.argv[1:3] == ["corpus", "record"] else contextlib.nullcontext()
                with devices:
                    rc, said = _navir(argv[1:])
                assert rc == 0, f"README.md:{c.line}: {shlex.join(argv)} exited {rc}:\n{said}"
            elif c.argv[:2] == ["python", "-c"]:
                with pytest.MonkeyPatch.context() as mp:
                    for k, v in c.env.items():
                        mp.setenv(k, v)
                    exec(compile(c.argv[2], f"README.md:{c.line}", "exec"), {"__name__": "__readme__"})


def _navir(argv: list[str]) -> tuple[int, str]:
    """``navir ARGV`` in this process: its exit code and the end of what it said on stderr."""
    from agents.cli import main

    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main([*argv, *(["--no-progress"] if _takes_no_progress(argv) else [])])
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    return rc, err.getvalue()[-2000:]


def _takes_no_progress(argv: list[str]) -> bool:
    """Whether this command has ``--no-progress`` (quiet runs here; the README lines leave the bars on)."""
    from agents.cli import build_parser

    return vars(build_parser().parse_args(argv)).get("no_progress") is False


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Session:
    data_root = tmp_path_factory.mktemp("readme-data")
    data = {"/data/GRID": _grid(data_root / "GRID"), "/path/to/UrbanSound8K": _us8k(data_root / "UrbanSound8K")}
    assert set(data) == set(USER_DATA)
    return Session(tmp_path_factory.mktemp("readme-run"), data)


# -- the tests -----------------------------------------------------------------------------------------
def test_the_readme_has_its_blocks():
    langs = [b.lang for b in BLOCKS]
    assert langs.count("python") >= 3 and langs.count("bash") >= 8
    assert len(NAVIR) >= 30 and BENCH


@pytest.mark.parametrize("command", NAVIR, ids=_ids(NAVIR))
def test_every_navir_line_parses(command, capsys):
    from agents.cli import build_parser

    try:
        build_parser().parse_args(command.argv[1:])
    except SystemExit as exc:
        pytest.fail(f"README.md:{command.line}: {command.text}\n{capsys.readouterr().err}exit {exc.code}")


class _Parsed(Exception):
    pass


@pytest.mark.parametrize("command", BENCH, ids=_ids(BENCH))
def test_every_bench_line_parses(command, monkeypatch, capsys):
    script = ROOT / command.argv[1]
    assert script.is_file(), f"README.md:{command.line}: no {command.argv[1]}"
    real = argparse.ArgumentParser.parse_args

    def parse_and_stop(self, args=None, namespace=None):
        real(self, args, namespace)  # exits 2 on an unknown flag
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_and_stop)
    monkeypatch.setattr(sys, "argv", [str(script), *command.argv[2:]])
    monkeypatch.setattr(sys, "path", list(sys.path))  # the scripts put the checkout first
    try:
        runpy.run_path(str(script), run_name="__main__")
    except _Parsed:
        return
    except SystemExit as exc:
        pytest.fail(f"README.md:{command.line}: {command.text}\n{capsys.readouterr().err}exit {exc.code}")
    pytest.fail(f"README.md:{command.line}: {command.argv[1]} never parsed its arguments")


def test_every_recipe_exists_and_parses():
    recipes = [c for c in COMMANDS if c.argv[0] == "bash"]
    assert recipes
    for c in recipes:
        script = ROOT / c.argv[1]
        assert script.is_file(), f"README.md:{c.line}: no {c.argv[1]}"
        subprocess.run(["bash", "-n", str(script)], check=True)


def test_every_pip_extra_is_declared():
    declared = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    pips = [c for c in COMMANDS if c.argv[:2] == ["pip", "install"]]
    assert pips
    for c in pips:
        for word in c.argv[2:]:
            m = re.fullmatch(r"(?:\.|navir)\[([a-z0-9_,-]+)\]", word)
            if m:
                assert set(m.group(1).split(",")) <= declared, f"README.md:{c.line}: {word}"


def test_every_other_command_is_one_this_module_knows():
    known = {"navir", "python", "bash", "pip"}
    for c in COMMANDS:
        assert c.argv[0] in known, f"README.md:{c.line}: {c.text}: add how to check it here"
        if c.argv[0] == "python":
            assert c.argv[1] == "-c" or c.argv[1].startswith("bench/") or c.argv[1:3] == ["-m", "pytest"], c.text


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=[b.id for b in BLOCKS])
def test_each_block_runs_in_readme_order(session, index):
    session.through(index)
    if index in session.failures:
        earlier = {i: f for i, f in session.failures.items() if i < index}
        pytest.fail(f"README.md:{BLOCKS[index].line}: {session.failures[index]}"
                    + (f"\n(earlier blocks failed too: {earlier})" if earlier else ""))


def test_the_committed_avsr_report_is_what_the_readme_command_makes():
    """The README's ``navir avsr report ... --out docs/avsr`` has the committed report's n and slots."""
    from agents.cli import build_parser

    lines = [c for c in NAVIR if c.argv[1:3] == ["avsr", "report"] and "docs/avsr" in c.argv]
    assert len(lines) == 1
    args = build_parser().parse_args(lines[0].argv[1:])
    committed = json.loads((ROOT / "docs" / "avsr" / "results.json").read_text())
    slots = dict(s.split("=", 1) for s in args.model)
    assert args.count == committed["count"]
    assert set(slots) == set(committed["models"])
    assert {k: v for k, v in slots.items() if k.endswith("/qat")} == \
        {k: v for k, v in committed["models"].items() if k.endswith("/qat")}
