"""One procedurally built street: road, buildings, street furniture, parked and moving cars, and the
camera's path through it. Everything is drawn from one random generator, so a sequence is a pure
function of its seed.

World frame (metres): x right, y down, z forward along the road; the road surface is ``y = 0``. The road
centre line is ``x = road.centre(z)``; the lateral offset of a point is ``lat = x - road.centre(z)``
(positive to the right). The ego lane is at ``lat = +LANE``, the oncoming lane at ``lat = -LANE``.

Why this file is long: road, buildings, cars and camera path are placed by one builder from one random
generator, and their rules refer to each other (cars on the road's lanes, the camera in the ego lane), so
the whole street is read in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dipe.synth.config import SynthConfig, oncoming_interval
from dipe.synth.motion import Drive, varied_drive

# Cross-section of the street (lateral offsets in metres).
LANE = 1.75  # lane centre
PARKING = 4.6  # parked-car lane centre
KERB = 5.8  # kerb line (road half width)
KERB_HEIGHT = 0.12
PAVEMENT = 3.0  # pavement width beyond the kerb
BUILDING_LINE = KERB + PAVEMENT

# Primitive kinds
BOX, CYLINDER, SPHERE = 0, 1, 2

# Materials
(
    SKY,
    ROAD,
    PAVE,
    KERB_STONE,
    VERGE,
    FACADE,
    BACKDROP,
    CAR_BODY,
    CAR_GLASS,
    CAR_CHASSIS,
    POLE,
    TRUNK,
    FOLIAGE,
) = range(13)

# Motion labels (the format's contract)
STATIC, SAME_DIRECTION, ONCOMING, OTHER_MOVER = 0, 1, 2, 3


@dataclass(frozen=True)
class Road:
    """Centre line ``x = sum_k a_k sin(w_k z + p_k)``: straight when there are no terms."""

    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray

    def centre(self, z: np.ndarray | float) -> np.ndarray:
        z = np.asarray(z)
        out = np.zeros_like(z, dtype=z.dtype if z.dtype.kind == "f" else np.float64)
        for a, w, p in zip(self.amplitudes, self.frequencies, self.phases, strict=True):
            out = out + a * np.sin(w * z + p)
        return out

    def slope(self, z: np.ndarray | float) -> np.ndarray:
        z = np.asarray(z)
        out = np.zeros_like(z, dtype=z.dtype if z.dtype.kind == "f" else np.float64)
        for a, w, p in zip(self.amplitudes, self.frequencies, self.phases, strict=True):
            out = out + a * w * np.cos(w * z + p)
        return out

    def heading(self, z: np.ndarray | float) -> np.ndarray:
        return np.arctan(self.slope(z))


@dataclass
class Primitives:
    """A flat list of primitives (struct of arrays, world frame, float64).

    ``half``: box half extents (local x, y, z); cylinder ``(r, half height, r)``; sphere ``(r, r, r)``.
    ``yaw``: rotation about y; a box's local z axis points along ``(sin yaw, 0, cos yaw)``.
    """

    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    label: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    tint: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    texoff: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))

    def __len__(self) -> int:
        return len(self.kind)

    def select(self, index: np.ndarray) -> Primitives:
        return Primitives(*(getattr(self, f)[index] for f in _PRIM_FIELDS))

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Primitives()
        return Primitives(*(np.concatenate([getattr(p, f) for p in parts]) for f in _PRIM_FIELDS))


_PRIM_FIELDS = ("kind", "centre", "half", "yaw", "material", "label", "tint", "texoff")


class _Builder:
    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, kind, centre, half, yaw, material, label, tint, texoff) -> None:
        self.rows.append((kind, centre, half, yaw, material, label, tint, texoff))

    def build(self) -> Primitives:
        if not self.rows:
            return Primitives()
        cols = list(zip(*self.rows, strict=True))
        return Primitives(
            kind=np.asarray(cols[0], np.int8),
            centre=np.asarray(cols[1], np.float64).reshape(-1, 3),
            half=np.asarray(cols[2], np.float64).reshape(-1, 3),
            yaw=np.asarray(cols[3], np.float64),
            material=np.asarray(cols[4], np.int16),
            label=np.asarray(cols[5], np.uint8),
            tint=np.asarray(cols[6], np.float32).reshape(-1, 3),
            texoff=np.asarray(cols[7], np.float32).reshape(-1, 2),
        )


@dataclass(frozen=True)
class Car:
    """A car's body plan (metres) and look; where it is comes from its trajectory."""

    length: float
    width: float
    colour: tuple[float, float, float]
    texoff: tuple[float, float]


