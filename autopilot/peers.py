"""The ground links' peer table: who receives telemetry. Pure (time is an argument, no sockets).

Rules:
- Each link (GCS, API) has its default peers (the ports a ground station listens on, 14550+N
  and 14540+N). They are always in the table and receive telemetry whether or not anyone
  talks from there; they count as *heard* while they talk to us.
- Any other address joins only when a datagram from it held a valid MAVLink message (``heard``
  is called after the datagram was parsed; garbage never joins). A joined peer is *heard*.
- A peer not heard for ``quiet_s`` is *silent* (the loop packs its telemetry into fewer
  datagrams); a joined peer not heard for ``expiry_s`` leaves the table and receives nothing.
- At most ``max_joined`` joined peers per link. A newcomer to a full link takes the place of
  the joined peer heard longest ago if that one has been silent (not heard for ``quiet_s``);
  otherwise the newcomer is refused (counted in ``refused``), so a flood of new addresses
  cannot push out a ground station that keeps talking (one HEARTBEAT a second).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

Addr = tuple[str, int]  # a UDP (host, port)
Key = tuple[int, Addr]  # (link, address)

MAX_JOINED_PER_LINK = 8
"""Joined peers per link: QGroundControl, MAVProxy, MAVSDK and a few ``gcs`` commands at once."""
QUIET_S = 3.0
"""Not heard this long (a ground station sends a HEARTBEAT every second): silent."""
EXPIRY_S = 10.0
"""Not heard this long: a joined peer leaves the table."""


@dataclass
class PeerTable:
    """Peers of the ground links (see the module docstring). ``now`` is any monotonic clock, s."""

    defaults: Mapping[int, Iterable[Addr]]
    max_joined: int = MAX_JOINED_PER_LINK
    quiet_s: float = QUIET_S
    expiry_s: float = EXPIRY_S
    last_heard: dict[Key, float] = field(init=False, default_factory=dict)
    """Every peer heard within ``expiry_s`` (defaults and joined) -> when it last was."""
    refused: int = field(init=False, default=0)  # newcomers refused by a full link
    evicted: int = field(init=False, default=0)  # joined peers pushed out by a newcomer
    expired: int = field(init=False, default=0)  # joined peers that left, not heard
    _defaults: dict[int, tuple[Addr, ...]] = field(init=False, repr=False)
    _joined: dict[int, list[Addr]] = field(init=False, repr=False)  # in order of joining
    _loud: set[Key] = field(init=False, default_factory=set, repr=False)  # heard, not expired
    _next_change: float = field(init=False, default=math.inf, repr=False)

    def __post_init__(self) -> None:
        if self.max_joined < 0 or not 0.0 < self.quiet_s <= self.expiry_s:
            raise ValueError("need max_joined >= 0 and 0 < quiet_s <= expiry_s")
        self._defaults = {link: tuple(addrs) for link, addrs in self.defaults.items()}
        self._joined = {link: [] for link in self._defaults}

    # --- reading ----------------------------------------------------------------------------
    def peers(self, link: int) -> list[Addr]:
        """Everyone on ``link`` who receives telemetry: the defaults, then the joined peers."""
        return [*self._defaults[link], *self._joined[link]]

    def is_heard(self, link: int, addr: Addr, now: float) -> bool:
        """``addr`` talked to us on ``link`` within ``quiet_s``."""
        t = self.last_heard.get((link, addr))
        return t is not None and now - t <= self.quiet_s

    def split(self, now: float) -> tuple[list[Key], list[Key]]:
        """(heard, silent) peers of every link, each in ``peers`` order, links in order."""
        heard: list[Key] = []
        silent: list[Key] = []
        for link in self._defaults:
            for addr in self.peers(link):
                (heard if self.is_heard(link, addr, now) else silent).append((link, addr))
        return heard, silent

    # --- changing ---------------------------------------------------------------------------
    def heard(self, link: int, addr: Addr, now: float) -> bool:
        """A valid MAVLink message came from ``addr`` on ``link`` at ``now``. True when the
        targets changed (it joined, or a silent peer is heard again), False when nothing did
        or the newcomer was refused (the link is full of peers that keep talking)."""
        key = (link, addr)
        was_heard = self.is_heard(link, addr, now)
        if addr not in self._defaults[link] and addr not in self._joined[link]:
            if not self._make_room(link, now):
                self.refused += 1
                return False
            self._joined[link].append(addr)
        self.last_heard[key] = now
        self._loud.add(key)
        self._next_change = min(self._next_change, now + self.quiet_s)
        return not was_heard

    def _make_room(self, link: int, now: float) -> bool:
        joined = self._joined[link]
        if len(joined) < self.max_joined:
            return True
        if not joined:
            return False
        oldest = min(joined, key=lambda a: self.last_heard.get((link, a), -math.inf))
        if self.is_heard(link, oldest, now):
            return False
        joined.remove(oldest)
        self.last_heard.pop((link, oldest), None)
        self._loud.discard((link, oldest))
        self.evicted += 1
        return True

    def expire(self, now: float) -> bool:
        """Forget what ``now`` makes old: peers silent after ``quiet_s``, joined peers gone
        after ``expiry_s``. True when the heard/silent split or the table changed."""
        if now < self._next_change:
            return False
        changed = False
        nxt = math.inf
        for key, t in list(self.last_heard.items()):
            link, addr = key
            age = now - t
            if age > self.expiry_s:
                del self.last_heard[key]
                if addr in self._joined[link]:
                    self._joined[link].remove(addr)
                    self.expired += 1
                changed = True
            elif age > self.quiet_s:
                changed |= key in self._loud
                self._loud.discard(key)
                nxt = min(nxt, t + self.expiry_s)
            else:
                nxt = min(nxt, t + self.quiet_s)
        self._next_change = nxt
        return changed
