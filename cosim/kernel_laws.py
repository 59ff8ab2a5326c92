"""Which coupling laws the compiled loop runs in C, and their parameters for it.

A controller is compiled when it is an in-process instance of a shipped law (exactly
that class, not a subclass that may override `step`) whose Python step the C code in
`_kernel.c` reproduces operation for operation. `law_params` returns the law's fields of
the kernel's KCtrl structure, or raises `NotCompiled` naming why it stays in Python.

χ = tanh and χ = cubic stay in Python: numpy's tanh and its z**3 are its own vectorized
routines and differ from libm's tanh/pow in the last bit for about a quarter of the
arguments, so C could not give the same bytes. np.sin is libm's sin bit for bit.
"""

from __future__ import annotations

from .controllers._common import GainSchedule
from .controllers.kuramoto import Kuramoto
from .controllers.nonlinear_sync import NonlinearSync
from .controllers.output_sync import OutputSync
from .controllers.spring_damper import SpringDamper

LAW_KURAMOTO, LAW_OUTPUT_SYNC, LAW_NONLINEAR, LAW_SPRING_DAMPER = 1, 2, 3, 4
CHI_CODES = {"linear": 0, "sin": 2, "saturation": 3}     # tanh = 1, cubic = 4: not compiled
OUT_PORTS = {Kuramoto: ["u"], OutputSync: ["u"], NonlinearSync: ["u", "Vc"], SpringDamper: ["u"]}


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
        return {"law": LAW_OUTPUT_SYNC, "sigma": law.sigma, **_gain(name, law.K)}
    if cls is SpringDamper:
        return {"law": LAW_SPRING_DAMPER, "K": law.K, "B": law.B}
    if law.dynamic:
        raise NotCompiled(f"controller {name}: nonlinear_sync with the dynamic spring_damper χ "
                          "runs in Python")
    chi = law.chi
    if chi.name not in CHI_CODES:
        raise NotCompiled(f"controller {name}: χ = {chi.name} runs in Python (numpy's {chi.name} "
                          "is not libm's bit for bit)")
    return {"law": LAW_NONLINEAR, "chi": CHI_CODES[chi.name], "K": chi.K, "a": chi.a,
            "limit": chi.limit}


def _gain(name: str, K: GainSchedule) -> dict:
    if K.constant is not None:
        return {"K": K.constant, "gain": None}
    if K.interp != "previous":
        raise NotCompiled(f"controller {name}: a linearly interpolated gain table runs in Python")
    return {"K": 0.0, "gain": (K.t, K.v)}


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
    u = d // 2 if cls is SpringDamper else d
    if runtime.in_ports["nbr"].size != d or runtime.out_ports["u"].size != u:
        return f"controller {name} has port sizes the compiled law does not take"
    return None
