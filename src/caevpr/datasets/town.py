"""The embedded default dataset: a synthetic town driven four times under the paper's conditions.

A smoke-test world that exercises every stage offline, not a benchmark. A grid of streets lined with
textured facades, trees, street lamps, road markings and parked cars is rendered by vectorised ray
casting (one ray per image column against the facades, per-pixel ground and sky, objects as
depth-tested sprites). Every traversal drives the same route with its own lateral offset, heading
jitter, parked and moving cars and GPS noise, under one condition: sun/cloud, night (dark sky, lit
windows and street lamps, sensor noise, low exposure), autumn (foliage colours, wet road) or snow
(white ground and trees, low contrast). Output is the RobotCar SDK layout (Bayer GBRG PNGs named by
timestamp plus gps/ins.csv), so the same reader reads it as a real download.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..run.atomic import atomic_dir
from ..run.progress import progress
from .images import mosaic_gbrg
from .robotcar import IMAGE_DIR, INS_FILE, write_ins

CAMERA_HEIGHT = 1.6  # metres
HFOV_DEG = 66.0  # horizontal field of view (the RobotCar Bumblebee's centre camera is about 66 degrees)
VIEW_M = 160.0  # facades and objects further away are not drawn
SIDEWALK_M = 2.6
UTM_ORIGIN = (620_000.0, 5_735_000.0)  # easting, northing: somewhere in zone 30U
SPEED_MPS = 7.0


# ------------------------------------------------------------------------------------- noise helpers

def _hash(*ints) -> np.ndarray:
    """A vectorised integer hash to [0, 1): the same inputs always give the same value."""
    h = np.uint32(2166136261)
    for k, v in enumerate(ints):
        h = _mix(h, v, k)
    return _unit(h)


def _mix(h, v, k: int):
    """One step of `_hash`: fold the k-th input `v` into the state `h` (uint32)."""
    v = np.asarray(v)
    v = (v if v.dtype.kind in "iu" else v.astype(np.int64)).astype(np.uint32)  # floats via int64: wraps negatives
    v *= np.uint32((0x9E3779B1 + 0x632BE5AB * k) & 0xFFFFFFFF)
    h = np.bitwise_xor(h, v, out=v if v.ndim else None)  # in place: these arrays are a frame's size
    h *= np.uint32(16777619)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    return h


def _unit(h) -> np.ndarray:
    return (h >> np.uint32(8)).astype(np.float32) / np.float32(1 << 24)


def _value_noise(x, y, seed: int) -> np.ndarray:
    """Smooth noise in [0, 1) on a unit lattice, bilinearly interpolated with a smoothstep."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    xi, yi = x0.astype(np.int64), y0.astype(np.int64)
    h0 = np.uint32(2166136261)
    left, right = _mix(h0, xi, 0), _mix(h0, xi + 1, 0)  # _hash(x, y, seed) of the four corners, x folded once per column
    a, b = (_unit(_mix(_mix(h, yi, 1), seed, 2)) for h in (left, right))
    c, d = (_unit(_mix(_mix(h, yi + 1, 1), seed, 2)) for h in (left, right))
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _fbm(x, y, seed: int, octaves: int = 3) -> np.ndarray:
    total, amp, norm = 0.0, 1.0, 0.0
    for o in range(octaves):
        total = total + amp * _value_noise(x * 2**o, y * 2**o, seed + 17 * o)
        norm += amp
        amp *= 0.5
    return total / norm


# ------------------------------------------------------------------------------------- conditions

@dataclass(frozen=True)
class Look:
    """How one condition looks: light, sky, foliage, ground and sensor."""

    sky_top: tuple
    sky_horizon: tuple
    clouds: float  # cloud cover 0..1
    ambient: float  # diffuse light on surfaces
    sun: float  # strength of directional shading
    foliage: tuple  # crown colours to mix
    snow: float  # snow cover on ground, trees and cars
    wet: float  # wet-road darkening and sky reflection
    night: bool
    exposure: float
    noise: float  # sensor noise (std, in [0, 1] units after exposure)
    fog_m: float
    desaturate: float


LOOKS = {
    "sun_cloud": Look((0.28, 0.45, 0.80), (0.70, 0.80, 0.92), 0.45, 0.75, 0.45,
                      ((0.20, 0.42, 0.15), (0.28, 0.50, 0.18), (0.16, 0.34, 0.12)), 0.0, 0.0, False, 1.0, 0.01, 420.0, 0.0),
    "night": Look((0.24, 0.20, 0.17), (0.36, 0.27, 0.19), 0.0, 0.22, 0.0,
                  ((0.10, 0.16, 0.08), (0.12, 0.18, 0.09), (0.08, 0.12, 0.06)), 0.0, 0.0, True, 0.85, 0.035, 200.0, 0.3),
    "autumn": Look((0.58, 0.60, 0.64), (0.78, 0.78, 0.78), 0.8, 0.70, 0.15,
                   ((0.80, 0.42, 0.10), (0.70, 0.20, 0.08), (0.85, 0.65, 0.15)), 0.0, 0.7, False, 0.95, 0.015, 260.0, 0.1),
    "snow": Look((0.80, 0.82, 0.86), (0.92, 0.92, 0.93), 1.0, 0.85, 0.08,
                 ((0.90, 0.92, 0.95), (0.78, 0.80, 0.82), (0.85, 0.87, 0.90)), 0.9, 0.0, False, 1.0, 0.015, 160.0, 0.45),
}


