"""The controller's inbox: per building, the newest *valid* state, taken round robin.

A state is checked (size, JSON, schema, bounds, building id, run and sequence, and its shape when
the building's config is already known) before it may replace the one waiting, so a flood of
garbage never pushes a real state out. Each building holds at most one pending state (at most
MAX_PAYLOAD_BYTES), and at most `max_pending` buildings may wait, so the inbox is bounded in bytes
by construction. Workers take buildings in turn and never two workers the same building: a
building that floods or decides slowly holds one worker, never the others' turn.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass

from . import protocol as P


@dataclass
class Pending:
    msg: P.StateMsg
    state: object  # the checked BuildingState, or None when the config is new (checked later)
    nbytes: int
    received: float  # perf_counter at arrival


class Inbox:
    def __init__(self, max_pending: int, max_queries: int = 64):
        self.max_pending = max_pending
        self._cv = threading.Condition()
        self._pending: OrderedDict[str, Pending] = OrderedDict()  # ready order: round robin
        self._busy: set[str] = set()  # buildings a worker is deciding right now
        self._queries: deque = deque()
        self._leases: OrderedDict[str, bytes] = OrderedDict()  # newest lease message per building
        self.max_queries = max_queries
        self.bytes = 0  # bytes of the pending states (the bound: max_pending x MAX_PAYLOAD_BYTES)

    def offer(self, bid: str, item: Pending) -> str:
        """'queued', 'superseded' (it replaced an older pending state) or 'full'; an item whose
        seq is not above the pending one's of the same run is the caller's to refuse first."""
        with self._cv:
            old = self._pending.get(bid)
            if old is None and len(self._pending) >= self.max_pending:
                return "full"
            if old is not None:
                self.bytes -= old.nbytes
            self._pending[bid] = item  # an update keeps its place in the round
            self.bytes += item.nbytes
            self._cv.notify()
            return "superseded" if old is not None else "queued"

    def pending_seq(self, bid: str, run_id: str) -> int:
        p = self._pending.get(bid)
        return p.msg.seq if p is not None and p.msg.run_id == run_id else 0

    def offer_lease(self, bid: str, raw: bytes) -> None:
        """The building's newest lease message (the newest says who holds it now: older ones
        carry nothing more). At most one per pending-building slot, a few hundred bytes each."""
        with self._cv:
            if bid not in self._leases and len(self._leases) >= self.max_pending:
                return
            self._leases[bid] = raw
            self._cv.notify()

    def offer_query(self, query) -> bool:
        with self._cv:
            if len(self._queries) >= self.max_queries:
                return False
            self._queries.append(query)
            self._cv.notify()
            return True

    def take(self, timeout: float):
        """('query', q), ('lease', bid, raw) or ('state', bid, Pending), or None after `timeout`;
        the caller must `done(bid)` after a lease or a state."""
        until = time.monotonic() + timeout
        with self._cv:
            while True:
                if self._queries:
                    return ("query", self._queries.popleft())
                for bid in self._leases:  # before the building's state: a grant may answer it
                    if bid not in self._busy:
                        raw = self._leases.pop(bid)
                        self._busy.add(bid)
                        return ("lease", bid, raw)
                for bid in self._pending:
                    if bid not in self._busy:
                        item = self._pending.pop(bid)
                        self.bytes -= item.nbytes
                        self._busy.add(bid)
                        return ("state", bid, item)
                left = until - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)

    def done(self, bid: str) -> None:
        with self._cv:
            self._busy.discard(bid)
            if bid in self._pending or bid in self._leases:
                self._cv.notify()

    def busy(self, bid: str) -> bool:
        with self._cv:
            return bid in self._busy or bid in self._pending

    def wake_all(self) -> None:
        with self._cv:
            self._cv.notify_all()
