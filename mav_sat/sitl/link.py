"""UDP links: sockets, per-link faults, MAVLink 2 signing, and safe parsing of what comes in.

* :class:`Link` is one non-blocking UDP socket bound on loopback. It sends to its fixed
  destinations plus the peers it has heard valid MAVLink from (at most ``MAX_PEERS``,
  forgotten after ``PEER_TIMEOUT_WALL_S`` of silence), and parses every incoming datagram on
  its own with a robust pymavlink parser (garbage never raises, never spills into the next).
* Faults (``mav_sat.sitl.config.FaultSpec``): loss in both directions; delay (simulated ms),
  duplication and corruption on the way out; drawn from the link's own seeded generator.
* Signing: with a key, only correctly signed messages are accepted (``allow_unsigned_callback``
  returns False), with one signing state per link so replay timestamps hold across sources;
  rejected ones are counted.
* :class:`Sender` is the file object of one pymavlink encoder (one sysid/compid): the
  generated ``mav.*_send`` methods write through it to the links it routes to.

Imports: numpy, pymavlink and ``mav_sat.sitl.config`` only.
"""

from __future__ import annotations

import heapq
import logging
import socket
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.sitl.config import FaultSpec

log = logging.getLogger(__name__)

Addr = tuple[str, int]
MAX_PEERS = 8
PEER_TIMEOUT_WALL_S = 30.0
MAX_DATAGRAMS_PER_POLL = 512
#: Seconds between 2015-01-01 and the Unix epoch: MAVLink signing timestamps count 10 µs
#: units from 2015-01-01.
SIGNING_EPOCH_S = 1420070400


def signing_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


def _reject_unsigned(_mav: Any, _msg_id: int) -> bool:
    return False