# ------------------------------------------------------------------------------------- the world

@dataclass(frozen=True)
class World:
    """Everything fixed about the town: streets, facades, trees, lamps, parking spots and the route."""

    block_m: float
    street_m: float
    seg_p0: np.ndarray  # (S, 2) facade start
    seg_p1: np.ndarray  # (S, 2) facade end
    seg_normal: np.ndarray  # (S, 2) unit normal pointing at the street
    seg_height: np.ndarray  # (S,)
    seg_colour: np.ndarray  # (S, 3)
    seg_floor: np.ndarray  # (S,) floor height
    seg_pitch: np.ndarray  # (S,) window pitch
    seg_style: np.ndarray  # (S,) integer style id
    trees: np.ndarray  # (T, 3) x, y, size
    lamps: np.ndarray  # (L, 2)
    parking: np.ndarray  # (P, 3) x, y, spot id
    park_blocks: np.ndarray  # (K, 2) block indices that are parks
    route: np.ndarray  # (R, 2) polyline of street-centre vertices
    seed: int

    @property
    def road_half(self) -> float:
        return self.street_m / 2 - SIDEWALK_M

    def route_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.route, axis=0), axis=1).sum())


def _route_walk(rng: np.random.Generator, n_nodes: int, length_m: float, block_m: float) -> np.ndarray:
    """A random walk over interior street intersections that never drives the same street twice."""
    need = int(np.ceil(length_m / block_m)) + 1
    moves = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)])
    for _ in range(2000):
        node = np.array([rng.integers(1, n_nodes - 1), rng.integers(1, n_nodes - 1)])
        path, used, heading = [node.copy()], set(), int(rng.integers(4))
        while len(path) <= need:
            options = []
            for k in (heading, (heading + 1) % 4, (heading + 3) % 4):
                nxt = node + moves[k]
                edge = tuple(sorted((tuple(node), tuple(nxt))))
                if 1 <= nxt[0] <= n_nodes - 2 and 1 <= nxt[1] <= n_nodes - 2 and edge not in used:
                    options.append((k, nxt, edge))
            if not options:
                break
            weights = np.array([2.5 if k == heading else 1.0 for k, _, _ in options])
            k, nxt, edge = options[rng.choice(len(options), p=weights / weights.sum())]
            used.add(edge)
            node, heading = nxt, k
            path.append(node.copy())
        if len(path) > need:
            return np.asarray(path, dtype=float) * block_m
    raise ValueError(f"could not lay a {length_m} m route without repeating a street; use more demo.blocks")


