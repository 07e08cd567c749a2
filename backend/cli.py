"""The ``hexapod`` command line.

hexapod model --xml FILE                       write the generated MJCF
hexapod scenario stand --duration 10 --out DIR stand and write DIR/summary.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

MAX_SCENARIO_DURATION_S = 3600.0


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= MAX_SCENARIO_DURATION_S):
        raise argparse.ArgumentTypeError(f"duration must be in (0, {MAX_SCENARIO_DURATION_S:.0f}] s, got {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hexapod", description="hexapod-rescue: simulated parallel-leg hexapod")
    commands = parser.add_subparsers(dest="command", required=True)

    model = commands.add_parser("model", help="write the generated MuJoCo model")
    model.add_argument("--xml", required=True, type=Path, help="output MJCF file")

    scenario = commands.add_parser("scenario", help="run a headless scenario")
    scenarios = scenario.add_subparsers(dest="scenario", required=True)
    stand = scenarios.add_parser("stand", help="the joint servo holds the nominal stance")
    stand.add_argument("--duration", type=_duration, default=10.0, help="simulated seconds (default 10)")
    stand.add_argument("--out", type=Path, default=Path("out/stand"), help="output folder for summary.json")
    return parser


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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hexapod`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    handlers = {("model", None): _cmd_model, ("scenario", "stand"): _cmd_stand}
    handler = handlers[(args.command, getattr(args, "scenario", None))]
    try:
        return handler(args)
    except (OSError, ValueError) as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
