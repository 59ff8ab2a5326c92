"""Variable tables of the built-in plant FMUs, and everything generated from them.

Each model folder ``fmus/<name>/`` holds only ``model.c`` (equations) and
``model.toml`` (variables, units, defaults). This module reads the table, expands
repeated variables for a build variant, assigns value references, and renders the
files of a source FMU: ``modelDescription.xml`` for FMI 2 or FMI 3,
``sources/model_vars.h`` (value references, start values, kinds) and
``sources/buildDescription.xml``. The table is the one source of truth: the C
code, the model descriptions and the ModelStructure all come from it.

Layout of the value references: 0 is ``time``; then the continuous states in
table order; then their derivatives ``der(x)`` in the same order; then every
other variable in table order. ``rk4_step`` (the Co-Simulation integrator's step)
is added to every model unless the table declares it.

See docs/models.md for the table format.
"""

from __future__ import annotations

import ast
import hashlib
import math
import operator
import re
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from cosim.errors import BadInput

GENERATOR_VERSION = "1"

GLUE_HEADERS = ("cosim_model.h", "cosim_core.c")
GLUE_MAIN = {2: "cosim_fmi2.c", 3: "cosim_fmi3.c"}

# FMI BaseUnit exponents of the units the tables may use; a table can add more in [units].
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.s": {"kg": 1, "m": 1, "s": -1},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/s": {"kg": 1, "m": 2, "s": -3},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
}
DISPLAY_UNITS: dict[str, list[tuple[str, float]]] = {
    "rad": [("deg", 180.0 / math.pi)],
    "rad/s": [("deg/s", 180.0 / math.pi)],
}
_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

LOG_CATEGORIES = (
    ("logStatusError", "errors: invalid parameters, misuse of the API, non-finite states"),
    ("logStatusWarning", "warnings"),
    ("logEvents", "mode changes (instantiate, initialization, reset)"),
    ("logCalls", "traces of FMI calls, including every doStep (slow; off unless enabled)"),
)

# how the C glue may set a variable (must match the KIND_* enum in cosim_core.c)
C_KIND = {"independent": 0, "parameter": 1, "tunable": 2, "input": 3, "state": 4, "calculated": 5}

_VAR_KEYS = {"name", "causality", "variability", "start", "unit", "description", "state", "der_depends",
             "der_description", "depends", "nominal", "repeat", "c_name"}
_C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass
class Variable:
    """One scalar FMI variable of a model variant."""

    name: str
    c_name: str                  # identifier used in model_vars.h (VR_<c_name>)
    causality: str               # independent | parameter | input | output | local
    variability: str             # continuous | fixed | tunable
    description: str = ""
    start: float | None = None
    unit: str | None = None
    state: bool = False
    derivative_of: "Variable | None" = None
    depends: list[str] | None = None  # names; None = depends on everything
    nominal: float = 1.0
    group: str | None = None     # C base name of a repeated group
    index: int = 0               # 0-based index in the group
    vr: int = -1

    @property
    def initial(self) -> str | None:
        if self.causality in ("independent", "input"):
            return None
        if self.causality == "parameter" or self.state:
            return "exact"
        return "calculated"

    @property
    def kind(self) -> str:
        if self.causality == "independent":
            return "independent"
        if self.causality == "parameter":
            return "tunable" if self.variability == "tunable" else "parameter"
        if self.causality == "input":
            return "input"
        if self.state:
            return "state"
        return "calculated"

    @property
    def is_known_at_init(self) -> bool:
        return self.kind in ("parameter", "tunable", "input", "state")


