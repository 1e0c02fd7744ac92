"""The data stage shared by demo and ablate: concurrent callers on one folder take turns."""

from __future__ import annotations

import json
import multiprocessing as mp
from pathlib import Path

import pytest

from dipe.apps.pipeline.data import prepare_data
from dipe.synth import SynthConfig


def _prepare(folder: str, queue) -> None:
    try:
        _, generated = prepare_data(Path(folder), SynthConfig.preset("tiny"), True, False, lambda _: None)
        queue.put(("ok", generated))
    except BaseException as exc:  # report to the parent rather than die silently
        queue.put(("error", repr(exc)))


@pytest.mark.slow
def test_two_processes_asking_for_one_missing_benchmark_generate_it_once(tmp_path):
    # The failure this guards: two `dipe ablate` jobs of a study started at once on the same missing
    # folder both generated into it and both failed.
    folder = tmp_path / "data" / "traffic1"
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_prepare, args=(str(folder), queue)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=300) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert [r[0] for r in results] == ["ok", "ok"], results
    assert sorted(r[1] for r in results) == [False, True]  # one generated, the other reused
    meta = json.loads((folder / "dataset.json").read_text())
    assert SynthConfig.from_dict(meta["parameters"]) == SynthConfig.preset("tiny")
    assert not list(folder.rglob(".*.tmp"))


def test_a_file_where_the_folder_should_be_is_refused_before_any_lock(tmp_path):
    target = tmp_path / "data"
    target.write_text("not a folder")
    with pytest.raises(NotADirectoryError, match="data"):
        prepare_data(target, SynthConfig.preset("tiny"), True, False, lambda _: None)
    assert not (tmp_path / ".data.lock").exists()


def test_a_complete_benchmark_is_reused_without_taking_the_lock(tmp_path, monkeypatch):
    # A shared, read-only dataset folder has no room for a lock file: reuse must not need one.
    from dipe.synth import generate

    generate(tmp_path / "bench", SynthConfig.preset("tiny"), progress=False, workers=1)

    def no_lock(*args, **kwargs):
        raise PermissionError("read-only folder")

    monkeypatch.setattr("filelock.FileLock", no_lock)
    said: list[str] = []
    root, generated = prepare_data(tmp_path / "bench", SynthConfig.preset("tiny"), True, False, said.append)
    assert (root, generated) == (tmp_path / "bench", False)
    assert said == [f"data: reusing the synthetic benchmark in {tmp_path / 'bench'}"]
    with pytest.raises(PermissionError):  # a missing one is generated under the lock
        prepare_data(tmp_path / "other", SynthConfig.preset("tiny"), True, False, said.append)