def car_boxes(b: _Builder, car: Car, x: float, z: float, yaw: float, label: int, ground: float = 0.0) -> None:
    """Chassis with wheels, body and glass cabin, all sharing the car's yaw."""
    s, c = np.sin(yaw), np.cos(yaw)
    fwd = np.array([s, 0.0, c])
    base = np.array([x, ground, z])
    L, W = car.length, car.width
    # chassis (wheels are painted on it), body, cabin (slightly back of centre)
    b.add(BOX, base + [0, -0.23, 0], (0.48 * W, 0.23, 0.42 * L), yaw, CAR_CHASSIS, label, car.colour, car.texoff)
    b.add(BOX, base + [0, -0.64, 0], (0.5 * W, 0.32, 0.5 * L), yaw, CAR_BODY, label, car.colour, car.texoff)
    b.add(
        BOX,
        base + [0, -1.19, 0] - 0.08 * L * fwd,
        (0.44 * W, 0.23, 0.27 * L),
        yaw,
        CAR_GLASS,
        label,
        car.colour,
        car.texoff,
    )


def _random_car(rng: np.random.Generator) -> Car:
    palette = np.array(
        [
            [0.75, 0.1, 0.08],
            [0.1, 0.2, 0.6],
            [0.85, 0.85, 0.82],
            [0.15, 0.15, 0.16],
            [0.5, 0.52, 0.55],
            [0.1, 0.45, 0.2],
            [0.9, 0.65, 0.1],
            [0.35, 0.2, 0.12],
            [0.55, 0.1, 0.45],
            [0.2, 0.55, 0.7],
        ]
    )
    colour = palette[rng.integers(len(palette))] * rng.uniform(0.8, 1.1)
    return Car(
        length=float(rng.uniform(3.8, 4.8)),
        width=float(rng.uniform(1.7, 1.9)),
        colour=tuple(np.clip(colour, 0, 1).tolist()),
        texoff=tuple(rng.uniform(0, 100, 2).tolist()),
    )


@dataclass(frozen=True)
class CameraPath:
    """Camera centres ``[N, 3]`` and camera-to-world rotations ``[N, 3, 3]`` in the world frame."""

    centres: np.ndarray
    rotations: np.ndarray

    def poses(self) -> np.ndarray:
        """``[N, 4, 4]`` camera-to-world, relative to the first camera (KITTI odometry convention)."""
        T = np.tile(np.eye(4), (len(self.centres), 1, 1))
        T[:, :3, :3] = self.rotations
        T[:, :3, 3] = self.centres
        T0_inv = np.eye(4)
        T0_inv[:3, :3] = T[0, :3, :3].T
        T0_inv[:3, 3] = -T[0, :3, :3].T @ T[0, :3, 3]
        out = T0_inv[None] @ T
        out[0] = np.eye(4)  # exactly, as in KITTI's own files
        return out


@dataclass(frozen=True)
class MovingCar:
    """A car and its trajectory: per frame ``lat``/``z`` along the road (or, when ``crossing``, a lateral
    path across the road at ``z``)."""

    car: Car
    label: int
    z: np.ndarray  # [N] along-road position per frame
    lat: np.ndarray  # [N] lateral offset per frame
    yaw_offset: float  # added to the road heading (pi for oncoming, +-pi/2 crossing)
    crossing: bool = False