@dataclass
class ModelSpec:
    """A model variant: its variables with value references, and metadata."""

    name: str
    identifier: str              # modelIdentifier, binary and file name
    key: str                     # "name" or "name@n=10": cache and CLI name
    description: str
    folder: Path
    params: dict[str, int]
    variables: list[Variable]
    experiment: dict[str, float]
    units: dict[str, dict[str, int]]
    by_name: dict[str, Variable] = field(default_factory=dict)
    integrator: dict[str, str] | None = None    # [passivity] integrator, as XML attributes

    @property
    def states(self) -> list[Variable]:
        return [v for v in self.variables if v.state]

    @property
    def derivatives(self) -> list[Variable]:
        return [v for v in self.variables if v.derivative_of is not None]

    @property
    def outputs(self) -> list[Variable]:
        return [v for v in self.variables if v.causality == "output"]

    def token(self, digest: str) -> str:
        """GUID / instantiation token, derived from the source hash."""
        return "{" + str(uuid.UUID(hex=hashlib.sha256(digest.encode()).hexdigest()[:32])) + "}"


# ------------------------------------------------------------ expressions

_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod, ast.Pow: operator.pow}
_FUNCS = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "sqrt": math.sqrt, "exp": math.exp,
          "log": math.log, "abs": abs, "min": min, "max": max, "int": int, "float": float}


def evaluate(expression: str, names: dict[str, float]) -> float:
    """Evaluate an arithmetic expression over `names`, pi, and a few math functions."""
    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in names:
                return names[node.id]
            if node.id == "pi":
                return math.pi
            raise ValueError(f"unknown name {node.id!r}")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            value = ev(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS
                and not node.keywords):
            return _FUNCS[node.func.id](*[ev(a) for a in node.args])
        raise ValueError(f"unsupported expression element {ast.dump(node)[:40]}")

    return ev(ast.parse(expression, mode="eval"))


def _expand_template(text: str, names: dict[str, float]) -> str:
    """Replace every {expression} in text by its integer value."""
    def repl(match):
        value = evaluate(match.group(1), names)
        if float(value) != int(value):
            raise ValueError(f"{{{match.group(1)}}} is not an integer")
        return str(int(value))
    return re.sub(r"\{([^{}]+)\}", repl, text)


# ------------------------------------------------------------- the table

def _fail(path: Path, message: str) -> BadInput:
    return BadInput(f"{path}: {message}")


def read_table(folder: Path) -> dict:
    path = folder / "model.toml"
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise _fail(path, "missing (every model folder needs model.toml and model.c)") from None
    except tomllib.TOMLDecodeError as e:
        raise _fail(path, f"not valid TOML: {e}") from None


def build_parameters(folder: Path) -> dict[str, dict]:
    """The build-time (variant) parameters a model declares in [build]."""
    table = read_table(folder)
    return dict(table.get("build", {}))


def resolve_params(folder: Path, params: dict | None) -> dict[str, int]:
    """Defaults filled in and ranges checked for the build parameters of a model."""
    path = folder / "model.toml"
    declared = build_parameters(folder)
    params = dict(params or {})
    resolved: dict[str, int] = {}
    for key in params:
        if key not in declared:
            known = ", ".join(sorted(declared)) or "none"
            raise BadInput(f"model {folder.name}: unknown build parameter {key!r} (build parameters: {known})")
    for key, decl in declared.items():
        if not isinstance(decl, dict) or "default" not in decl:
            raise _fail(path, f"[build.{key}] needs a default")
        value = params.get(key, decl["default"])
        try:
            ivalue = int(value)
            if ivalue != float(value):
                raise ValueError
        except (TypeError, ValueError):
            raise BadInput(f"model {folder.name}: build parameter {key} = {value!r} must be an integer") from None
        lo, hi = decl.get("min"), decl.get("max")
        if (lo is not None and ivalue < lo) or (hi is not None and ivalue > hi):
            raise BadInput(f"model {folder.name}: build parameter {key} = {ivalue} is outside [{lo}, {hi}]")
        resolved[key] = ivalue
    return resolved


def variant_key(name: str, params: dict[str, int]) -> str:
    if not params:
        return name
    return name + "@" + ",".join(f"{k}={v}" for k, v in sorted(params.items()))


