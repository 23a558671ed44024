"""The ``navir`` command.

Each layer contributes its own sub-commands (``agents.cli.corpus`` for corpora,
``agents.cli.avsr`` for recognizers, ``agents.cli.run`` for closed-loop
evaluation and episode videos, ``agents.cli.policy`` for SB3 policies); this module only assembles them, so the top of the stack is
the one place that knows every layer.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from . import run as agent_commands
from . import policy as train_policy_cli
from navir_avsr import __version__
from . import avsr as avsr_cli
from . import corpus as corpus_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="navir",
        description="Spoken-command robot manipulation benchmark: corpora, recognizers, environments.",
    )
    parser.add_argument("--version", action="version", version=f"navir {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    corpus_cli.add_commands(sub)
    avsr_cli.add_commands(sub)
    agent_commands.add_commands(sub)
    train_policy_cli.add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except corpus_cli.UserError as exc:
        print(f"navir: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
