"""Carriers: how lockstep messages travel between the orchestrator and controller processes.

* `zenoh` — Zenoh publications under ``cosim/<run-id>/…`` (peer on 127.0.0.1 by default).
* `can` — CAN frames laid out by a DBC (cantools): python-can `virtual` in one process,
  a python-can-remote server on 127.0.0.1 between processes, or a real `socketcan` bus.

A carrier only moves bytes: *when* a value is delivered is decided by the network emulator
in logical time (docs/carriers.md), so results do not depend on the carrier. The common
interface is in `cosim.carriers.base`; the protocol in `cosim.protocol`.
"""

CARRIERS = ("zenoh", "can")