def _number(path: Path, where: str, value, names: dict) -> float:
    if isinstance(value, bool):
        raise _fail(path, f"{where}: {value!r} is not a number")
    if isinstance(value, (int, float)):
        result = float(value)
    elif isinstance(value, str):
        try:
            result = float(evaluate(value, names))
        except (ValueError, SyntaxError, ZeroDivisionError, TypeError) as e:
            raise _fail(path, f"{where}: cannot evaluate {value!r}: {e}") from None
    else:
        raise _fail(path, f"{where}: {value!r} is not a number or expression")
    if not math.isfinite(result):
        raise _fail(path, f"{where}: {value!r} is not finite")
    return result


def load_model(folder: Path, params: dict | None = None) -> ModelSpec:
    """Read fmus/<name>/model.toml and expand it into a variant's variable list."""
    folder = Path(folder)
    path = folder / "model.toml"
    name = folder.name
    if not _C_IDENT.match(name):
        raise _fail(folder, "a model folder name must be a C identifier")
    if not (folder / "model.c").is_file():
        raise _fail(folder / "model.c", "missing (every model folder needs model.toml and model.c)")
    table = read_table(folder)
    unknown = set(table) - {"model", "experiment", "build", "units", "variable", "passivity"}
    if unknown:
        raise _fail(path, f"unknown section(s) {', '.join(sorted(unknown))}")
    params = resolve_params(folder, params)
    model = table.get("model", {})
    units = dict(UNITS)
    for uname, base in table.get("units", {}).items():
        if not isinstance(base, dict) or not set(base) <= set(_BASE_UNIT_ORDER):
            raise _fail(path, f"[units] {uname!r} must map base units {_BASE_UNIT_ORDER} to exponents")
        units[uname] = {k: int(v) for k, v in base.items()}

    names: dict[str, float] = dict(params)
    variables: list[Variable] = []
    entries = table.get("variable", [])
    if not isinstance(entries, list) or not entries:
        raise _fail(path, "needs at least one [[variable]]")
    declared_rk4 = False
    for n, entry in enumerate(entries, 1):
        where = f"variable #{n} ({entry.get('name', '?')})"
        bad = set(entry) - _VAR_KEYS
        if bad:
            raise _fail(path, f"{where}: unknown key(s) {', '.join(sorted(bad))}")
        if "name" not in entry or not isinstance(entry["name"], str):
            raise _fail(path, f"{where}: needs a name")
        causality = entry.get("causality", "local")
        if causality not in ("parameter", "input", "output", "local"):
            raise _fail(path, f"{where}: causality {causality!r} must be parameter, input, output or local")
        state = bool(entry.get("state", False))
        if state and causality not in ("output", "local"):
            raise _fail(path, f"{where}: a state must have causality output or local")
        variability = entry.get("variability", "fixed" if causality == "parameter" else "continuous")
        allowed = ("fixed", "tunable") if causality == "parameter" else ("continuous",)
        if variability not in allowed:
            raise _fail(path, f"{where}: variability {variability!r} must be one of {', '.join(allowed)}")
        needs_start = causality in ("parameter", "input") or state
        if needs_start and "start" not in entry:
            raise _fail(path, f"{where}: needs a start value")
        if not needs_start and "start" in entry:
            raise _fail(path, f"{where}: a calculated variable cannot have a start value")
        if not state and ("der_depends" in entry or "der_description" in entry):
            raise _fail(path, f"{where}: der_depends/der_description only apply to states")
        unit = entry.get("unit")
        if unit is not None and unit not in units:
            raise _fail(path, f"{where}: unknown unit {unit!r} (declare it in [units])")
        repeat = entry.get("repeat")
        if repeat is None:
            indices = [None]
        else:
            count = _number(path, f"{where}: repeat", repeat, names)
            if count != int(count) or count < 0:
                raise _fail(path, f"{where}: repeat = {repeat!r} must give a whole number >= 0")
            indices = list(range(1, int(count) + 1))
        base = entry.get("c_name") or re.sub(r"\W", "_", re.sub(r"\[?\{[^{}]*\}\]?", "", entry["name"])).strip("_")
        if not _C_IDENT.match(base or ""):
            raise _fail(path, f"{where}: cannot derive a C name from {entry['name']!r}; give c_name")
        for k, i in enumerate(indices):
            env = dict(names, **({"i": i} if i is not None else {}))
            try:
                vname = _expand_template(entry["name"], env)
                depends = None if "depends" not in entry else [_expand_template(d, env) for d in entry["depends"]]
                if state and depends is None:
                    depends = [vname]  # a state output is the state itself
                der_depends = (None if "der_depends" not in entry
                               else [_expand_template(d, env) for d in entry["der_depends"]])
            except (ValueError, SyntaxError, ZeroDivisionError) as e:
                raise _fail(path, f"{where}: {e}") from None
            var = Variable(
                name=vname,
                c_name=base if i is None else f"{base}_{k}",
                causality=causality,
                variability=variability,
                description=_expand_template(entry.get("description", ""), env) if i is not None
                else entry.get("description", ""),
                start=_number(path, f"{where}: start", entry["start"], env) if needs_start else None,
                unit=unit,
                state=state,
                depends=depends,
                nominal=_number(path, f"{where}: nominal", entry.get("nominal", 1.0), env),
                group=None if i is None else base,
                index=k,
            )
            if var.nominal <= 0:
                raise _fail(path, f"{where}: nominal must be > 0")
            variables.append(var)
            if vname == "rk4_step":
                declared_rk4 = True
            if state:
                variables.append(Variable(
                    name=f"der({vname})",
                    c_name=f"der_{var.c_name}",
                    causality="local",
                    variability="continuous",
                    description=entry.get("der_description", f"time derivative of {vname}"),
                    unit=_derivative_unit(unit, units),
                    derivative_of=var,
                    depends=der_depends,
                    group=None if i is None else f"der_{base}",
                    index=k,
                ))
    if not declared_rk4:
        step = _number(path, "[model] rk4_step", model.get("rk4_step", 1e-3), names)
        variables.append(Variable(
            name="rk4_step", c_name="rk4_step", causality="parameter", variability="fixed", start=step, unit="s",
            description="internal step of the Co-Simulation RK4 integrator: a communication step is split into "
                        "substeps of this size, the last one shortened to end on the communication point (> 0)"))
    time = Variable(name="time", c_name="time", causality="independent", variability="continuous",
                    description="simulation time", unit="s")
    states = [v for v in variables if v.state]
    ders = [v for v in variables if v.derivative_of is not None]
    rest = [v for v in variables if not v.state and v.derivative_of is None]
    ordered = [time] + states + ders + rest
    by_name: dict[str, Variable] = {}
    c_names: set[str] = set()
    for vr, var in enumerate(ordered):
        var.vr = vr
        if var.name in by_name:
            raise _fail(path, f"variable name {var.name!r} is used twice")
        if var.c_name in c_names:
            raise _fail(path, f"C name {var.c_name!r} of {var.name!r} is used twice; give c_name")
        by_name[var.name] = var
        c_names.add(var.c_name)
    if by_name["rk4_step"].causality != "parameter":
        raise _fail(path, "rk4_step must be a parameter")
    identifier = name + "".join(f"_{k}{v}" for k, v in sorted(params.items()))
    description = model.get("description", name)
    if params:
        description += " [" + ", ".join(f"{k} = {v}" for k, v in sorted(params.items())) + "]"
    experiment = {k: _number(path, f"[experiment] {k}", v, names)
                  for k, v in table.get("experiment", {}).items() if k in ("start", "stop", "step", "tolerance")}
    spec = ModelSpec(name=name, identifier=identifier, key=variant_key(name, params), description=description,
                     folder=folder, params=params, variables=ordered, experiment=experiment, units=units,
                     by_name=by_name)
    for var in ordered:  # resolve now so that a bad dependency fails while loading
        _resolved_depends(spec, var, path)
    spec.integrator = _integrator(path, table.get("passivity", {}), by_name)
    return spec


