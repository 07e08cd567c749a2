"""The ``hexapod`` command line.

hexapod model --xml FILE                       write the generated MJCF
hexapod scenario stand --duration 10 --out DIR stand and write DIR/summary.json
hexapod terrain FILE [--roi X0,X1,Y0,Y1] [--resolution R] --out DIR  cloud -> world: map, metrics, start poses
hexapod scenario stairs --steps 4 --rise 0.12 --run 0.30 --out DIR  climb up and down a staircase
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import zenoh

from backend.cli.args import body_speed, duration, finite, positive, roi_box, start_pose, yaw_rate
from backend.cli.service import HANDLERS as SERVICE_HANDLERS
from backend.cli.service import add_service_parsers
from backend.control.command import PUSH_MAX_FORCE_N
from backend.control.gaits import Gait
from backend.recording.cli import add_record_arguments, recording_from_args

GAIT_CHOICES = " | ".join(g.value for g in Gait)


def _gait(text: str) -> Gait:
    try:
        return Gait.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _gait_or_auto(text: str) -> Gait | str:
    return "auto" if text.strip().lower() == "auto" else _gait(text)


def _switch(text: str) -> tuple[float, Gait]:
    time_text, sep, gait_text = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"a switch is TIME:GAIT, e.g. 8:one-by-one, got {text!r}")
    when = finite(time_text)
    if when < 0.0:
        raise argparse.ArgumentTypeError(f"switch time must be >= 0 s, got {time_text}")
    return when, _gait(gait_text)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hexapod", description="hexapod-rescue: simulated parallel-leg hexapod")
    commands = parser.add_subparsers(dest="command", required=True)

    model = commands.add_parser("model", help="write the generated MuJoCo model")
    model.add_argument("--xml", required=True, type=Path, help="output MJCF file")

    scenario = commands.add_parser("scenario", help="run a headless scenario")
    scenarios = scenario.add_subparsers(dest="scenario", required=True)
    stand = scenarios.add_parser("stand", help="the joint servo holds the nominal stance")
    stand.add_argument("--duration", type=duration, default=10.0, help="simulated seconds (default 10)")
    stand.add_argument("--out", type=Path, default=Path("out/stand"), help="output folder for summary.json")

    walk = scenarios.add_parser("walk", help="walk on flat ground with a constant command")
    walk.add_argument("--gait", type=_gait, default=Gait.TRIPOD, help=GAIT_CHOICES)
    walk.add_argument("--vx", type=body_speed, default=0.15, help="forward speed command [m/s] (default 0.15)")
    walk.add_argument("--vy", type=body_speed, default=0.0, help="sideways speed command, left positive [m/s]")
    walk.add_argument("--yaw-rate", type=yaw_rate, default=0.0, help="turn rate command, left positive [rad/s]")
    walk.add_argument("--duration", type=duration, default=20.0, help="simulated seconds (default 20)")
    walk.add_argument(
        "--switch",
        type=_switch,
        action="append",
        default=[],
        metavar="TIME:GAIT",
        help="change gait at TIME seconds (repeatable), e.g. --switch 8:one-by-one",
    )
    walk.add_argument("--out", type=Path, default=Path("out/walk"), help="output folder")
    add_record_arguments(walk)

    push = scenarios.add_parser("push-recovery", help="tripod walking pushed sideways at 18, 27 and 36 s (paper 5.2)")
    push.add_argument(
        "--forces", type=_forces, default=(250.0, 400.0, 750.0), help="three push forces [N] (default 250,400,750)"
    )
    push.add_argument("--no-adapt", action="store_true", help="switch margin-triggered adaptation off")
    push.add_argument("--out", type=Path, default=Path("out/push-recovery"), help="output folder")
    add_record_arguments(push)

    terrain = commands.add_parser("terrain", help="point cloud -> elevation map, terrain metrics and stairs")
    terrain.add_argument("file", type=Path, help="PLY, PCD, LAS/LAZ, XYZ/CSV/TXT or NPY point cloud")
    terrain.add_argument(
        "--resolution", type=positive, default=None, help="grid cell size [m] (default: from the point density)"
    )
    terrain.add_argument("--roi", type=roi_box, default=None, metavar="X0,X1,Y0,Y1", help="the world's region [m]")
    terrain.add_argument("--out", type=Path, default=Path("out/terrain"), help="folder for summary.json, elevation.png")

    walk_terrain = scenarios.add_parser("terrain", help="walk across a point-cloud terrain (gait or auto)")
    walk_terrain.add_argument("--terrain", type=Path, required=True, metavar="FILE", help="point-cloud file")
    walk_terrain.add_argument("--gait", type=_gait_or_auto, default="auto", help=f"{GAIT_CHOICES} | auto (default)")
    walk_terrain.add_argument("--vx", type=body_speed, default=0.08, help="forward speed command [m/s] (default 0.08)")
    walk_terrain.add_argument(
        "--start-dy", type=finite, default=0.0, metavar="M", help="start this far to the side (+y) [m] (default 0)"
    )
    walk_terrain.add_argument(
        "--start", type=start_pose, default=None, metavar="X,Y,YAW", help="start pose [m, m, rad] (default: found)"
    )
    walk_terrain.add_argument("--duration", type=duration, default=None, help="bound the walk [s of simulated time]")
    walk_terrain.add_argument(
        "--distance", type=positive, default=None, help="stop after this far along the start heading [m]"
    )
    walk_terrain.add_argument("--out", type=Path, default=Path("out/terrain-walk"), help="output folder")
    add_record_arguments(walk_terrain)

    add_service_parsers(commands)

    limit = scenarios.add_parser("push-limit", help="bisect the largest 0.3 s sideways push the robot survives")
    limit.add_argument("--no-adapt", action="store_true", help="switch margin-triggered adaptation off")
    limit.add_argument("--out", type=Path, default=Path("out/push-limit"), help="output folder")

    rough = scenarios.add_parser("rough-terrain", help="blind walking over bricks on the floor (paper 5.1)")
    rough.add_argument("--brick-height", type=_brick_height, default=0.02, help="brick height [m] (default 0.02)")
    rough.add_argument("--rubble", action="store_true", help="random rubble: heights in [0, brick height]")
    rough.add_argument("--seed", type=_seed, default=0, help="terrain seed (default 0)")
    rough.add_argument("--gait", type=_gait, default=Gait.TRIPOD, help=GAIT_CHOICES)
    rough.add_argument("--no-compliance", action="store_true", help="switch compliance and posture off")
    rough.add_argument(
        "--adapt", action="store_true", help="margin-triggered adaptation on (without the push reflexes)"
    )
    rough.add_argument("--out", type=Path, default=Path("out/rough-terrain"), help="output folder")
    add_record_arguments(rough)

    for name, load, distance in (
        ("carry-one", "5 kg at foot 1", 2.0),
        ("carry-two", "a 15 kg box between feet 1, 2", 1.0),
    ):
        carry = scenarios.add_parser(name, help=f"take up {load}, walk carrying it, put it down (paper 4.1.2)")
        carry.add_argument(
            "--distance", type=positive, default=distance, help=f"walk this far [m] (default {distance})"
        )
        carry.add_argument("--vx", type=positive, default=0.05, help="speed asked for [m/s]; the crawl limits it")
        carry.add_argument("--max-duration", type=duration, default=200.0, help="give up after this [s]")
        carry.add_argument("--out", type=Path, default=Path(f"out/{name}"), help="output folder")
        add_record_arguments(carry)

    stairs = scenarios.add_parser("stairs", help="climbing-stairs gait: up a staircase, over the landing, down")
    stairs.add_argument("--steps", type=_count, default=4, help="number of steps up (and down) (default 4)")
    stairs.add_argument("--rise", type=finite, default=0.12, help="step rise [m] (default 0.12)")
    stairs.add_argument("--run", type=finite, default=0.30, help="tread depth [m] (default 0.30)")
    stairs.add_argument("--landing", type=finite, default=1.5, help="top landing length [m] (default 1.5)")
    stairs.add_argument("--up-only", action="store_true", help="no way down: stop on the landing")
    stairs.add_argument("--given", action="store_true", help="tell the controller the dimensions, not the map")
    stairs.add_argument("--out", type=Path, default=Path("out/stairs"), help="output folder")
    add_record_arguments(stairs)
    return parser


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"steps must be a whole number, got {text!r}") from None


def _brick_height(text: str) -> float:
    from backend.world.terrain import MAX_BRICK_HEIGHT_M

    value = finite(text)
    if not 0.0 < value <= MAX_BRICK_HEIGHT_M:
        raise argparse.ArgumentTypeError(f"brick height must be in (0, {MAX_BRICK_HEIGHT_M}] m, got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be a whole number, got {text!r}") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"seed must be in [0, 2^32), got {text}")
    return value


def _forces(text: str) -> tuple[float, ...]:
    parts = [p for p in text.split(",") if p.strip()]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"give three forces F1,F2,F3 in N, got {text!r}")
    values = tuple(finite(p) for p in parts)
    if any(not 0.0 <= v <= PUSH_MAX_FORCE_N for v in values):
        raise argparse.ArgumentTypeError(f"push forces must be in [0, {PUSH_MAX_FORCE_N:.0f}] N, got {text}")
    return values


def _recording(args: argparse.Namespace, scenario: str):
    """``--record``'s recorder for a scenario (blocking, never dropping: a scenario has no real-time tick)."""
    return recording_from_args(args, "hexapod", f"scenario {scenario}", block=True)


