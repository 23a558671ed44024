"""The ``navir`` command.

One module per sub-command group, each with an ``add_commands(sub)`` that
registers its commands: :mod:`.corpus` (``navir corpus ...``), :mod:`.avsr`
(``navir avsr ...``), :mod:`.run` (``navir eval``, with ``--sweep``, and
``navir render``), :mod:`.policy` (``navir train-policy``), :mod:`.demos`
(``navir demos``), :mod:`.snapshot` (``navir snapshot``), :mod:`.listen`
(``navir listen``, the live front end) and :mod:`.arm_run` (``navir run``, a
decoded command carried out in the cell or on an xArm). What they share
(the parser class, argument types, checks, :class:`~.args.UserError`) lives in
:mod:`.args`; the listening options of ``listen`` and ``run`` in :mod:`.listening`.
This module only assembles them, so the top of the stack is the one place
that knows every layer.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from navir_avsr import __version__
from navir_avsr.errors import WriteError

from . import arm_run, avsr, corpus, demos, listen, policy, run, snapshot
from .args import NavirParser, UserError

__all__ = ["build_parser", "main"]


def build_parser() -> NavirParser:
    """The ``navir`` parser, every sub-command registered."""
    parser = NavirParser(
        prog="navir",
        description="Spoken-command robot manipulation benchmark: corpora, recognizers, environments.",
    )
    parser.add_argument("--version", action="version", version=f"navir {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in (corpus, avsr, run, policy, demos, snapshot, listen, arm_run):
        group.add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``navir ARGV`` (default ``sys.argv[1:]``); its exit code: 0, 2 for bad input (argparse exits itself)
    or an output that cannot be written (a full disk, a read-only folder: one line naming the file, and what is
    kept), 1 for a run past its ``--max-crash-rate``. After SIGTERM the process exits with 143 at once (``os._exit``,
    once the command has unwound), so this does not return.

    SIGTERM unwinds the command (:func:`navir_avsr.runtime.workers.exit_on_sigterm`): worker pools are
    stopped, output files keep every complete record, and one line says so on stderr.
    """
    from navir_avsr.runtime.workers import Terminated, exit_on_sigterm

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with exit_on_sigterm():
            return int(args.func(args) or 0)
    except (UserError, WriteError) as exc:
        print(f"navir: error: {exc}", file=sys.stderr)
        return 2
    except Terminated as exc:
        print("navir: terminated by SIGTERM; what was written so far is complete (--resume, or a corpus build run "
              "again, continues from it)", file=sys.stderr)
        # Every finally block has run: files are closed, pools and clusters stopped. The interpreter's own
        # exit would join a process pool's manager thread, which a worker killed in the middle of sending
        # its result leaves blocked on the pipe for good, so leave at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(exc.code))


if __name__ == "__main__":
    sys.exit(main())