def _integrator(path: Path, table: dict, by_name: dict[str, Variable]) -> dict[str, str] | None:
    """[passivity] integrator = {output, input, inertia, requires}: the plant is the
    drift-free integrator  m ẏ = u  of `output` driven by `input`, with m a parameter name
    or a number, while the parameters in `requires` have those values. Carried in the
    model description's vendor annotations, so that metrics read it from the FMU."""
    if set(table) - {"integrator"}:
        raise _fail(path, f"[passivity]: unknown key(s) {', '.join(sorted(set(table) - {'integrator'}))}")
    spec = table.get("integrator")
    if spec is None:
        return None
    if not isinstance(spec, dict) or set(spec) - {"output", "input", "inertia", "requires"} \
            or not {"output", "input", "inertia"} <= set(spec):
        raise _fail(path, "[passivity] integrator needs output, input, inertia (and optionally requires)")
    for role, causality in (("output", "output"), ("input", "input")):
        if by_name.get(spec[role]) is None or by_name[spec[role]].causality != causality:
            raise _fail(path, f"[passivity] integrator.{role} = {spec[role]!r} is not an {causality}")
    inertia = spec["inertia"]
    if isinstance(inertia, str) and (inertia not in by_name or by_name[inertia].causality != "parameter"):
        raise _fail(path, f"[passivity] integrator.inertia = {inertia!r} is not a parameter")
    requires = spec.get("requires", {})
    if any(k not in by_name or by_name[k].causality != "parameter" for k in requires):
        raise _fail(path, "[passivity] integrator.requires names parameters only")
    out = {"output": spec["output"], "input": spec["input"], "inertia": str(inertia)}
    if requires:
        out["requires"] = " ".join(f"{k}={_xml_float(float(v))}" for k, v in sorted(requires.items()))
    return out


