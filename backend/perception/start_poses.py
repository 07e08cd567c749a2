"""Where the robot can stand on a map: a search over poses (x, y, yaw), ranked.

A pose stands the robot as the simulator does (:meth:`backend.world.sim.SimRobot.standing_pose`): a level body
at (x, y, yaw), the six feet at the nominal footholds turned with the heading, each foot sphere resting on
the surface (:func:`foot_rest_heights`), the hip plane the standing height above the feet's mean ground.
It is **feasible** when

- every foot stands on known ground whose traversability is at least ``min_foot_traversability``
  (not on an edge, not in a hole);
- every actuator keeps ``min_stroke_margin_m`` from both stroke ends and every joint ``min_cone_margin_deg``
  from its cone limit (the legs can still move from there);
- the body clears the highest ground within reach of its shell (any heading) by ``min_body_clearance_m``;
- the normalised energy stability margin (below) is at least ``min_support_margin``.

Feasible poses are ranked by ``score`` in [0, 1], the weighted mean of: the support margin, flatness
(1 - the spread of the foot heights over the legs' reach), the workspace margin, nearness to the
region's centre, and the clear run ahead (how far along the heading the ground stays traversable,
over ``run_ahead_m``), so a walk from the best pose has somewhere to go.

**Support margin** (energy stability margin, Messuri and Klein 1985): for each edge of the support
polygon (feet a -> b in leg order), the COG rotates about the edge's line; the height it must rise to
tip over is ``a_z + (r . e) e_z + |r_perp| sqrt(1 - e_z^2) - c_z`` (e the unit edge, r = c - a,
r_perp its part normal to e). The margin is the smallest over the edges, divided by the same figure for
the nominal stance on flat ground (1 there; it falls on slopes and with uneven feet).

The search screens a lattice of poses with a coarse foot-rest estimate, then checks the best ones in
order with the simulator's exact footholds and IK, so every pose returned stands in MuJoCo.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from backend.params import tunable, validate
from backend.perception.elevation import ElevationMap
from robot_model.geometry import RobotGeometry
from robot_model.kinematics import body_ik
from robot_model.leg import WorkspaceError, leg_ik, limit_margins
from robot_model.mass import cog_world
from robot_model.rotations import Array

HeightAt = Callable[[Array], Array]  # points (..., 2) [m] -> surface heights (...,) [m]

N_YAWS = 8  # headings tried at each place (every 45 deg)
EXACT_RINGS, EXACT_ANGLES = 7, 24  # the simulator's foot-rest sampling
COARSE_RINGS, COARSE_ANGLES = 2, 8


@dataclass(frozen=True, kw_only=True)
class StartPoseConfig:
    """Feasibility limits and ranking weights of the start-pose search."""

    spacing_m: float = tunable(0.2, 0.02, 1.0, 0.01, "m")  # lattice step (never finer than the map)
    min_stroke_margin_m: float = tunable(0.03, 0.0, 0.15, 0.005, "m")
    min_cone_margin_deg: float = tunable(4.0, 0.0, 20.0, 0.5, "deg")
    min_body_clearance_m: float = tunable(0.15, 0.0, 0.6, 0.01, "m")
    min_support_margin: float = tunable(0.6, 0.0, 1.0, 0.05, "")
    min_foot_traversability: float = tunable(0.3, 0.0, 1.0, 0.05, "")
    run_ahead_m: float = tunable(3.0, 0.5, 10.0, 0.5, "m")
    weight_support: float = tunable(0.3, 0.0, 1.0, 0.05, "")
    weight_flatness: float = tunable(0.2, 0.0, 1.0, 0.05, "")
    weight_workspace: float = tunable(0.1, 0.0, 1.0, 0.05, "")
    weight_centre: float = tunable(0.15, 0.0, 1.0, 0.05, "")
    weight_run: float = tunable(0.25, 0.0, 1.0, 0.05, "")
    max_poses: int = 10
    min_separation_m: float = tunable(0.5, 0.0, 5.0, 0.1, "m")  # between the places of returned poses

    def __post_init__(self) -> None:
        validate(self)
        if not 1 <= self.max_poses <= 100:
            raise ValueError(f"max_poses must be in [1, 100], got {self.max_poses}")


@dataclass(frozen=True)
class StartPose:
    """A place to stand: body at (x, y) [m] facing yaw [rad], its score in [0, 1] and the figures behind it."""

    x_m: float
    y_m: float
    yaw_rad: float
    score: float
    support_margin: float
    flatness_m: float  # max - min of the foot heights
    workspace_margin_m: float  # the smallest stroke margin of the 18 actuators
    run_ahead_m: float

    def to_dict(self) -> dict[str, float]:
        return {k: round(float(v), 4) for k, v in self.__dict__.items()}

    @property
    def xy_yaw(self) -> tuple[float, float, float]:
        return self.x_m, self.y_m, self.yaw_rad


@dataclass(frozen=True)
class StartPoseSearch:
    """The poses found, best first, or why there are none (``reason``: one line)."""

    poses: tuple[StartPose, ...]
    reason: str | None
    tried: int


def foot_rest_heights(height_at: HeightAt, xy: Array, radius_m: float, rings: int, angles: int) -> Array:
    """Centre height (...,) [m] of a foot sphere of ``radius_m`` resting on the surface over points (..., 2):
    the highest contact under it, max over a disc of samples of ``height(p) + sqrt(r^2 - |p - c|^2)``.
    The simulator uses ``EXACT_RINGS`` x ``EXACT_ANGLES`` samples."""
    radii = radius_m * np.linspace(0.0, 1.0, rings)[:, None]
    phi = np.linspace(0.0, 2.0 * math.pi, angles, endpoint=False)[None, :]
    offsets = np.stack([radii * np.cos(phi), radii * np.sin(phi)], axis=-1).reshape(-1, 2)
    lift = np.sqrt(np.maximum(radius_m * radius_m - np.sum(offsets**2, axis=1), 0.0))
    points = np.asarray(xy, dtype=float)[..., None, :] + offsets
    return np.max(height_at(points) + lift, axis=-1)  # (the centre repeats: harmless for a max)


def yaw_matrices(yaw_rad: Array) -> Array:
    """Rz(yaw) (..., 3, 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.zeros((*np.shape(yaw_rad), 3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def stance(geom: RobotGeometry, height_at: HeightAt, xy: Array, yaw: Array, rings: int, angles: int):
    """The simulator's standing pose for places (n, 2) and headings (n,): (body positions (n, 3), feet (n, 6, 3))."""
    R = yaw_matrices(yaw)[..., :2, :2]
    feet_xy = xy[:, None, :] + np.einsum("nij,kj->nki", R, geom.nominal_feet_in_body[:, :2])
    feet_z = foot_rest_heights(height_at, feet_xy, geom.leg.foot_radius_m, rings, angles)
    ground = feet_z.mean(axis=1) - geom.leg.foot_radius_m
    body = np.column_stack([xy, ground + geom.body.standing_height_m])
    return body, np.concatenate([feet_xy, feet_z[..., None]], axis=-1)


def energy_stability_margin(feet_w: Array, cog_w: Array) -> Array:
    """Smallest energy stability margin [m] over the support polygon's edges (feet in leg order), (...,)."""
    a, b = feet_w, np.roll(feet_w, -1, axis=-2)
    e = b - a
    e /= np.linalg.norm(e, axis=-1, keepdims=True)
    r = cog_w[..., None, :] - a
    along = np.sum(r * e, axis=-1)
    r_perp = r - along[..., None] * e
    top = a[..., 2] + along * e[..., 2] + np.linalg.norm(r_perp, axis=-1) * np.sqrt(1.0 - e[..., 2] ** 2)
    return np.min(top - cog_w[..., None, 2], axis=-1)


def cog_below_hips_m(geom: RobotGeometry) -> float:
    """The standing robot's COG below the hip plane [m] (the body's shell and the legs' parts)."""
    p0, R0 = np.zeros(3), np.eye(3)
    return float(-cog_world(geom, p0, R0, body_ik(geom, p0, R0, geom.nominal_feet_in_body))[2])


class StartPoseFinder:
    """Searches a map for start poses; ``find(...)`` is pure given the map and the surface."""

    def __init__(self, geom: RobotGeometry, config: StartPoseConfig | None = None) -> None:
        self.geom, self.config = geom, config or StartPoseConfig()
        self._cog_drop_m = cog_below_hips_m(geom)
        flat_feet = geom.nominal_feet_in_body.copy()
        flat_feet[:, 2] = 0.0
        self._nominal_esm = float(
            energy_stability_margin(flat_feet, np.array([0.0, 0.0, geom.body.standing_height_m - self._cog_drop_m]))
        )
        sx, sy, sz = geom.body.shell_half_size_m
        self._shell = (sx, sy, sz)

    def find(
        self,
        elevation: ElevationMap,
        traversability: Array,
        height_at: HeightAt,
        centre_xy_m: tuple[float, float] | None = None,
    ) -> StartPoseSearch:
        """Poses on ``elevation`` (traversability (ny, nx) of its cells, ``height_at`` the surface the simulator
        stands on), best first; ``centre_xy_m`` the region's centre (default the map's)."""
        cfg, geom = self.config, self.geom
        x0, x1, y0, y1 = elevation.extent_xy_m
        centre = np.array(centre_xy_m if centre_xy_m is not None else (0.5 * (x0 + x1), 0.5 * (y0 + y1)))
        reach_m = float(np.max(np.linalg.norm(geom.nominal_feet_in_body[:, :2], axis=1))) + geom.leg.foot_radius_m
        step = max(cfg.spacing_m, elevation.resolution_m)
        xs = np.arange(x0 + reach_m, x1 - reach_m + 1e-9, step)
        ys = np.arange(y0 + reach_m, y1 - reach_m + 1e-9, step)
        if len(xs) == 0 or len(ys) == 0:
            return StartPoseSearch(
                (),
                f"no place to stand: the map ({x1 - x0:.2f} x {y1 - y0:.2f} m) is smaller "
                f"than the robot's stance ({2 * reach_m:.2f} m across)",
                0,
            )
        places = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        places = places[self._footprint_known(elevation, traversability, places, reach_m)]
        failures: Counter[str] = Counter()
        tried = len(places) * N_YAWS
        if len(places) == 0:
            return StartPoseSearch(
                (), "no place to stand: nowhere is the ground under the whole stance known and traversable", tried
            )
        yaws = np.arange(N_YAWS) * (2.0 * math.pi / N_YAWS)
        xy = np.repeat(places, N_YAWS, axis=0)
        yaw = np.tile(yaws, len(places))
        self._shell_top = self._shell_maxima(elevation)
        figures = self._evaluate(elevation, traversability, height_at, xy, yaw, COARSE_RINGS, COARSE_ANGLES, failures)
        ok = figures["ok"]
        if not ok.any():
            return StartPoseSearch((), _reason(failures, tried), tried)
        run = self._run_ahead(elevation, traversability, xy[ok], yaw[ok])
        half_diagonal = max(math.hypot(x1 - x0, y1 - y0) / 2.0, 1e-6)
        terms = {
            "support": np.clip(figures["support"][ok], 0.0, 1.0),
            "flatness": 1.0 - np.clip(figures["flatness"][ok] / (2.0 * 0.165), 0.0, 1.0),
            "workspace": np.clip(figures["stroke"][ok] / (0.5 * geom.leg.stroke_m), 0.0, 1.0),
            "centre": 1.0 - np.clip(np.linalg.norm(xy[ok] - centre, axis=1) / half_diagonal, 0.0, 1.0),
            "run": np.clip(run / cfg.run_ahead_m, 0.0, 1.0),
        }
        weights = {k: getattr(cfg, f"weight_{k}") for k in terms}
        score = sum(weights[k] * terms[k] for k in terms) / max(sum(weights.values()), 1e-9)
        order = np.argsort(-score, kind="stable")
        cand_xy, cand_yaw = xy[ok][order], yaw[ok][order]
        poses: list[StartPose] = []
        for k in range(len(order)):
            if len(poses) >= cfg.max_poses:
                break
            if any(math.hypot(cand_xy[k, 0] - p.x_m, cand_xy[k, 1] - p.y_m) < cfg.min_separation_m for p in poses):
                continue
            exact = self._evaluate(
                elevation,
                traversability,
                height_at,
                cand_xy[k : k + 1],
                cand_yaw[k : k + 1],
                EXACT_RINGS,
                EXACT_ANGLES,
                Counter(),
            )
            if not exact["ok"][0]:
                continue
            i = order[k]
            poses.append(
                StartPose(
                    float(cand_xy[k, 0]),
                    float(cand_xy[k, 1]),
                    float(_wrap(cand_yaw[k])),
                    float(score[i]),
                    float(exact["support"][0]),
                    float(exact["flatness"][0]),
                    float(exact["stroke"][0]),
                    float(run[i]),
                )
            )
        if not poses:
            return StartPoseSearch((), _reason(failures, tried), tried)
        return StartPoseSearch(tuple(poses), None, tried)

    def _footprint_known(self, elevation: ElevationMap, traversability: Array, places: Array, reach_m: float) -> Array:
        """(n,) bool: the disc of the stance around each place holds no unknown cell."""
        radius = max(1, math.ceil(reach_m / elevation.resolution_m))
        yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
        disc = xx * xx + yy * yy <= radius * radius
        known = np.isfinite(elevation.heights) & np.isfinite(traversability)
        if disc.size > 2500:  # a coarse box test instead of a large footprint filter
            all_known = ndimage.minimum_filter(known, size=2 * radius + 1, mode="constant", cval=False)
        else:
            all_known = ndimage.minimum_filter(known, footprint=disc, mode="constant", cval=False)
        i, j, inside = elevation.cell_of(places)
        return inside & all_known[i, j]

    def _evaluate(self, elevation, traversability, height_at, xy, yaw, rings, angles, failures) -> dict[str, Array]:
        """Feasibility and figures of poses (n,); the first failed test of each pose is counted in ``failures``."""
        cfg, geom = self.config, self.geom
        body, feet = stance(geom, height_at, xy, yaw, rings, angles)
        R = yaw_matrices(yaw)
        rel = feet - body[:, None, :]
        feet_body = np.einsum("nji,nkj->nki", R, rel)  # R^T (p - p0)
        feet_leg = np.einsum("kij,nkj->nki", geom.R_leg_body, feet_body) - geom.hip_in_leg
        n = len(xy)
        ok = np.ones(n, dtype=bool)
        i, j, inside = elevation.cell_of(feet[..., :2])
        foot_trav = np.where(inside, traversability[i, j], np.nan)
        foot_ok = np.all(np.isfinite(foot_trav) & (foot_trav >= cfg.min_foot_traversability), axis=1)
        _count(failures, ok & ~foot_ok, "a foot would stand on unknown or untraversable ground (an edge or a hole)")
        ok &= foot_ok
        try:
            pose = leg_ik(feet_leg, geom.leg)
            margins = limit_margins(pose)  # (n, 6, 8)
            stroke = margins[..., :3].min(axis=(1, 2))
            cone = margins[..., 3:].min(axis=(1, 2))
        except WorkspaceError:
            stroke = cone = np.full(n, -1.0)
        reach_ok = (stroke >= cfg.min_stroke_margin_m) & (cone >= math.radians(cfg.min_cone_margin_deg))
        _count(failures, ok & ~reach_ok, "the ground under a foot is out of the leg's reach (too high or too low)")
        ok &= reach_ok
        ci, cj, _ = elevation.cell_of(body[:, :2])
        clearance = body[:, 2] - self._shell[2] - self._shell_top[ci, cj]
        clear_ok = clearance >= cfg.min_body_clearance_m
        _count(failures, ok & ~clear_ok, "the ground under the body is too high")
        ok &= clear_ok
        cog = body.copy()
        cog[:, 2] -= self._cog_drop_m
        support = energy_stability_margin(feet, cog) / self._nominal_esm
        support_ok = support >= cfg.min_support_margin
        _count(failures, ok & ~support_ok, "the stance would be too close to tipping (slope or uneven feet)")
        ok &= support_ok
        flatness = feet[..., 2].max(axis=1) - feet[..., 2].min(axis=1)
        return {"ok": ok, "support": support, "flatness": flatness, "stroke": stroke}

    def _shell_maxima(self, elevation: ElevationMap) -> Array:
        """(ny, nx): the highest known ground within the shell's circumscribed square around each cell (any yaw)."""
        sx, sy, _ = self._shell
        half_cells = math.ceil(math.hypot(sx, sy) / elevation.resolution_m)
        heights = np.where(np.isfinite(elevation.heights), elevation.heights, -np.inf)
        return ndimage.maximum_filter(heights, size=2 * half_cells + 1, mode="nearest")

    def _run_ahead(self, elevation: ElevationMap, traversability: Array, xy: Array, yaw: Array) -> Array:
        """How far [m] along its heading each pose's corridor (the stance's width) stays known and traversable."""
        cfg = self.config
        step = max(elevation.resolution_m, 0.05)
        s = np.arange(step, cfg.run_ahead_m + 1e-9, step)
        lateral = np.array([-0.5, 0.0, 0.5])
        heading = np.column_stack([np.cos(yaw), np.sin(yaw)])
        normal = np.column_stack([-heading[:, 1], heading[:, 0]])
        points = xy[:, None, None, :] + s[None, :, None, None] * heading[:, None, None, :]
        points = points + lateral[None, None, :, None] * normal[:, None, None, :]
        i, j, inside = elevation.cell_of(points)
        t = np.where(inside, traversability[i, j], np.nan)
        blocked = ~np.all(np.isfinite(t) & (t >= cfg.min_foot_traversability), axis=2)  # (n, len(s))
        first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(s))
        return first * step


def _count(failures: Counter, mask: Array, why: str) -> None:
    count = int(mask.sum())
    if count:
        failures[why] += count


def _reason(failures: Counter, tried: int) -> str:
    if not failures:
        return "no place to stand: no pose passed the exact check"
    why, count = failures.most_common(1)[0]
    return f"no place to stand: {why} in {count:,} of the {tried:,} poses tried"


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