@dataclass(frozen=True)
class Scene:
    road: Road
    camera: CameraPath
    static: Primitives
    movers: list[MovingCar]
    sky_seed: float
    z_range: tuple[float, float]

    def primitives_at(self, frame: int) -> Primitives:
        """Static primitives plus every moving car where it is at ``frame``."""
        b = _Builder()
        for m in self.movers:
            z = float(m.z[frame])
            lat = float(m.lat[frame])
            x = float(self.road.centre(z)) + lat
            yaw = float(self.road.heading(z)) + m.yaw_offset
            car_boxes(b, m.car, x, z, yaw, m.label)
        return Primitives.concat([self.static, b.build()])


def _smooth_noise(
    rng: np.random.Generator, t: np.ndarray, amplitude: float, periods: tuple[float, float]
) -> np.ndarray:
    out = np.zeros_like(t, dtype=np.float64)
    for _ in range(2):
        period = rng.uniform(*periods)
        out += np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    return amplitude * out / 2.0


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0] = c
    R[:, 0, 2] = s
    R[:, 1, 1] = 1
    R[:, 2, 0] = -s
    R[:, 2, 2] = c
    return R


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0] = 1
    R[:, 1, 1] = c
    R[:, 1, 2] = -s
    R[:, 2, 1] = s
    R[:, 2, 2] = c
    return R


def _plan_oncoming(rng: np.random.Generator, n: int, cam_z: np.ndarray, fraction: float) -> list[float]:
    """Frames at which a new oncoming car is 42 m ahead, spaced so that about ``fraction`` of the
    frames have one 5-40 m ahead (a car closing at ~2 m/frame stays in that range ~18 frames)."""
    if fraction <= 0:
        return []
    duration = 18.0
    target = min(1.0, 1.12 * fraction)
    mean_gap = duration * (1 - target) / target
    starts = []
    t = -rng.uniform(0, duration + mean_gap)
    while t < n:
        starts.append(t)
        t += duration + rng.uniform(0.6, 1.4) * mean_gap if mean_gap > 0 else duration * rng.uniform(0.5, 0.9)
    return starts


def _lead_distance(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """Distance ahead per frame of a car in the ego lane: 9-42 m, changing by at most 0.15 m/frame."""
    mean = rng.uniform(14.0, 30.0)
    period = rng.uniform(100.0, 300.0)
    amp = rng.uniform(1.0, min(mean - 9.0, 12.0, 0.15 * period / (2 * np.pi)))
    return mean + amp * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))


def _oncoming_car(
    rng: np.random.Generator, config: SynthConfig, start: float, t: np.ndarray, cam_z: np.ndarray
) -> MovingCar:
    """A car in the oncoming lane that is 42 m ahead of the camera at (fractional) frame ``start``."""
    v = rng.uniform(0.7, 1.3)
    ego_speed = 0.0 if config.ego_motion == "parked" else config.speed  # before the first frame and after the last
    z_start = (
        float(
            np.interp(
                start,
                t,
                cam_z,
                left=cam_z[0] + start * ego_speed,
                right=cam_z[-1] + (start - t[-1]) * ego_speed,
            )
        )
        + 42.0
    )
    return MovingCar(_random_car(rng), ONCOMING, z_start - v * (t - start), np.full(len(t), -LANE), np.pi)


def _crossing_car(rng: np.random.Generator, zc: float, tc: float, t: np.ndarray) -> MovingCar:
    """A car crossing the road through the side street at ``zc``, on the centre line at frame ``tc``."""
    direction = 1.0 if rng.random() < 0.5 else -1.0
    v = rng.uniform(0.5, 0.9)
    return MovingCar(
        _random_car(rng),
        OTHER_MOVER,
        np.full(len(t), zc),
        direction * v * (t - tc),
        direction * np.pi / 2,
        crossing=True,
    )