def build_world(seed: int, blocks: int, block_m: float, street_m: float, route_m: float) -> World:
    """Lay out the town deterministically from `seed`."""
    rng = np.random.default_rng(seed)
    hw = street_m / 2
    p0, p1, normal, height, colour, floor_h, pitch, style = ([] for _ in range(8))
    trees, lamps, parking, parks = [], [], [], []
    palette = np.array([
        (0.62, 0.36, 0.28), (0.72, 0.66, 0.55), (0.55, 0.55, 0.58), (0.80, 0.76, 0.66), (0.45, 0.30, 0.25),
        (0.70, 0.58, 0.42), (0.60, 0.65, 0.68), (0.85, 0.82, 0.75), (0.50, 0.42, 0.36), (0.76, 0.52, 0.38),
    ])
    for i in range(blocks):
        for j in range(blocks):
            x0, y0 = i * block_m + hw, j * block_m + hw
            side = block_m - 2 * hw
            if rng.random() < 0.12 and 0 < i < blocks - 1 and 0 < j < blocks - 1:
                parks.append((i, j))
                n_trees = int(side * side / 120)
                trees += [(x0 + rng.uniform(3, side - 3), y0 + rng.uniform(3, side - 3), rng.uniform(0.9, 1.6)) for _ in range(n_trees)]
                continue
            corners = [(x0, y0), (x0 + side, y0), (x0 + side, y0 + side), (x0, y0 + side)]
            for k in range(4):
                a, b = np.array(corners[k]), np.array(corners[(k + 1) % 4])
                direction = (b - a) / side
                outward = np.array([direction[1], -direction[0]])
                pos = 0.0
                while pos < side - 1e-6:
                    w = min(rng.uniform(8.0, 22.0), side - pos)
                    if side - pos - w < 6.0:
                        w = side - pos
                    p0.append(a + direction * pos)
                    p1.append(a + direction * (pos + w))
                    normal.append(outward)
                    height.append(rng.uniform(4.0, 8.0) if rng.random() < 0.2 else rng.uniform(8.0, 36.0))
                    colour.append(np.clip(palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.15), 0, 1))
                    floor_h.append(rng.uniform(2.9, 3.8))
                    pitch.append(rng.uniform(2.2, 4.2))
                    style.append(rng.integers(3))
                    pos += w
    # trees, lamps and parking spots along every street's sidewalks
    extent = blocks * block_m
    for line in range(blocks + 1):
        c = line * block_m
        for side in (-1, 1):
            off = side * (hw - 1.1)
            for along in np.arange(rng.uniform(0, 10), extent, 1.0):
                if min(along % block_m, block_m - along % block_m) < hw + 2:
                    continue  # keep intersections clear
                u = rng.random()
                if u < 0.045:
                    trees.append((c + off, along, rng.uniform(0.8, 1.3)))
                    trees.append((along, c + off, rng.uniform(0.8, 1.3)))
            for along in np.arange(block_m / 2 + (side + 1) * 7.5, extent, 30.0):
                lamps.append((c + side * (hw - 0.5), along))
                lamps.append((along, c + side * (hw - 0.5)))
            pk = side * (hw - SIDEWALK_M - 1.1)
            for along in np.arange(hw + 4, extent, 6.0):
                if min(along % block_m, block_m - along % block_m) < hw + 5:
                    continue
                parking.append((c + pk, along, len(parking)))
                parking.append((along, c + pk, len(parking)))
    route = _route_walk(rng, blocks + 1, route_m, block_m)
    return World(
        block_m=block_m, street_m=street_m,
        seg_p0=np.array(p0), seg_p1=np.array(p1), seg_normal=np.array(normal), seg_height=np.array(height),
        seg_colour=np.array(colour), seg_floor=np.array(floor_h), seg_pitch=np.array(pitch), seg_style=np.array(style),
        trees=np.array(trees), lamps=np.array(lamps), parking=np.array(parking),
        park_blocks=np.array(parks, dtype=int).reshape(-1, 2), route=route, seed=seed,
    )


# ------------------------------------------------------------------------------------- a drive

@dataclass(frozen=True)
class Drive:
    """One traversal of the world's route: camera poses, GPS and the traversal's own objects."""

    name: str
    condition: str
    positions: np.ndarray  # (N, 2) true camera positions
    headings: np.ndarray  # (N,) radians, counter-clockwise from east
    timestamps: np.ndarray  # (N,) microseconds
    parked: np.ndarray  # (P, 5) x, y, r, g, b of this traversal's parked cars
    moving: np.ndarray  # (M, 6) s along route, lane offset, speed, r, g, b
    seed: int


def _point_at(route: np.ndarray, s: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg)])
    s = np.clip(s, 0, cum[-1])
    return np.column_stack([np.interp(s, cum, route[:, 0]), np.interp(s, cum, route[:, 1])])


def _smooth_jitter(rng, s: np.ndarray, amplitude: float, wavelength: tuple = (40.0, 250.0)) -> np.ndarray:
    out = np.zeros_like(s, dtype=float)
    for _ in range(4):
        lam = rng.uniform(*wavelength)
        out += np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi)) * rng.uniform(0.3, 1.0)
    return amplitude * out / 2.0


def plan_drive(world: World, name: str, condition: str, seed: int, frame_m: float) -> Drive:
    """Camera poses every `frame_m` metres with this traversal's own offset, jitter and objects."""
    rng = np.random.default_rng(seed)
    length = world.route_length()
    s = np.arange(rng.uniform(0, frame_m) + 8.0, length - 8.0, frame_m)
    centre = _point_at(world.route, s)
    ahead, behind = _point_at(world.route, s + 6.0), _point_at(world.route, s - 6.0)
    tangent = ahead - behind
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    right = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    lane = world.road_half / 2 + rng.uniform(-0.6, 0.6) + _smooth_jitter(rng, s, 0.35)
    positions = (behind + ahead) / 2 * 0.5 + centre * 0.5 + right * lane[:, None]
    headings = np.arctan2(tangent[:, 1], tangent[:, 0]) + np.deg2rad(_smooth_jitter(rng, s, 2.5, (15.0, 80.0)))
    t0 = int(1.4e15) + int(rng.integers(0, 10**12))
    timestamps = t0 + np.round((s - s[0]) / SPEED_MPS * 1e6).astype(np.int64)
    occupied = rng.random(len(world.parking)) < 0.45
    spots = world.parking[occupied]
    parked = np.column_stack([spots[:, :2], rng.uniform(0.05, 0.9, (len(spots), 3))])
    n_moving = max(2, int(length / 120))
    moving = np.column_stack([
        rng.uniform(0, length, n_moving),
        np.full(n_moving, -world.road_half / 2),  # oncoming lane: the camera never drives into them
        rng.uniform(-9.0, -3.0, n_moving),
        rng.uniform(0.05, 0.9, (n_moving, 3)),
    ])
    return Drive(name, condition, positions, headings, timestamps, parked, moving, seed)


