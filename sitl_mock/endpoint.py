"""The mock's UDP endpoint: one socket behind the faulty link, and a MAVLink parser per peer.

Everything it sends goes to the `--out` address and to every address that has
talked to it, as a SITL does.
"""

import socket

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.faults import Address, FaultyLink


class Endpoint:
    """A UDP socket on 127.0.0.1 (any free port) and the peers heard on it.

    Parameters
    ----------
    out : (host, port)
        The first peer: where MAVLink goes before anyone has talked to the mock.
    seed : int
        Seeds the link's fault draws.
    sysid : int
        Messages addressed to another system are not handed on.

    Example
    -------
    >>> endpoint = Endpoint(("127.0.0.1", 14540), seed=0, sysid=1)
    >>> endpoint.local_address[0]
    '127.0.0.1'
    >>> endpoint.close()
    """

    def __init__(self, out: Address, seed: int, sysid: int) -> None:
        self.sysid = sysid
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self.link = FaultyLink(self._sock, seed)
        self._peers: dict[Address, mavlink.MAVLink] = {out: _parser()}

    @property
    def local_address(self) -> Address:
        """The (host, port) the mock sends from and listens on."""
        return self._sock.getsockname()

    def send(self, data: bytes) -> None:
        """One datagram to every peer, through the faulty link."""
        for address in self._peers:
            self.link.send(data, address)

    def messages(self, data: bytes, address: Address) -> list[mavlink.MAVLink_message]:
        """The messages of one datagram from `address` that are for this system (or all)."""
        parser = self._peers.get(address)
        if parser is None:
            parser = self._peers[address] = _parser()
        found = []
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            target = getattr(msg, "target_system", 0)
            if target not in (0, self.sysid):
                continue
            found.append(msg)
        return found

    def close(self) -> None:
        self._sock.close()


def _parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


__all__ = ["Endpoint"]
