"""The planner process, started before the heavy imports: ``start_planner_process()`` first thing in the
backend's command, so the worker imports the planner (~2 s) while the backend imports the rest.

This module imports nothing heavy: spawning pickles the worker's entry point by name, and the entry point
here imports the planner in the child only (backend.control.plan_worker's ``ProcessRunner`` takes the
started process)."""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess


@dataclass(frozen=True)
class PlannerProcess:
    """A started worker process and the tick's end of its pipe."""

    process: BaseProcess
    conn: Connection


def start_planner_process(delay_s: float = 0.0) -> PlannerProcess:
    """Spawn the worker (``delay_s`` of busy time per plan: tests of a slow planner)."""
    ctx = multiprocessing.get_context("spawn")
    conn, child = ctx.Pipe(duplex=True)
    process = ctx.Process(target=worker_entry, args=(child, delay_s), name="planner", daemon=True)
    process.start()
    child.close()
    return PlannerProcess(process, conn)


def worker_entry(conn: Connection, delay_s: float) -> None:
    """The worker process's entry point: the planner is imported here, in the child."""
    from backend.control.plan_worker import worker_main

    worker_main(conn, delay_s)
