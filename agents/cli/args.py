"""What every ``navir`` sub-command shares: the parser class, argument types, option helpers, checks, the error.

Every module of :mod:`agents.cli` takes these from here, never from another
command's module. Two kinds of validation, on purpose:

* argument *types* (``type=positive_int``, ``type=snr``, ...) raise
  :class:`argparse.ArgumentTypeError`, which argparse reports as a usage error
  (exit 2) before any handler runs;
* *checks* (:func:`snr_value`, :func:`check_noise`, ...) run in the handlers,
  in the order the handler chooses, and raise :class:`UserError`, which the
  ``navir`` command prints as ``navir: error: ...`` without a traceback (exit 2).

Heavy imports happen inside the helpers that need them, so building the
parser (``navir --help``) stays fast.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Collection, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

from agents.errors import AgentsError
from navir_avsr.speech.speakers import VOICE_SETS

__all__ = [
    "UserError", "NavirParser", "SubCommands", "bind_number_values", "is_negative_number", "CLEAN",
    "int_at_least", "positive_int", "count", "fraction", "parse_snr", "snr", "snr_value", "snr_values", "snr_list",
    "names",
    "noise_help", "rt60_arg", "add_condition_args", "add_speakers_arg", "add_corpus_args", "corpus_of",
    "add_backend_args", "backend_of",
    "log_line",
    "check_noise", "check_verbs", "check_camera",
]

#: The words an SNR option reads as "no noise" (:func:`parse_snr`).
CLEAN: tuple[str, ...] = ("clean", "none", "inf")

_NEGATIVE = re.compile(r"-\.?\d")


class UserError(AgentsError):
    """A problem with what the user asked for, reported without a traceback."""


# -- the parser ---------------------------------------------------------------------------
class NavirParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose number options take negative values as written.

    argparse reads a token that starts with ``-`` as an option unless it looks
    like one plain negative number, so ``--snrs -20,-10`` would fail with
    "expected one argument". An option added with
    ``add_argument(..., numbers=True)`` takes the next token as its value
    whenever that token starts as a negative number does
    (:func:`is_negative_number`): ``--snrs -20,-10``, ``--snrs=-20,-10`` and
    ``--snr-db -5`` all work, for the option and for any abbreviation argparse
    accepts for it. No navir option starts with ``-<digit>``, so this never
    hides an option; the value is checked as any other (its ``type`` or the
    handler's check).

    Sub-parsers made by :meth:`add_subparsers` are NavirParsers too (argparse
    builds them with the parent's class), each binding its own number options.
    Only the public argparse API is used: the tokens are rewritten to the
    ``--option=VALUE`` form before :meth:`argparse.ArgumentParser.parse_known_args` reads them.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: The option strings added with ``numbers=True``.
        self.number_options: set[str] = set()

    def add_argument(self, *args: Any, numbers: bool = False, **kwargs: Any) -> argparse.Action:
        """:meth:`argparse.ArgumentParser.add_argument`; ``numbers=True`` makes a one-value option a number option.

        Raises:
            ValueError: ``numbers=True`` on a positional, a flag or an option of several values.
        """
        if numbers and (not args or not all(a.startswith("-") for a in args) or kwargs.get("nargs") is not None
                        or kwargs.get("action", "store") not in ("store", "append")):
            raise ValueError(f"numbers=True needs an option of exactly one value, got {args} {kwargs}")
        action = super().add_argument(*args, **kwargs)
        if numbers:
            self.number_options.update(action.option_strings)
        return action

    def parse_known_args(self, args: Sequence[str] | None = None,
                         namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        argv = sys.argv[1:] if args is None else list(args)
        bound = bind_number_values(argv, self.number_options, abbrev=self.allow_abbrev)
        return super().parse_known_args(bound, namespace)


class SubCommands(Protocol):
    """What each module's ``add_commands`` registers on: what :meth:`NavirParser.add_subparsers` returns."""

    def add_parser(self, name: str, **kwargs: Any) -> NavirParser: ...


def is_negative_number(text: str) -> bool:
    """Whether ``text`` starts as a negative number does: ``-`` then a digit, or ``-.`` then a digit.

    ``-5``, ``-20,-10``, ``-0.5,3``, ``-1e3`` and ``-10,clean`` do (and so does
    ``-10,loud``: the option's own check refuses it, with its message); ``--json``,
    ``-`` and ``-clean`` do not. No navir option starts this way.
    """
    return _NEGATIVE.match(text) is not None