# Extra traffic keeps its cars apart: oncoming cars at least this far from each other while in view,
# cars in the ego lane at least this far behind the one ahead, crossing cars on one side street at
# least this many frames apart.
_MIN_GAP_M = 7.0
_VIEW_M = (-10.0, 160.0)
_MIN_CROSSING_FRAMES = 25.0


def _scale_traffic(
    config: SynthConfig,
    rng: np.random.Generator,
    t: np.ndarray,
    cam_z: np.ndarray,
    lead: MovingCar | None,
    oncoming: list[tuple[float, MovingCar]],
    crossing: list[tuple[float, MovingCar]],
    crossings: list[float],
) -> tuple[list[MovingCar], list[float]]:
    """The movers at ``config.traffic`` != 1 and the side streets they need.

    Below 1 each car of the traffic-1 plan is kept with probability ``traffic``. Above 1 the plan is
    kept and ``traffic - 1`` times its expected number of cars of each class is added: same-direction
    cars as a convoy ahead in the ego lane, oncoming cars at random times (redrawn while they would come
    within ``_MIN_GAP_M`` of another oncoming car in view), crossing cars through the existing side
    streets or new ones. Expected cars of every class are ``traffic`` times those of traffic 1.
    """
    traffic = float(config.traffic)
    n = len(t)
    if traffic < 1.0:
        keep = [m for m in [lead] + [m for _, m in oncoming] + [m for _, m in crossing] if m is not None]
        return [m for m in keep if rng.random() < traffic], crossings
    extra = traffic - 1.0
    # same direction: a convoy in the ego lane, each car 10-25 m (at least _MIN_GAP_M) ahead of the last
    convoy: list[MovingCar] = [lead] if lead is not None else []
    for _ in range(rng.poisson(config.lead_car_probability * extra)):
        if not convoy:
            d = _lead_distance(rng, t)
        else:
            ahead = convoy[-1].z - cam_z
            gap_mean = rng.uniform(10.0, 25.0)
            amp = rng.uniform(0.0, gap_mean - _MIN_GAP_M)
            d = ahead + gap_mean + amp * np.sin(2 * np.pi * t / rng.uniform(100.0, 300.0) + rng.uniform(0, 2 * np.pi))
        lat = LANE + (0.0 if not convoy else rng.uniform(-0.7, 0.7))
        convoy.append(MovingCar(_random_car(rng), SAME_DIRECTION, cam_z + d, np.full(n, lat), 0.0))
    # oncoming: a Poisson process of extra start times at (traffic - 1) times the plan's rate
    cars = [m for _, m in oncoming]
    interval = oncoming_interval(config.oncoming_fraction)
    if np.isfinite(interval):
        t_lo = -interval
        for _ in range(rng.poisson(extra * (n - t_lo) / interval)):
            for _attempt in range(30):
                car = _oncoming_car(rng, config, float(rng.uniform(t_lo, n)), t, cam_z)
                in_view = (car.z - cam_z > _VIEW_M[0]) & (car.z - cam_z < _VIEW_M[1])
                if all(np.abs(car.z - other.z)[in_view].min(initial=np.inf) >= _MIN_GAP_M for other in cars):
                    cars.append(car)
                    break
    # crossing: `traffic - 1` more copies of the plan's process (the last one thinned to the fraction),
    # each car through a side street of the plan or an earlier copy (at another time) or a new one
    streets = {zc: [tc] for zc, (tc, _) in zip(crossings, crossing, strict=True)}
    crossers = [m for _, m in crossing]
    copies = int(np.ceil(extra))
    for copy in range(copies):
        keep = 1.0 if copy < copies - 1 or extra == copies else extra - (copies - 1)
        local: list[float] = []
        for _ in range(rng.poisson(config.crossing_rate * n / 100.0) if config.crossing_rate > 0 else 0):
            for _attempt in range(20):
                tc = rng.uniform(0, n - 1)
                ahead = rng.uniform(12.0, 40.0)
                if all(abs(ahead - float(np.interp(tc, t, m.z - cam_z))) > _MIN_GAP_M for m in convoy):
                    break
            else:
                continue
            zc = float(np.interp(tc, t, cam_z)) + ahead
            if any(abs(zc - other) < 30 for other in local):
                continue
            local.append(zc)
            if rng.random() >= keep:
                continue
            near = [s for s in streets if abs(zc - s) < 30]
            if near:
                zc = near[0]
                if any(abs(tc - other) < _MIN_CROSSING_FRAMES for other in streets[zc]):
                    continue
            streets.setdefault(zc, []).append(tc)
            crossers.append(_crossing_car(rng, zc, tc, t))
    return convoy + cars + crossers, list(streets)


