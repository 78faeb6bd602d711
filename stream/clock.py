"""The time the live path keeps: now and sleep, from one object.

The recognizer times arrivals, performers' timeouts, its watcher's looks and a restarted
worker's back-off on its clock; the replay paces frames on its own. :data:`REAL_TIME` is
the machine's monotonic clock and asyncio's sleep. :class:`SteppedClock` is a clock a test
or a simulation moves by hand: a sleeper wakes when the clock is stepped past its
deadline, however little real time passed, so that nothing waits on the wall clock.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time


class Clock:
    """Seconds: :meth:`now` and :meth:`sleep` (the machine's, as :data:`REAL_TIME`)."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


REAL_TIME = Clock()


class SteppedClock(Clock):
    """A clock that moves only when :meth:`step` moves it (from ``start`` seconds).

    ``await clock.sleep(s)`` returns once the clock has been stepped ``s`` seconds on;
    :meth:`step` wakes every sleeper whose time has come and lets each run up to its next
    ``await`` before it returns (so that a test sees what the woken code did)."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)
        self._sleepers: list[tuple[float, int, asyncio.Future]] = []
        self._order = itertools.count()

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            await asyncio.sleep(0)
            return
        woken = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self.t + seconds, next(self._order), woken))
        await woken

    async def step(self, seconds: float) -> None:
        """Move the clock ``seconds`` on, waking the sleepers due on the way, in order
        (the tasks ready to run first run up to their next ``await``: a task just made
        sleeps from now, not from the end of the step)."""
        for _ in range(3):
            await asyncio.sleep(0)
        end = self.t + seconds
        while self._sleepers and self._sleepers[0][0] <= end:
            due, _, woken = heapq.heappop(self._sleepers)
            self.t = max(self.t, due)
            if not woken.done():
                woken.set_result(None)
            for _ in range(3):  # the woken coroutine's turn, and what it scheduled
                await asyncio.sleep(0)
        self.t = end
        await asyncio.sleep(0)

    @property
    def sleepers(self) -> int:
        """Sleepers not yet woken (a test may wait for one to be there)."""
        return sum(1 for _, _, f in self._sleepers if not f.done())
