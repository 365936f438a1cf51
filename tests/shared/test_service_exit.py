"""A service's exit code says how its main task ended: a failure is never rc 0."""

from __future__ import annotations

import asyncio

import pytest

from shared.service import _exit_code


async def _ended(coro, cancel: bool = False) -> asyncio.Task[None]:
    task = asyncio.create_task(coro)
    await asyncio.sleep(0)
    if cancel:
        task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    return task


async def _raise(exc: BaseException) -> None:
    raise exc


async def _forever() -> None:
    await asyncio.Event().wait()


@pytest.mark.parametrize(
    ("make", "cancel", "asked_to_stop", "rc"),
    [
        (lambda: asyncio.sleep(0), False, False, 0),  # the body finished (a source that ended)
        (lambda: _raise(ValueError("bad file x.npz")), False, True, 2),  # bad input, even while stopping
        (lambda: _raise(RuntimeError("clean-up failed")), False, True, 1),  # raised during its clean-up
        (_forever, True, True, 0),  # cut short at the end of the grace period after a stop
        (_forever, True, False, 1),  # cancelled by something else: a failure
        (lambda: _raise(asyncio.CancelledError()), False, False, 1),
    ],
)
async def test_exit_code(make, cancel: bool, asked_to_stop: bool, rc: int) -> None:
    task = await _ended(make(), cancel)
    assert _exit_code("svc", task, asked_to_stop) == rc