def build_scene(
    config: SynthConfig,
    n_frames: int,
    rng: np.random.Generator,
    traffic_rng: np.random.Generator | None = None,
    motion_rng: np.random.Generator | None = None,
) -> Scene:
    """Lay out one street and the camera's drive along it; ``traffic_rng`` draws what a traffic other
    than 1 changes (default: the first child of ``rng``'s seed sequence), ``motion_rng`` the road and
    the camera of ``ego_motion: varied`` (default: ``rng``)."""
    if config.ego_motion == "varied":
        drive = varied_drive(
            motion_rng if motion_rng is not None else rng,
            n_frames,
            config.speed,
            config.curvature,
            config.camera_height,
            LANE,
            PARKING,
        )
        t = np.arange(n_frames, dtype=np.float64)
        return _street(config, n_frames, rng, traffic_rng, drive.road, _drive_camera(drive), drive.z, t, drive)
    if config.ego_motion == "parked":
        road, camera, z, t = _parked_camera(config, n_frames)
    else:
        road, camera, z, t = _straight_camera(config, n_frames, rng)
    return _street(config, n_frames, rng, traffic_rng, road, camera, z, t, None)


def _parked_camera(config: SynthConfig, n_frames: int):
    """Road and camera of ``ego_motion: parked``: a straight road and one pose for every frame (no wobble:
    a camera that stands still has no parallax at all, which is what the data check must recognise)."""
    road = Road(np.zeros(0), np.zeros(0), np.zeros(0))
    t = np.arange(n_frames, dtype=np.float64)
    z = np.zeros(n_frames)
    centres = np.tile([LANE, -config.camera_height, 0.0], (n_frames, 1))
    rotations = np.repeat(np.eye(3)[None], n_frames, axis=0)
    return road, CameraPath(centres, rotations), z, t


def _drive_camera(drive: Drive) -> CameraPath:
    """The camera of a varied drive (:func:`dipe.synth.motion.varied_drive`)."""
    centres = np.stack([drive.road.centre(drive.z) + drive.lat, -drive.height, drive.z], axis=1)
    return CameraPath(centres, _rot_y(drive.yaw) @ _rot_x(drive.pitch))


def _straight_camera(config: SynthConfig, n_frames: int, rng: np.random.Generator):
    """Road and camera of ``ego_motion: straight``: the draws and bytes the benchmark always had."""
    # --- road
    if config.curvature > 0 and rng.random() < 0.75:
        k = 2
        wavelengths = rng.uniform(250.0, 600.0, k)
        w = 2 * np.pi / wavelengths
        max_slope = 0.07 * config.curvature * rng.uniform(0.4, 1.0)  # per term; both together <= ~8 degrees
        road = Road(max_slope / w, w, rng.uniform(0, 2 * np.pi, k))
    else:
        road = Road(np.zeros(0), np.zeros(0), np.zeros(0))

    # --- camera: about config.speed metres per frame, small yaw/pitch/height wobble
    t = np.arange(n_frames, dtype=np.float64)
    speed = config.speed * (1.0 + _smooth_noise(rng, t, 0.15, (40.0, 160.0)))
    z = np.concatenate([[0.0], np.cumsum(speed[:-1])])
    lat = LANE + _smooth_noise(rng, t, 0.12, (30.0, 120.0))
    yaw = road.heading(z) + _smooth_noise(rng, t, 0.012, (15.0, 60.0))
    pitch = _smooth_noise(rng, t, 0.008, (8.0, 40.0))
    height = config.camera_height + _smooth_noise(rng, t, 0.01, (5.0, 20.0))
    centres = np.stack([road.centre(z) + lat, -height, z], axis=1)
    rotations = _rot_y(yaw) @ _rot_x(pitch)
    return road, CameraPath(centres, rotations), z, t


