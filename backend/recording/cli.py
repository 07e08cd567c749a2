"""The recording's command-line options (``--record`` of ``hexapod backend`` and ``hexapod scenario ...``) and
``hexapod replay``."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

from backend.cli.args import finite, positive
from backend.recording.tap import NO_RECORDING, Tap

MIN_SPEED, MAX_SPEED = 0.25, 8.0


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """``--record FILE.mcap`` and its limits."""
    group = parser.add_argument_group("recording")
    group.add_argument("--record", type=Path, default=None, metavar="FILE.mcap",
                       help="record every message, command and map to this MCAP file (Foxglove opens it; "
                       "hexapod replay serves it)")  # fmt: skip
    group.add_argument("--record-max-mb", type=positive, default=512.0, metavar="MB",
                       help="start a new file (FILE-2.mcap, ...) past this size (default 512)")  # fmt: skip
    group.add_argument("--record-max-s", type=positive, default=None, metavar="S",
                       help="start a new file past this many seconds (default: no limit)")  # fmt: skip


@contextlib.contextmanager
def recording_from_args(args: argparse.Namespace, robot_id: str, source: str, *, block: bool = False) -> Iterator[Tap]:
    """A :class:`~backend.recording.writer.Recorder` for ``--record`` (closed at the end, with a line saying
    what it wrote), or a tap that records nothing."""
    if getattr(args, "record", None) is None:
        yield NO_RECORDING
        return
    from backend.recording.writer import MIB, Recorder, RecordingLimits

    if args.record.suffix != ".mcap":
        raise ValueError(f"--record {args.record}: the file name must end in .mcap")
    limits = RecordingLimits(max_bytes=round(args.record_max_mb * MIB), max_s=args.record_max_s)
    recorder = Recorder(args.record, robot_id=robot_id, source=source, limits=limits, block=block)
    try:
        yield recorder
    finally:
        recorder.close()
        files = ", ".join(str(p) for p in recorder.files)
        print(f"recorded {recorder.written} messages to {files} ({recorder.dropped} dropped)", flush=True)


def playback_speed(text: str) -> float:
    value = finite(text)
    if not MIN_SPEED <= value <= MAX_SPEED:
        raise argparse.ArgumentTypeError(f"speed must be in [{MIN_SPEED:g}, {MAX_SPEED:g}], got {text}")
    return value


def start_time(text: str) -> float:
    value = finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"--from must be >= 0 s, got {text}")
    return value


def add_replay_parser(commands: argparse._SubParsersAction) -> None:
    from backend.wire.link import DEFAULT_ENDPOINT, add_link_arguments

    replay = commands.add_parser("replay", help="serve an MCAP recording over Zenoh as a backend would (read-only)")
    replay.add_argument("file", type=Path, help="a recording (hexapod backend --record FILE.mcap)")
    replay.add_argument("--speed", type=playback_speed, default=1.0,
                        help=f"playback speed, {MIN_SPEED:g} to {MAX_SPEED:g} (default 1)")  # fmt: skip
    replay.add_argument("--from", dest="from_s", type=start_time, default=0.0, metavar="SECONDS",
                        help="start this many seconds into the recording (default 0)")  # fmt: skip
    replay.add_argument("--robot-id", default=None, help="serve as this robot (default: the recorded id)")
    replay.add_argument("--exit-at-end", action="store_true",
                        help="exit when the recording ends (default: stay online, paused at the end)")  # fmt: skip
    replay.add_argument("--paused", action="store_true",
                        help="start paused: a play on hexapod/<id>/replay/control starts it")  # fmt: skip
    add_link_arguments(replay, listener=True)
    replay.set_defaults(default_listen=(DEFAULT_ENDPOINT,))


def cmd_replay(args: argparse.Namespace) -> int:
    """``hexapod replay``: 1 with one line for a file that is not a readable recording."""
    from backend.cli.service import stop_on_signals
    from backend.recording.reader import RecordingError, read_recording
    from backend.recording.replay import ReplayOptions, run_replay
    from backend.wire.link import link_options

    try:
        recording = read_recording(args.file)
    except RecordingError as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return 1
    if recording.warning is not None:
        print(f"hexapod: warning: {recording.warning}", file=sys.stderr, flush=True)
    options = ReplayOptions(speed=args.speed, from_s=args.from_s, robot_id=args.robot_id, exit_at_end=args.exit_at_end,
                            paused=args.paused)  # fmt: skip
    link = link_options(args, default_listen=args.default_listen)
    with stop_on_signals() as stop:
        return run_replay(recording, options, link, stop)
