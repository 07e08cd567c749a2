"""Benchmarks behind ``make bench``: writes bench/results.json and prints a table.

These machines are noisy, so every figure comes with a ratio to a baseline
measured in the same process: kinematics against one numpy ufunc call on six
elements (the unit cost of vectorised code on tiny arrays), physics against
one MuJoCo step of a lone sphere resting on a plane, perception against one
``np.sort`` of 1M float64 (the unit cost of one pass over a million points).
``--perception`` runs the perception figures alone.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
import timeit
import tracemalloc
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
from console_bench import console_markdown, run_console_bench  # bench/ is on sys.path: run as bench/run.py

from backend.control.compliance import ComplianceConfig, ComplianceController
from backend.control.controller import Command, Controller
from backend.control.gaits import Gait, LegPhase
from backend.control.posture import PostureConfig, PostureController
from backend.control.servo import JointServo
from backend.control.stability import StabilityObserver
from backend.frames import ActuatorCommand, SensorFrame
from backend.scenarios.rough import RoughSpec
from backend.scenarios.terrain_walk import set_up_on_terrain
from backend.world.sim import SimRobot
from backend.world.terrain import scatter_bricks
from robot_model import REFERENCE
from robot_model.kinematics import (
    body_fk,
    body_ik,
    jbar,
    jbar_inverse,
    nominal_feet_in_leg_frames,
    nominal_stance_q,
)
from robot_model.mass import cog_jacobian

TERRAINS = Path(__file__).resolve().parents[1] / "static" / "terrains"

RESULTS = Path(__file__).with_name("results.json")
REPEATS = 7


def per_call_us(fn: Callable[[], object], number: int) -> float:
    """Median over REPEATS of the mean time per call [us]."""
    return statistics.median(timeit.repeat(fn, number=number, repeat=REPEATS)) / number * 1e6


def physics_steps_per_s(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    rates = []
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def baseline_sphere() -> tuple[mujoco.MjModel, mujoco.MjData]:
    xml = """<mujoco><worldbody><geom type="plane" size="5 5 .1"/>
    <body pos="0 0 .1"><freejoint/><geom size=".1"/></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for _ in range(500):
        mujoco.mj_step(model, data)
    return model, data


def standing_robot() -> tuple[SimRobot, JointServo]:
    sim = SimRobot(REFERENCE)
    servo = JointServo.for_robot(REFERENCE)
    q_ref = nominal_stance_q(REFERENCE)
    frame = sim.read()
    for _ in range(500):  # settle contacts, then freeze the servo forces
        frame = sim.step(ActuatorCommand(servo.update(frame.actuator_pos_m, frame.actuator_vel_mps, q_ref).force_n))
    return sim, servo


WALK_SPEED_MPS = {Gait.TRIPOD: 0.17, Gait.QUADRUPED: 0.10, Gait.ONE_BY_ONE: 0.05}


def warm_up(sim: SimRobot, controller: Controller, frame: SensorFrame, command: Command, seconds: float) -> SensorFrame:
    """Run the stack ``seconds`` of simulated time before measuring; returns the latest frame."""
    for _ in range(round(seconds / sim.config.control_dt_s)):
        actuators, _ = controller.step(frame, command)
        frame = sim.step(actuators)
    return frame