def _cmd_model(args: argparse.Namespace) -> int:
    from robot_model import REFERENCE
    from robot_model.mjcf import write_xml

    args.xml.parent.mkdir(parents=True, exist_ok=True)
    write_xml(REFERENCE, str(args.xml))
    print(f"wrote {args.xml}")
    return 0


def _cmd_stand(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.stand import run_stand
    from robot_model import REFERENCE

    summary = run_stand(REFERENCE, args.duration)
    path = write_summary(args.out, summary)
    keys = ("fell", "body_height_m", "body_height_std_m", "max_loop_error_m", "foot_force_sum_n", "weight_n", "sim_rtf")
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    print(f"wrote {path}")
    return 0


def _cmd_walk(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.walk import WalkSpec, run_walk, write_walk_outputs
    from robot_model import REFERENCE

    spec = WalkSpec(
        gait=args.gait,
        vx_mps=args.vx,
        vy_mps=args.vy,
        yaw_rate_rad_s=args.yaw_rate,
        duration_s=args.duration,
        switches=tuple(args.switch),
    )
    with _recording(args, "walk") as recording:
        summary, log = run_walk(REFERENCE, spec, recording)
    path = write_summary(args.out, summary)
    csv_path, png_path = write_walk_outputs(args.out, log)
    keys = (
        "fell",
        "distance_m",
        "mean_speed_mps",
        "lateral_drift_m",
        "heading_error_rad",
        "duty_factor_measured",
        "max_tracking_error_m",
        "sim_rtf",
    )
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    for event in summary["events"]:
        print(f"  {event['t_s']:7.2f} s  {event['kind']:8s} {event['message']}")
    print(f"wrote {path}, {csv_path}, {png_path}")
    return 0


def _cmd_push_recovery(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.push import PushSpec, plot_push_recovery, run_pushes
    from robot_model import REFERENCE

    with _recording(args, "push-recovery") as recording:
        summary, log = run_pushes(REFERENCE, PushSpec(forces_n=args.forces, adapt=not args.no_adapt), recording)
    path = write_summary(args.out, summary)
    png = Path(args.out) / "push_recovery.png"
    plot_push_recovery(log, png, summary["margin_threshold"])
    print(json.dumps({k: summary[k] for k in ("fell", "recovered", "pushes")}, indent=2))
    print(f"wrote {path}, {png}")
    return 0


def _cmd_push_limit(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.push import push_limit
    from robot_model import REFERENCE

    summary = push_limit(REFERENCE, adapt=not args.no_adapt)
    path = write_summary(args.out, summary)
    print(json.dumps({k: summary[k] for k in ("adapt", "max_survived_force_n", "bracket_n")}, indent=2))
    print(f"wrote {path}")
    return 0


def _cmd_terrain_walk(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.terrain_walk import TerrainWalkSpec, run_terrain_walk
    from robot_model import REFERENCE

    gait = None if args.gait == "auto" else args.gait
    spec = TerrainWalkSpec(
        terrain=args.terrain,
        gait=gait,
        speed_mps=args.vx,
        start_dy_m=args.start_dy,
        start_xy_yaw=args.start,
        duration_s=args.duration,
        distance_m=args.distance,
    )
    with _recording(args, "terrain") as recording:
        summary = run_terrain_walk(REFERENCE, spec, recording)
    path = write_summary(args.out, summary)
    keys = ("terrain", "gait", "fell", "start_xy_yaw", "distance_m", "target_distance_m", "reached_far_edge")
    print(json.dumps({k: summary[k] for k in (*keys, "end_of_map", "min_margin", "duration_s")}, indent=2))
    for event in summary["events"]:
        print(f"  {event['t_s']:7.2f} s  {event['message']}")
    for change in summary["gait_changes"]:
        print(f"  {change['t_s']:7.2f} s  {change['from']} -> {change['to']}: {change['reason']}")
    print(f"wrote {path}")
    return 0


def _cmd_terrain(args: argparse.Namespace) -> int:
    from backend.perception.report import run_terrain_command

    text, json_path, png_path = run_terrain_command(args.file, args.out, args.resolution, args.roi)
    print(text)
    print(f"wrote {json_path}, {png_path}")
    return 0


def _cmd_rough_terrain(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.rough import NO_ADAPTATION, ROUGH_ADAPTATION, RoughSpec, plot_brick_step, run_rough
    from robot_model import REFERENCE

    spec = RoughSpec(
        brick_height_m=args.brick_height,
        rubble=args.rubble,
        seed=args.seed,
        gait=args.gait,
        compliance=not args.no_compliance,
        adaptation=ROUGH_ADAPTATION if args.adapt else NO_ADAPTATION,
    )
    with _recording(args, "rough-terrain") as recording:
        summary, brick_step = run_rough(REFERENCE, spec, recording)
    path = write_summary(args.out, summary)
    keys = ("fell", "distance_m", "max_body_tilt_deg", "early_touchdowns", "late_touchdowns")
    keys += ("peak_foot_force_n", "peak_foot_force_10ms_n")
    print(json.dumps({k: summary[k] for k in (*keys, "brick_step", "sim_rtf")}, indent=2))
    written = [str(path)]
    if brick_step is not None:
        png = Path(args.out) / "brick_step.png"
        plot_brick_step(brick_step, png)
        written.append(str(png))
    print(f"wrote {', '.join(written)}")
    return 0


def _cmd_carry(args: argparse.Namespace) -> int:
    from backend.scenarios.carry import CarrySpec, run_carry
    from backend.scenarios.common import write_summary
    from robot_model import REFERENCE

    spec = CarrySpec(
        gait=Gait.parse(args.scenario), vx_mps=args.vx, distance_m=args.distance, max_duration_s=args.max_duration
    )
    with _recording(args, args.scenario) as recording:
        summary = run_carry(REFERENCE, spec, recording=recording)
    path = write_summary(args.out, summary)
    keys = ("fell", "distance_m", "payload_dropped", "min_margin", "min_margin_at_lift", "min_cog_edge_at_lift_m")
    keys += ("cog_tracking_error_m",) if "cog_tracking_error_m" in summary else ()
    print(json.dumps({k: summary[k] for k in (*keys, "sim_rtf")}, indent=2))
    print(f"wrote {path}")


def _cmd_stairs(args: argparse.Namespace) -> int:
    from backend.scenarios.common import write_summary
    from backend.scenarios.stairs import StairsSpec, plot_stairs, run_stairs
    from backend.world.staircase import StaircaseSpec
    from robot_model import REFERENCE

    staircase = StaircaseSpec(
        steps=args.steps, rise_m=args.rise, run_m=args.run, landing_m=args.landing, down=not args.up_only
    )
    with _recording(args, "stairs") as recording:
        summary, series = run_stairs(REFERENCE, StairsSpec(staircase=staircase, use_map=not args.given), recording)
    path = write_summary(args.out, summary)
    keys = ("fell", "steps_climbed_up", "steps_climbed_down", "min_margin", "min_cog_margin_m")
    print(json.dumps({k: summary[k] for k in (*keys, "max_body_tilt_deg", "duration_s", "sim_rtf")}, indent=2))
    png = Path(args.out) / "stairs.png"
    plot_stairs(series, png)
    print(f"wrote {path}, {png}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hexapod`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh=warn (or debug) shows the links' own log on stderr
    handlers = {
        ("model", None): _cmd_model,
        ("scenario", "stand"): _cmd_stand,
        ("scenario", "walk"): _cmd_walk,
        ("scenario", "push-recovery"): _cmd_push_recovery,
        ("scenario", "push-limit"): _cmd_push_limit,
        ("terrain", None): _cmd_terrain,
        ("scenario", "rough-terrain"): _cmd_rough_terrain,
        ("scenario", "terrain"): _cmd_terrain_walk,
        ("scenario", "carry-one"): _cmd_carry,
        ("scenario", "carry-two"): _cmd_carry,
        ("scenario", "stairs"): _cmd_stairs,
    }
    handlers.update({(name, None): cmd for name, cmd in SERVICE_HANDLERS.items()})
    handler = handlers[(args.command, getattr(args, "scenario", None))]
    try:
        return handler(args)
    except (OSError, ValueError) as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