def bind_number_values(argv: Sequence[str], options: Collection[str], *, abbrev: bool = True) -> list[str]:
    """``argv`` with each negative-number token (:func:`is_negative_number`) after one of ``options`` joined to it.

    ``["--snrs", "-20,-10"]`` becomes ``["--snrs=-20,-10"]``; so does an
    abbreviation of an option (``--snr`` for ``--snr-db``) when ``abbrev``.
    Every other token, and everything after ``--``, is kept as it is.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--":  # argparse reads everything after it as positionals
            out.extend(argv[i:])
            break
        if i + 1 < len(argv) and _names_option(token, options, abbrev) and is_negative_number(argv[i + 1]):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
        else:
            out.append(token)
            i += 1
    return out


def _names_option(token: str, options: Collection[str], abbrev: bool) -> bool:
    if token in options:
        return True
    return abbrev and token.startswith("--") and len(token) > 2 and "=" not in token \
        and any(o.startswith(token) for o in options)


# -- argument types (argparse reports their errors) -------------------------------------
def int_at_least(text: str, minimum: int) -> int:
    """``text`` as a whole number of at least ``minimum``.

    Raises:
        argparse.ArgumentTypeError: not a whole number, or below ``minimum``.
    """
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from exc
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected at least {minimum}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (:func:`int_at_least`)."""
    return int_at_least(text, 1)


def count(text: str) -> int:
    """argparse type: a whole number >= 0 (:func:`int_at_least`)."""
    return int_at_least(text, 0)


def fraction(text: str) -> float:
    """argparse type: a number from 0 to 1 (a rate; ``0.05``, not ``5 %``).

    Raises:
        argparse.ArgumentTypeError: not a number, or outside [0, 1] (NaN included).
    """
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number from 0 to 1, got {text!r}") from exc
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number from 0 to 1, got {text}")
    return value