def _street(
    config: SynthConfig,
    n_frames: int,
    rng: np.random.Generator,
    traffic_rng: np.random.Generator | None,
    road,
    camera: CameraPath,
    z: np.ndarray,
    t: np.ndarray,
    drive: Drive | None,
) -> Scene:
    """Movers and the static street around the camera's drive; a varied ``drive`` gives way to the
    oncoming cars (:func:`_yield_to_oncoming`) and keeps the crossing cars out of its way."""
    z_lo, z_hi = float(z[0]) - 40.0, float(z[-1]) + 260.0

    # --- moving cars. The traffic-1 plan is drawn from `rng` whatever `config.traffic` is, so that the
    # street and, at traffic 1, every byte stay what they always were; another traffic thins (< 1) or
    # adds to (> 1) these cars with draws from a generator of its own (`_scale_traffic`).
    lead: MovingCar | None = None
    lead_distance = np.full(n_frames, np.inf)
    if rng.random() < config.lead_car_probability:
        # distance 9-42 m, changing by at most 0.15 m/frame: the lead car keeps near the ego speed
        # a varied drive stops: the lead car's distance is a function of the road driven, so it stops too
        d = _lead_distance(rng, t if drive is None else z / config.speed)
        lead_distance = d
        lead = MovingCar(_random_car(rng), SAME_DIRECTION, z + d, np.full(n_frames, LANE), 0.0)
    oncoming: list[tuple[float, MovingCar]] = []
    for start in _plan_oncoming(rng, n_frames, z, config.oncoming_fraction):
        oncoming.append((start, _oncoming_car(rng, config, start, t, z)))
    crossing: list[tuple[float, MovingCar]] = []
    crossings: list[float] = []
    n_cross = rng.poisson(config.crossing_rate * n_frames / 100.0) if config.crossing_rate > 0 else 0
    for _ in range(n_cross):
        for _attempt in range(20):
            tc = rng.uniform(0, n_frames - 1)
            ahead = rng.uniform(12.0, 40.0)
            ld = float(np.interp(tc, t, lead_distance)) if np.isfinite(lead_distance).all() else np.inf
            if abs(ahead - ld) > 7.0:
                break
        else:
            continue
        zc = float(np.interp(tc, t, z)) + ahead
        if any(abs(zc - other) < 30 for other in crossings):
            continue
        crossings.append(zc)
        crossing.append((tc, _crossing_car(rng, zc, tc, t)))
    if drive is not None:  # the lane changes give way to the traffic-1 plan: the same drive at any traffic
        drive = _yield_to_oncoming(drive, [m for _, m in oncoming])
        camera = _drive_camera(drive)
    if config.traffic == 1.0:
        movers = ([lead] if lead is not None else []) + [m for _, m in oncoming] + [m for _, m in crossing]
    else:
        extra = traffic_rng if traffic_rng is not None else rng.spawn(1)[0]
        movers, crossings = _scale_traffic(config, extra, t, z, lead, oncoming, crossing, crossings)
    if drive is not None:
        movers = _clear_of_the_camera(movers, road, camera, drive)

    # --- static street
    b = _Builder()
    streets = [(zc - 7.0, zc + 7.0) for zc in crossings]

    def free(z0: float, z1: float) -> bool:
        return all(z1 < lo or z0 > hi for lo, hi in streets)

    facade_palette = np.array(
        [
            [0.72, 0.62, 0.5],
            [0.6, 0.35, 0.28],
            [0.8, 0.78, 0.72],
            [0.55, 0.55, 0.58],
            [0.7, 0.55, 0.35],
            [0.45, 0.4, 0.38],
            [0.82, 0.7, 0.55],
            [0.5, 0.58, 0.62],
        ]
    )
    for side in (-1.0, 1.0):
        zz = z_lo
        while zz < z_hi:
            if rng.random() < 0.22:  # gap, with a building further back
                gap = rng.uniform(5.0, 15.0)
                zc = zz + gap / 2
                if free(zz, zz + gap):
                    depth, lat_c = rng.uniform(10, 20), side * rng.uniform(22.0, 35.0)
                    b.add(
                        BOX,
                        (road.centre(zc) + lat_c, -rng.uniform(4, 10), zc),
                        (depth / 2, 0, rng.uniform(6, 14)),
                        road.heading(zc),
                        BACKDROP,
                        STATIC,
                        facade_palette[rng.integers(len(facade_palette))] * 0.9,
                        rng.uniform(0, 200, 2),
                    )
                    # height half set below (boxes stand on the ground)
                    b.rows[-1] = _stand(b.rows[-1])
                zz += gap
                continue
            length = rng.uniform(8.0, 28.0)
            if not free(zz, zz + length):
                zz += 2.0
                continue
            depth = rng.uniform(8.0, 16.0)
            height = rng.uniform(5.0, 22.0)
            setback = rng.uniform(0.0, 1.5)
            zc = zz + length / 2
            lat_c = side * (BUILDING_LINE + setback + depth / 2)
            tint = facade_palette[rng.integers(len(facade_palette))] * rng.uniform(0.85, 1.1)
            b.add(
                BOX,
                (road.centre(zc) + lat_c, -height / 2 - KERB_HEIGHT, zc),
                (depth / 2, height / 2, length / 2),
                road.heading(zc),
                FACADE,
                STATIC,
                np.clip(tint, 0, 1),
                rng.uniform(0, 200, 2),
            )
            zz += length + rng.uniform(0.0, 1.0)
        # street lamps
        zz = z_lo + rng.uniform(0, 20)
        while zz < z_hi:
            if free(zz - 1, zz + 1):
                lat_c = side * (KERB + 0.45)
                b.add(
                    CYLINDER,
                    (road.centre(zz) + lat_c, -3.25 - KERB_HEIGHT, zz),
                    (0.09, 3.25, 0.09),
                    0.0,
                    POLE,
                    STATIC,
                    (0.45, 0.47, 0.5),
                    rng.uniform(0, 100, 2),
                )
                b.add(
                    BOX,
                    (road.centre(zz) + lat_c - side * 0.6, -6.4 - KERB_HEIGHT, zz),
                    (0.7, 0.08, 0.16),
                    road.heading(zz),
                    POLE,
                    STATIC,
                    (0.35, 0.36, 0.38),
                    rng.uniform(0, 100, 2),
                )
            zz += rng.uniform(22.0, 34.0)
        # trees
        zz = z_lo + rng.uniform(0, 10)
        while zz < z_hi:
            if rng.random() < 0.6 and free(zz - 2, zz + 2):
                lat_c = side * (KERB + 1.9)
                trunk = rng.uniform(2.2, 3.2)
                r = rng.uniform(1.1, 1.8)
                x = road.centre(zz) + lat_c
                b.add(
                    CYLINDER,
                    (x, -trunk / 2 - KERB_HEIGHT, zz),
                    (0.14, trunk / 2, 0.14),
                    0.0,
                    TRUNK,
                    STATIC,
                    (0.35, 0.25, 0.18),
                    rng.uniform(0, 100, 2),
                )
                green = np.array([0.22, 0.42, 0.15]) * rng.uniform(0.7, 1.2)
                b.add(
                    SPHERE,
                    (x, -trunk - 0.6 * r - KERB_HEIGHT, zz),
                    (r, r, r),
                    0.0,
                    FOLIAGE,
                    STATIC,
                    np.clip(green, 0, 1),
                    rng.uniform(0, 100, 2),
                )
            zz += rng.uniform(9.0, 18.0)
        # parked cars
        zz = z_lo + rng.uniform(0, 8)
        while zz < z_hi:
            car = _random_car(rng)
            # (a varied drive's lane change to the kerbside lane finds it empty)
            kerbside = drive is not None and side > 0 and drive.kerbside(zz - 4, zz + 4)
            if rng.random() < 0.45 and free(zz - 3, zz + 3) and not kerbside:
                lat_c = side * PARKING
                car_boxes(
                    b,
                    car,
                    float(road.centre(zz) + lat_c),
                    zz,
                    float(road.heading(zz)) + (np.pi if side < 0 else 0),
                    STATIC,
                )
            zz += car.length + rng.uniform(1.5, 9.0)

    return Scene(road, camera, b.build(), movers, float(rng.uniform(0, 1000)), (z_lo, z_hi))


