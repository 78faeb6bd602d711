"""The stepped clock tests and simulations move by hand instead of waiting."""

from __future__ import annotations

import asyncio

from mocaprec.stream.clock import REAL_TIME, SteppedClock


async def test_sleepers_wake_when_the_clock_is_stepped_past_them_in_order():
    clock = SteppedClock(10.0)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, seconds: float) -> None:
        await clock.sleep(seconds)
        woke.append((name, clock.now()))

    tasks = [asyncio.create_task(sleeper(n, s)) for n, s in (("b", 2.0), ("a", 1.0), ("c", 5.0))]
    await asyncio.sleep(0)
    assert clock.sleepers == 3
    await clock.step(0.5)
    assert woke == [] and clock.now() == 10.5  # none due yet
    await clock.step(2.0)
    assert woke == [("a", 11.0), ("b", 12.0)] and clock.now() == 12.5  # each at its time
    await clock.step(10.0)
    assert woke[-1] == ("c", 15.0) and clock.sleepers == 0
    await asyncio.gather(*tasks)


async def test_a_zero_sleep_yields_and_the_real_clock_moves():
    clock = SteppedClock()
    await clock.sleep(0)  # returns at once, the clock where it was
    assert clock.now() == 0.0
    before = REAL_TIME.now()
    await REAL_TIME.sleep(0.01)
    assert REAL_TIME.now() > before
