"""The daemon's inbox in front of the EKF queue: a message is handled at once only when
nothing is queued before it, so the estimator sees the messages in the order they came."""

from __future__ import annotations

import asyncio

import pytest

from msd700d.service.daemon import _Inbox


def test_handled_now_only_while_open_and_the_queue_is_empty() -> None:
    async def run() -> tuple[list[str], list[str]]:
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=2)
        handled: list[str] = []
        inbox = _Inbox(queue, handled.append)
        inbox.put_nowait("before the loop")  # closed: queued
        inbox.open = True
        inbox.put_nowait("behind it")  # something is queued: queued too, not overtaking
        with pytest.raises(asyncio.QueueFull):
            inbox.put_nowait("no room")
        queued = [queue.get_nowait(), queue.get_nowait()]
        inbox.put_nowait("now")  # open and empty: handled in the caller
        return handled, queued

    handled, queued = asyncio.run(run())
    assert queued == ["before the loop", "behind it"]
    assert handled == ["now"]