def walking(gait: Gait, warmup_s: float = 2.0, measure_s: float = 6.0) -> dict[str, float]:
    """Controller tick cost while walking, and the full stack against the bare physics of the same run."""
    sim = SimRobot(REFERENCE)
    controller = Controller(REFERENCE)
    frame = sim.read()
    controller.reset(frame)
    command = Command(WALK_SPEED_MPS[gait], gait=gait)
    frame = warm_up(sim, controller, frame, command, warmup_s)
    ctl_s, sim_s, adapt_events = [], [], 0
    for _ in range(round(measure_s / sim.config.control_dt_s)):
        t0 = time.perf_counter()
        actuators, tel = controller.step(frame, command)
        t1 = time.perf_counter()
        adapt_events += sum(e.kind == "adapt" for e in tel.events)
        frame = sim.step(actuators)
        ctl_s.append(t1 - t0)
        sim_s.append(time.perf_counter() - t1)
    ctl_us, sim_total = np.array(ctl_s) * 1e6, float(np.sum(sim_s))
    full_rtf = measure_s / (sim_total + float(np.sum(ctl_s)))
    bare_rtf = measure_s / sim_total
    return {
        "controller_tick_median_us": float(np.median(ctl_us)),
        "controller_tick_p99_us": float(np.percentile(ctl_us, 99)),
        "controller_tick_max_us": float(ctl_us.max()),
        "physics_tick_median_us": float(np.median(np.array(sim_s) * 1e6)),
        "full_stack_rtf": full_rtf,
        "bare_physics_rtf": bare_rtf,
        "ratio_full_to_bare": full_rtf / bare_rtf,
        "adaptation_events": adapt_events,  # false alarms: nothing pushes the robot here
    }


def synthetic_cloud(n: int, side_m: float, rng: np.random.Generator) -> np.ndarray:
    """n points (n, 3) on a wavy square of side_m, 5 mm noise."""
    xy = rng.uniform(-side_m / 2, side_m / 2, (n, 2))
    z = 0.1 * np.sin(xy[:, 0]) * np.cos(xy[:, 1]) + rng.normal(0.0, 0.005, n)
    return np.column_stack([xy, z])


