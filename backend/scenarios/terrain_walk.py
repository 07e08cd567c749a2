"""Walking across a point-cloud terrain, with the operator's gait or the rolling (``auto``) choice.

The terrain file becomes the simulated ground (heightfield of its region of
interest) and the robot's prior map (its metrics feed the auto gait; stairs it
shows are handed to the stairs gait, which the auto gait walks near them). The
robot starts at the documented start pose of a bundled sample
(``static/terrains/index.json``), else at the best start pose the loader found,
or at the operator's ``start``; it walks along its start heading with compliance
on (touch-downs sensed, feet soft) and stops when it reaches the end of the map
ahead (the map's edge, or where the known ground ends: ``END_GAP_M`` of unknown
cells in a row) or has walked ``distance_m`` when one is given, falls, or runs
out of time (``duration_s``, or an allowance for the slowest gait). Distances
are measured along the start heading.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.control.compliance import ComplianceConfig
from backend.control.controller import OBSERVER_WARMUP_S, Command, Controller
from backend.control.gaits import DEFAULT_PARAMS, PHASE_TABLES, Gait, max_speed_mps
from backend.control.plan_worker import Runner
from backend.control.posture import PostureConfig
from backend.control.stairs import STAIRS_STEP_PERIOD_S, StairProfile, stairs_in_map, stairs_params
from backend.frames import SensorFrame
from backend.loading.index import documented_start
from backend.perception import terrain_metrics
from backend.recording.scenario import scenario_recording
from backend.recording.tap import NO_RECORDING, Tap
from backend.scenarios.common import has_fallen
from backend.world.ground import START_FROM_EDGE_M, GroundGrid, ground_from_file
from backend.world.sim import SimRobot
from robot_model.geometry import RobotGeometry

TIME_ALLOWANCE = 3.0  # times the nominal crossing time, plus a margin, before giving up
EXTRA_TIME_S = 20.0
MAX_START_DY_M = 0.5  # the bundled terrains are 2 m wide
END_GAP_M = 0.5  # unknown ground this long across the path is the end of the map, not a gap to cross
CORRIDOR_HALF_WIDTH_M = 0.5


@dataclass(frozen=True, kw_only=True)
class TerrainWalkSpec:
    terrain: Path
    gait: Gait | None = None  # None: auto
    speed_mps: float = 0.08
    start_dy_m: float = 0.0  # the start moved sideways (+y) from the documented pose
    start_xy_yaw: tuple[float, float, float] | None = None  # None: documented, else the best start pose
    duration_s: float | None = None  # None: an allowance for the slowest gait the walk may take
    distance_m: float | None = None  # None: to the end of the map ahead

    def __post_init__(self) -> None:
        if self.distance_m is not None and not (math.isfinite(self.distance_m) and 0.0 < self.distance_m <= 1000.0):
            raise ValueError(f"distance must be in (0, 1000] m, got {self.distance_m}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and 0.0 < self.duration_s <= 3600.0):
            raise ValueError(f"duration must be in (0, 3600] s, got {self.duration_s}")
        if not (math.isfinite(self.speed_mps) and 0.0 < self.speed_mps <= 0.2):
            raise ValueError(f"speed must be in (0, 0.2] m/s, got {self.speed_mps}")
        if not (math.isfinite(self.start_dy_m) and abs(self.start_dy_m) <= MAX_START_DY_M):
            raise ValueError(f"start offset must be within +-{MAX_START_DY_M} m, got {self.start_dy_m}")


def start_pose(grid: GroundGrid, terrain: Path) -> tuple[float, float, float]:
    """The bundled sample's documented start pose, else the best start pose found (else the -x edge)."""
    return documented_start(terrain) or grid.default_start_xy_yaw


@dataclass
class TerrainSetup:
    """A robot standing at the start of a terrain, its controller given the terrain's map and stairs."""

    grid: GroundGrid
    start: tuple[float, float, float]
    sim: SimRobot
    controller: Controller
    stairs: StairProfile | None
    frame: SensorFrame  # the sensors the controller was reset on


def set_up_on_terrain(
    geom: RobotGeometry,
    terrain: Path,
    start_dy_m: float = 0.0,
    start_xy_yaw: tuple[float, float, float] | None = None,
    runner: Runner | None = None,
) -> TerrainSetup:
    """The terrain as the simulated ground and the controller's map, the robot at ``start_xy_yaw`` (default
    :func:`start_pose`) moved ``start_dy_m`` sideways, compliance on; ``runner`` plans the steps (default:
    in-process in simulated time, backend.control.plan_worker)."""
    grid = ground_from_file(terrain.read_bytes(), terrain.name)
    x0, y0, yaw0 = start_xy_yaw or start_pose(grid, terrain)
    start = (x0, y0 + start_dy_m, yaw0)
    sim = SimRobot(geom, ground=grid, start_xy_yaw=start)
    controller = Controller(
        geom, compliance_config=ComplianceConfig(), posture_config=PostureConfig(), planner_runner=runner
    )
    frame = sim.read()
    controller.reset(frame)
    controller.set_terrain(terrain_metrics(grid.elevation))
    stairs = stairs_in_map(grid.elevation, start)
    controller.set_stairs(stairs)
    return TerrainSetup(grid, start, sim, controller, stairs, frame)


