"""Model files never run code: a crafted pickle payload is refused by every loading path (nothing runs,
one clear error naming the file); safetensors model folders round-trip exactly; corrupt files are errors."""

from __future__ import annotations

import builtins
import os
import pickle
from pathlib import Path

import pytest
import torch
from test_predict_fixtures import make_checkpoint, one_thread  # noqa: F401 - autouse fixture

import dipe
from dipe.cli import main
from dipe.models.checkpoint import read_training_checkpoint, strip_compile_prefix
from dipe.models.model_folder import load_model_folder, save_model_folder


class _RunsCommand:
    """Unpickling this calls ``os.system(command)``."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _RunsPython:
    """Unpickling this calls ``builtins.exec(code)``."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        return (builtins.exec, (self.code,))


def _malicious_files(folder: Path, marker: Path, real: Path) -> list[Path]:
    """Three shapes of attack: torch.save of a real-looking checkpoint with a payload inside, a plain
    pickle (legacy format) of one, and an ``exec`` payload; each would create ``marker`` if unpickled."""
    good = torch.load(real, map_location="cpu", weights_only=True)
    a = folder / "payload_in_zip.ckpt"
    torch.save({**good, "callbacks": {"x": _RunsCommand(f"touch {marker}")}}, a)
    b = folder / "plain_pickle.ckpt"
    with open(b, "wb") as f:
        pickle.dump({"dipe_config": good["dipe_config"], "state_dict": _RunsCommand(f"touch {marker}")}, f)
    c = folder / "exec_payload.ckpt"
    torch.save({**good, "dipe_config": _RunsPython(f"open({str(marker)!r}, 'w').write('ran')")}, c)
    return [a, b, c]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt", seed=2)


def test_payload_would_run_if_unpickled(tmp_path, checkpoint):
    """The test's files are real attacks: plain unpickling creates the marker (so the checks below mean something)."""
    marker = tmp_path / "ran"
    files = _malicious_files(tmp_path, marker, checkpoint)
    torch.load(files[0], map_location="cpu", weights_only=False)
    assert marker.exists()


def _every_loading_path(path: Path, tmp: Path):
    """(name, callable) for each way a user hands a model file to dipe."""
    from dipe.apps.export import export_depth, export_model_folder
    from dipe.inference import PoseEstimator

    data = tmp / "data"
    images = tmp / "images"
    if not images.is_dir():
        from PIL import Image

        images.mkdir()
        Image.new("RGB", (96, 64), (120, 80, 40)).save(images / "a.png")
    return [
        ("read_training_checkpoint", lambda: read_training_checkpoint(path)),
        ("DepthEstimator.from_checkpoint", lambda: dipe.DepthEstimator.from_checkpoint(path, device="cpu")),
        ("PoseEstimator.from_checkpoint", lambda: PoseEstimator.from_checkpoint(path, device="cpu")),
        ("export_depth", lambda: export_depth(path, "torchscript", tmp / "d.pt")),
        ("export_model_folder", lambda: export_model_folder(path, tmp / "m")),
        ("cli predict", lambda: main(["predict", str(images), "--checkpoint", str(path), "--out", str(tmp / "p")])),
        ("cli export", lambda: main(["export", "--checkpoint", str(path), "--out", str(tmp / "x.onnx")])),
        ("cli export safetensors", lambda: main(["export", "--checkpoint", str(path), "--format", "safetensors",
                                                 "--out", str(tmp / "y")])),
        ("cli evaluate depth", lambda: main(["evaluate", "depth", "--checkpoint", str(path), "--dataset", "folder",
                                             "--data", str(data), "--out", str(tmp / "e")])),
        ("cli evaluate pose", lambda: main(["evaluate", "pose", "--checkpoint", str(path), "--dataset", "synth",
                                            "--data", str(data), "--sequence", "s", "--out", str(tmp / "f")])),
        ("cli train --resume", lambda: main(["train", "--resume", str(path), "--print-config"])),
        ("cli train --config --resume", lambda: main(["train", "--config", "synth_demo", "--resume", str(path),
                                                      "--print-config"])),
    ]