class Link:
    """One UDP socket of the sitl.

    Args:
        name: For logs and the summary (``"offboard[0]"``, ``"gcs"``, ``"swarm"``).
        host: Loopback address to bind and send to.
        port: Local port to bind.
        dests: Fixed destinations that always get this link's traffic.
        faults: Faults of this link.
        rng: The link's fault generator.
        signing_key: 32-byte key, or None for no signing.
    """

    def __init__(self, name: str, host: str, port: int, dests: list[Addr], faults: FaultSpec,
                 rng: np.random.Generator, signing_key: bytes | None) -> None:
        self.name = name
        self.faults = faults
        self.rng = rng
        self.signing_key = signing_key
        self.dests = list(dests)
        self.peers: OrderedDict[Addr, float] = OrderedDict()
        self._targets: list[Addr] | None = None
        self._targets_wall_s = 0.0
        self._signing: mavlink2.MAVLinkSigning | None = None
        if signing_key is not None:
            self._signing = mavlink2.MAVLinkSigning()
            self._signing.secret_key = signing_key
            self._signing.allow_unsigned_callback = _reject_unsigned
            # a new stream must be at most a minute older than now (pymavlink's rule): no replays
            # of old captures
            self._signing.timestamp = signing_timestamp()
        self._delayed: list[tuple[float, int, bytes, Addr]] = []
        self._delay_seq = 0
        self.counts = {"rx_datagrams": 0, "rx_messages": 0, "rx_bad": 0, "rx_signature_rejected": 0,
                       "rx_dropped_fault": 0, "tx_datagrams": 0, "tx_dropped_fault": 0,
                       "tx_errors": 0, "tx_duplicated": 0, "tx_corrupted": 0}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"{name}: cannot bind UDP {host}:{port}: {exc.strerror}; is another sitl "
                          f"running, or choose other ports") from exc
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # -- receiving ----------------------------------------------------------------------
    def _parser(self) -> mavlink2.MAVLink:
        """A fresh parser: every datagram is parsed on its own (over UDP a datagram carries whole
        frames, so garbage in one can never swallow the frames of the next). The signing state
        (replay timestamps, counters) is the link's, shared by every parser of it."""
        p = mavlink2.MAVLink(None, 0, 0)
        p.robust_parsing = True
        if self._signing is not None:
            p.signing = self._signing
        return p

    def receive(self, now_sim_s: float) -> list[tuple[Any, Addr]]:
        """Read every pending datagram; return the valid messages with their source."""
        out: list[tuple[Any, Addr]] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP errors reported on the socket
                log.debug("%s: recv error %s", self.name, exc)
                continue
            self.counts["rx_datagrams"] += 1
            if self.faults.loss > 0 and self.rng.random() < self.faults.loss:
                self.counts["rx_dropped_fault"] += 1
                continue
            try:
                msgs = self._parser().parse_buffer(data) or []
            except Exception as exc:  # noqa: BLE001 - untrusted bytes must never kill the loop
                log.debug("%s: parser error from %s: %s", self.name, addr, exc)
                self.counts["rx_bad"] += 1
                continue
            for m in msgs:
                t = m.get_type()
                if t == "BAD_DATA" or t.startswith("UNKNOWN"):
                    self.counts["rx_bad"] += 1
                    continue
                self.counts["rx_messages"] += 1
                out.append((m, addr))
                self._learn_peer(addr)
        return out

    def _learn_peer(self, addr: Addr) -> None:
        now_wall_s = time.monotonic()
        if addr in self.peers:
            self.peers.move_to_end(addr)
        else:
            self._targets = None
        self.peers[addr] = now_wall_s
        while len(self.peers) > MAX_PEERS:
            self.peers.popitem(last=False)

    def signature_rejected(self) -> int:
        return self._signing.reject_count if self._signing is not None else 0

    def targets(self) -> list[Addr]:
        """Fixed destinations plus live peers, without duplicates (cached; peers expire)."""
        now_wall_s = time.monotonic()
        if self._targets is None or now_wall_s - self._targets_wall_s > 1.0:
            for a in [a for a, t in self.peers.items() if now_wall_s - t > PEER_TIMEOUT_WALL_S]:
                del self.peers[a]
            out = list(self.dests)
            out.extend(a for a in self.peers if a not in out)
            self._targets, self._targets_wall_s = out, now_wall_s
        return self._targets

    # -- sending ------------------------------------------------------------------------
    def send(self, buf: bytes, now_sim_s: float, addr: Addr | None = None,
             faults: FaultSpec | None = None) -> None:
        """Send ``buf`` to ``addr`` or to every target, through the faults."""
        spec = self.faults if faults is None else faults
        for a in ([addr] if addr is not None else self.targets()):
            if not spec.active:
                self._sendto(buf, a)
                continue
            rng = self.rng
            if spec.loss > 0 and rng.random() < spec.loss:
                self.counts["tx_dropped_fault"] += 1
                continue
            data = buf
            if spec.corrupt > 0 and rng.random() < spec.corrupt:
                b = bytearray(buf)
                b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
                data = bytes(b)
                self.counts["tx_corrupted"] += 1
            copies = 2 if spec.dup > 0 and rng.random() < spec.dup else 1
            if copies == 2:
                self.counts["tx_duplicated"] += 1
            for _ in range(copies):
                if spec.delay_ms > 0:
                    self._delay_seq += 1
                    heapq.heappush(self._delayed, (now_sim_s + spec.delay_ms / 1000.0, self._delay_seq, data, a))
                else:
                    self._sendto(data, a)

    def flush_delayed(self, now_sim_s: float) -> None:
        while self._delayed and self._delayed[0][0] <= now_sim_s:
            _, _, data, a = heapq.heappop(self._delayed)
            self._sendto(data, a)

    def _sendto(self, data: bytes, addr: Addr) -> None:
        try:
            self.sock.sendto(data, addr)
            self.counts["tx_datagrams"] += 1
        except OSError:  # full buffer, nobody listening: UDP may drop
            self.counts["tx_errors"] += 1


class Sender:
    """File object of one pymavlink encoder; ``self.mav.*_send`` writes through it.

    Args:
        sysid, compid: Source of every message.
        routes: ``(link, faults or None, address or None)`` used by default (no address:
            every target of the link).
        clock_now: Callable returning simulated time (s), for delayed faults.
        signing_key: Signs every outgoing message when given.
        link_id: MAVLink signing link id.
    """

    def __init__(self, sysid: int, compid: int, routes: list[tuple[Link, FaultSpec | None, Addr | None]],
                 clock_now: Callable[[], float], signing_key: bytes | None, link_id: int = 0) -> None:
        self.routes = routes
        #: Routes used instead of ``routes`` while set (the hot telemetry path sets it).
        self.override: list[tuple[Link, FaultSpec | None, Addr | None]] | None = None
        self._clock_now = clock_now
        self._only: tuple[Link, Addr | None, FaultSpec | None] | None = None
        self.mav = mavlink2.MAVLink(self, sysid, compid)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id & 0xFF
            self.mav.signing.timestamp = signing_timestamp()

    def write(self, buf: bytes) -> None:
        now = self._clock_now()
        if self._only is not None:
            link, addr, faults = self._only
            link.send(buf, now, addr=addr, faults=faults)
            return
        for link, faults, addr in (self.routes if self.override is None else self.override):
            link.send(buf, now, addr=addr, faults=faults)

    @contextmanager
    def only(self, link: Link, addr: Addr | None = None, faults: FaultSpec | None = None) -> Iterator[Any]:
        """Within the block, messages go to one link (one address when given) only."""
        prev = self._only
        self._only = (link, addr, faults)
        try:
            yield self.mav
        finally:
            self._only = prev
