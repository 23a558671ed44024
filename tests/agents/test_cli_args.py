"""agents.cli.args: the parser every ``navir`` command uses, its negative numbers, and the shared types and checks."""

from __future__ import annotations

import argparse
import itertools

import pytest

from agents.cli import args as cli_args
from agents.cli import build_parser
from agents.cli.args import NavirParser, UserError, bind_number_values, is_negative_number
from agents.errors import AgentsError


def navir(*argv: str) -> int:
    """``navir ARGV`` as the console command runs it: its exit code (2 for bad input)."""
    from agents.cli import main

    try:
        return main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


# Every option that takes an SNR or a list of SNRs: (command and its required arguments, option, dest, value).
SNR_OPTIONS = [
    (["eval"], "--snr-db", "snr_db", "-20,-10"),
    (["eval", "--sweep"], "--snr-db", "snr_db", "-20,-15,-10"),
    (["render", "--out", "x.mp4"], "--snr-db", "snr_db", "-5"),
    (["train-policy", "--algo", "sac", "--verbs", "goto"], "--snr-db", "snr_db", "-15,0"),
    (["train-policy", "--algo", "sac", "--verbs", "goto"], "--eval-snr-db", "eval_snr_db", "-5"),
    (["avsr", "train", "--out", "run"], "--train-snrs", "train_snrs", "-15,-10,-5,0"),
    (["avsr", "eval"], "--snr-db", "snr_db", "-5"),
    (["avsr", "report", "--out", "rep"], "--snrs", "snrs", "-20,-10"),
    (["avsr", "finetune", "--corpus", "c", "--out", "run"], "--snr-db", "snr_db", "-2.5"),
    (["avsr", "ship", "ck.pt", "x"], "--snrs", "snrs", "-10,clean"),
    (["corpus", "export", "--count", "1", "--out", "out"], "--snr-db", "snr_db", "-5"),
    (["demos", "--out", "d"], "--snr-db", "snr_db", "-5"),
]


