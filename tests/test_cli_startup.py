"""The command line starts without torch: ``dipe --help``, every command's ``--help``, ``dipe models`` and the
bad arguments that need no model are answered before torch, Lightning and matplotlib load (6-8 s on a 2-core
CPU); and a closed pipe ends a command quietly.

Each case runs in a fresh interpreter, since the test process has torch loaded already."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "lightning", "matplotlib", "torchvision")


def _run_without_heavy_imports(code: str) -> dict:
    probe = (
        f"import contextlib, io, json, sys\n{code}\n"
        f"print(json.dumps({{'result': result, 'loaded': [m for m in {HEAVY!r} if m in sys.modules]}}))"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_parser_of_every_command_loads_no_torch():
    out = _run_without_heavy_imports(
        "from dipe.cli import build_parser\n"
        "parser = build_parser()\n"
        "result = sorted(parser._subparsers._group_actions[0].choices)"
    )
    assert out["loaded"] == []
    assert {"demo", "ablate", "fit", "check", "predict", "train", "evaluate"} <= set(out["result"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--seed", "-5"], "--seed"),
        (["demo", "--minutes", "-1"], "--minutes"),
        (["ablate", "--seeds", "x"], "--seeds"),
        (["ablate", "--variants", "nope"], "nope"),
        (["ablate", "--init-seeds", "x", "--init", "a{init_seed}.ckpt"], "--init-seeds"),
        (["fit", "no_such_clip.mp4"], "video not found: no_such_clip.mp4"),
        (["fit", "tests", "--poses", "no_such_poses.txt"], "pose file not found: no_such_poses.txt"),
        (["check", "no_such_folder"], "frame folder or video not found: no_such_folder"),
    ],
)
def test_bad_arguments_are_refused_before_torch_loads(argv, message):
    out = _run_without_heavy_imports(
        "from dipe.cli import main\n"
        "err = io.StringIO()\n"
        "with contextlib.redirect_stderr(err):\n"
        f"    rc = main({argv!r})\n"
        "result = [rc, err.getvalue()]"
    )
    rc, err = out["result"]
    assert rc == 2 and message in err and err.count("\n") == 1, err
    assert out["loaded"] == [], (argv, out["loaded"])


def test_the_published_models_are_listed_without_torch():
    out = _run_without_heavy_imports(
        "from dipe.cli import main\n"
        "text = io.StringIO()\n"
        "with contextlib.redirect_stdout(text):\n"
        "    rc = main(['models'])\n"
        "result = [rc, text.getvalue()]"
    )
    rc, text = out["result"]
    assert rc == 0 and "monodepth2/mono_640x192" in text and "licence:" in text
    assert out["loaded"] == []


def test_a_reader_that_closes_the_pipe_ends_the_command_without_a_traceback():
    """``dipe models | head -1``: the listing stops where the reader left, with the shell's status for it."""
    code = (
        "import os, sys\n"
        "read_end, write_end = os.pipe()\n"
        "os.close(read_end)\n"  # the reader has gone before the first line
        "os.dup2(write_end, 1)\n"
        "from dipe.cli import main\n"
        "sys.exit(main(['models']))\n"
    )
    proc = subprocess.run([sys.executable, "-u", "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 141 and proc.stderr == "", proc.stderr[-2000:]
