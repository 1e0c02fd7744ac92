"""A write that fails on a full disk: one error naming the file and the space left, the old file intact, no
partial file beside it; any other failure stays what it was."""

from __future__ import annotations

import errno
from collections import namedtuple

import pytest

import dipe.atomic
from dipe.atomic import LOW_SPACE, atomic_write, atomic_write_text, make_folder

Usage = namedtuple("Usage", "total used free")


def _free(monkeypatch, free: int) -> None:
    monkeypatch.setattr(dipe.atomic.shutil, "disk_usage", lambda path: Usage(10 * free, 9 * free, free))


def _fails_midway(exc: BaseException):
    def write(tmp):
        tmp.write_bytes(b"x" * 1000)  # part of it written, as torch.save leaves it
        raise exc
    return write


def test_a_failure_on_a_full_disk_names_the_file_and_the_space_left(tmp_path, monkeypatch):
    target = tmp_path / "last.ckpt"
    atomic_write_text(target, "the old checkpoint")
    _free(monkeypatch, 3 * 2**20)
    with pytest.raises(OSError) as info:
        atomic_write(target, _fails_midway(RuntimeError("[enforce fail at inline_container.cc:672] unexpected pos")))
    assert info.value.errno == errno.ENOSPC
    assert str(target) in info.value.strerror and "3 MiB free" in info.value.strerror
    assert isinstance(info.value.__cause__, RuntimeError)  # the library's own message stays in the chain
    assert target.read_text() == "the old checkpoint"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_enospc_itself_is_reported_the_same_even_with_space_left(tmp_path, monkeypatch):
    _free(monkeypatch, 100 * LOW_SPACE)  # a quota, say: the errno decides
    with pytest.raises(OSError) as info:
        atomic_write(tmp_path / "a.bin", _fails_midway(OSError(errno.ENOSPC, "No space left on device")))
    assert "no space left on the device to write" in info.value.strerror
    assert list(tmp_path.iterdir()) == []


def test_other_failures_with_space_left_are_not_taken_for_a_full_disk(tmp_path, monkeypatch):
    _free(monkeypatch, 100 * LOW_SPACE)
    with pytest.raises(RuntimeError, match="unexpected pos"):
        atomic_write(tmp_path / "a.bin", _fails_midway(RuntimeError("unexpected pos")))
    _free(monkeypatch, 2**20)  # an interrupt is never a full disk
    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "a.bin", _fails_midway(KeyboardInterrupt()))
    assert list(tmp_path.iterdir()) == []


def test_a_checkpoint_that_fills_the_disk_is_one_error_naming_it(tmp_path, monkeypatch):
    import torch

    from dipe.training.checkpoints import AtomicCheckpointIO

    def save(obj, f):
        open(f, "wb").write(b"PK" * 100)
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 178067200 vs 178067092")

    monkeypatch.setattr(torch, "save", save)
    _free(monkeypatch, 98 * 2**20 // 100)
    target = tmp_path / "checkpoints" / "epoch=00-step=000062.ckpt"
    with pytest.raises(OSError, match=r"epoch=00-step=000062\.ckpt \(1 MiB free\)"):
        AtomicCheckpointIO().save_checkpoint({"state_dict": {}}, target)
    assert list(target.parent.iterdir()) == []


def test_the_command_line_prints_one_line_for_a_full_disk(tmp_path, monkeypatch, capsys):
    import dipe.cli.models
    from dipe.cli import main

    def run(args):
        atomic_write(tmp_path / "models.json", _fails_midway(RuntimeError("unexpected pos")))

    monkeypatch.setattr(dipe.cli.models, "_list", run)  # `dipe models` lists the published models
    _free(monkeypatch, 2**20)
    assert main(["models"]) == 2
    err = capsys.readouterr().err.strip()
    expected = f"no space left on the device to write {tmp_path / 'models.json'} (1 MiB free); nothing of it was kept"
    assert err == f"dipe models: error: {expected}"


def test_a_folder_that_fills_the_disk_is_removed_and_named(tmp_path, monkeypatch):
    from dipe.atomic import atomic_folder

    _free(monkeypatch, 2**20)
    target = tmp_path / "frames"
    with pytest.raises(OSError, match=r"to write .*frames \(1 MiB free\)"):
        with atomic_folder(target) as folder:
            (folder / "000000.png").write_bytes(b"x" * 100)
            raise OSError(errno.ENOSPC, "No space left on device", str(folder / "000001.png"))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("code", [errno.EACCES, errno.EROFS])
def test_an_output_folder_that_cannot_be_written_is_one_line(tmp_path, monkeypatch, capsys, code):
    import dipe.cli.models
    from dipe.cli import main

    def run(args):
        raise OSError(code, "denied", str(tmp_path / "out" / "depth.png"))

    monkeypatch.setattr(dipe.cli.models, "_list", run)
    assert main(["models"]) == 2
    assert capsys.readouterr().err.strip() == f"dipe models: error: denied: {tmp_path / 'out' / 'depth.png'}"


def test_a_file_in_the_way_of_an_output_folder_is_named(tmp_path):
    """Path.mkdir said only "[Errno 17] File exists"; the error now says which part of the path is a file."""
    blocker = tmp_path / "runs"
    blocker.write_text("not a folder")
    deep = blocker / "a" / "b"
    with pytest.raises(NotADirectoryError, match=rf"^cannot make the folder {deep}: {blocker} is a file$"):
        atomic_write_text(blocker / "a" / "b" / "x.txt", "x")
    assert blocker.read_text() == "not a folder"
    with pytest.raises(NotADirectoryError, match=rf"^cannot make the folder {blocker}: {blocker} is a file$"):
        make_folder(blocker)  # the video cache's folder itself
    assert make_folder(tmp_path / "new" / "deeper").is_dir()
