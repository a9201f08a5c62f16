"""The bodies the service refuses unread, taken at a bounded rate.

A refusal at the door (401, 503, 413 by its declared length) is answered before the body is read,
but an HTTP/1.1 connection stays usable only once the whole body has arrived, and most clients
send all of it before they read the answer. Taken as fast as it comes, a flood of large refused
uploads (16 clients of 23 MB V2 batches) keeps the event loop receiving and throwing away about
800 MB/s: measured with the server on a core of its own (``loadtest overload --pin``), /plan kept
a third of its throughput beside such a flood. So a body over ``LARGE`` bytes that the service
refuses is answered whole at once (the client can read it at any time; one that reads while it
sends can stop) and then read no faster than ``discard_mb_s`` in all: past uvicorn's small
buffer the connection stops being read, TCP holds the client, and the flood costs the server
that rate, not its link's. Smaller bodies (any /plan request) are taken as they come, as before.
"""

from __future__ import annotations

import asyncio
import time

LARGE = 4 * 2**20  # bytes: over any /plan request (six 1600x900 JPEGs are about 1 MB)


class Discard:
    """A shared budget of bytes per second for the bodies of refused requests."""

    def __init__(self, mb_s: float):
        self.rate = mb_s * 2**20  # bytes/s
        self.free_at = time.monotonic()  # when the budget is next unspent

    def wait_for(self, nbytes: int) -> float:
        """Seconds to wait before ``nbytes`` more may be taken (the budget is booked for them)."""
        now = time.monotonic()
        start = max(now, self.free_at)
        self.free_at = start + nbytes / self.rate
        return self.free_at - now

    async def drain(self, receive) -> None:
        """Take the rest of a request's body within the budget; stop at its end or a disconnect."""
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            await asyncio.sleep(self.wait_for(len(message.get("body", b""))))
            if not message.get("more_body", False):
                return
