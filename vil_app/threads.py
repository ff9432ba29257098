"""Torch's thread count, pinned while a stage runs.

Torch splits a reduction across its threads, so the float result of one computation depends on
how many threads it ran on; `vil-app execute` with 1 thread and with 2 chose different grasp
refinements from the same seed, and then different trial outcomes. Stages pin the count from
their config so that a seed gives the same result on any core count (and under any
``OMP_NUM_THREADS``)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from vil_app.errors import VilError


def check_threads(n: int) -> None:
    """A thread count a stage can run with (VilError otherwise), checked before it writes anything."""
    if n < 1:
        raise VilError(f"threads must be at least 1, got {n}")


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch threads; the previous count is restored after it."""
    check_threads(n)
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)
