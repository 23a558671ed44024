"""``navir snapshot``: a picture of the cell (a seeded layout, the arm at a named pose) as a PNG.

Heavy imports (mujoco, OpenCV) happen inside the handler so that ``navir --help`` stays fast.
"""

from __future__ import annotations

import argparse

from navir_avsr.lang.grammar import POSES

from .args import SubCommands, UserError, check_camera, log_line, positive_int

__all__ = ["add_commands"]


def add_commands(sub: SubCommands) -> None:
    """Register ``snapshot`` on the top-level ``navir`` parser."""
    s = sub.add_parser("snapshot", help="render a picture of the cell to a PNG (shadows on; the README's picture)",
                       description="Render a seeded layout of the cell with the arm at a named pose, offscreen, "
                                   "with shadows (slow on a CPU, fine for one frame).")
    s.add_argument("--out", default=None, metavar="FILE.png", help="the .png to write")
    # The output was a positional before every other command's --out; kept so that scripts calling
    # 'navir snapshot FILE.png' go on working, with a note on stderr (not in --help).
    s.add_argument("legacy_out", nargs="?", default=None, help=argparse.SUPPRESS)
    s.add_argument("--camera", default="front", help="front, overhead or wrist (default front)")
    s.add_argument("--seed", type=int, default=0, help="layout seed (default 0)")
    s.add_argument("--pose", default="ready", choices=POSES, help="arm pose (default ready)")
    s.add_argument("--width", type=positive_int, default=960)
    s.add_argument("--height", type=positive_int, default=720)
    s.set_defaults(func=_cmd_snapshot)


def _out(args: argparse.Namespace) -> str:
    """The file to write: ``--out``, or the deprecated positional (with a note on stderr).

    Raises:
        UserError: neither, or both.
    """
    if args.out is not None and args.legacy_out is not None:
        raise UserError(f"give the output once: --out {args.out} (the positional {args.legacy_out} is the old "
                        f"spelling)")
    if args.legacy_out is not None:
        log_line(f"navir snapshot: the positional output is deprecated; use --out {args.legacy_out}")
        return args.legacy_out
    if args.out is None:
        raise UserError("give the picture to write: --out FILE.png")
    return args.out


def _cmd_snapshot(args: argparse.Namespace) -> int:
    import cv2

    from navir_env.snapshot import snapshot

    args.out = _out(args)
    check_camera(args.camera)
    image, backend = snapshot(args.camera, args.seed, args.pose, args.width, args.height)
    if not cv2.imwrite(args.out, cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise UserError(f"cannot write {args.out} (a missing folder, or not an image name such as .png)")
    print(f"wrote {args.out} ({args.width}x{args.height}, camera {args.camera}, GL backend {backend})")
    return 0
