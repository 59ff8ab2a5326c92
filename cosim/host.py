"""Controller hosts: where a controller runtime executes, seen from the master.

The master talks to every controller through the same four calls, so an in-process host
and a remote host (a `cosim controller` process over Zenoh or CAN, cosim.remote_host) stand in
for each other unchanged:

    host.start()                       # create the plug-in, call its setup
    host.submit(tick, t, delivery)     # hand it the inputs of one tick (non-blocking)
    outputs = host.collect()           # wait for that tick's outputs
    host.stop()                        # teardown; always called, also after a failure

The master submits to every controller due at a tick before it collects from any, so
remote controllers of one tick compute in parallel.
"""

from __future__ import annotations

import numpy as np

from .runtime import ControllerRuntime, Delivery


class ControllerHost:
    name: str
    reads_links = False     # True: submit gets no Delivery, the host reads the links itself

    def start(self) -> None:
        raise NotImplementedError

    def submit(self, tick: int, t: float, delivery: Delivery) -> None:
        raise NotImplementedError

    def collect(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def get_state(self):
        """The plug-in's state for a checkpoint (plug-ins that define get_state/set_state)."""
        raise NotImplementedError(f"controller {self.name!r} cannot be checkpointed here")

    def set_state(self, state) -> None:
        raise NotImplementedError(f"controller {self.name!r} cannot be checkpointed here")


def plugin_state(controller, name: str):
    """An in-process plug-in's checkpoint state (plug-ins that define get_state/set_state)."""
    if controller is None or not hasattr(controller, "get_state"):
        raise NotImplementedError(f"controller {name!r}: its plug-in has no get_state/set_state")
    return controller.get_state()


class InProcessHost(ControllerHost):
    """Runs the runtime in the orchestrator's own process."""

    def __init__(self, runtime: ControllerRuntime):
        self.runtime = runtime
        self.name = runtime.name
        self._pending: dict[str, np.ndarray] | None = None

    def start(self) -> None:
        if self.runtime.controller is None:      # set up already when asked to compile
            self.runtime.setup()

    def submit(self, tick: int, t: float, delivery: Delivery) -> None:
        self._pending = self.runtime.step(t, delivery)

    def collect(self) -> dict[str, np.ndarray]:
        out, self._pending = self._pending, None
        return out

    def stop(self) -> None:
        self.runtime.teardown()

    def get_state(self):
        return plugin_state(self.runtime.controller, self.name)

    def set_state(self, state) -> None:
        self.runtime.controller.set_state(state)


class BatchMemberHost(ControllerHost):
    """One agent of a batch (cosim.batch.BatchGroup): the master keeps talking to every
    agent, while the group steps them all in one plug-in call at the first `collect`."""

    def __init__(self, group, member: int):
        self.group = group
        self.member = member
        self.name = group.names[member]

    @property
    def reads_links(self) -> bool:
        return self.group.links is not None

    def start(self) -> None:
        self.group.start()

    def submit(self, tick: int, t: float, delivery: Delivery | None) -> None:
        self.group.submit(self.member, tick, t, delivery)

    def collect(self) -> dict[str, np.ndarray]:
        return self.group.collect(self.member)

    def stop(self) -> None:
        self.group.stop()

    def get_state(self):
        """The batch's state is held by its first member (asked first); the others carry none."""
        return plugin_state(self.group.controller, self.name) if self.member == 0 else None

    def set_state(self, state) -> None:
        if self.member == 0:
            self.group.controller.set_state(state)