def _annotation_xml(spec: ModelSpec) -> str | None:
    return None if spec.integrator is None else f"<Integrator{_attrs(**spec.integrator)}/>"


def _derivative_unit(unit: str | None, units: dict) -> str | None:
    if unit is None:
        return None
    if unit + "/s" in units:
        return unit + "/s"
    if unit.endswith("/s") and unit + "2" in units:
        return unit + "2"
    if unit == "1" and "1/s" in units:
        return "1/s"
    return None


_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def _resolved_depends(spec: ModelSpec, var: Variable, path: Path, _stack: tuple = ()) -> list[Variable] | None:
    """The knowns (states, inputs, parameters) var depends on; calculated ones are expanded."""
    if var.depends is None:
        return None
    if var.name in _stack:
        raise _fail(path, f"dependency cycle {' -> '.join(_stack + (var.name,))}")
    result: dict[int, Variable] = {}
    names: list[str] = []
    for dep in var.depends:
        if dep.endswith("[*]"):  # every element of a repeated group
            members = [v.name for v in spec.variables
                       if (m := _INDEXED.match(v.name)) and m.group(1) == dep[:-3]]
            if not members:
                raise _fail(path, f"{var.name} depends on {dep!r}, but there is no group {dep[:-3]}[...]")
            names += members
        else:
            names.append(dep)
    for dep in names:
        other = spec.by_name.get(dep)
        if other is None:
            m = _INDEXED.match(dep)
            if m and any(v.name.startswith(m.group(1) + "[") for v in spec.variables):
                continue  # index outside a repeated group (e.g. x[0] at a chain's end): no dependency
            raise _fail(path, f"{var.name} depends on unknown variable {dep!r}")
        if other.is_known_at_init:
            result[other.vr] = other
        elif other.causality == "independent":
            continue
        else:
            sub = _resolved_depends(spec, other, path, _stack + (var.name,))
            if sub is None:
                return None
            result.update((v.vr, v) for v in sub)
    return [result[k] for k in sorted(result)]


def dependencies(spec: ModelSpec, var: Variable, at_init: bool) -> list[Variable] | None:
    """Dependencies as the ModelStructure lists them.

    Outputs and derivatives (continuous time): inputs and continuous states only.
    Initial unknowns: additionally the parameters (everything known at initialization).
    """
    deps = _resolved_depends(spec, var, spec.folder / "model.toml")
    if deps is None:
        return None
    if at_init:
        return deps
    return [d for d in deps if d.kind in ("input", "state")]


