"""protocol layer of swarm_fg: the gateway's serial protocols (sans-I/O).

* :mod:`.legacy` — the 2018 gateway's length-prefixed frames, byte-exact;
* :mod:`.v2` (+ :mod:`.cobs`) — COBS framing, CRC-32, sequence numbers, robot clocks;
* :mod:`.stream` — :class:`~swarm_fg.protocol.stream.StreamConverter`: bytes -> SI events;
* :mod:`.commands` — host commands, validation, v2 acknowledged delivery;
* :mod:`.servo_sweep` — sample times of the legacy servo sweep.

The wire formats are specified in ``firmware/PROTOCOL.md``.
"""