def gps_track(drive: Drive, noise_m: float, seed: int, rate_hz: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """INS timestamps and noisy positions that cover the drive's images with a margin on both sides."""
    rng = np.random.default_rng(seed)
    step = int(1e6 / rate_hz)
    t = np.arange(drive.timestamps[0] - 2_000_000, drive.timestamps[-1] + 2_000_001, step, dtype=np.int64)
    # positions at INS times: interpolate (and extrapolate linearly) the true camera path
    tt = drive.timestamps.astype(float)
    x = np.interp(t, tt, drive.positions[:, 0], left=np.nan, right=np.nan)
    y = np.interp(t, tt, drive.positions[:, 1], left=np.nan, right=np.nan)
    for arr, col in ((x, 0), (y, 1)):
        head, tail = np.isnan(arr[: len(arr) // 2]), np.isnan(arr[len(arr) // 2:])
        v0 = (drive.positions[1, col] - drive.positions[0, col]) / (tt[1] - tt[0])
        v1 = (drive.positions[-1, col] - drive.positions[-2, col]) / (tt[-1] - tt[-2])
        arr[: len(arr) // 2][head] = drive.positions[0, col] + v0 * (t[: len(arr) // 2][head] - tt[0])
        arr[len(arr) // 2:][tail] = drive.positions[-1, col] + v1 * (t[len(arr) // 2:][tail] - tt[-1])
    bias = np.cumsum(rng.normal(0, 0.05, (len(t), 2)), axis=0)
    bias = noise_m * bias / max(1e-9, np.abs(bias).max()) + rng.normal(0, 0.15 * noise_m, (len(t), 2))
    return t, np.column_stack([x, y]) + bias


# ------------------------------------------------------------------------------------- rendering

def _sprite_mask(kind: str, a: np.ndarray, b: np.ndarray, tone: float):
    """Shape and colour class of a sprite pixel at local (a across in [-.5, .5], b up in [0, 1])."""
    if kind == "tree":
        trunk = (np.abs(a) < 0.05) & (b < 0.5)
        n = _value_noise(a * 9 + tone * 50, b * 9, 3)
        crown = (a / 0.5) ** 2 + ((b - 0.64) / 0.36) ** 2 < 0.5 + 0.45 * n
        return trunk, crown & (b > 0.3)
    if kind == "lamp":
        pole = (np.abs(a) < 0.06) & (b < 0.96)
        head = (b >= 0.93) & (np.abs(a) < 0.45)
        return pole, head
    # car
    body = (b < 0.58) & (np.abs(a) < 0.5) & (b > 0.08)
    cabin = (b >= 0.55) & (np.abs(a) < 0.40 - 0.12 * (b - 0.55) / 0.45) & (b < 1.0)
    return body, cabin


class Renderer:
    """Renders frames of one drive; vectorised numpy, one call per image."""

    def __init__(self, world: World, width: int, height: int):
        self.world, self.w, self.h = world, width, height
        self.f = (width / 2) / np.tan(np.deg2rad(HFOV_DEG) / 2)
        c = np.arange(width) + 0.5
        r = np.arange(height) + 0.5
        self.xc = ((c - width / 2) / self.f).astype(np.float32)  # per column
        self.yr = ((height / 2 - r) / self.f).astype(np.float32)  # per row, up positive
        self.kc = (1 / np.sqrt(1 + self.xc**2)).astype(np.float32)
        self.seg_len = np.linalg.norm(world.seg_p1 - world.seg_p0, axis=1)
        self.seg_mid = (world.seg_p0 + world.seg_p1) / 2
        self.sun = np.array([np.cos(0.7), np.sin(0.7)])

    # -- geometry
    def _cast(self, o, dirs):
        """Nearest facade hit per column: distance, facade index, metres along it (inf/−1 for none)."""
        wd = self.world
        near = np.flatnonzero(np.linalg.norm(self.seg_mid - o, axis=1) < VIEW_M + self.seg_len / 2)
        t_hit = np.full(len(dirs), np.inf, np.float32)
        idx = np.full(len(dirs), -1)
        along = np.zeros(len(dirs), np.float32)
        if len(near) == 0:
            return t_hit, idx, along
        p0, e = wd.seg_p0[near] - o, (wd.seg_p1 - wd.seg_p0)[near]
        dx, dy = dirs[:, :1], dirs[:, 1:]
        denom = dx * e[:, 1] - dy * e[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (p0[:, 0] * e[:, 1] - p0[:, 1] * e[:, 0]) / denom
            u = (p0[:, 0] * dy - p0[:, 1] * dx) / denom
        ok = (np.abs(denom) > 1e-9) & (t > 0.05) & (u >= 0) & (u <= 1)
        t = np.where(ok, t, np.inf)
        best = np.argmin(t, axis=1)
        rows = np.arange(len(dirs))
        t_hit = t[rows, best].astype(np.float32)
        hit = np.isfinite(t_hit)
        idx = np.where(hit, near[best], -1)
        along = np.where(hit, u[rows, best] * self.seg_len[near][best], 0).astype(np.float32)
        return t_hit, idx, along

    def render(self, drive: Drive, k: int, look: Look) -> np.ndarray:
        """Frame k of `drive` as an (H, W, 3) uint8 RGB image."""
        wd, H, W = self.world, self.h, self.w
        rng = np.random.default_rng([drive.seed, k])
        o, th = drive.positions[k], drive.headings[k]
        lamps = self._near_lamps(o)  # the street lamps that can light this frame
        fwd = np.array([np.cos(th), np.sin(th)])
        right = np.array([np.sin(th), -np.cos(th)])
        dirs = fwd[None, :] + self.xc[:, None] * right[None, :]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        t_wall, seg, along = self._cast(o, dirs)

        yr, kc = self.yr[:, None], self.kc[None, :]
        img = np.zeros((H, W, 3), np.float32)
        depth = np.full((H, W), np.inf, np.float32)

        # ---- ground
        with np.errstate(divide="ignore"):
            t_ground = np.where(yr < 0, CAMERA_HEIGHT / (-yr * kc), np.inf)
        ground = t_ground < t_wall[None, :]
        gt = t_ground[ground]
        cols = np.broadcast_to(np.arange(W)[None, :], (H, W))[ground]
        gx = o[0] + gt * dirs[cols, 0]
        gy = o[1] + gt * dirs[cols, 1]
        img[ground] = self._ground_colour(gx, gy, gt, look, lamps)
        depth[ground] = (gt * self.kc[cols]).astype(np.float32)

        # ---- facades
        z = CAMERA_HEIGHT + t_wall[None, :] * yr * kc
        segc = np.broadcast_to(seg[None, :], (H, W))
        hgt = np.where(seg >= 0, wd.seg_height[np.maximum(seg, 0)], 0)
        wall = ~ground & (seg[None, :] >= 0) & (z >= 0) & (z < hgt[None, :])
        wcol = np.broadcast_to(np.arange(W)[None, :], (H, W))[wall]
        img[wall] = self._facade_colour(segc[wall], np.broadcast_to(along[None, :], (H, W))[wall], z[wall],
                                         t_wall[wcol], o + t_wall[wcol, None] * dirs[wcol], look, lamps)
        depth[wall] = (t_wall[wcol] * self.kc[wcol]).astype(np.float32)

        # ---- sky
        sky = ~ground & ~wall
        img[sky] = self._sky_colour(np.broadcast_to(yr, (H, W))[sky], np.broadcast_to(
            (th - np.arctan(self.xc))[None, :], (H, W))[sky], look, drive.seed)

        # ---- objects, far to near
        self._draw_objects(img, depth, drive, k, o, fwd, right, look, lamps)

        # ---- atmosphere, exposure, sensor
        fog = np.exp(-depth / look.fog_m)[..., None]  # 0 where no surface was hit (the sky, left as it is)
        haze = np.array(look.sky_horizon, np.float32) * (0.6 if look.night else 1.0)
        img = np.where(np.isfinite(depth)[..., None], img * fog + haze * (1 - fog), img)
        if look.desaturate:
            grey = img.mean(axis=2, keepdims=True)
            img = img * (1 - look.desaturate) + grey * look.desaturate
        img *= look.exposure
        if look.snow > 0.5:  # falling snow: bright flakes, different in every frame
            flakes = rng.random((H, W)) < 0.002
            img[flakes] = 0.5 * img[flakes] + 0.5
        img += rng.normal(0, look.noise, img.shape).astype(np.float32) * (0.5 + np.sqrt(np.clip(img, 0, 1)))
        return (np.clip(img, 0, 1) ** (1 / 1.15) * 255 + 0.5).astype(np.uint8)

    # -- shading
    def _lamp_light(self, x, y, near_lamps) -> np.ndarray:
        light = np.zeros_like(x, dtype=np.float32)
        for lx, ly in near_lamps:
            d2 = (x - lx) ** 2 + (y - ly) ** 2
            light += 0.9 / (1.0 + d2 / 8.0)
        return light

    def _near_lamps(self, o, radius=70.0):
        lamps = self.world.lamps
        return lamps[np.linalg.norm(lamps - o, axis=1) < radius]

    def _ground_colour(self, gx, gy, dist, look: Look, lamps) -> np.ndarray:
        wd = self.world
        B, hw, rh = wd.block_m, wd.street_m / 2, wd.road_half
        lx = np.abs(((gx + B / 2) % B) - B / 2)  # distance to the nearest north-south street centre
        ly = np.abs(((gy + B / 2) % B) - B / 2)
        on_ns, on_ew = lx < hw, ly < hw
        road = (lx < rh) | (ly < rh)
        walk = ~road & (on_ns | on_ew)
        inside = ~road & ~walk
        fade = np.exp(-dist / 25.0).astype(np.float32)
        grain = (_value_noise(gx * 3, gy * 3, wd.seed) - 0.5) * fade
        col = np.empty(gx.shape + (3,), np.float32)
        col[:] = (0.33, 0.33, 0.35)
        col[road] += 0.10 * grain[road, None]
        tile = ((np.floor(gx * 1.6) + np.floor(gy * 1.6)) % 2) * 0.04 * fade
        col[walk] = np.array((0.58, 0.56, 0.52)) + (tile[walk] + 0.1 * grain[walk])[:, None]
        col[inside] = np.array((0.25, 0.42, 0.18)) + 0.15 * grain[inside, None]
        # markings: dashed centre lines, edge lines and zebra crossings
        mid_ns = (lx < 0.09) & (ly > hw) & ((gy % 6.0) < 3.0)
        mid_ew = (ly < 0.09) & (lx > hw) & ((gx % 6.0) < 3.0)
        edge = ((np.abs(lx - (rh - 0.3)) < 0.07) & (ly > hw)) | ((np.abs(ly - (rh - 0.3)) < 0.07) & (lx > hw))
        zebra = ((ly > hw) & (ly < hw + 3.0) & (lx < rh) & ((gx % 1.0) < 0.5)) | (
            (lx > hw) & (lx < hw + 3.0) & (ly < rh) & ((gy % 1.0) < 0.5))
        marks = mid_ns | mid_ew | edge | zebra
        col[marks] = (0.85, 0.85, 0.80)
        kerb = (np.abs(lx - rh) < 0.12) & (ly > rh) | (np.abs(ly - rh) < 0.12) & (lx > rh)
        col[kerb] *= 0.6
        if look.snow:
            wheel = 0.8  # tyre tracks of the lane's traffic, 0.8 m either side of each lane centre
            tracks = road & ~marks & (
                ((ly > hw) & (np.abs(np.abs(lx - rh / 2) - wheel) < 0.3))
                | ((lx > hw) & (np.abs(np.abs(ly - rh / 2) - wheel) < 0.3)))
            white = np.where(road, 0.75, 0.95) * look.snow
            cover = np.where(tracks, 0.35 * look.snow, white) * (0.8 + 0.2 * _value_noise(gx, gy, wd.seed + 5))
            col = col * (1 - cover[:, None]) + np.array((0.93, 0.94, 0.97), np.float32) * cover[:, None]
        if look.wet:
            col[road] *= 1 - 0.45 * look.wet
            col[road] += look.wet * 0.25 * np.array(look.sky_horizon, np.float32) * (1 - fade[road, None])
            leaves = walk & (_value_noise(gx * 4, gy * 4, wd.seed + 9) > 0.72)
            col[leaves] = (0.65, 0.32, 0.08)
        light = np.full(gx.shape, look.ambient, np.float32) + look.sun * 0.25
        if look.night:
            light += self._lamp_light(gx, gy, lamps)
        return col * light[:, None]

    def _facade_colour(self, seg, u, z, dist, hit, look: Look, lamps) -> np.ndarray:
        wd = self.world
        base = wd.seg_colour[seg].astype(np.float32)
        fh, pitch, style = wd.seg_floor[seg], wd.seg_pitch[seg], wd.seg_style[seg]
        floor = np.floor(z / fh)
        fz = z / fh - floor
        column = np.floor(u / pitch)
        fu = u / pitch - column
        fade = np.exp(-dist / 40.0).astype(np.float32)
        brick = (_value_noise(u * 4, z * 6, wd.seed + 11) - 0.5) * 0.12 * fade
        col = base * (1 + brick)[:, None]
        win_w = np.where(style == 0, 0.30, np.where(style == 1, 0.22, 0.36))
        window = (floor >= 1) & (fz > 0.28) & (fz < 0.80) & (np.abs(fu - 0.5) < win_w)
        shop = (floor == 0) & (fz > 0.12) & (fz < 0.78) & (np.abs(fu - 0.5) < 0.42) & (style != 2)
        band = (np.abs(fz - 0.02) < 0.03) & (floor >= 1)
        edge = (u < 0.25) | (u > self.seg_len[seg] - 0.25)
        col[band | edge] *= 0.75
        glass = window | shop
        col[glass] = np.array((0.16, 0.19, 0.24)) + 0.5 * np.array(look.sky_horizon) * 0.25
        n = wd.seg_normal[seg]
        shade = look.ambient + look.sun * np.clip(n @ self.sun, 0, 1) + 0.1 * look.sun
        if look.night:
            shade = shade + 0.4 * self._lamp_light(hit[:, 0], hit[:, 1], lamps) * np.exp(-z / 6.0)
        col *= shade[:, None].astype(np.float32)
        if look.night:
            lit = glass & (_hash(seg, column, floor, 99) < np.where(shop, 0.35, 0.15))
            warmth = 0.6 + 0.4 * _hash(seg, column, floor, 7)[lit]
            col[lit] = np.column_stack([np.full(lit.sum(), 0.7), 0.55 * warmth, 0.3 * warmth])
        if look.snow:
            ledge = (fz < 0.06) & (floor >= 1)
            col[ledge] = col[ledge] * 0.3 + 0.7 * look.snow
        return col

    def _sky_colour(self, y, azimuth, look: Look, seed) -> np.ndarray:
        t = np.clip(y * 2.2, 0, 1)[:, None]
        col = np.array(look.sky_horizon, np.float32) * (1 - t) + np.array(look.sky_top, np.float32) * t
        if look.clouds > 0:
            n = _fbm(azimuth * 5.0, y * 12.0, seed + 123)
            cover = np.clip((n - (1 - look.clouds)) * 3.0, 0, 1)[:, None]
            cloud = np.array(look.sky_horizon, np.float32) * 0.95 + 0.05
            col = col * (1 - cover) + cloud * cover
        if look.night:
            stars = _hash(np.floor(azimuth * 900), np.floor(y * 900), seed) > 0.9985
            col[stars] = 0.6
        return col

    def _draw_objects(self, img, depth, drive: Drive, k, o, fwd, right, look: Look, lamps):
        wd = self.world
        cx, cy, f = self.w / 2, self.h / 2, self.f
        objs = []  # (depth, x, y, kind, width, height, colour, tone)
        length = wd.route_length()

        def add(points, kind, w, h, colours, tones):
            rel = points - o
            zc, xc = rel @ fwd, rel @ right
            keep = (zc > 1.0) & (zc < VIEW_M) & (np.abs(xc) < zc * 1.2 + w)
            for i in np.flatnonzero(keep):
                objs.append((zc[i], xc[i], kind, w[i] if np.ndim(w) else w, h[i] if np.ndim(h) else h, colours[i], tones[i]))

        if len(wd.trees):
            size = wd.trees[:, 2]
            add(wd.trees[:, :2], "tree", 4.0 * size, 7.0 * size, [None] * len(size), _hash(np.arange(len(size)), 1))
        add(wd.lamps, "lamp", 1.1, 6.0, [None] * len(wd.lamps), np.zeros(len(wd.lamps)))
        if len(drive.parked):
            add(drive.parked[:, :2], "car", 1.9, 1.5, drive.parked[:, 2:5], np.zeros(len(drive.parked)))
        # moving cars: positions along the route at this frame's time
        tsec = (drive.timestamps[k] - drive.timestamps[0]) * 1e-6
        s = (drive.moving[:, 0] + drive.moving[:, 2] * tsec) % length
        pts = _point_at(wd.route, s)
        ahead = _point_at(wd.route, s + 1.0) - pts
        ahead /= np.maximum(np.linalg.norm(ahead, axis=1, keepdims=True), 1e-9)
        pts = pts + np.column_stack([ahead[:, 1], -ahead[:, 0]]) * drive.moving[:, 1:2]
        add(pts, "car", 1.9, 1.5, drive.moving[:, 3:6], np.ones(len(pts)))

        foliage = np.array(look.foliage, np.float32)
        for zc, xc, kind, w, h, colour, tone in sorted(objs, key=lambda x: -x[0]):
            u0, u1 = cx + f * (xc - w / 2) / zc, cx + f * (xc + w / 2) / zc
            vb, vt = cy + f * CAMERA_HEIGHT / zc, cy - f * (h - CAMERA_HEIGHT) / zc
            c0, c1 = max(int(np.floor(u0)), 0), min(int(np.ceil(u1)), self.w)
            r0, r1 = max(int(np.floor(vt)), 0), min(int(np.ceil(vb)), self.h)
            if c1 <= c0 or r1 <= r0:
                continue
            cc = np.arange(c0, c1) + 0.5
            rr = np.arange(r0, r1) + 0.5
            a = ((cc - (u0 + u1) / 2) / (u1 - u0))[None, :]
            b = ((vb - rr) / (vb - vt))[:, None]
            a, b = np.broadcast_arrays(a, b)
            part1, part2 = _sprite_mask(kind, a, b, tone)
            closer = zc < depth[r0:r1, c0:c1]
            patch, dpatch = img[r0:r1, c0:c1], depth[r0:r1, c0:c1]
            light = look.ambient + 0.3 * look.sun
            if look.night:
                light += float(self._lamp_light(np.array([o[0] + fwd[0] * zc + right[0] * xc]),
                                                np.array([o[1] + fwd[1] * zc + right[1] * xc]),
                                                lamps)[0]) * 0.5
            m1, m2 = part1 & closer, part2 & closer
            if kind == "tree":
                patch[m1] = np.array((0.30, 0.22, 0.16)) * light
                n = _value_noise(a[m2] * 12 + tone * 77, b[m2] * 12, 5)
                pick = np.minimum((n * 3).astype(int), 2)
                leaf = foliage[pick] * (0.75 + 0.5 * n[:, None])
                patch[m2] = leaf * light
            elif kind == "lamp":
                patch[m1] = np.array((0.22, 0.23, 0.25)) * light
                patch[m2] = (1.0, 0.92, 0.7) if look.night else np.array((0.3, 0.3, 0.32)) * light
            else:
                body = np.asarray(colour, np.float32) * light
                if look.snow and tone == 0:  # parked cars carry snow on top
                    body = body * 0.5 + 0.45
                patch[m1] = body
                patch[m2] = np.array((0.08, 0.09, 0.11)) * (0.5 + light) * (1.6 if look.snow and tone == 0 else 1.0)
                wheels = (b < 0.2) & (np.abs(np.abs(a) - 0.34) < 0.1) & closer
                patch[wheels] = 0.04
                if look.night:
                    lamps_ = (b > 0.3) & (b < 0.45) & (np.abs(np.abs(a) - 0.40) < 0.07) & closer
                    patch[lamps_] = (1.0, 0.95, 0.8) if tone else (0.9, 0.1, 0.05)
            dpatch[m1 | m2] = zc

    def frame(self, drive: Drive, k: int) -> np.ndarray:
        return self.render(drive, k, LOOKS[drive.condition])


# ------------------------------------------------------------------------------------- writing

_WORKER: dict = {}


def _init_worker(world: World, width: int, height: int):
    _WORKER["renderer"] = Renderer(world, width, height)


def _render_to_file(args):
    drive, k, path = args
    rgb = _WORKER["renderer"].frame(drive, k)
    ok, buf = cv2.imencode(".png", mosaic_gbrg(rgb))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    Path(path).write_bytes(buf.tobytes())
    return path


def drive_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


SKIPPED = "NOT_RENDERED.txt"


def needed(P, out: str | Path) -> bool:
    """Whether the run reads the demo town: `data.root` is its folder (a configuration for real data, such as
    configs/nordland.yaml, is not, and gets no town: minutes of rendering for nothing)."""
    return Path(P.data.root).resolve() == Path(out).resolve()


def skip(out: str | Path, root: str) -> dict:
    """What the demo stage leaves when the run does not read the town: a folder with a note saying why."""
    with atomic_dir(out) as tmp:
        (tmp / SKIPPED).write_text(f"The demo town was not rendered: data.root is {root}, not this folder.\n"
                                   f"Set data.root to {out} (the default params.yaml) to render it.\n")
    return {"rendered": False, "data.root": root}


def generate(p, out: str | Path, workers: int = 2) -> dict:
    """Render every traversal of the `demo` params into `out` in the RobotCar SDK layout (atomically)."""
    world = build_world(p.seed, p.blocks, p.block_m, p.street_m, p.route_m)
    drives = [plan_drive(world, t.name, t.condition, drive_seed(p.seed, i), p.frame_m) for i, t in enumerate(p.traversals)]
    summary = {"route_m": round(world.route_length(), 1), "traversals": {}}
    with atomic_dir(out) as tmp:
        jobs = []
        for i, d in enumerate(drives):
            run = tmp / d.name
            (run / IMAGE_DIR).mkdir(parents=True)
            t, xy = gps_track(d, p.gps_noise_m, drive_seed(p.seed, 1000 + i))
            write_ins(run / INS_FILE, t, xy[:, 0] + UTM_ORIGIN[0], xy[:, 1] + UTM_ORIGIN[1])
            jobs += [(d, k, run / IMAGE_DIR / f"{ts}.png") for k, ts in enumerate(d.timestamps)]
            summary["traversals"][d.name] = {"condition": d.condition, "images": len(d.timestamps)}
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(world, p.width, p.height)) as pool:
            for _ in progress(pool.map(_render_to_file, jobs, chunksize=8), total=len(jobs), desc="rendering demo town"):
                pass
    return summary
