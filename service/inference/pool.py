"""A bounded pool for model calls: inference runs in its own threads, never on the event loop; when every
thread is busy and ``queue`` more calls wait, the next one is refused (``Busy``: 503 with Retry-After)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import TypeVar

from service.errors import Busy

T = TypeVar("T")


def _set_torch_threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)


class InferencePool:
    def __init__(self, workers: int, queue: int, torch_threads: int | None = None) -> None:
        """``torch_threads``: set in each inference thread as it starts. Torch's intra-op thread count is per
        thread (OpenMP), so without it an inference thread runs with whatever count the thread that started it
        had -- and a model's float sums (so its millimetre-rounded answers) can differ with that count."""
        self.workers = workers
        self.capacity = workers + queue
        init = partial(_set_torch_threads, torch_threads) if torch_threads is not None else None
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="inference", initializer=init)
        self._pending = 0  # touched on the event loop only

    @property
    def pending(self) -> int:
        return self._pending

    async def run(self, fn: Callable[[], T]) -> T:
        if self._pending >= self.capacity:
            raise Busy(f"inference queue full ({self.capacity} requests in flight)", retry_after_s=1)
        self._pending += 1
        try:
            return await asyncio.get_running_loop().run_in_executor(self._executor, fn)
        finally:
            self._pending -= 1

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