def distance_ahead_m(grid: GroundGrid, start: tuple[float, float, float]) -> tuple[float, str]:
    """How far the walk may go along the start heading, and why it ends there: the map's edge less the
    stance's reach, or where ``END_GAP_M`` of unknown ground in a row crosses the path's corridor."""
    x0, x1, y0, y1 = grid.elevation.extent_xy_m
    heading = np.array([math.cos(start[2]), math.sin(start[2])])
    origin = np.array(start[:2])
    limits = []
    for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
        if abs(heading[k]) > 1e-9:
            limits.append(((hi if heading[k] > 0 else lo) - origin[k]) / heading[k])
    edge = max(0.0, min(limits) - START_FROM_EDGE_M)
    step = grid.resolution_m
    s = np.arange(0.0, edge + START_FROM_EDGE_M, step)
    normal = np.array([-heading[1], heading[0]])
    lateral = np.linspace(-CORRIDOR_HALF_WIDTH_M, CORRIDOR_HALF_WIDTH_M, 5)
    points = origin + s[:, None, None] * heading + lateral[None, :, None] * normal
    i, j, inside = grid.elevation.cell_of(points)
    unknown = np.any(~inside | ~np.isfinite(grid.elevation.heights[i, j]), axis=1)
    run = max(1, round(END_GAP_M / step))
    gaps = np.convolve(unknown.astype(int), np.ones(run, dtype=int), mode="valid") >= run
    if gaps.any():
        end = max(0.0, float(s[int(np.argmax(gaps))]) - START_FROM_EDGE_M)
        if end < edge:
            return end, f"the known ground ends {end + START_FROM_EDGE_M:.2f} m ahead"
    return edge, "the far edge of the map"


def run_terrain_walk(geom: RobotGeometry, spec: TerrainWalkSpec, recording: Tap = NO_RECORDING) -> dict[str, Any]:
    """Walk across the terrain; the summary of docs/README ("scenario terrain")."""
    setup = set_up_on_terrain(geom, spec.terrain, spec.start_dy_m, spec.start_xy_yaw)
    grid, start, sim, controller, frame = setup.grid, setup.start, setup.sim, setup.controller, setup.frame
    stairs = setup.stairs
    recorded = scenario_recording(recording, "terrain", sim, controller)  # --record
    edge_m, end_reason = distance_ahead_m(grid, start)
    distance_m = edge_m
    if spec.distance_m is not None and spec.distance_m < edge_m:
        distance_m, end_reason = spec.distance_m, f"walked the {spec.distance_m:g} m asked for"
    heading = np.array([math.cos(start[2]), math.sin(start[2])])
    command = Command(spec.speed_mps, gait=spec.gait, auto_gait=spec.gait is None)
    # The time allowed is for the slowest gait the walk may take: auto's most stable, one-by-one (0.046 m/s
    # at its stride limit), or the gait asked for; the stairs gait at its own pace.
    slowest = Gait.ONE_BY_ONE if spec.gait is None else spec.gait
    speed = min(spec.speed_mps, max_speed_mps(slowest, DEFAULT_PARAMS[slowest]))
    if stairs is not None and spec.gait in (None, Gait.STAIRS):  # one run per stairs-gait cycle
        stride_m = stairs_params(float(np.abs(stairs.rise_m).max()), stairs.min_run_m).stride_limit_m
        speed = min(speed, stride_m / (PHASE_TABLES[Gait.STAIRS].stance_steps * STAIRS_STEP_PERIOD_S))
    allowance_s = TIME_ALLOWANCE * distance_m / speed + EXTRA_TIME_S
    max_ticks = round((spec.duration_s or allowance_s) / sim.config.control_dt_s)
    fell, min_margin, changes, adaptations, events = False, 1.0, [], [], []
    t_start = frame.time_s
    wall0 = time.perf_counter()
    along = 0.0
    for _ in range(max_ticks):
        actuators, tel = controller.step(frame, command)
        frame = sim.step(actuators)
        if recorded is not None:
            recorded.tick(command, tel, frame)
        for e in tel.events:
            if e.kind == "gait" and e.message.startswith("auto: "):
                gaits, _, reason = e.message[len("auto: ") :].partition(": ")
                before, _, after = gaits.partition(" -> ")
                changes.append({"t_s": e.time_s, "from": before, "to": after, "reason": reason})
            elif e.kind == "adapt":
                adaptations.append({"t_s": e.time_s, "message": e.message})
        if tel.time_s - t_start > OBSERVER_WARMUP_S:
            min_margin = min(min_margin, tel.stability.margin)
        body_xy = frame.body_pos_w_m[:2]
        if has_fallen(frame, geom, float(grid.height_at(body_xy))):
            fell = True
            break
        along = float((body_xy - np.array(start[:2])) @ heading)
        if along >= distance_m:
            events.append({"t_s": frame.time_s, "kind": "stopped", "message": f"stopped: {end_reason}"})
            break
    return {
        "terrain": spec.terrain.name,
        "gait": "auto" if spec.gait is None else spec.gait.value,
        "fell": fell,
        "start_xy_yaw": list(start),
        "distance_m": along,
        "target_distance_m": distance_m,
        "end_of_map": end_reason,
        "reached_far_edge": bool(along >= edge_m),
        "duration_s": frame.time_s,
        "gait_changes": changes,
        "adaptations": adaptations,
        "events": events,
        "min_margin": min_margin,
        "stairs_risers_in_map": 0 if stairs is None else len(stairs.riser_s_m),
        "sim_rtf": frame.time_s / max(time.perf_counter() - wall0, 1e-9),
    }
