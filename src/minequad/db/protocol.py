"""The request/reply protocol of a sync channel (ZeroMQ multipart frames).

Requests (client -> server), replies ``[b"OK", ...]`` or ``[b"ERR", reason]``:

=======  ==============================================  =================================================
PING     ``[]``                                          ``[node_id, u64 max_seq]``
LIST     ``[<QQBBQI since, until, has_after, prio,        ``[<QBBQ until, more, prio, seq, hashes 6*n]``
         seq, limit>]``  (until 0 = the server's now)     (prio, seq: cursor of the last hash listed)
GET      ``[hashes 6*n]``                                ``[row, row, ...]`` the first rows asked for,
                                                         up to the server's reply size limit
PUT      ``[row, row, ...]`` rows of the caller's table   ``[<I new>]`` (all or nothing)
HEAD     ``[table, feature, key]``                       ``[<QQ newest rank (0 if none), next rank>]``
                                                         (rank: ``epoch << 32 | version``; the next
                                                         rank of the server's own table is above its
                                                         incarnation's epoch)
STAT     ``[]``                                          ``[json of server counters]``
=======  ==============================================  =================================================
"""

from __future__ import annotations

import struct

PING, LIST, GET, PUT, HEAD, STAT = b"PING", b"LIST", b"GET", b"PUT", b"HEAD", b"STAT"
COMMANDS = (PING, LIST, GET, PUT, HEAD, STAT)
OK, ERR = b"OK", b"ERR"

LIST_REQ = struct.Struct("<QQBBQI")
LIST_REP = struct.Struct("<QBBQ")
U64 = struct.Struct("<Q")
HEAD_REP = struct.Struct("<QQ")
U32 = struct.Struct("<I")


class ProtocolError(ValueError):
    """A request or reply that does not follow the protocol."""


class RemoteError(RuntimeError):
    """The server answered ERR."""