def best_s(fn: Callable[[], object], repeat: int = 3) -> float:
    """Best of ``repeat`` wall times of one call [s] (the machine is shared: the best is the least disturbed)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def perception() -> dict:
    """Point cloud -> map + metrics at 1M and 10M points, loading, one LIDAR scan and one spindle sweep."""
    from backend.perception import (
        LidarConfig,
        build_elevation_map,
        fuse_points,
        heightfield_data,
        load_cloud,
        load_cloud_bytes,
        simulate_scan,
        simulate_sweep,
        terrain_mesh,
        terrain_metrics,
    )
    from backend.perception.raycast import heightfield_caster
    from backend.perception.writers import cloud_bytes

    rng = np.random.default_rng(0)
    one_m = synthetic_cloud(1_000_000, 10.0, rng)
    sort_s = best_s(lambda: np.sort(one_m[:, 2]), 5)
    map_1m = best_s(lambda: terrain_metrics(build_elevation_map(one_m)))
    grid_1m = best_s(lambda: build_elevation_map(one_m))
    loads = {}
    for name in ("cloud.npy", "cloud.laz", "cloud.pcd"):
        data = cloud_bytes(one_m, name)
        loads[name] = {"s": best_s(lambda d=data, n=name: load_cloud_bytes(d, n), 2), "mb": len(data) / 1e6}
    one_m = np.empty((0, 3))  # free it before the 10M cloud

    ten_m = synthetic_cloud(10_000_000, 20.0, rng)
    tracemalloc.start()
    start = time.perf_counter()
    big = build_elevation_map(ten_m)
    terrain_metrics(big)
    map_10m = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    input_mb = ten_m.nbytes / 1e6
    ten_m = np.empty((0, 3))

    world = terrain_worlds(rng)
    terrain = build_elevation_map(load_cloud(TERRAINS / "bricks.laz").points_m)
    cast = heightfield_caster(terrain)
    config = LidarConfig()
    body = np.array([-1.3, 0.0, REFERENCE.body.standing_height_m])
    mount = REFERENCE.body.lidar_mount_in_body_m
    scan_s = best_s(lambda: simulate_scan(cast, body, np.eye(3), 0.3, mount, config, rng), 5)
    sweep = simulate_sweep(cast, body, np.eye(3), mount, config, rng)
    sweep_s = best_s(lambda: simulate_sweep(cast, body, np.eye(3), mount, config, rng), 2)
    fuse_s = best_s(lambda: fuse_points(terrain, sweep.points_w), 5)
    hfield_s = best_s(lambda: heightfield_data(terrain), 5)
    mesh_s = best_s(lambda: terrain_mesh(terrain), 5)
    return {
        "baseline_sort_1m_s": sort_s,
        "map_metrics_1m_s": map_1m,
        "grid_1m_s": grid_1m,
        "map_metrics_10m_s": map_10m,
        "map_metrics_10m_peak_mb": peak / 1e6 + input_mb,
        "map_10m_cells": list(big.shape),
        "load_1m": loads,
        "lidar_scan_ms": scan_s * 1e3,
        "lidar_sweep_s": sweep_s,
        "lidar_sweep_beams": len(sweep.ranges_m),
        "lidar_sweep_points": len(sweep.points_w),
        "fuse_sweep_ms": fuse_s * 1e3,
        "heightfield_data_ms": hfield_s * 1e3,
        "terrain_mesh_ms": mesh_s * 1e3,
        "terrain_cells": list(terrain.shape),
        **world,
    }


def airborne_tile(n: int, rng: np.random.Generator) -> np.ndarray:
    """n points (n, 3) of a 2 x 1.25 km airborne tile (4 points per square metre), rolling hills, 3 cm noise,
    at UTM-like coordinates."""
    xy = rng.uniform([0.0, 0.0], [2000.0, 1250.0], (n, 2))
    z = 30.0 * np.sin(xy[:, 0] / 300.0) + 15.0 * np.cos(xy[:, 1] / 200.0) + rng.normal(0.0, 0.03, n)
    return np.column_stack([xy + np.array([512_000.0, 4_100_000.0]), z + 200.0])


def terrain_worlds(rng: np.random.Generator) -> dict:
    """A 10M-point airborne tile to its ROI map and start poses (peak memory of the pipeline, the points'
    own array included), and the start-pose search alone on a 500 x 500 map."""
    from backend.loading.pipeline import WorldRequest, build_world
    from backend.perception import build_elevation_map, terrain_metrics
    from backend.perception.cloud import CloudConfig, prepare_cloud
    from backend.perception.readers import RawPoints
    from backend.perception.start_poses import StartPoseFinder
    from backend.world.ground import GroundGrid

    points = airborne_tile(10_000_000, rng)
    offset = np.floor(points.min(axis=0))
    raw = RawPoints(points - offset, offset, None, "metres", np.ones(3), crs="projected CRS (bench)")
    points = np.empty((0, 3))
    tracemalloc.start()
    start = time.perf_counter()
    world = build_world(prepare_cloud(raw, "tile", CloudConfig()), WorldRequest())
    tile_s = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    input_mb = raw.xyz.nbytes / 1e6
    del raw
    flat = synthetic_cloud(1_000_000, 10.0, rng)
    elevation = build_elevation_map(flat)
    grid = GroundGrid(elevation)
    traversability = terrain_metrics(elevation).traversability
    finder = StartPoseFinder(REFERENCE)
    search_s = best_s(lambda: finder.find(elevation, traversability, grid.height_at), 3)
    return {
        "world_10m_tile_s": tile_s,
        "world_10m_tile_peak_mb": peak / 1e6 + input_mb,
        "world_10m_tile_cells": list(world.ground.shape) if world.ground is not None else None,
        "world_10m_tile_start_poses": len(world.search.poses),
        "world_10m_tile_timing_s": world.timing_s,
        "start_pose_search_cells": list(elevation.shape),
        "start_pose_search_s": search_s,
        "start_pose_search_tried": finder.find(elevation, traversability, grid.height_at).tried,
    }


def perception_markdown(p: dict) -> str:
    sort = p["baseline_sort_1m_s"]
    rows = [
        (
            "1M points -> 2 cm grid + metrics",
            f"{p['map_metrics_1m_s']:.2f} s",
            f"{p['map_metrics_1m_s'] / sort:.0f}x sort",
        ),
        ("1M points -> grid only", f"{p['grid_1m_s']:.2f} s", f"{p['grid_1m_s'] / sort:.0f}x sort"),
        (
            f"10M points -> grid ({p['map_10m_cells'][1]} x {p['map_10m_cells'][0]}) + metrics",
            f"{p['map_metrics_10m_s']:.2f} s, peak {p['map_metrics_10m_peak_mb']:.0f} MB",
            f"{p['map_metrics_10m_s'] / sort:.0f}x sort",
        ),
    ]
    for name, entry in p["load_1m"].items():
        rows.append((f"load + clean 1M points, {name[6:].upper()} ({entry['mb']:.1f} MB)", f"{entry['s']:.2f} s", ""))
    rows += [
        ("LIDAR scan, 541 beams, numpy heightfield caster", f"{p['lidar_scan_ms']:.1f} ms", ""),
        (
            f"LIDAR spindle sweep, {p['lidar_sweep_beams']:,} beams -> {p['lidar_sweep_points']:,} points",
            f"{p['lidar_sweep_s']:.2f} s",
            "",
        ),
        ("fuse one sweep into the map", f"{p['fuse_sweep_ms']:.1f} ms", ""),
        (
            f"heightfield data, {p['terrain_cells'][1]} x {p['terrain_cells'][0]} map",
            f"{p['heightfield_data_ms']:.2f} ms",
            "",
        ),
        ("ray-only mesh of the same map", f"{p['terrain_mesh_ms']:.2f} ms", ""),
        (
            f"10M-point airborne tile -> ROI map ({_cells(p['world_10m_tile_cells'])}) + "
            f"{p['world_10m_tile_start_poses']} start poses",
            f"{p['world_10m_tile_s']:.2f} s, peak {p['world_10m_tile_peak_mb']:.0f} MB",
            f"{p['world_10m_tile_s'] / sort:.0f}x sort",
        ),
        (
            f"start-pose search, {_cells(p['start_pose_search_cells'])} map, {p['start_pose_search_tried']:,} poses",
            f"{p['start_pose_search_s']:.2f} s",
            f"{p['start_pose_search_s'] / sort:.0f}x sort",
        ),
        ("baseline: np.sort of 1M float64", f"{sort * 1e3:.0f} ms", "1"),
    ]
    lines = ["| perception | value | ratio |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def _cells(shape: list[int] | None) -> str:
    return "none" if shape is None else f"{shape[1]} x {shape[0]}"


def compliance_tick_us(geom, six_supports: bool = False) -> float:
    """Posture + six foot impedances + load sharing + touch-down check for one tick, on a plan taken from a
    tripod walk (three supports: nothing to share), or with all six feet supporting (the least-squares
    shares of six loads every tick)."""
    sim = SimRobot(geom)
    controller = Controller(geom, compliance_config=ComplianceConfig(), posture_config=PostureConfig())
    frame = sim.read()
    controller.reset(frame)
    command = Command(0.1, gait=Gait.TRIPOD)
    for _ in range(300):
        actuators, _ = controller.step(frame, command)
        frame = sim.step(actuators)
    plan = controller.plan
    compliance = ComplianceController(geom, ComplianceConfig())
    posture = PostureController(PostureConfig())
    if six_supports:
        plan = replace(plan, phases=(LegPhase.STANCE,) * 6, landing=())
    contact = tuple(p is LegPhase.STANCE for p in plan.phases)
    rpy = np.array([0.001, -0.002, 0.0])

    def tick() -> None:
        leveled = posture.update(plan, rpy)
        compliance.update(leveled, frame.foot_force_w_n, contact, frame.actuator_pos_m)

    return per_call_us(tick, 2000)


def rough_terrain(warmup_s: float = 2.0, measure_s: float = 6.0) -> dict[str, float]:
    """The rough-terrain scenario's stack (20 mm bricks, tripod, 2.5 s swings, compliance on):
    controller tick and real-time factor, against the bare physics of the same run."""
    spec = RoughSpec(brick_height_m=0.02, seed=0)
    sim = SimRobot(REFERENCE, bricks=scatter_bricks(spec.bricks()))
    controller = Controller(REFERENCE, compliance_config=ComplianceConfig(), posture_config=PostureConfig())
    frame = sim.read()
    controller.reset(frame)
    command = Command(spec.speed_mps, gait=spec.gait, params=spec.params)
    frame = warm_up(sim, controller, frame, command, warmup_s)
    ctl_s, sim_s = [], []
    for _ in range(round(measure_s / sim.config.control_dt_s)):
        t0 = time.perf_counter()
        actuators, _ = controller.step(frame, command)
        t1 = time.perf_counter()
        frame = sim.step(actuators)
        ctl_s.append(t1 - t0)
        sim_s.append(time.perf_counter() - t1)
    full_rtf = measure_s / (float(np.sum(sim_s)) + float(np.sum(ctl_s)))
    bare_rtf = measure_s / float(np.sum(sim_s))
    return {
        "controller_tick_median_us": float(np.median(ctl_s) * 1e6),
        "controller_tick_p99_us": float(np.percentile(ctl_s, 99) * 1e6),
        "physics_tick_median_us": float(np.median(sim_s) * 1e6),
        "full_stack_rtf": full_rtf,
        "bare_physics_rtf": bare_rtf,
        "ratio_full_to_bare": full_rtf / bare_rtf,
    }


def mapped_walk(warmup_s: float = 2.0, measure_s: float = 30.0) -> dict[str, float]:
    """bricks.laz in ``auto`` from its start, on its map (compliance on): the controller tick, and the ticks at a
    step boundary, where the planner plans the next step (stride bisection, partial steps, footholds off holes
    and edges), against the median tick of the same run."""
    setup = set_up_on_terrain(REFERENCE, TERRAINS / "bricks.laz")
    sim, controller, frame = setup.sim, setup.controller, setup.frame
    command = Command(0.08, auto_gait=True)
    frame = warm_up(sim, controller, frame, command, warmup_s)
    ticks, boundary, index = [], [], None
    for _ in range(round(measure_s / sim.config.control_dt_s)):
        t0 = time.perf_counter()
        actuators, tel = controller.step(frame, command)
        ticks.append(time.perf_counter() - t0)
        if index is not None and tel.step_index != index:  # this tick planned the next step
            boundary.append(ticks[-1])
        index = tel.step_index
        frame = sim.step(actuators)
    ctl_us, boundary_us = np.array(ticks) * 1e6, np.array(boundary) * 1e6
    median = float(np.median(ctl_us))
    return {
        "controller_tick_median_us": median,
        "controller_tick_p99_us": float(np.percentile(ctl_us, 99)),
        "step_boundary_ticks": len(boundary),
        "step_boundary_tick_median_us": float(np.median(boundary_us)),
        "step_boundary_tick_max_us": float(boundary_us.max()),
        "ratio_boundary_max_to_median": float(boundary_us.max()) / median,
    }


def markdown(results: dict) -> str:
    """The figures as Markdown tables, for docs/performance.md."""
    lines = ["| benchmark | value | ratio |", "|---|---|---|"]
    names = {
        "six_leg_ik_us": "six-leg IK",
        "six_leg_ik_jacobians_us": "six-leg IK + Jbar + Jbar^-1",
        "six_leg_fk_newton_us": "six-leg FK (Newton)",
        "cog_jacobian_us": "COG Jacobian (3 x 24)",
        "stability_observer_tick_us": "stability observer, one tick",
        "compliance_tick_us": "compliance (posture + 6 impedances + touch-downs), one tick",
        "compliance_six_supports_tick_us": "compliance, six supports sharing their load, one tick",
    }
    for key, entry in results["kinematics"].items():
        lines.append(f"| {names[key]} | {entry['us']:.0f} us | {entry['ratio_to_ufunc']:.0f}x ufunc |")
    phys, ctl, base = results["physics"], results["control"], results["baseline"]
    steps, ratio = phys["standing_steps_per_s"], phys["ratio_to_sphere"]
    lines.append(f"| physics, standing robot | {steps:,.0f} steps/s | {ratio:.3f}x sphere |")
    lines.append(
        f"| standing tick (servo + 2 physics steps) | {ctl['tick_us']:.0f} us | RTF {ctl['realtime_factor']:.1f} |"
    )
    lines.append(f"| baseline: numpy ufunc, 6 elements | {base['numpy_ufunc_6_elements_us']:.2f} us | 1 |")
    lines.append(f"| baseline: lone sphere | {base['sphere_steps_per_s']:,.0f} steps/s | 1 |")
    lines += [
        "",
        "| gait | controller tick median | p99 | physics tick median | RTF full stack | RTF bare physics | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for gait, w in results["walking"].items():
        lines.append(
            f"| {gait} | {w['controller_tick_median_us']:.0f} us | {w['controller_tick_p99_us']:.0f} us | "
            f"{w['physics_tick_median_us']:.0f} us | {w['full_stack_rtf']:.2f} | {w['bare_physics_rtf']:.2f} | "
            f"{w['ratio_full_to_bare']:.2f} |"
        )
    if "perception" in results:
        lines += ["", perception_markdown(results["perception"])]
    if "console" in results:
        lines += console_markdown(results["console"])
    r = results["rough_terrain"]
    lines += [
        "",
        "| rough terrain (20 mm bricks, tripod 2.5 s) | controller tick median | p99 | physics tick median "
        "| RTF full stack | RTF bare physics | ratio |",
        "|---|---|---|---|---|---|---|",
        f"| compliance on | {r['controller_tick_median_us']:.0f} us | {r['controller_tick_p99_us']:.0f} us | "
        f"{r['physics_tick_median_us']:.0f} us | {r['full_stack_rtf']:.2f} | {r['bare_physics_rtf']:.2f} | "
        f"{r['ratio_full_to_bare']:.2f} |",
    ]
    m = results["mapped_walk"]
    lines += [
        "",
        "| bricks.laz in auto, on its map (30 s) | controller tick median | p99 | step-boundary ticks "
        "| their median | their max | max / median tick |",
        "|---|---|---|---|---|---|---|",
        f"| compliance on | {m['controller_tick_median_us']:.0f} us | {m['controller_tick_p99_us']:.0f} us | "
        f"{m['step_boundary_ticks']} | {m['step_boundary_tick_median_us']:.0f} us | "
        f"{m['step_boundary_tick_max_us']:.0f} us | {m['ratio_boundary_max_to_median']:.1f}x |",
    ]
    return "\n".join(lines)


def main() -> int:
    if "--perception" in sys.argv:
        results = {"perception": perception()}
        print(perception_markdown(results["perception"]))
        return 0
    geom = REFERENCE
    a, b = np.random.default_rng(0).random((2, 6))
    unit_us = per_call_us(lambda: a * b, 200_000)

    p0 = np.array([0.0, 0.0, geom.body.standing_height_m])
    R0 = np.eye(3)
    feet = p0 + geom.nominal_feet_in_body
    pose = body_ik(geom, p0, R0, feet)
    guess = nominal_feet_in_leg_frames(geom)

    def ik_and_jacobians() -> None:
        p = body_ik(geom, p0, R0, feet)
        jbar(geom, R0, p)
        jbar_inverse(geom, R0, p)

    observer = StabilityObserver(geom)
    rng = np.random.default_rng(1)
    stance_forces = np.array([174.0, 174.0, 290.0, 172.0, 172.0, 290.0])
    noisy = [stance_forces + rng.normal(0.0, 8.0, 6) for _ in range(64)]
    counter = iter(range(10**9))

    def observer_tick() -> None:
        observer.update(noisy[next(counter) % 64], feet)

    kin = {
        "six_leg_ik_us": per_call_us(lambda: body_ik(geom, p0, R0, feet), 3000),
        "six_leg_ik_jacobians_us": per_call_us(ik_and_jacobians, 2000),
        "six_leg_fk_newton_us": per_call_us(lambda: body_fk(geom, p0, R0, pose.q_m, guess), 500),
        "cog_jacobian_us": per_call_us(lambda: cog_jacobian(geom, p0, R0, pose), 500),
        "stability_observer_tick_us": per_call_us(observer_tick, 2000),
        "compliance_tick_us": compliance_tick_us(geom),
        "compliance_six_supports_tick_us": compliance_tick_us(geom, six_supports=True),
    }

    sphere_model, sphere_data = baseline_sphere()
    sphere_rate = physics_steps_per_s(sphere_model, sphere_data, 20_000)
    sim, servo = standing_robot()
    robot_rate = physics_steps_per_s(sim.model, sim.data, 3000)
    q_ref = nominal_stance_q(geom)
    frame = sim.read()

    def control_tick() -> None:
        nonlocal frame
        out = servo.update(frame.actuator_pos_m, frame.actuator_vel_mps, q_ref)
        frame = sim.step(ActuatorCommand(out.force_n))

    tick_us = per_call_us(control_tick, 300)

    walk = {gait.value: walking(gait) for gait in WALK_SPEED_MPS}  # the walking gaits, not carrying or stairs
    rough = rough_terrain()
    mapped = mapped_walk()

    results = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "mujoco": mujoco.__version__},
        "baseline": {"numpy_ufunc_6_elements_us": unit_us, "sphere_steps_per_s": sphere_rate},
        "kinematics": {k: {"us": v, "ratio_to_ufunc": v / unit_us} for k, v in kin.items()},
        "physics": {
            "standing_steps_per_s": robot_rate,
            "ratio_to_sphere": robot_rate / sphere_rate,
            "realtime_factor_bare": robot_rate * sim.config.physics_dt_s,
        },
        "control": {
            "tick_us": tick_us,
            "realtime_factor": sim.config.control_dt_s / (tick_us * 1e-6),
            "ticks_per_physics_ms": sim.config.substeps,
        },
        "walking": walk,
        "perception": perception(),
        "console": run_console_bench(),
        "rough_terrain": rough,
        "mapped_walk": mapped,
    }
    RESULTS.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    print(f"baseline: numpy ufunc on 6 elements {unit_us:.2f} us; lone sphere {sphere_rate:,.0f} steps/s")
    print(f"{'benchmark':34s} {'value':>14s} {'ratio':>10s}")
    for name, entry in results["kinematics"].items():
        print(f"{name:34s} {entry['us']:11.1f} us {entry['ratio_to_ufunc']:9.0f}x ufunc")
    print(f"{'physics, standing robot':34s} {robot_rate:8,.0f} steps/s {robot_rate / sphere_rate:9.3f}x sphere")
    print(
        f"{'control tick (servo + 2 steps)':34s} {tick_us:11.1f} us   RTF {results['control']['realtime_factor']:.1f}"
    )
    header = ("walking", "ctl median", "ctl p99", "physics", "RTF full", "RTF bare", "ratio")
    print("{:12s} {:>11s} {:>9s} {:>9s} {:>9s} {:>9s} {:>6s}".format(*header))
    for name, w in walk.items():
        print(
            f"{name:12s} {w['controller_tick_median_us']:8.0f} us {w['controller_tick_p99_us']:6.0f} us "
            f"{w['physics_tick_median_us']:6.0f} us {w['full_stack_rtf']:9.2f} {w['bare_physics_rtf']:9.2f} "
            f"{w['ratio_full_to_bare']:6.2f}"
        )
    print(perception_markdown(results["perception"]))
    for d in results["console"]["deliver"]:
        print(
            f"console, {d['clients']:2d} clients: {d['pose_updates_per_s_per_client_mean']:5.1f} pose updates/s each "
            f"(min {d['pose_updates_per_s_per_client_min']:.1f}), {d['console_cpu_per_update_ms']:.2f} ms CPU/update"
        )
    print(
        f"{'rough terrain':12s} {rough['controller_tick_median_us']:8.0f} us {rough['controller_tick_p99_us']:6.0f} us "
        f"{rough['physics_tick_median_us']:6.0f} us {rough['full_stack_rtf']:9.2f} {rough['bare_physics_rtf']:9.2f} "
        f"{rough['ratio_full_to_bare']:6.2f}"
    )
    print(
        f"{'bricks.laz, auto':12s} {mapped['controller_tick_median_us']:8.0f} us "
        f"{mapped['controller_tick_p99_us']:6.0f} us; {mapped['step_boundary_ticks']} step boundaries: median "
        f"{mapped['step_boundary_tick_median_us']:.0f} us, max {mapped['step_boundary_tick_max_us']:.0f} us "
        f"({mapped['ratio_boundary_max_to_median']:.1f}x the median tick)"
    )
    print(f"wrote {RESULTS}")
    if "--markdown" in sys.argv:
        print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
