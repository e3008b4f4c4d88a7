"""Physical tracks as a limited, shared resource.

A lab has, say, two printed circuits, one UMBmark square and one strip
(``--tracks circuit=2,square=1,strip=1``); in simulation every kind is unlimited. Each robot
worker asks for *any* of the track kinds it still has runs for, so a robot waiting for the
square can use the free strip meanwhile and no track stands idle while a robot could use it.

Fairness: waiters are served first-come first-served per kind — a waiter may take a unit of a
kind only if no earlier waiter also wants that kind — so no robot starves.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class TrackSlot:
    """One physical track: its kind and its number (1-based) within the kind."""

    kind: str
    number: int

    def __str__(self) -> str:
        return f"{self.kind} #{self.number}"


class TrackPool:
    """Thread-safe pool of tracks.

    Parameters
    ----------
    limits
        Count per kind; kinds not listed are unlimited.
    """

    def __init__(self, limits: Mapping[str, int] | None = None) -> None:
        self._limits = dict(limits or {})
        self._free: dict[str, list[int]] = {
            k: list(range(1, n + 1)) for k, n in self._limits.items()
        }
        self._unlimited_next: dict[str, itertools.count] = {}
        self._cond = threading.Condition()
        self._tickets = itertools.count()
        self._waiting: dict[int, frozenset[str]] = {}

    def limited(self, kind: str) -> bool:
        return kind in self._limits

    def acquire(self, kinds: Iterable[str], timeout: float | None = None) -> TrackSlot | None:
        """Take a free track of one of ``kinds`` (in the given order of preference).

        Returns ``None`` on timeout.
        """
        wanted = tuple(dict.fromkeys(kinds))
        if not wanted:
            raise ValueError("acquire needs at least one track kind")
        with self._cond:
            ticket = next(self._tickets)
            self._waiting[ticket] = frozenset(wanted)
            taken: list[TrackSlot] = []

            def ready() -> bool:
                slot = self._take(ticket, wanted)
                if slot is not None:
                    taken.append(slot)
                return bool(taken)

            try:
                return taken[0] if self._cond.wait_for(ready, timeout) else None
            finally:
                del self._waiting[ticket]
                self._cond.notify_all()

    def _take(self, ticket: int, wanted: tuple[str, ...]) -> TrackSlot | None:
        for kind in wanted:
            if kind not in self._limits:
                counter = self._unlimited_next.setdefault(kind, itertools.count(1))
                return TrackSlot(kind, next(counter))
            earlier = any(t < ticket and kind in ks for t, ks in self._waiting.items())
            if self._free[kind] and not earlier:
                return TrackSlot(kind, self._free[kind].pop(0))
        return None

    def release(self, slot: TrackSlot) -> None:
        """Give a track back."""
        with self._cond:
            if slot.kind in self._limits:
                if slot.number in self._free[slot.kind]:
                    raise ValueError(f"{slot} released twice")
                self._free[slot.kind].append(slot.number)
                self._free[slot.kind].sort()
            self._cond.notify_all()

    def free(self, kind: str) -> int | None:
        """Free units of ``kind`` (``None`` for unlimited)."""
        with self._cond:
            return len(self._free[kind]) if kind in self._limits else None