def test_malicious_checkpoint_runs_nothing_on_any_path(tmp_path, checkpoint, capsys):
    marker = tmp_path / "ran"
    files = _malicious_files(tmp_path, marker, checkpoint)
    for path in files:
        for name, load in _every_loading_path(path, tmp_path):
            capsys.readouterr()
            try:
                rc = load()
            except ValueError as exc:
                message = str(exc)
            else:
                assert rc == 2, f"{name} accepted {path.name}"
                message = capsys.readouterr().err.strip()
            assert not marker.exists(), f"{name} ran the payload of {path.name}"
            assert str(path) in message, (name, message)
            assert "\n" not in message, (name, message)
            assert "refused" in message or "not a" in message, (name, message)
    assert not (tmp_path / "m").exists() and not (tmp_path / "y").exists()  # nothing half-written


def test_refusal_names_what_was_refused(tmp_path, checkpoint):
    files = _malicious_files(tmp_path, tmp_path / "ran", checkpoint)
    with pytest.raises(ValueError, match=r"refused.*(system|exec)"):
        read_training_checkpoint(files[0])


def test_a_file_torch_did_not_write_is_named_as_such(tmp_path, checkpoint):
    """Text, noise, an empty file or a bare pickle are told apart from a damaged torch file, in one line;
    the unpickler's own words for them ("KeyError: 101", "Unsupported operand 227") are not the message."""
    from dipe.models.checkpoint import safe_torch_load

    whole = checkpoint.read_bytes()
    cases = {
        "text.ckpt": (b"hello world\n", "not a file torch saved"),
        "noise.ckpt": (bytes(range(256)) * 3, "not a file torch saved"),
        "empty.ckpt": (b"", "not a file torch saved (neither a zip archive nor torch's legacy format; empty)"),
        "bare_pickle.ckpt": (pickle.dumps({"dipe_config": {}, "state_dict": {}}), "not a file torch saved"),
        "truncated.ckpt": (whole[: len(whole) // 2], "(truncated or damaged?)"),
    }
    for name, (content, expected) in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(ValueError) as info:
            read_training_checkpoint(path)
        message = str(info.value)
        assert message.startswith(f"{path}: not a readable checkpoint") and expected in message, message
        assert "\n" not in message and "KeyError" not in message and "operand" not in message, message
    legacy = tmp_path / "legacy.pt"  # torch's pre-1.6 format is still a torch file, and loads
    torch.save({"w": torch.arange(3.0)}, legacy, _use_new_zipfile_serialization=False)
    assert torch.equal(safe_torch_load(legacy, "weight file")["w"], torch.arange(3.0))


def test_real_checkpoint_reads_as_plain_data(checkpoint):
    ckpt = read_training_checkpoint(checkpoint)
    assert ckpt.config["data"]["height"] == 64 and ckpt.epoch == 0 and ckpt.global_step == 0
    assert "encoder.conv1.weight" in ckpt.depth_state and "decoder.squeeze.weight" in ckpt.pose_state


def test_compiled_checkpoint_keys_are_stripped(tmp_path, checkpoint):
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    ckpt["state_dict"] = {
        k.replace("depth_net.", "depth_net._orig_mod.", 1): v for k, v in ckpt["state_dict"].items()
    }
    path = tmp_path / "compiled.ckpt"
    torch.save(ckpt, path)
    x = torch.rand(1, 3, 64, 96)
    a = dipe.DepthEstimator.from_checkpoint(checkpoint, device="cpu").predict_batch(x)
    b = dipe.DepthEstimator.from_checkpoint(path, device="cpu").predict_batch(x)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert strip_compile_prefix({"a._orig_mod.b": 1, "c": 2}) == {"a.b": 1, "c": 2}


# -- model folders ---------------------------------------------------------------------------------


def test_model_folder_round_trip_gives_the_same_outputs(tmp_path, checkpoint):
    out = tmp_path / "model"
    assert main(["export", "--checkpoint", str(checkpoint), "--format", "safetensors", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "config.yaml", "model.safetensors"]
    card = (out / "README.md").read_text()
    assert "Training data" in card and "ResNet-18" in card and "not recorded" in card

    x = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    ours = dipe.DepthEstimator.from_checkpoint(checkpoint, device="cpu")
    loaded = dipe.DepthEstimator.from_pretrained(out, device="cpu")
    torch.testing.assert_close(loaded.predict_batch(x), ours.predict_batch(x), rtol=0, atol=0)
    assert (loaded.height, loaded.width, loaded.min_depth) == (ours.height, ours.width, ours.min_depth)

    from dipe.inference import PoseEstimator

    frames = torch.rand(2, 3, 3, 64, 96, generator=torch.Generator().manual_seed(1))
    p0 = PoseEstimator.from_checkpoint(checkpoint, device="cpu").predict(frames)
    p1 = PoseEstimator.from_pretrained(out, device="cpu").predict(frames)
    torch.testing.assert_close(p0, p1, rtol=0, atol=0)
    # a model folder is accepted wherever a checkpoint is
    p2 = PoseEstimator.from_checkpoint(out, device="cpu").predict(frames)
    torch.testing.assert_close(p0, p2, rtol=0, atol=0)

    from safetensors import safe_open

    with safe_open(str(out / "model.safetensors"), "pt") as f:
        keys = set(f.keys())
        assert f.metadata()["format"] == "dipe-model-1"
    assert "depth_net.encoder.conv1.weight" in keys and "pose_net.decoder.squeeze.weight" in keys
    assert main(["export", "--checkpoint", str(checkpoint), "--format", "safetensors", "--out", str(out)]) == 2


def test_model_card_carries_metrics(tmp_path, checkpoint):
    import json

    from dipe.apps.export import export_model_folder

    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"abs_rel": 0.1234, "num_images": 697, "options": {"crop": "garg"}}))
    out = export_model_folder(checkpoint, tmp_path / "m", metrics=metrics)
    card = (out / "README.md").read_text()
    assert "abs_rel: 0.1234" in card and "num_images: 697" in card