def parse_snr(text: str) -> float | None:
    """The one reading of an SNR value, for every option that takes one: a finite number of dB, or None
    (no noise) for a :data:`CLEAN` word. ``inf`` is a CLEAN word: an infinite SNR is clean speech.

    Raises:
        ValueError: anything else; the message says what was expected and what was given.
    """
    t = text.strip().lower()
    if t in CLEAN:
        return None
    try:
        value = float(t)
    except ValueError:
        raise ValueError(f"expected a number of dB or 'clean', got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"expected a finite number of dB or 'clean', got {text!r}")
    return value


def snr(text: str) -> float | None:
    """argparse type: an SNR in dB or a :data:`CLEAN` word (None), read by :func:`parse_snr`.

    Raises:
        argparse.ArgumentTypeError: what :func:`parse_snr` refuses.
    """
    try:
        return parse_snr(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def rt60_arg(text: str) -> float:
    """argparse type of ``--reverb``: an RT60 in seconds (:func:`navir_avsr.speech.room.check_rt60`)."""
    from navir_avsr.speech.room import RoomError, check_rt60

    try:
        return check_rt60(text)
    except RoomError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def log_line(line: str) -> None:
    """Print one line of a command's progress to stderr, at once (its stdout holds the result)."""
    print(line, file=sys.stderr, flush=True)


# -- values checked in the handlers (UserError) -----------------------------------------
def names(text: str | None) -> list[str] | None:
    """The stripped, non-empty items of a comma list; None for None (the option was not given)."""
    if text is None:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def snr_value(text: str, flag: str = "--snr-db") -> float | None:
    """One SNR as :func:`parse_snr` reads it, for an option the handler checks (a comma list, a range).

    Raises:
        UserError: what :func:`parse_snr` refuses, the message led by ``flag``.
    """
    try:
        return parse_snr(text)
    except ValueError as exc:
        raise UserError(f"{flag}: {exc}") from None


def snr_values(text: str, flag: str = "--snr-db") -> list[float | None]:
    """A comma list of :func:`snr_value` items (``-20,-10,clean``), in order; empty items are skipped."""
    return [snr_value(t, flag) for t in names(text) or []]


def snr_list(text: str, flag: str) -> tuple[float, ...]:
    """A comma list of numbers of dB (:func:`parse_snr`, no clean item), in order; empty items are skipped.

    Raises:
        UserError: an item is not a finite number (a :data:`CLEAN` word included), the message led by ``flag``.
    """
    values = []
    for item in names(text) or []:
        try:
            value = parse_snr(item)
        except ValueError:
            value = None
        if value is None:
            raise UserError(f"{flag}: SNR must be a number of dB, got {item!r} (a finite one: this list has no clean "
                            f"item)")
        values.append(value)
    return tuple(values)


def check_out_file(path: Path | None, flag: str, suffix: str | None = None) -> None:
    """Refuse an output file ``path`` that cannot be written: a folder, the wrong ``suffix``, or a parent
    folder that cannot be created because a file stands in its way (None: nothing to check).

    Raises:
        UserError: naming ``flag``.
    """
    if path is None:
        return
    if path.is_dir():
        raise UserError(f"{flag}: {path} is a folder; give a file name")
    if suffix is not None and path.suffix.lower() != suffix:
        raise UserError(f"{flag}: {path} should end in {suffix}")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{flag}: {path.parent} cannot be created ({parent} is a file)")


def check_noise(spec: str, *, mixture: bool = False, flag: str | None = "--noise") -> None:
    """Refuse a noise spec :func:`navir_avsr.speech.noise.noise_source` refuses (names and paths alike).

    With ``mixture`` the spec may join several by commas (each checked). The
    message is led by ``flag`` unless it is None.

    Raises:
        UserError: an unknown name, a missing or unreadable path.
    """
    from navir_avsr.speech.noise import noise_source

    try:
        for part in ([p.strip() for p in spec.split(",")] if mixture else [spec]):
            noise_source(part)
    except ValueError as exc:
        raise UserError(f"{flag}: {exc}" if flag else str(exc)) from None


def check_verbs(text: str | None) -> list[str] | None:
    """The verbs of a ``--verbs`` comma list (None: not given, all verbs).

    Raises:
        UserError: an empty list or a verb not in :data:`navir_avsr.lang.grammar.VERBS`.
    """
    from navir_avsr.lang.grammar import VERBS

    verbs = names(text)
    if verbs is None:
        return None
    unknown = [v for v in verbs if v not in VERBS]
    if unknown or not verbs:
        raise UserError(f"--verbs: unknown verbs {unknown or text!r}; expected a comma list of {', '.join(VERBS)}")
    return verbs


def check_camera(name: str) -> None:
    """Refuse a ``--camera`` that is not one of :data:`navir_env.scene.CAMERAS`.

    Raises:
        UserError: an unknown camera.
    """
    from navir_env.api import CAMERAS

    if name not in CAMERAS:
        raise UserError(f"--camera: unknown camera {name!r}; expected one of {', '.join(CAMERAS)}")


# -- option groups -------------------------------------------------------------------------
def noise_help() -> str:
    """The ``--noise`` help of every command: the names :func:`.speech.noise.noise_source` takes, or a path."""
    from navir_avsr.speech.noise import NOISE_NAMES

    return (f"{', '.join(NOISE_NAMES)} ('machinery' mixes the machinery classes, 'babble' is synthetic "
            f"talkers), or a path to a WAV file, a folder of WAVs or an UrbanSound8K folder (default machinery)")


def add_condition_args(p: argparse.ArgumentParser, *, video_degrade: bool = False) -> None:
    """Add ``--reverb RT60`` (and with ``video_degrade``, ``--video-degrade KIND``) to a parser.

    Both are checked by argparse (a bad value exits 2 before any work) and default
    to None: dry speech, clean lips.
    """
    from navir_avsr.speech.camera import DEGRADATIONS
    from navir_avsr.speech.room import RT60_RANGE

    p.add_argument("--reverb", type=rt60_arg, default=None, metavar="RT60",
                   help=f"reverberate the clean speech in a room drawn per clip with this RT60 in seconds "
                        f"({RT60_RANGE[0]:g}-{RT60_RANGE[1]:g}), before the noise is mixed (default: dry)")
    if video_degrade:
        p.add_argument("--video-degrade", choices=DEGRADATIONS, default=None, metavar="KIND",
                       help=f"camera fault on the lip frames of each clip: {', '.join(DEGRADATIONS)} "
                            f"(default: none)")


def add_speakers_arg(p: argparse.ArgumentParser, *, default: str, what: str = "speaker pool") -> None:
    """Add ``--speakers``: the env's speaker pools (:data:`navir_env.operator.SPEAKER_SPLITS`), the same choices
    for every command; ``what`` leads the help, ``default`` ends it."""
    from navir_env.operator import SPEAKER_SPLITS

    p.add_argument("--speakers", default=default, choices=SPEAKER_SPLITS,
                   help=f"{what}: seen (the recognizer's training speakers) or unseen (held-out accents and voices) "
                        f"(default {default})")


def add_corpus_args(p: argparse.ArgumentParser, *, other_corpora: bool = False) -> None:
    """Add the synthetic corpus's options (group "corpus") that :func:`corpus_of` reads.

    With ``other_corpora``, also ``--corpus SPEC``: a folder written by
    ``navir corpus import`` or ``grid:ROOT``, used instead of the synthetic corpus.
    """
    g = p.add_argument_group("corpus")
    g.add_argument("--corpus-seed", type=int, default=0,
                   help="corpus seed: speakers, held-out sentences, clip randomness (default 0)")
    g.add_argument("--train-speakers", type=positive_int, default=20, help="training-speaker pool size (default 20)")
    g.add_argument("--unseen-speakers", type=positive_int, default=8, help="unseen-speaker pool size (default 8)")
    g.add_argument("--voices", choices=VOICE_SETS, default="espeak",
                   help="training voices: espeak (espeak-ng only) or wide (espeak-ng and flite, wider pitch and "
                        "tempo; needs flite); default espeak")
    g.add_argument("--train-sentences", type=count, default=0,
                   help="sentences per training speaker, spread evenly over the grammar (default 0: all)")
    g.add_argument("--cache", type=Path, default=None, help="cache root (default $NAVIR_CACHE or ~/.cache/navir)")
    if other_corpora:
        g.add_argument("--corpus", default=None, metavar="SPEC",
                       help="another corpus instead of the synthetic one: a folder written by 'navir corpus import', "
                            "or grid:ROOT for the GRID corpus (GRID grammar, LipNet splits); the options above "
                            "then do not apply")


def corpus_of(args: argparse.Namespace, *, needs_video: bool = False):
    """The corpus the options of :func:`add_corpus_args` name.

    ``--corpus`` (if the parser has it and it is given) opens that corpus, its
    video-less clips dropped if ``needs_video``; otherwise the synthetic corpus
    of the spec options.

    Raises:
        UserError: ``--corpus`` names no readable corpus.
    """
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    if getattr(args, "corpus", None):
        from navir_avsr.data.corpora import CorpusError
        from navir_avsr.data.named import open_corpus

        try:
            return open_corpus(args.corpus, cache_dir=args.cache, needs_video=needs_video)
        except CorpusError as exc:
            raise UserError(str(exc)) from exc
    spec = CorpusSpec(seed=args.corpus_seed, train_speakers=args.train_speakers, unseen_speakers=args.unseen_speakers,
                      voices=args.voices, train_sentences=args.train_sentences)
    return Corpus(spec, cache_dir=args.cache)


def add_backend_args(p: argparse.ArgumentParser) -> None:
    """Add ``--backend local|ray`` and ``--address HOST:PORT`` (group "backend"), read by :func:`backend_of`."""
    from navir_avsr.runtime.backends import BACKENDS

    g = p.add_argument_group("backend")
    g.add_argument("--backend", choices=BACKENDS, default="local",
                   help="where the work runs: local (worker processes of this machine) or ray (the actors of a Ray "
                        "cluster, one per --workers; needs pip install 'navir[ray]') (default local)")
    g.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="with --backend ray: the running cluster to join ('auto': the one 'ray start' made on this "
                        "machine); default: a private cluster on this machine, stopped at the end")


@contextmanager
def backend_of(args: argparse.Namespace, *, local_workers: int | None, preload: Sequence[str] = ()) -> Iterator[Any]:
    """The backend that :func:`add_backend_args`' options and ``--workers`` name, closed on leaving the block.

    ``local_workers`` is the local backend's worker count when ``--workers`` is not given (None: every
    core); the Ray backend then takes every CPU of its cluster. ``preload``: modules Ray actors import as
    they start (:class:`~navir_avsr.runtime.backends.RayBackend`).

    Raises:
        UserError: ``--address`` without ``--backend ray``, Ray not installed, or a cluster that cannot be joined.
    """
    import os

    from navir_avsr.runtime.backends import BackendError, make_backend

    workers = args.workers
    if args.backend == "local" and workers is None:
        workers = local_workers or os.cpu_count() or 1
    try:
        backend = make_backend(args.backend, workers=workers, address=args.address, preload=preload)
        if args.backend == "ray":
            backend.start(wait=False)  # the cluster and its actors start while the command checks its inputs
    except (BackendError, ValueError) as exc:
        raise UserError(f"--backend {args.backend}: {exc}") from None
    try:
        yield backend
    except BackendError as exc:  # the cluster could not be started or joined after all
        raise UserError(f"--backend {args.backend}: {exc}") from None
    finally:
        backend.close()
