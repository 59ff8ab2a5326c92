"""docs/scenario.md cannot drift from the code it documents.

* The plant-variable tables (between `<!-- plant-variables: MODEL -->` and
  `<!-- /plant-variables -->`) list exactly the inputs, outputs and parameters of
  fmus/MODEL/model.toml, with their causality, unit and default. The description column
  is prose and is not compared.
* Every key of `[verdict]` (cosim.scenario.Verdict) is in the doc's `[verdict]` table.

To regenerate the tables after a change to a model.toml (descriptions are taken from the
model.toml and may then be shortened by hand):

    python tests/test_docs_scenario_reference.py --write
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "scenario.md"
FMUS = ROOT / "fmus"
MODELS = sorted(p.name for p in FMUS.iterdir() if (p / "model.toml").is_file())

_SECTION = re.compile(r"(<!-- plant-variables: (?P<model>\w+) -->\n)(?P<body>.*?)(<!-- /plant-variables -->)", re.S)
_INDEXED = re.compile(r"^(?P<base>[A-Za-z_]\w*)\[(?P<index>\d+)\]$")
# Descriptions of merged rows X[1..N] (their model.toml entries describe one element each).
GROUP_DESCRIPTIONS = {
    ("muscle_arm", "u"): "muscle inputs abar_i = f0 alpha_i (1, 2 shoulder flexor/extensor; 3, 4 elbow "
                         "flexor/extensor; 5, 6 biarticular flexor/extensor); saturated to [0, abar_max[i]] "
                         "(muscle_model = 0) or alpha = u/fm0[i] to [0, 1] (muscle_model = 1)",
    ("muscle_arm", "W1"): "constant shoulder moment arms of muscles 1..6 (row 1 of W; geometry = 0) "
                          "[A: placeholder set, d = 0.03 m]",
    ("muscle_arm", "W2"): "constant elbow moment arms of muscles 1..6 (row 2 of W; geometry = 0) "
                          "[A: placeholder set, d = 0.03 m]",
    ("muscle_arm", "l0"): "rest lengths (> 0): Hill rate constant b = 0.9 l0 (per s), and the lengths at q_rest "
                          "when geometry = 0 [A: the default geometry's lengths at (30 deg, 90 deg)]",
}
HEADER = "| variable | causality | unit | default | description |\n|---|---|---|---|---|\n"


def _fmt(value) -> str:
    if isinstance(value, str):
        return value                       # an expression such as "pi / 6", as written
    if isinstance(value, bool):
        return str(int(value))
    return f"{float(value):g}"


def _describe(text: str) -> str:
    text = re.sub(r"\{([^{}]+)\}", r"\1", text.strip())
    return text.replace("|", "\\|")


def plant_rows(model: str) -> list[tuple[str, str, str, str, str]]:
    """(variable, causality, unit, default, description) per documented row of a model:
    build parameters, then the inputs, outputs and parameters of model.toml in table order;
    a repeated entry is one row `name[1..N]`; consecutive scalar entries `X[1]`, `X[2]`, …
    with the same causality and unit are merged into one row `X[1..N]`."""
    table = tomllib.loads((FMUS / model / "model.toml").read_text(encoding="utf-8"))
    rows: list[list[str]] = []
    for name, spec in table.get("build", {}).items():
        rows.append([name, "build parameter", "", _fmt(spec["default"]),
                     _describe(spec.get("description", "")) + f" ({spec.get('min')} … {spec.get('max')}; "
                     f"select with `fmu = \"{model}@N\"`)"])
    merge: tuple | None = None            # (base, causality, unit) of the row being merged
    has_rk4 = False
    for entry in table["variable"]:
        causality = entry.get("causality", "local")
        if causality == "local":
            merge = None
            continue
        name = entry["name"]
        has_rk4 |= name == "rk4_step"
        kind = causality + (" (state)" if entry.get("state") else "")
        unit = entry.get("unit", "")
        default = _fmt(entry["start"]) if "start" in entry else ""
        if "repeat" in entry:
            rows.append([re.sub(r"\[\{i\}\]$", f"[1..{entry['repeat']}]", name), kind, unit, default,
                         _describe(entry.get("description", ""))])
            merge = None
            continue
        m = _INDEXED.match(name)
        key = (m["base"], kind, unit) if m else None
        if m and merge == key and int(m["index"]) == rows[-1][5] + 1:
            row = rows[-1]
            row[5] += 1
            row[0] = f"{m['base']}[{row[6]}..{row[5]}]"
            row[7].append(default)
            row[3] = row[7][0] if len(set(row[7])) == 1 else ", ".join(row[7])
            row[4] = GROUP_DESCRIPTIONS.get((model, m["base"]), row[4])
            continue
        rows.append([name, kind, unit, default, _describe(entry.get("description", ""))])
        merge = None
        if m:
            rows[-1] += [int(m["index"]), int(m["index"]), [default]]
            merge = key
    if not has_rk4:
        rows.append(["rk4_step", "parameter", "s", _fmt(table.get("model", {}).get("rk4_step", 1e-3)),
                     "internal step of the Co-Simulation RK4 integrator (> 0)"])
    return [tuple(r[:5]) for r in rows]


def render(model: str) -> str:
    lines = [f"| `{v}` | {c} | {u} | {d} | {text} |" for v, c, u, d, text in plant_rows(model)]
    return HEADER + "\n".join(lines) + "\n"


def doc_rows(body: str) -> list[tuple[str, str, str, str]]:
    """The compared columns (variable, causality, unit, default) of a doc table."""
    rows = []
    for line in body.splitlines():
        if not line.startswith("|") or line.startswith("|---") or line.startswith("| variable "):
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        rows.append((cells[0].strip("`"), cells[1], cells[2], cells[3]))
    return rows


def doc_sections() -> dict[str, str]:
    return {m["model"]: m["body"] for m in _SECTION.finditer(DOC.read_text(encoding="utf-8"))}


def test_every_builtin_plant_has_a_table():
    assert sorted(doc_sections()) == MODELS, "docs/scenario.md needs one plant-variables table per fmus/<model>"


@pytest.mark.parametrize("model", MODELS)
def test_plant_table_matches_model_toml(model):
    expected = [r[:4] for r in plant_rows(model)]
    got = doc_rows(doc_sections().get(model, ""))
    assert got == expected, (f"docs/scenario.md table of {model} differs from fmus/{model}/model.toml; "
                             f"regenerate with `python tests/test_docs_scenario_reference.py --write`:\n"
                             + render(model))


def test_plant_tables_agree_with_the_built_model_description():
    """The tables' reading of model.toml agrees with the model loader (names and defaults)."""
    from cosim.models_builtin import load_model

    for model in MODELS:
        spec = load_model(FMUS / model)
        documented = {}
        for v, c, _, d in (r[:4] for r in plant_rows(model)):
            if c != "build parameter" and "[" not in v and d and not re.search(r"[a-z]", d):
                documented[v] = float(d)
        for var in spec.variables:
            if var.name in documented:
                assert var.start == pytest.approx(documented[var.name], rel=1e-5), (model, var.name)


def test_every_verdict_key_is_documented():
    from cosim.scenario import Verdict

    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## `[verdict]`"):]
    section = section[:section.find("\n## ", 1)] if "\n## " in section[1:] else section
    for key in Verdict.model_fields:
        assert f"| `{key}` |" in section, f"[verdict] key {key!r} is not in docs/scenario.md"


def write() -> None:
    text = DOC.read_text(encoding="utf-8")

    def repl(m):
        return m.group(1) + render(m["model"]) + m.group(4)

    DOC.write_text(_SECTION.sub(repl, text), encoding="utf-8")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write()
    else:
        print(__doc__)