def test_truncated_or_garbage_safetensors_is_one_clear_error(tmp_path, checkpoint):
    config, depth, pose = load_model_folder(
        save_model_folder(tmp_path / "good", *dipe.inference.load_checkpoint(checkpoint))
    )
    for name, mutate in (
        ("truncated", lambda b: b[: len(b) // 2]),
        ("garbage", lambda b: b"\x00garbage" * 100),
        ("empty", lambda b: b""),
    ):
        folder = tmp_path / name
        save_model_folder(folder, config, depth, pose)
        weights = folder / "model.safetensors"
        weights.write_bytes(mutate(weights.read_bytes()))
        with pytest.raises(ValueError) as info:
            dipe.DepthEstimator.from_pretrained(folder, device="cpu")
        message = str(info.value)
        assert str(weights) in message and "safetensors" in message and "\n" not in message
    missing = tmp_path / "missing"
    save_model_folder(missing, config, depth, pose)
    (missing / "config.yaml").unlink()
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        load_model_folder(missing)


def test_model_folder_with_wrong_shapes_names_the_key(tmp_path, checkpoint):
    from safetensors.torch import load_file, save_file

    config, depth, pose = dipe.inference.load_checkpoint(checkpoint)
    folder = save_model_folder(tmp_path / "m", config, depth, pose)
    tensors = load_file(str(folder / "model.safetensors"))
    tensors["depth_net.decoder.heads.0.1.weight"] = torch.zeros(1, 16, 5, 5)
    save_file(tensors, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"depth_net.*heads\.0\.1\.weight.*\(1, 16, 5, 5\)"):
        load_model_folder(folder)


def test_weights_holding_nan_are_refused_by_key_on_every_path(tmp_path, checkpoint, capsys):
    """A diverged run's weights: predict wrote all-NaN depth maps, export a NaN model folder and ONNX failed
    with a RuntimeError traceback from its output comparison."""
    import json

    from PIL import Image

    ckpt = torch.load(checkpoint, weights_only=True)
    key = next(k for k in ckpt["state_dict"] if k.startswith("depth_net.") and k.endswith(".weight"))
    ckpt["state_dict"][key] = torch.full_like(ckpt["state_dict"][key], float("nan"))
    nan = tmp_path / "nan.ckpt"
    torch.save(ckpt, nan)
    name = key.removeprefix("depth_net.")
    image = tmp_path / "a.png"
    Image.new("RGB", (64, 40), (90, 120, 150)).save(image)
    for argv in (["predict", str(image), "--checkpoint", str(nan), "--out", str(tmp_path / "p"), "--no-progress"],
                 ["export", "--checkpoint", str(nan), "--format", "safetensors", "--out", str(tmp_path / "m")],
                 ["export", "--checkpoint", str(nan), "--out", str(tmp_path / "d.onnx")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{nan}: weight {name!r} of depth_net holds NaN or inf" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists() and not (tmp_path / "d.onnx").exists()
    assert not (tmp_path / "p").exists() or not any((tmp_path / "p").iterdir())
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"abs_rel": float("nan"), "a1": 0.9}))
    assert main(["export", "--checkpoint", str(checkpoint), "--format", "safetensors", "--out", str(tmp_path / "m"),
                 "--metrics", str(metrics)]) == 2
    assert f"{metrics}: metric 'abs_rel' is nan" in capsys.readouterr().err and not (tmp_path / "m").exists()


def test_compare_state_dicts_names_missing_unexpected_and_reshaped_keys():
    from dipe.models.checkpoint import compare_state_dicts

    expected = {"a": torch.zeros(2), "b": torch.zeros(3), "c": torch.zeros(1, 4)}
    assert not compare_state_dicts(expected, {k: v.clone() for k, v in expected.items()})
    mismatch = compare_state_dicts(expected, {"c": torch.zeros(4, 1), "a": torch.zeros(2), "z": torch.zeros(1)})
    assert mismatch.missing == ["b"] and mismatch.unexpected == ["z"] and mismatch.wrong_shape == ["c"]
    assert mismatch.describe("f.pt") == (
        "1 weights missing from f.pt (e.g. b); 1 weights the network has no place for (e.g. z); "
        "1 weights of another shape (e.g. c (4, 1), expected (1, 4))"
    )


def test_init_from_names_weights_that_do_not_fit_the_run(tmp_path):
    """``model.init_from`` into a run with one tensor more and one of another shape: both are named."""
    from dipe.config import config_from_dict
    from dipe.training.init_from import check_init_checkpoint

    path = make_checkpoint(tmp_path / "c.ckpt")
    ckpt = read_training_checkpoint(path)
    config = config_from_dict(ckpt.config)
    config.model.init_from = str(path)
    state = {**{f"depth_net.{k}": v for k, v in ckpt.depth_state.items()},
             **{f"pose_net.{k}": v for k, v in ckpt.pose_state.items()}}
    assert check_init_checkpoint(config, state).keys() == state.keys()  # the run it came from fits
    first = next(iter(state))
    state[first] = torch.zeros(1)
    state["depth_net.extra.weight"] = torch.zeros(1)
    with pytest.raises(ValueError, match="does not match this run's architecture") as exc:
        check_init_checkpoint(config, state)
    assert "1 weights missing from the checkpoint (e.g. depth_net.extra.weight)" in str(exc.value)
    saved_shape = tuple(ckpt.depth_state[first.removeprefix("depth_net.")].shape)
    assert f"1 weights of another shape (e.g. {first} {saved_shape}, expected (1,))" in str(exc.value)