@pytest.mark.parametrize("command, option, dest, value", SNR_OPTIONS, ids=lambda v: v if isinstance(v, str) else None)
def test_every_snr_option_takes_negative_values_in_every_spelling(command, option, dest, value):
    parser = build_parser()
    spellings = [[option, value], [f"{option}={value}"], [option[:-1], value]]  # the last: an abbreviation
    got = [getattr(parser.parse_args([*command, *s]), dest) for s in spellings]
    expected = float(value) if isinstance(got[0], float) else value  # a type=snr option, or the text its handler reads
    assert got == [expected] * 3


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """Every parser under ``parser`` with its command path (argparse keeps sub-parsers in a private action)."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_snr_option_of_navir_is_a_number_option():
    """A new SNR option that forgets numbers=True fails here."""
    listed = {(tuple(c[: 2 if c[0] in ("avsr", "corpus") else 1]), o) for c, o, _, _ in SNR_OPTIONS}
    found = set()
    for path, p in _parsers(build_parser()):
        assert isinstance(p, NavirParser), path
        for action in p._actions:
            for opt in action.option_strings:
                if "snr" in opt:
                    assert opt in p.number_options, (path, opt)
                    found.add((path, opt))
    assert found == listed


def test_bind_number_values_joins_only_negative_numbers_after_number_options():
    opts = {"--snrs", "--snr-db"}
    assert bind_number_values(["--snrs", "-20,-10", "--seed", "-1"], opts) == ["--snrs=-20,-10", "--seed", "-1"]
    assert bind_number_values(["--snr", "-.5"], opts) == ["--snr=-.5"]  # unique or not, argparse judges the prefix
    assert bind_number_values(["--snr", "-5"], opts, abbrev=False) == ["--snr", "-5"]
    assert bind_number_values(["--snrs", "--json"], opts) == ["--snrs", "--json"]
    assert bind_number_values(["--snrs", "clean"], opts) == ["--snrs", "clean"]
    assert bind_number_values(["--", "--snrs", "-5"], opts) == ["--", "--snrs", "-5"]
    assert bind_number_values(["--snrs"], opts) == ["--snrs"]
    assert [t for t in ("-5", "-20,-10", "-0.5,3", "-.5", "-1e3", "-10,clean", "-10,loud") if is_negative_number(t)] \
        == ["-5", "-20,-10", "-0.5,3", "-.5", "-1e3", "-10,clean", "-10,loud"]
    assert not any(is_negative_number(t) for t in ("--json", "-", "-clean", "5", "", "-inf"))


def test_number_options_need_one_value_and_other_options_are_unchanged():
    p = NavirParser(prog="t")
    with pytest.raises(ValueError, match="one value"):
        p.add_argument("--flag", action="store_true", numbers=True)
    with pytest.raises(ValueError, match="one value"):
        p.add_argument("pos", numbers=True)
    p.add_argument("--snrs", numbers=True)
    p.add_argument("--name")
    assert p.parse_args(["--snrs", "-1,-2"]).snrs == "-1,-2"
    with pytest.raises(SystemExit):  # not a number option: argparse's usual reading
        p.parse_args(["--name", "-1,-2"])


def test_user_error_is_an_agents_error():
    assert issubclass(UserError, AgentsError)


def test_shared_types_and_checks():
    assert cli_args.positive_int("3") == 3 and cli_args.count("0") == 0
    for bad, fn, needle in (("0", cli_args.positive_int, "at least 1"), ("-1", cli_args.count, "at least 0"),
                            ("x", cli_args.count, "whole number"), ("nan", cli_args.snr, "finite"),
                            ("loud", cli_args.snr, "number of dB")):
        with pytest.raises(argparse.ArgumentTypeError, match=needle):
            fn(bad)
    assert cli_args.snr_value("clean") is None and cli_args.snr_value(" -5 ") == -5.0
    assert cli_args.snr_values("-20, -10,,clean") == [-20.0, -10.0, None]
    assert cli_args.snr_list("-20,,-10", "--snrs") == (-20.0, -10.0)
    with pytest.raises(UserError, match="^--eval: expected a finite"):
        cli_args.snr_value("nan", "--eval")
    with pytest.raises(UserError, match="^--train-snrs: SNR must be"):
        cli_args.snr_list("-5,x", "--train-snrs")
    assert cli_args.names(None) is None and cli_args.names(" a, ,b ") == ["a", "b"]
    assert cli_args.check_verbs("goto,pick") == ["goto", "pick"] and cli_args.check_verbs(None) is None
    with pytest.raises(UserError, match="--verbs: unknown verbs \\['fly'\\]"):
        cli_args.check_verbs("goto,fly")
    cli_args.check_noise("machinery")
    cli_args.check_noise("machinery, white", mixture=True)
    with pytest.raises(UserError, match="^--noise: .*thunder"):
        cli_args.check_noise("thunder")
    with pytest.raises(UserError, match="^(?!--noise).*thunder"):
        cli_args.check_noise("machinery,thunder", mixture=True, flag=None)
    with pytest.raises(UserError, match="unknown camera 'ceiling'"):
        cli_args.check_camera("ceiling")


def test_python_m_avsr_is_navir_avsr(capsys):
    from agents.cli import avsr

    assert avsr.main(["recognize"]) == 2
    assert "navir: error: give a WAV file" in capsys.readouterr().err


# -- navir snapshot -------------------------------------------------------------------------
def test_snapshot_writes_a_png(tmp_path, capsys):
    import cv2

    out = tmp_path / "cell.png"
    assert navir("snapshot", str(out), "--width", "64", "--height", "48", "--seed", "2", "--pose", "home") == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"wrote {out} (64x48, camera front, GL backend ")
    img = cv2.imread(str(out))
    assert img.shape == (48, 64, 3) and img.std() > 0


@pytest.mark.parametrize("argv, needle", [
    (["--camera", "ceiling"], "unknown camera 'ceiling'"),
    (["--pose", "dance"], "invalid choice: 'dance'"),
    (["--width", "0"], "at least 1"),
])
def test_snapshot_bad_input_exits_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "x.png"
    assert navir("snapshot", str(out), *argv) == 2
    assert needle in capsys.readouterr().err and not out.exists()


def test_snapshot_reports_an_unwritable_path(tmp_path, capsys):
    assert navir("snapshot", str(tmp_path / "no" / "such" / "x.png"), "--width", "32", "--height", "32") == 2
    assert "cannot write" in capsys.readouterr().err


# -- one reading of SNR values, one set of speaker pools, one spelling of the output (issue 24) ----------
SINGLE_SNR_OPTIONS = [o for o in SNR_OPTIONS if o[1] in ("--snr-db", "--eval-snr-db") and "--sweep" not in o[0]]


@pytest.mark.parametrize("command, option, dest, value", SINGLE_SNR_OPTIONS,
                         ids=lambda v: v if isinstance(v, str) else None)
def test_every_snr_option_reads_clean_and_refuses_other_words_alike(command, option, dest, value, capsys):
    """``clean`` means no noise to every command, and a word that is no SNR gets one message everywhere,
    whether argparse reads the option (a type) or the handler (a list, a range)."""
    parser = build_parser()
    got = getattr(parser.parse_args([*command, option, "clean"]), dest)
    assert (cli_args.snr_value(got, option) if isinstance(got, str) else got) is None
    try:
        text = getattr(parser.parse_args([*command, option, "loud"]), dest)
    except SystemExit:
        said = capsys.readouterr().err
    else:
        with pytest.raises(UserError) as refused:
            cli_args.snr_value(text, option)
        said = str(refused.value)
    assert f"{option}: expected a number of dB or 'clean', got 'loud'" in said


def test_every_speakers_option_offers_the_envs_pools():
    from navir_env.operator import SPEAKER_SPLITS

    found = {}
    for path, p in _parsers(build_parser()):
        for action in p._actions:
            if "--speakers" in action.option_strings:
                found[path] = tuple(action.choices)
    assert set(found) == {("eval",), ("render",), ("demos",), ("train-policy",)}
    assert all(choices == SPEAKER_SPLITS for choices in found.values()), found
    for command in (["eval"], ["render", "--out", "x.mp4"], ["demos", "--out", "d"],
                    ["train-policy", "--algo", "sac", "--verbs", "goto"]):
        for pool in SPEAKER_SPLITS:
            assert build_parser().parse_args([*command, "--speakers", pool]).speakers == pool


def test_navir_help_names_every_train_policy_algorithm(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    lines = capsys.readouterr().out.splitlines()
    first = next(i for i, line in enumerate(lines) if line.split()[:1] == ["train-policy"])
    indent = len(lines[first]) - len(lines[first].lstrip())
    rest = itertools.takewhile(lambda line: len(line) - len(line.lstrip()) > indent, lines[first + 1:])
    entry = " ".join(" ".join([lines[first], *rest]).split())  # its help runs on, indented deeper
    assert all(word in entry for word in ("SAC", "PPO", "bc")), entry
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train-policy", "--help"])
    assert "(default 20000)" in " ".join(capsys.readouterr().out.split())


def test_snapshot_writes_to_out_and_keeps_the_old_positional(tmp_path, capsys):
    out = tmp_path / "cell.png"
    assert navir("snapshot", "--out", str(out), "--width", "64", "--height", "48") == 0
    assert capsys.readouterr().out.startswith(f"wrote {out} (64x48") and out.is_file()
    old = tmp_path / "old.png"
    assert navir("snapshot", str(old), "--width", "32", "--height", "32") == 0
    assert "deprecated; use --out" in capsys.readouterr().err and old.is_file()
    assert navir("snapshot", str(old), "--out", str(out)) == 2
    assert "give the output once" in capsys.readouterr().err
    assert navir("snapshot") == 2
    assert "--out FILE.png" in capsys.readouterr().err
