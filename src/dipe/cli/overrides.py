"""The one override syntax of every command: ``--section.key value`` (or ``--section.key=value``).

:func:`dipe.cli.main` takes every ``--a.b`` flag out of the command line before argparse parses it,
passes them to the commands that take a config (marked with :func:`accept_overrides`) and rejects them
elsewhere with one message. ``--set KEY=VALUE`` is the
older spelling of ``dipe demo``/``dipe ablate``, kept as a deprecated alias for one release.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["INFERENCE_OVERRIDES_HELP", "accept_overrides", "overrides_of", "split_dotted"]

# What the commands that load a trained model (predict, evaluate, export) accept: the keys of
# dipe.inference.INFERENCE_OVERRIDES, spelt out here so that building the parser imports no torch.
INFERENCE_OVERRIDES_HELP = (
    "--data.height H --data.width W --objective.min_depth D --objective.max_depth D --model.pose_length depth"
)


def accept_overrides(parser: argparse.ArgumentParser, deprecated_set: bool = False) -> None:
    """Mark a subcommand as taking dotted config overrides (and, if asked, the old ``--set`` alias)."""
    parser.set_defaults(accepts_overrides=True, dotted=[])
    if deprecated_set:
        parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=argparse.SUPPRESS)


def split_dotted(argv: list[str]) -> tuple[list[str], list[str]]:
    """A command line -> (dotted override arguments with their values, everything else).

    A dotted flag is ``--a.b`` (or ``--a.b=v``); without ``=`` the next argument is its value. Nothing
    after a bare ``--`` is an override.
    """
    dotted: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            rest += argv[i:]
            break
        if arg.startswith("--") and "." in arg.split("=", 1)[0]:
            dotted.append(arg)
            if "=" not in arg and i + 1 < len(argv):
                dotted.append(argv[i + 1])
                i += 1
        else:
            rest.append(arg)
        i += 1
    return dotted, rest


def overrides_of(args: argparse.Namespace) -> dict[str, Any]:
    """The config overrides a parsed command line names: ``--set`` items first, then dotted flags."""
    from dipe.config import parse_overrides

    items: list[str] = []
    for item in getattr(args, "set", None) or []:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        items.append("--" + item)
    if items:
        print(
            f"dipe {args.command}: --set KEY=VALUE is deprecated; write --KEY VALUE (e.g. --data.batch_size 4)",
            file=sys.stderr,
        )
    return parse_overrides(items + list(getattr(args, "dotted", None) or []))
