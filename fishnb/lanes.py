"""Several pairs at once, results in order: the lanes of ``measure`` and ``ablate``.

One onnxruntime session on all cores keeps them only partly busy: its
threads wait for each other at every operator.  On this project's two
cores the detector takes 116 ms a pair that way, 94 ms as two
single-thread runs side by side.  So a CPU runs pairs in
*lanes*: each lane takes a whole pair (read, networks, measure) on a thread
of its own, with sessions of ``cores // lanes`` threads, and the results
come back in the pairs' order.  On a GPU two lanes let one pair decode and
measure while the other's networks run.
"""

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

MAX_LANES = 4  # beyond this, more threads per network pay better than more pairs in memory
GPU_LANES = 2
CPU = "CPUExecutionProvider"
CONCURRENT_PROVIDERS = ("CUDAExecutionProvider", "ROCMExecutionProvider")  # accelerators whose sessions take runs from several threads


def cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def plan(provider: str = CPU, lanes: int | None = None, threads: int | None = None) -> tuple[int, int | None]:
    """``(lanes, threads per network session)`` for onnxruntime's execution ``provider``, each taken from the other where only one is given.

    On a CPU by default one lane per core up to :data:`MAX_LANES`, the cores
    shared out among them (rounded: 6 cores give 4 lanes of 2 threads); on
    CUDA or ROCm :data:`GPU_LANES`, on other accelerators (DirectML runs one
    call at a time per session) one, with onnxruntime's threads (``None``)
    for what runs on the CPU.
    """
    if provider != CPU:
        return lanes or (GPU_LANES if provider in CONCURRENT_PROVIDERS else 1), threads
    available = cores()
    if lanes is None:
        lanes = max(1, min(MAX_LANES, available // threads)) if threads else min(available, MAX_LANES)
    return lanes, threads or max(1, round(available / lanes))


def in_order(function: Callable, items: Iterable, lanes: int) -> Iterator:
    """``function(item)`` for every item, on ``lanes`` threads (on this one for a single lane), yielded in the items' order.

    At most ``2 * lanes`` items are started ahead of the one yielded next.
    An error raises where its item's result would have come, after the
    results before it; the items not yet started then never start.
    """
    if lanes <= 1:
        yield from map(function, items)
        return
    with ThreadPoolExecutor(lanes) as pool:
        running = deque()
        try:
            for item in items:
                running.append(pool.submit(function, item))
                while running and (len(running) > 2 * lanes or running[0].done()):
                    yield running.popleft().result()
            while running:
                yield running.popleft().result()
        finally:
            for future in running:
                future.cancel()