def initial_unknowns(spec: ModelSpec) -> list[Variable]:
    return [v for v in spec.variables
            if (v.causality == "output" and v.initial == "calculated") or v.derivative_of is not None]


# ---------------------------------------------------------- C header

def _c_float(x: float) -> str:
    text = repr(float(x))
    return text if ("." in text or "e" in text or "inf" in text or "nan" in text) else text + ".0"


def _c_comment(s: str) -> str:
    return s.replace("*/", "* /")


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def render_header(spec: ModelSpec, token: str) -> str:
    states = spec.states
    nstates = len(states)
    lines = [
        f"/* model_vars.h - GENERATED by cosim {GENERATOR_VERSION} from {spec.name}/model.toml; do not edit. */",
        "#ifndef MODEL_VARS_H",
        "#define MODEL_VARS_H",
        "",
        f"#define MODEL_IDENTIFIER_STR {_c_string(spec.identifier)}",
        f"#define MODEL_TOKEN {_c_string(token)}",
        f"#define NUM_VARS {len(spec.variables)}",
        f"#define NUM_STATES {nstates}",
        "#define NUM_EVENT_INDICATORS 0",
        "#define VR_STATE0 1",
        f"#define VR_DER0 {1 + nstates}",
        f"#define VR_RK4_STEP {spec.by_name['rk4_step'].vr}",
        "",
    ]
    if spec.params:
        lines.append("/* build (variant) parameters */")
        lines += [f"#define BUILD_{k} {v}" for k, v in sorted(spec.params.items())]
        lines.append("")
    lines.append("/* value references (index into r) and state indices (index into x, dx) */")
    groups: dict[str, list[Variable]] = {}
    for var in spec.variables:
        if var.group is not None:
            groups.setdefault(var.group, []).append(var)
        lines.append(f"#define VR_{var.c_name} {var.vr} /* {_c_comment(var.name)} */")
        if var.state:
            lines.append(f"#define IX_{var.c_name} {var.vr - 1}")
    # a group's first element is <group>_0, so VR_<group>_0 / IX_<group>_0 are defined above
    for gname, members in groups.items():
        lines.append(f"#define N_{gname} {len(members)}")
    lines.append("")
    lines.append("static const double VAR_START[NUM_VARS] = {")
    lines += [f"    {_c_float(v.start if v.start is not None else 0.0)}, /* {_c_comment(v.name)} */"
              for v in spec.variables]
    lines.append("};")
    lines.append("static const unsigned char VAR_KIND[NUM_VARS] = {")
    lines.append("    " + ", ".join(str(C_KIND[v.kind]) for v in spec.variables))
    lines.append("};")
    lines.append("static const char *const VAR_NAME[NUM_VARS] = {")
    lines += [f"    {_c_string(v.name)}," for v in spec.variables]
    lines.append("};")
    lines.append(f"static const double STATE_NOMINAL[{max(nstates, 1)}] = {{")
    lines.append("    " + (", ".join(_c_float(v.nominal) for v in states) if states else "1.0"))
    lines.append("};")
    lines += ["", "#endif /* MODEL_VARS_H */", ""]
    return "\n".join(lines)


# -------------------------------------------------------- XML documents

