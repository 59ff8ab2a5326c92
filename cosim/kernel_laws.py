"""Which coupling laws the compiled loop runs in C, and their parameters for it.

A controller is compiled when it is an in-process instance of a shipped law (exactly
that class, not a subclass that may override `step`) whose Python step the C code in
`_kernel.c` reproduces operation for operation. `law_params` returns the law's fields of
the kernel's KCtrl structure, or raises `NotCompiled` naming why it stays in Python.

delayed_tracking is compiled for point masses with one coordinate (y = [q, q̇]), where its
storage ½ m r @ r is ½ m r²; the arm2 model's matrices run in Python.

The dynamic spring-damper χ of nonlinear_sync is compiled for scalar outputs: its
storage sums z @ z, which numpy hands to BLAS (ddot, fused multiply-adds in an order
of the library's choosing) for vectors, and which is z·z for one value.

χ = tanh and χ = cubic stay in Python: numpy's tanh and its z**3 are its own vectorized
routines and differ from libm's tanh/pow in the last bit for about a quarter of the
arguments, so C could not give the same bytes. np.sin is libm's sin bit for bit.
"""

from __future__ import annotations

import numpy as np

from .controllers._common import GainSchedule, edge_key, vec
from .controllers.delayed_tracking import DelayedTracking
from .controllers.kuramoto import Kuramoto
from .controllers.nonlinear_sync import NonlinearSync
from .controllers.output_sync import OutputSync
from .controllers.spring_damper import SpringDamper

LAW_KURAMOTO, LAW_OUTPUT_SYNC, LAW_NONLINEAR, LAW_SPRING_DAMPER, LAW_SPRING_CHI, LAW_TRACKING = range(1, 7)
CHI_CODES = {"linear": 0, "sin": 2, "saturation": 3}     # tanh = 1, cubic = 4: not compiled
OUT_PORTS = {Kuramoto: ["u"], OutputSync: ["u"], NonlinearSync: ["u", "Vc"], SpringDamper: ["u"],
             DelayedTracking: ["u", "r", "ubar", "Vr"]}


class NotCompiled(Exception):
    """The reason a controller runs in Python."""


def law_params(name: str, law) -> dict:
    """The KCtrl fields of a set-up plug-in instance `law` of controller `name`."""
    cls = type(law)
    if cls not in OUT_PORTS:
        raise NotCompiled(f"controller {name} ({cls.__module__}.{cls.__name__}) is not a "
                          "compiled law")
    if cls is Kuramoto:
        return {"law": LAW_KURAMOTO, "K": law.K, "N": law.N or 0}
    if cls is OutputSync:
        return {"law": LAW_OUTPUT_SYNC, "sigma": law.sigma, **_gain(law.K)}
    if cls is SpringDamper:
        return {"law": LAW_SPRING_DAMPER, "K": law.K, "B": law.B}
    if cls is DelayedTracking:
        if law.arm:
            raise NotCompiled(f"controller {name}: delayed_tracking of arm2 runs in Python")
        return {"law": LAW_TRACKING, "K": law.K, "lam": law.lam, "mass": law.m, "h": law.h,
                "exact": int(law.exact)}
    if law.dynamic:        # K: stiffness, B: the midpoint damping B + K h / 2
        return {"law": LAW_SPRING_CHI, "K": law.Ks, "B": law.Beff, "h": law.h}
    chi = law.chi
    if chi.name not in CHI_CODES:
        raise NotCompiled(f"controller {name}: χ = {chi.name} runs in Python (numpy's {chi.name} "
                          "is not libm's bit for bit)")
    return {"law": LAW_NONLINEAR, "chi": CHI_CODES[chi.name], "K": chi.K, "a": chi.a,
            "limit": chi.limit}


def _gain(K: GainSchedule) -> dict:
    """A constant K, or the table of K(t) ("previous" or "linear", both in C)."""
    if K.constant is not None:
        return {"K": K.constant, "gain": None}
    return {"K": 0.0, "gain": (K.t, K.v), "gain_linear": int(K.interp == "linear")}


def port_reason(name: str, runtime) -> str | None:
    """Why the ports and slots of a compiled law's controller do not fit the C law, or None."""
    cls = type(runtime.controller)
    if runtime.out_names != OUT_PORTS[cls]:
        return f"controller {name} has output ports the compiled law does not know"
    slots = runtime.slots
    if [s.port for s in slots if s.port == "y"] != ["y"] or \
            any(s.port not in ("y", "nbr") or s.kind != "real" for s in slots):
        return f"controller {name} is not wired as y + nbr of real values"
    d = runtime.in_ports["y"].size
    if cls is SpringDamper and d % 2:
        return f"controller {name}: y has an odd size (the Python loop reports it)"
    if cls is NonlinearSync and runtime.controller.dynamic:
        if d != 1:
            return f"controller {name}: the spring_damper χ with vector outputs runs in Python"
        keys = [edge_key(s.source, s.meta) for s in slots if s.port == "nbr"]
        if len(set(keys)) != len(keys):
            return f"controller {name}: two neighbour slots share one spring state"
        try:
            edge_state(runtime)
        except ValueError as exc:       # e.g. x0 without an agent: the Python loop reports it
            return f"controller {name}: {exc}"
    if cls is DelayedTracking:
        if d != 2:
            return f"controller {name}: delayed_tracking compiles for one point-mass coordinate [q, dq]"
        return None
    u = d // 2 if cls is SpringDamper else d
    if runtime.in_ports["nbr"].size != d or runtime.out_ports["u"].size != u:
        return f"controller {name} has port sizes the compiled law does not take"
    return None


def edge_state(runtime) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The spring states of a dynamic χ per nbr slot (the plug-in's after its tick-0 step, the
    initial value for an edge not seen yet), whether each was seen, and the slots in the
    order the plug-in first saw them (the order its storage Vc sums them in)."""
    law = runtime.controller
    nbr = [s for s in runtime.slots if s.port == "nbr"]
    keys = [edge_key(s.source, s.meta) for s in nbr]
    z = np.array([float(law.z[k][0]) if k in law.z else float(vec(law._z0(k, False))[0])
                  for k in keys])
    seen = np.array([k in law.z for k in keys], dtype=np.int32)
    order = [keys.index(k) for k in law.z]
    return z, seen, order