# A lane change into the oncoming lane happens only if no oncoming car is this near (metres behind,
# ahead) while the camera is out of its lane; otherwise the camera stays in its lane.
_CLEAR_FOR_LANE_CHANGE = (-10.0, 60.0)


def _yield_to_oncoming(drive: Drive, movers: list[MovingCar]) -> Drive:
    """The drive without the lane changes to the left that would meet an oncoming car (the traffic has
    priority, so the oncoming cars of the plan stay what they are)."""
    away = drive.away_by_change()
    if not len(away):
        return drive
    lo, hi = _CLEAR_FOR_LANE_CHANGE
    blocked = np.zeros(len(away), dtype=bool)
    right = drive.lanes.widths > 0
    for m in movers:
        if m.label == ONCOMING:
            gap = m.z - drive.z
            blocked |= (away & ((gap > lo) & (gap < hi))[None]).any(1)
    return drive.keep(right | ~blocked)


def _clear_of_the_camera(movers: list[MovingCar], road, camera: CameraPath, drive: Drive) -> list[MovingCar]:
    """The movers of a varied drive: no oncoming car added by a traffic above 1 where the camera is in
    the oncoming lane, no crossing car where the camera drives (it can stop and speed up, so the plan's
    timing does not keep them apart), and crossing cars turned along their side street (which runs
    along x, at an angle to a bend)."""
    cam_z = drive.z
    cam_lat = camera.centres[:, 0] - road.centre(cam_z)
    left = drive.lanes.offset(cam_z)[0] < -1.0
    lo, hi = _CLEAR_FOR_LANE_CHANGE
    out = []
    for m in movers:
        if m.label == ONCOMING:
            gap = m.z - cam_z
            if (left & (gap > lo) & (gap < hi)).any():
                continue
        elif m.crossing:
            along = np.abs(m.z - cam_z) < 0.5 * m.car.width + 1.5
            if (along & (np.abs(m.lat - cam_lat) < 0.5 * m.car.length + 1.5)).any():
                continue
            m = replace(m, yaw_offset=m.yaw_offset - float(road.heading(m.z[0])))
        out.append(m)
    return out


def _stand(row: tuple) -> tuple:
    """Make a backdrop box stand on the ground: its centre y is minus its half height."""
    kind, centre, half, yaw, material, label, tint, texoff = row
    hy = -centre[1]
    centre = (centre[0], -hy - KERB_HEIGHT, centre[2])
    half = (half[0], hy, half[2])
    return (kind, centre, half, yaw, material, label, tint, texoff)