def _attrs(**kw) -> str:
    return "".join(f" {k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None)


def _xml_float(x: float) -> str:
    return repr(float(x))


def _units_xml(spec: ModelSpec, indent: str) -> list[str]:
    used = sorted({v.unit for v in spec.variables if v.unit})
    if not used:
        return []
    out = [f"{indent}<UnitDefinitions>"]
    for name in used:
        base = spec.units[name]
        base_attrs = "".join(f" {k}=\"{base[k]}\"" for k in _BASE_UNIT_ORDER if k in base)
        displays = DISPLAY_UNITS.get(name, [])
        if displays:
            out.append(f"{indent}  <Unit name={quoteattr(name)}>")
            out.append(f"{indent}    <BaseUnit{base_attrs}/>")
            for dname, factor in displays:
                out.append(f"{indent}    <DisplayUnit{_attrs(name=dname, factor=_xml_float(factor))}/>")
            out.append(f"{indent}  </Unit>")
        else:
            out.append(f"{indent}  <Unit name={quoteattr(name)}><BaseUnit{base_attrs}/></Unit>")
    out.append(f"{indent}</UnitDefinitions>")
    return out


def _header_lines(spec: ModelSpec) -> list[str]:
    out = ["  <LogCategories>"]
    out += [f"    <Category{_attrs(name=n, description=d)}/>" for n, d in LOG_CATEGORIES]
    out.append("  </LogCategories>")
    e = spec.experiment
    out.append(f"  <DefaultExperiment{_attrs(startTime=_fmt_opt(e.get('start', 0.0)), stopTime=_fmt_opt(e.get('stop')), tolerance=_fmt_opt(e.get('tolerance')), stepSize=_fmt_opt(e.get('step')))}/>")
    return out


def _fmt_opt(x):
    return None if x is None else _xml_float(x)


def _deps(vars_: list[Variable] | None) -> str | None:
    if vars_ is None:
        return None
    return " ".join(str(v.vr) for v in vars_)


def render_model_description(spec: ModelSpec, fmi_version: int, token: str) -> str:
    if fmi_version == 2:
        return _render_fmi2(spec, token)
    if fmi_version == 3:
        return _render_fmi3(spec, token)
    raise BadInput(f"FMI version {fmi_version!r} is not supported (use 2 or 3)")


def _common_root_attrs(spec: ModelSpec) -> dict:
    from cosim import __version__
    return dict(modelName=spec.name, description=spec.description, generationTool=f"cosim {__version__}",
                variableNamingConvention="structured")


def _render_fmi2(spec: ModelSpec, token: str) -> str:
    src = f"<SourceFiles><File name={quoteattr(GLUE_MAIN[2])}/></SourceFiles>"
    flags = dict(canGetAndSetFMUstate="true", canSerializeFMUstate="true", canNotUseMemoryManagementFunctions="true")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f"<fmiModelDescription{_attrs(fmiVersion='2.0', guid=token, **_common_root_attrs(spec), numberOfEventIndicators=0)}>",
           f"  <ModelExchange{_attrs(modelIdentifier=spec.identifier, completedIntegratorStepNotNeeded='true', **flags)}>",
           f"    {src}",
           "  </ModelExchange>",
           f"  <CoSimulation{_attrs(modelIdentifier=spec.identifier, canHandleVariableCommunicationStepSize='true', canInterpolateInputs='false', maxOutputDerivativeOrder=0, **flags)}>",
           f"    {src}",
           "  </CoSimulation>"]
    out += _units_xml(spec, "  ")
    out += _header_lines(spec)
    if _annotation_xml(spec):
        out.append(f'  <VendorAnnotations><Tool name="cosim">{_annotation_xml(spec)}</Tool></VendorAnnotations>')
    out.append("  <ModelVariables>")
    for var in spec.variables[1:]:  # time is implicit in FMI 2
        out.append(f"    <!-- index {var.vr} -->")
        out.append(f"    <ScalarVariable{_attrs(name=var.name, valueReference=var.vr, description=var.description or None, causality=var.causality, variability=var.variability, initial=var.initial if var.causality not in ('input',) else None)}>")
        real = dict(start=_fmt_opt(var.start), unit=var.unit,
                    derivative=var.derivative_of.vr if var.derivative_of is not None else None,
                    nominal=_xml_float(var.nominal) if var.state and var.nominal != 1.0 else None)
        out.append(f"      <Real{_attrs(**real)}/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    if spec.outputs:
        out.append("    <Outputs>")
        out += [f"      <Unknown{_attrs(index=v.vr, dependencies=_deps(dependencies(spec, v, False)))}/>"
                for v in spec.outputs]
        out.append("    </Outputs>")
    if spec.derivatives:
        out.append("    <Derivatives>")
        out += [f"      <Unknown{_attrs(index=v.vr, dependencies=_deps(dependencies(spec, v, False)))}/>"
                for v in spec.derivatives]
        out.append("    </Derivatives>")
    unknowns = initial_unknowns(spec)
    if unknowns:
        out.append("    <InitialUnknowns>")
        out += [f"      <Unknown{_attrs(index=v.vr, dependencies=_deps(dependencies(spec, v, True)))}/>"
                for v in unknowns]
        out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def _render_fmi3(spec: ModelSpec, token: str) -> str:
    flags = dict(canGetAndSetFMUState="true", canSerializeFMUState="true")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f"<fmiModelDescription{_attrs(fmiVersion='3.0', instantiationToken=token, **_common_root_attrs(spec))}>",
           f"  <ModelExchange{_attrs(modelIdentifier=spec.identifier, needsCompletedIntegratorStep='false', **flags)}/>",
           f"  <CoSimulation{_attrs(modelIdentifier=spec.identifier, canHandleVariableCommunicationStepSize='true', hasEventMode='true', **flags)}/>"]
    out += _units_xml(spec, "  ")
    out += _header_lines(spec)
    out.append("  <ModelVariables>")
    for var in spec.variables:
        attrs = dict(name=var.name, valueReference=var.vr, description=var.description or None,
                     causality=var.causality, variability=var.variability,
                     initial=var.initial if var.causality not in ("input", "independent") else None,
                     start=_fmt_opt(var.start), unit=var.unit,
                     derivative=var.derivative_of.vr if var.derivative_of is not None else None,
                     nominal=_xml_float(var.nominal) if var.state and var.nominal != 1.0 else None)
        out.append(f"    <Float64{_attrs(**attrs)}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    out += [f"    <Output{_attrs(valueReference=v.vr, dependencies=_deps(dependencies(spec, v, False)))}/>"
            for v in spec.outputs]
    out += [f"    <ContinuousStateDerivative{_attrs(valueReference=v.vr, dependencies=_deps(dependencies(spec, v, False)))}/>"
            for v in spec.derivatives]
    out += [f"    <InitialUnknown{_attrs(valueReference=v.vr, dependencies=_deps(dependencies(spec, v, True)))}/>"
            for v in initial_unknowns(spec)]
    out.append("  </ModelStructure>")
    if _annotation_xml(spec):
        out.append(f'  <Annotations><Annotation type="cosim">{_annotation_xml(spec)}</Annotation></Annotations>')
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def render_build_description(spec: ModelSpec, fmi_version: int) -> str:
    """sources/buildDescription.xml (FMI 3 format; fmpy also reads it for FMI 2)."""
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiBuildDescription fmiVersion="3.0">',
        f"  <BuildConfiguration{_attrs(modelIdentifier=spec.identifier, description=spec.description)}>",
        '    <SourceFileSet language="C99">',
        f"      <SourceFile{_attrs(name=GLUE_MAIN[fmi_version])}/>",
        "    </SourceFileSet>",
        '    <Library name="m" external="true" description="C math library (libm)"/>',
        "  </BuildConfiguration>",
        "</fmiBuildDescription>",
        "",
    ])


def source_files(spec: ModelSpec, fmi_version: int, glue: Path, token: str) -> dict[str, bytes]:
    """Everything that goes into the FMU's sources/ folder, by file name."""
    files: dict[str, bytes] = {}
    for name in (GLUE_MAIN[fmi_version],) + GLUE_HEADERS:
        path = glue / name
        if not path.is_file():
            raise _fail(path, "missing from the FMI glue")
        files[name] = path.read_bytes()
    files["model.c"] = (spec.folder / "model.c").read_bytes()
    files["model_vars.h"] = render_header(spec, token).encode()
    files["buildDescription.xml"] = render_build_description(spec, fmi_version).encode()
    return files
