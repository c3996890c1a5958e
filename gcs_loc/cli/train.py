"""``gcs-loc train``: the command-line edge of :mod:`gcs_loc.prediction.training`.

The numeric training lives in the core (:func:`~gcs_loc.prediction.training.train_bundle`,
pure: no processes, no clocks but the progress timing); this module adds what a command needs —
the output file checked before minutes of work, a rich progress bar, one torch thread per
process, and the members trained in parallel worker processes (``--jobs``, default one per
member, at most one per usable CPU). Members are independent (own data stream, own seed), so
the workers' file is the one :func:`~gcs_loc.prediction.training.train_members` writes one
member after the other (tested, tensor for tensor). Ctrl-C stops every worker: they ignore
SIGINT and the parent terminates the pool.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from queue import Empty
from typing import Any

import torch

from gcs_loc.prediction.store import (
    NetBundle,
    WindowBundles,
    check_writable,
    member_entry,
    member_from_entry,
    save_weights,
)
from gcs_loc.prediction.training import (
    SIZES,
    TrainSize,
    file_meta,
    member_streams,
    train_bundle,
    train_members,
    train_steps,
)

__all__ = ["DEFAULT_OUT", "default_jobs", "train_members_parallel", "cmd_train"]

DEFAULT_OUT = Path("gcs-loc-weights.pt")


def default_jobs(sizes: tuple[TrainSize, ...]) -> int:
    """Worker processes without ``--jobs``: one per member, at most one per usable CPU."""
    return max(1, min(len(sizes), len(os.sched_getaffinity(0))))


def _member_job(size: TrainSize, seed: int, stream: int | None, queue: Any) -> dict[str, Any]:
    """Train one member in a worker; progress as (window, done, description) on ``queue`` (at
    most every 0.5 s, and the last step); the member as a :func:`member_entry` dictionary."""
    torch.set_num_threads(1)
    sent = [-1.0]

    def tick(done: int, total: int, desc: str) -> None:
        now = time.monotonic()
        if queue is not None and (done >= total or now - sent[0] >= 0.5):
            sent[0] = now
            queue.put((size.net.window, done, desc))

    return member_entry(train_bundle(size, seed, tick, stream=stream))


def _ignore_sigint() -> None:
    """Pool initialiser: Ctrl-C is the parent's to handle (it terminates the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def train_members_parallel(
    sizes: tuple[TrainSize, ...],
    seed: int,
    jobs: int,
    progress: Callable[[int, int, str], None] | None = None,
    name: str = "",
) -> WindowBundles:
    """:func:`~gcs_loc.prediction.training.train_members` with the members in ``jobs``
    ``spawn``ed worker processes (one torch thread each); the same result.

    With ``jobs`` <= 1 or a single member it runs in this process.
    """
    jobs = max(1, min(int(jobs), len(sizes)))
    if jobs == 1:
        return train_members(sizes, seed, progress, name)
    t0 = time.perf_counter()
    grand = sum(train_steps(s) for s in sizes)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager, ctx.Pool(jobs, _ignore_sigint) as pool:
        queue = manager.Queue() if progress is not None else None
        results = [pool.apply_async(_member_job, (size, seed, stream, queue))
                   for size, stream in zip(sizes, member_streams(sizes), strict=True)]
        try:
            if queue is not None:
                done_by: dict[int, int] = {}
                while not all(r.ready() for r in results):
                    try:
                        window, done, desc = queue.get(timeout=0.5)
                    except Empty:
                        continue
                    done_by[window] = done
                    progress(min(sum(done_by.values()), grand), grand, f"W={window} {desc}")
            entries = [r.get() for r in results]
        except BaseException:
            pool.terminate()  # Ctrl-C or a failed member: stop the others now
            raise
    members: list[NetBundle] = [member_from_entry(e).eval() for e in entries]
    return WindowBundles(members, file_meta(sizes, seed, name, time.perf_counter() - t0, jobs))


def cmd_train(args: argparse.Namespace) -> int:
    """``gcs-loc train [--out FILE] [--seed N] [--size tiny|default|long|ensemble2] [--jobs N]
    [--quiet]``."""
    size_name = getattr(args, "size", "default") or "default"
    sizes = SIZES[size_name]
    seed = int(getattr(args, "seed", 0) or 0)
    jobs = getattr(args, "jobs", None) or default_jobs(sizes)
    out = Path(args.out) if getattr(args, "out", None) is not None else DEFAULT_OUT
    quiet = bool(getattr(args, "quiet", False))
    check_writable(out)  # fail before minutes of training, not after
    threads = torch.get_num_threads()
    # one thread: these small networks train fastest single-threaded on a shared CPU
    torch.set_num_threads(1)
    try:
        if quiet:
            bundle = train_members_parallel(sizes, seed, jobs, name=size_name)
        else:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            with Progress(
                TextColumn("{task.description:<22}"), BarColumn(),
                TextColumn("{task.percentage:>5.1f}%"), TimeElapsedColumn(),
            ) as bar:
                task = bar.add_task("generating data", total=None)

                def tick(done: int, total: int, desc: str) -> None:
                    bar.update(task, completed=done, total=total, description=desc)

                bundle = train_members_parallel(sizes, seed, jobs, tick, name=size_name)
        save_weights(bundle, out)
    finally:
        torch.set_num_threads(threads)
    if not quiet:
        accs = ", ".join(
            f"W={m.cfg.window} {m.meta['val_mode_accuracy']:.4f}" for m in bundle.members
        )
        print(f"wrote {out}: validation mode accuracy {accs}, "
              f"{bundle.meta['train_seconds']:.0f} s")
    return 0
