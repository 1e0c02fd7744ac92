"""The camera's drive (``synth.ego_motion``): ``straight`` is the benchmark as it was, byte for byte;
``varied`` turns, changes speed and stops enough that "drive straight on at constant speed" is a poor
guess; the statistics that say so are right on trajectories whose answers are known."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from dipe.apps.pipeline.data import _same_parameters
from dipe.cli import main
from dipe.synth import SynthConfig, generate, render_sequence, sequence_scene
from dipe.synth.motion import BendRoad, bend_road, speed_plan
from dipe.synth.scene import ONCOMING, PARKING
from dipe.synth.statistics import format_motion_table, motion_statistics


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _fingerprint(*arrays: np.ndarray) -> list[float]:
    """Sum, sum of squares and one weighted sum of the arrays' values: a changed random draw or formula moves
    them by far more than 1e-9 relative; last-bit rounding, which differs between CPU kinds (numpy picks its
    sin and cos kernels by the CPU's vector instructions), does not."""
    flat = np.concatenate([np.ravel(a).astype(np.float64) for a in arrays])
    return [float(flat.sum()), float(np.square(flat).sum()), float(np.dot(flat, np.cos(0.7 * np.arange(flat.size))))]


# Digests of the code before ego_motion existed (the same script was run before and after the change).
PINNED = {
    "tiny 64x32 frames": "4dc70914e3ad5b6f",
    "tiny 64x32 poses": "1d1093bbc441099e",
    "demo test 000": "58c8ecfbc937b38d",
    "demo test 001": "7ab911f1ecdde764",
}
# The traffic-3 sequence's camera, street and movers by _fingerprint: their byte digest (5e9a3765bf4fb19d,
# taken before ego_motion existed) held on the AMD Zen 4 (AVX-512) it was taken on and not on a Zen 3 (AVX2),
# the other digests on both. The fingerprint was taken on the Zen 3 from the same code.
PINNED_MOVERS = [116693.64254219443, 27484735.165821403, 141.45568559061493]


def test_straight_is_the_benchmark_as_it_was():
    tiny = SynthConfig.preset(
        "tiny", width=64, height=32, train_frames=6, seed=7, oncoming_fraction=1.0, lead_car_probability=1.0
    )
    assert tiny.ego_motion == "straight"
    frames = list(render_sequence(tiny, "train", 0))
    images = [f.image for f in frames] + [f.depth for f in frames] + [f.motion for f in frames]
    assert _digest(*images) == PINNED["tiny 64x32 frames"]
    assert _digest(sequence_scene(tiny, "train", 0).camera.poses()) == PINNED["tiny 64x32 poses"]
    demo = SynthConfig.preset("demo", ego_motion="straight")
    for i in range(2):
        scene = sequence_scene(demo, "test", i)
        assert _digest(scene.camera.poses(), scene.static.centre, scene.static.half) == PINNED[f"demo test 00{i}"]
    dense = sequence_scene(SynthConfig.preset("demo", traffic=3.0, ego_motion="straight"), "train", 2)
    movers = [m.z for m in dense.movers] + [m.lat for m in dense.movers]
    assert _fingerprint(dense.camera.poses(), dense.static.centre, *movers) == pytest.approx(PINNED_MOVERS, rel=1e-9)


def test_the_presets_drive_straight_and_old_records_read_as_straight():
    # The demo's recipe does not learn the varied drive yet (docs/decisions.md), so the presets keep the
    # straight one; --synth.ego_motion varied selects the other.
    assert SynthConfig.preset("demo").ego_motion == SynthConfig.preset("full").ego_motion == "straight"
    old = SynthConfig.preset("demo", ego_motion="straight").to_dict()
    del old["ego_motion"]  # a dataset.json written before the setting existed
    assert SynthConfig.from_dict(old).ego_motion == "straight"
    # a cached benchmark is found stale when the setting differs
    assert not _same_parameters(old, SynthConfig.preset("demo", ego_motion="varied"))
    assert _same_parameters(old, SynthConfig.preset("demo"))
    varied = SynthConfig.preset("demo", ego_motion="varied")
    assert _same_parameters(varied.to_dict(), varied)


def test_the_demo_test_sequences_meet_the_motion_targets():
    """Targets of issue 31 (KITTI 07: CV 0.4, 1.25 deg/frame); straight is far from them."""
    for mode, meets in (("varied", True), ("straight", False)):
        config = SynthConfig.preset("demo", ego_motion=mode)
        for i in range(config.test_sequences):
            s = motion_statistics(sequence_scene(config, "test", i).camera.poses())
            targets = (s["speed_cv"] >= 0.2, s["rotation_mean_deg"] >= 0.5, s["constant_velocity_ate"] >= 0.03)
            assert all(targets) if meets else not any(targets), (mode, i, s)


def test_varied_drives_meet_the_targets_typically_and_stop_now_and_then():
    config = SynthConfig.preset("demo", test_sequences=24, ego_motion="varied")
    stats = [motion_statistics(sequence_scene(config, "test", i).camera.poses()) for i in range(24)]
    median = {k: float(np.median([s[k] for s in stats])) for k in stats[0]}
    assert median["speed_cv"] >= 0.25 and median["rotation_mean_deg"] >= 0.6, median
    assert median["constant_velocity_ate"] >= 0.035, median
    assert 0.6 <= median["speed_mean"] <= 1.2, median
    stopped = np.mean([s["stopped_share"] for s in stats])
    assert 0.01 < stopped < 0.15  # stops exist, and are short


def test_a_stopped_camera_is_still():
    plans = [speed_plan(np.random.default_rng(k), 200, 1.0) for k in range(10)]
    steps = np.concatenate(plans)
    assert (steps == 0).sum() >= 3 and steps.min() == 0.0 and steps.max() <= 1.5
    assert max(np.abs(np.diff(p)).max() for p in plans) <= 0.09 + 1e-9  # accelerations of a car, not jumps
    config = SynthConfig.preset("demo", train_sequences=12, ego_motion="varied")
    found = 0
    for i in range(12):
        poses = sequence_scene(config, "train", i).camera.poses()
        step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        for t in range(2, len(step) - 2):
            if step[t - 2 : t + 3].max() == 0.0:  # standing for a while: the pitch has settled
                found += 1
                np.testing.assert_allclose(poses[t + 1], poses[t], atol=1e-12)
    assert found > 0


def test_bend_road_is_exact_and_winds():
    road = bend_road(np.random.default_rng(0), -100.0, 400.0, 1.0)
    z = np.linspace(-100.0, 400.0, 5001)
    assert abs(float(road.centre(0.0))) < 1e-12
    # slope is the derivative of centre (the renderer's kerb intersection needs it), heading is its angle
    h = 1e-4
    numeric = (road.centre(z + h) - road.centre(z - h)) / (2 * h)
    np.testing.assert_allclose(numeric, road.slope(z), atol=1e-6)
    np.testing.assert_allclose(np.tan(road.heading(z)), road.slope(z), atol=1e-12)
    heading = road.heading(z)
    assert np.abs(heading).max() <= 0.6 + 1e-12 and np.ptp(heading) > 0.6
    assert np.abs(np.diff(heading)).max() < 0.03 * 0.1 + 1e-12  # no kinks: at most the bend rate
    assert road.centre(np.float32(10.0)).dtype == np.float32  # keeps the renderer's float32
    flat = bend_road(np.random.default_rng(0), -100.0, 400.0, 0.0)
    assert isinstance(flat, BendRoad) and np.all(flat.centre(z) == 0)


def test_varied_lane_changes_keep_clear_of_cars():
    config = SynthConfig.preset("demo", train_sequences=16, ego_motion="varied")
    kerbside = 0
    for i in range(16):
        scene = sequence_scene(config, "train", i)
        cam = scene.camera.centres
        lat = cam[:, 0] - scene.road.centre(cam[:, 2])
        kerbside += int((lat > 2.75).sum())
        assert lat.min() > -2.3 and lat.max() < PARKING + 0.4
        left = lat < 0.75
        for m in scene.movers:
            if m.label == ONCOMING:  # the camera pulls out only when the oncoming lane is clear
                gap = m.z - cam[:, 2]
                assert not (left & (gap > -10) & (gap < 60)).any()
            else:  # never inside a car
                x = scene.road.centre(m.z) + m.lat
                assert (np.hypot(x - cam[:, 0], m.z - cam[:, 2]) > 1.5).all(), (i, m.label)
        parked = scene.static.centre[(scene.static.label == 0) & (scene.static.material == 7)]
        parked_lat = parked[:, 0] - scene.road.centre(parked[:, 2])
        for x_lat, z in zip(parked_lat, parked[:, 2], strict=True):  # the kerbside lane is empty there
            near = np.abs(cam[:, 2] - z) < 3.0
            assert not (near & (np.abs(lat - x_lat) < 1.8)).any(), (i, z)
    assert kerbside > 0


def test_motion_statistics_known_answers():
    n = 20
    line = np.tile(np.eye(4), (n, 1, 1))
    line[:, 2, 3] = 0.8 * np.arange(n)
    s = motion_statistics(line)
    assert s["speed_mean"] == pytest.approx(0.8) and s["speed_cv"] == pytest.approx(0.0, abs=1e-12)
    assert s["rotation_mean_deg"] == pytest.approx(0.0, abs=1e-6) and s["stopped_share"] == 0.0
    assert s["constant_velocity_ate"] == pytest.approx(0.0, abs=1e-12)
    assert s["zero_motion_ate"] > 0.5
    # a circle of radius 50 m driven at 1 m/frame: 1/50 rad per frame, the camera looking along it
    angle = np.arange(n) / 50.0
    circle = np.tile(np.eye(4), (n, 1, 1))
    circle[:, 0, 0] = circle[:, 2, 2] = np.cos(angle)
    circle[:, 0, 2], circle[:, 2, 0] = np.sin(angle), -np.sin(angle)
    circle[:, 0, 3], circle[:, 2, 3] = 50 * (1 - np.cos(angle)), 50 * np.sin(angle)
    s = motion_statistics(circle)
    assert s["rotation_mean_deg"] == pytest.approx(np.degrees(1 / 50), rel=1e-9)
    assert s["rotation_max_deg"] == pytest.approx(np.degrees(1 / 50), rel=1e-9)
    assert s["speed_mean"] == pytest.approx(100 * np.sin(0.01), rel=1e-9) and s["constant_velocity_ate"] > 0.01
    # half the frames standing still
    stop = line.copy()
    stop[10:, 2, 3] = stop[9, 2, 3]
    s = motion_statistics(stop)
    assert s["stopped_share"] == pytest.approx(10 / 19) and s["speed_cv"] > 0.9
    table = format_motion_table({"test/000": s})
    assert table.count("\n") == 2 and "| test/000 |" in table and "53%" in table
    with pytest.raises(ValueError, match=r"\[N, 4, 4\] with N >= 5"):
        motion_statistics(line[:3])


KITTI_07 = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti_odom_sample" / "poses" / "07.txt"


@pytest.mark.skipif(not KITTI_07.is_file(), reason="the shared KITTI odometry sample is not here")
def test_motion_statistics_of_kitti_07_agree_with_the_issue_figures():
    """Issue 31 measured frames 0-159 of KITTI 07 on its own: 0.57 +- 0.23 m/frame, 1.25 degrees per
    frame on average and 3.5 at most, constant velocity 0.0454."""
    from dipe.data.calib import read_poses

    s = motion_statistics(read_poses(KITTI_07)[:160])
    assert s["speed_mean"] == pytest.approx(0.57, abs=0.005)
    assert s["speed_cv"] * s["speed_mean"] == pytest.approx(0.23, abs=0.005)
    assert s["rotation_mean_deg"] == pytest.approx(1.25, abs=0.01)
    assert s["rotation_max_deg"] == pytest.approx(3.46, abs=0.05)
    assert s["constant_velocity_ate"] == pytest.approx(0.0454, abs=5e-4)


def test_dataset_json_records_the_motion(tmp_path):
    config = SynthConfig.preset("tiny", width=32, height=32, test_frames=6, ego_motion="varied")
    meta_path = generate(tmp_path / "out", config, progress=False) / "dataset.json"
    meta = json.loads(meta_path.read_text())
    assert meta["ego_motion"] == "varied" and meta["parameters"]["ego_motion"] == "varied"
    stats = meta["motion_statistics"]
    assert set(stats) == {"train", "test"}  # val has 4 frames, shorter than a snippet
    assert stats["test"]["000"]["frames"] == 6
    assert stats["test"]["000"]["speed_mean"] == pytest.approx(
        motion_statistics(sequence_scene(config, "test", 0).camera.poses())["speed_mean"], abs=1e-5
    )


@pytest.mark.parametrize("value", ["sideways", "", 1, None])
def test_bad_ego_motion_is_one_error(value, tmp_path):
    with pytest.raises(ValueError, match="synth ego_motion must be one of varied, straight, parked, got"):
        generate(tmp_path / "out", SynthConfig.preset("tiny", ego_motion=value))
    assert not (tmp_path / "out").exists()


def test_bad_ego_motion_on_the_command_line(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path / "x"), "--synth.ego_motion", "zigzag"]) == 2
    err = capsys.readouterr().err
    assert "ego_motion must be one of varied, straight, parked, got 'zigzag'" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
