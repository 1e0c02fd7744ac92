"""``synth.traffic``: the density of moving cars as a benchmark knob. Traffic 1 is the benchmark as it
always was, 0 has no movers, more traffic means proportionally more cars of every class and a larger
measured mover share; bad values fail before any work. (The warp tests of ``test_synth.py`` run at
traffic 4 too.)"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from PIL import Image

from dipe.cli import main
from dipe.synth import SynthConfig, generate, render_sequence
from dipe.synth.config import max_traffic
from dipe.synth.generator import sequence_scene
from dipe.synth.scene import ONCOMING, OTHER_MOVER, SAME_DIRECTION


def _synth(tmp_path, traffic: str, name: str):
    out = tmp_path / name
    args = ["synth", "--preset", "tiny", "--synth.traffic", traffic, "--out", str(out), "--workers", "1"]
    assert main(args + ["--no-progress"]) == 0
    return out, json.loads((out / "dataset.json").read_text())


def test_traffic_zero_writes_no_mover_labels_and_four_writes_over_three_times_the_share(tmp_path):
    zero, meta0 = _synth(tmp_path, "0", "t0")
    labels = [np.array(Image.open(p)) for p in sorted(zero.rglob("motion/*.png"))]
    assert len(labels) == 14 and all((m == 0).all() for m in labels)
    assert meta0["traffic"] == 0.0 and meta0["parameters"]["traffic"] == 0.0
    for split in ("all", "train", "val", "test"):
        assert meta0["statistics"][split]["mover_pixel_fraction"] == 0.0
    _, meta1 = _synth(tmp_path, "1", "t1")
    _, meta4 = _synth(tmp_path, "4", "t4")
    share1 = meta1["statistics"]["all"]["mover_pixel_fraction"]
    share4 = meta4["statistics"]["all"]["mover_pixel_fraction"]
    assert share1 > 0 and share4 >= 3 * share1, (share1, share4)
    for meta in (meta1, meta4):  # per split, per class, and the classes add up to the mover share
        for split in ("train", "val", "test"):
            stats = meta["statistics"][split]
            fractions = stats["label_pixel_fraction"]
            movers = sum(v for k, v in fractions.items() if k != "static")
            assert stats["mover_pixel_fraction"] == pytest.approx(movers, abs=2e-5)
            assert sum(fractions.values()) == pytest.approx(1.0, abs=5e-5)


def test_traffic_one_is_the_benchmark_as_it_was():
    # Arrays of the tiny preset rendered before the knob existed (the written PNGs were compared
    # byte for byte at the time; these digests pin the arrays, which do not depend on the PNG encoder).
    frame = next(render_sequence(SynthConfig.preset("tiny"), "val", 0, range(0, 1)))
    same = next(render_sequence(SynthConfig.preset("tiny", traffic=1.0), "val", 0, range(0, 1)))
    assert hashlib.sha256(frame.image.tobytes()).hexdigest() == hashlib.sha256(same.image.tobytes()).hexdigest()
    assert hashlib.sha256(frame.image.tobytes()).hexdigest()[:16] == PINNED_VAL_FRAME_0
    assert (frame.motion > 0).any()


PINNED_VAL_FRAME_0 = "3ce7c61f73f7ece4"


def _scenes(traffic: float, n: int = 60, frames: int = 100, **changes):
    config = SynthConfig.preset("demo", train_sequences=n, train_frames=frames, traffic=traffic, **changes)
    return [sequence_scene(config, "train", i) for i in range(n)]


def _counts(scenes) -> dict[int, int]:
    labels = [m.label for s in scenes for m in s.movers]
    return {k: labels.count(k) for k in (SAME_DIRECTION, ONCOMING, OTHER_MOVER)}


def test_thinner_traffic_keeps_the_street_and_a_subset_of_the_cars():
    for i, (one, half, none) in enumerate(zip(_scenes(1.0, 8), _scenes(0.5, 8), _scenes(0.0, 8), strict=True)):
        for other in (half, none):
            np.testing.assert_array_equal(other.static.centre, one.static.centre)
            np.testing.assert_array_equal(other.camera.centres, one.camera.centres)
        assert none.movers == [], i
        kept = [m.car for m in half.movers]
        assert all(any(m.car == k for m in one.movers) for k in kept) and len(kept) <= len(one.movers)


def test_denser_traffic_has_proportionally_more_cars_of_every_class():
    one, four = _counts(_scenes(1.0)), _counts(_scenes(4.0))
    assert min(one.values()) >= 10, one  # enough cars for the ratio to mean something
    for label in one:
        assert 3.2 <= four[label] / one[label] <= 4.8, (label, one, four)
    # the traffic-1 cars are still there, first, in the same places
    for a, b in zip(_scenes(1.0, 5), _scenes(4.0, 5), strict=True):
        assert len(b.movers) >= len(a.movers)
        lead = [m for m in a.movers if m.label == SAME_DIRECTION]
        if lead:
            np.testing.assert_array_equal(lead[0].z, [m for m in b.movers if m.label == SAME_DIRECTION][0].z)


def test_dense_traffic_keeps_the_cars_apart():
    top = max_traffic(0.4)
    for scene in _scenes(top, 10):
        cam_z = scene.camera.centres[:, 2]
        oncoming = [m for m in scene.movers if m.label == ONCOMING]
        for i, a in enumerate(oncoming):
            for b in oncoming[i + 1 :]:
                in_view = (a.z - cam_z > -10) & (a.z - cam_z < 160) & (b.z - cam_z > -10) & (b.z - cam_z < 160)
                if in_view.any():
                    assert np.abs(a.z - b.z)[in_view].min() >= 7.0 - 1e-9
        convoy = [m for m in scene.movers if m.label == SAME_DIRECTION]
        for near, far in zip(convoy, convoy[1:], strict=False):
            assert (far.z - near.z).min() >= 7.0 - 1e-9
        assert all((m.z - cam_z).min() >= 9.0 - 1e-9 for m in convoy)  # never at the camera


def test_share_grows_with_traffic():
    shares = []
    for traffic in (0.0, 1.0, 2.0, 4.0):
        config = SynthConfig.preset(
            "demo",
            width=96,
            height=32,
            train_sequences=3,
            train_frames=30,
            val_sequences=0,
            test_sequences=0,
            traffic=traffic,
        )
        labels = [f.motion for i in range(3) for f in render_sequence(config, "train", i, range(0, 30, 3))]
        shares.append(float(np.mean([(m > 0).mean() for m in labels])))
    assert shares[0] == 0.0
    assert shares[0] < shares[1] < shares[2] < shares[3], shares


@pytest.mark.parametrize(
    "value, message",
    [
        (-0.5, r"synth traffic must be a number in \[0, 10\]"),
        (float("nan"), r"synth traffic must be a number in \[0, 10\]"),
        (11.0, r"synth traffic must be a number in \[0, 10\]"),
        (True, r"synth traffic must be a number"),
        ("dense", r"synth traffic must be a number"),
        (8.5, r"synth traffic 8.5 is too dense for oncoming_fraction 0.4: .* overlap each other; at most 8.04"),
    ],
)
def test_bad_traffic_fails_before_work(value, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        generate(tmp_path / "out", SynthConfig(**{**SynthConfig.preset("tiny").to_dict(), "traffic": value}))
    assert not (tmp_path / "out").exists()


def test_bad_traffic_on_the_command_line_is_one_message(tmp_path, capsys):
    for value in ("-1", "nan", "50"):
        assert main(["synth", "--preset", "tiny", "--synth.traffic", value, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert "synth traffic" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
    # the limit depends on how many oncoming cars the benchmark plans: fewer, more traffic allowed
    assert max_traffic(0.1) == 10.0 and max_traffic(1.0) == pytest.approx(2.52)
    SynthConfig.preset("tiny", oncoming_fraction=0.1, traffic=9.0)
