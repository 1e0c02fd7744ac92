"""The ``dipe`` command. Thin: each subcommand module registers a parser and calls one function."""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

# Each module defines ``register(subparsers)``; a module that is absent is skipped.

_COMMANDS = [
    "synth", "train", "check", "evaluate", "predict", "export", "import_", "models", "demo", "ablate", "fit", "kitti",
]


# Failures of the machine, not of dipe, that a user fixes (space, permissions): one line, exit 2.
_WRITE_ERRNOS = {errno.ENOSPC, errno.EACCES, errno.EPERM, errno.EROFS, getattr(errno, "EDQUOT", errno.ENOSPC)}


class UserError(Exception):
    """An error the user caused (bad file, bad option): printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    from dipe import __version__

    parser = argparse.ArgumentParser(
        prog="dipe",
        description="DiPE: self-supervised monocular depth and ego-motion (IROS 2020).",
        epilog="Config overrides, one syntax for every command that has a config: --section.key value "
        "(or --section.key=value; values read as YAML), e.g. dipe train --config synth_demo --data.root X "
        "--trainer.max_steps 10. See each command's --help for the keys it takes.",
    )
    parser.add_argument("--version", action="version", version=f"dipe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        try:
            module = importlib.import_module(f"dipe.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"dipe.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from dipe.cli.overrides import split_dotted

    parser = build_parser()
    # Dotted overrides leave the command line before argparse sees it, so that an override's value can
    # never be taken for a positional argument (``dipe predict --data.height 320 a.png``).
    dotted, rest = split_dotted(sys.argv[1:] if argv is None else list(argv))
    args = parser.parse_args(rest)
    if dotted and not getattr(args, "accepts_overrides", False):
        parser.error(
            f"dipe {args.command} takes no config overrides (--section.key value): {' '.join(dotted)}"
        )
    args.dotted = dotted
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        result = args.func(args)
    except (UserError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError) as exc:
        print(f"dipe {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # ``dipe models | head``: the reader has gone, which is no error of the command
        # Python flushes stdout again at exit; point it at /dev/null so that flush does not raise as well.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports a command that a closed pipe stopped
    except OSError as exc:
        if exc.errno not in _WRITE_ERRNOS:
            raise
        where = f": {exc.filename}" if exc.filename else ""  # dipe.atomic's message names the file itself
        print(f"dipe {args.command}: error: {exc.strerror}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dipe {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
