"""Split files: the project's own parser on the published lists, bad lines, the offline download."""

from __future__ import annotations

import hashlib

import pytest
from conftest import shared_data

from dipe.cli import main
from dipe.data import read_split
from dipe.data.splits import SPLIT_FILES, SplitEntry, SplitsUnavailableError, fetch_splits, resolve_split


def test_published_split_counts_and_checksums():
    root = shared_data("kitti_splits")
    eigen = read_split(root / "kitti_eigen" / "test_files.txt")
    assert len(eigen) == 697
    assert eigen[0] == SplitEntry("2011_09_26/2011_09_26_drive_0002_sync", 69, "l")
    assert len(read_split(root / "kitti_eigen_zhou" / "train_files.txt")) == 39_810
    odom = read_split(root / "kitti_odom" / "test_files_pairs_09.txt")
    assert odom[0] == SplitEntry("9", 0, "l")
    assert len(read_split(root / "kitti_benchmark" / "test_files.txt")) == 500
    for rel, (digest, lines) in SPLIT_FILES.items():
        data = (root / rel).read_bytes()
        assert hashlib.sha256(data).hexdigest() == digest, rel
        assert len(read_split(root / rel)) == lines, rel
    assert resolve_split("eigen", root) == root / "kitti_eigen" / "test_files.txt"


def test_two_and_three_column_lines(tmp_path):
    p = tmp_path / "s.txt"
    p.write_text("seqA 12\n\nseqB 0000000007 r\n")
    assert read_split(p) == [SplitEntry("seqA", 12, None), SplitEntry("seqB", 7, "r")]


@pytest.mark.parametrize(
    "line,match",
    [("a b l", "frame 'b'"), ("a 1 x", "side"), ("a", "folder frame"), ("a 1 l extra", "folder frame")],
)
def test_bad_line_names_file_and_line(tmp_path, line, match):
    p = tmp_path / "bad.txt"
    p.write_text(f"ok 1 l\n{line}\n")
    with pytest.raises(ValueError, match=rf"bad\.txt:2: .*{match}"):
        read_split(p)


def test_missing_split_says_how_to_get_it(tmp_path):
    with pytest.raises(SplitsUnavailableError, match=r"dipe kitti splits --out"):
        resolve_split("eigen", tmp_path)
    with pytest.raises(FileNotFoundError, match="split file not found"):
        read_split(tmp_path / "nope.txt")


def test_offline_download_fails_clearly_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "splits"
    with pytest.raises(SplitsUnavailableError, match="could not download.*any local folder"):
        fetch_splits(out, base_url="http://127.0.0.1:9/none", timeout=2)
    assert not out.exists() or not any(out.rglob("*"))
    assert main(["kitti", "splits", "--out", str(out), "--base-url", "http://127.0.0.1:9/none"]) == 2
    assert "--splits-dir" in capsys.readouterr().err


def test_download_verifies_checksums(tmp_path):
    root = shared_data("kitti_splits")
    rel = "kitti_eigen/test_files.txt"
    got = fetch_splits(tmp_path / "out", base_url=root.as_uri(), files=[rel])
    assert got == [tmp_path / "out" / rel] and got[0].read_bytes() == (root / rel).read_bytes()
    # A tampered source is refused and not written.
    fake = tmp_path / "fake" / "kitti_eigen"
    fake.mkdir(parents=True)
    (fake / "test_files.txt").write_text("x 1 l\n")
    with pytest.raises(SplitsUnavailableError, match="checksum mismatch"):
        fetch_splits(tmp_path / "out2", base_url=(tmp_path / "fake").as_uri(), files=[rel])
    assert not (tmp_path / "out2" / rel).exists()
