"""bench/against_rev.py: the old commit's package is the one its cases import, the rounds alternate their order,
and today's set-ups follow what ``auto`` picks for the CPU's ISA."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"


@pytest.fixture(scope="module")
def against_rev():
    sys.path.insert(0, str(BENCH))  # it imports train_step beside it
    try:
        spec = importlib.util.spec_from_file_location("bench_against_rev", BENCH / "against_rev.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCH))
    return module


def test_rounds_alternate_the_order(against_rev):
    labels = ["old", "paper", "demo"]
    assert [against_rev.order(labels, r) for r in range(3)] == [labels, labels[::-1], labels]


def test_table_gives_speed_ups_over_the_baseline_by_medians(against_rev):
    text = against_rev.table({"old": [0.9, 0.8, 1.0], "new": [0.5, 0.4, 0.6]}, "old")
    assert "| old | 0.900, 0.800, 1.000 | 0.900 | 1.00x | 1.00, 1.00, 1.00 (1.00x) |" in text
    # by the medians 0.9 / 0.5; round by round 1.80, 2.00, 1.67, whose median is 1.80
    assert "| new | 0.500, 0.400, 0.600 | 0.500 | 1.80x | 1.80, 2.00, 1.67 (1.80x) |" in text


def test_todays_set_ups_follow_auto_for_the_isa(against_rev):
    avx2 = against_rev.now_setups("160x64", "AVX2")
    layout = ["--channels-last", "--coarse-conv", "im2col"]
    assert list(avx2.values()) == [[*layout, "--pose-downsample", "1"], [*layout, "--pose-downsample", "2"]]
    # KITTI size on AVX2: NCHW and oneDNN's stage 4; on AMX channels_last and oneDNN at every size
    assert against_rev.now_setups("640x192", "AVX2")["now, the paper's networks"][:2] == ["--coarse-conv", "native"]
    amx = against_rev.now_setups("160x64", "AMX")["now, the paper's networks"]
    assert amx[:3] == ["--channels-last", "--coarse-conv", "native"]


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs this git checkout")
def test_the_exported_tree_is_what_its_cases_import(against_rev, tmp_path):
    commit = against_rev.export("HEAD", tmp_path)
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT, check=True)
    assert commit == head.stdout.strip()
    tree = tmp_path / "tree"
    assert (tree / "src" / "dipe" / "__init__.py").is_file() and (tree / "bench" / "train_step.py").is_file()
    # a case that only imports dipe and prints where from, through the same path check
    probe = [sys.executable, "-c", "import json, dipe; print(json.dumps({'s_per_step': 1.0, 'at': dipe.__file__}))"]
    row = against_rev.run_case(tree, against_rev.tree_env(tree), probe)
    assert Path(row["at"]).resolve().is_relative_to(tree.resolve())


def test_a_revision_that_is_not_a_commit_is_one_line(against_rev, tmp_path):
    with pytest.raises(SystemExit, match="--rev 'no-such-rev'"):
        against_rev.export("no-such-rev", tmp_path)
