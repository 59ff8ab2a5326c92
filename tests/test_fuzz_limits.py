"""Seeded fuzz of the shipped scenarios: extreme and ill-typed values on their keys.

Each case sets one or two keys through `--set` (the path users take) and runs
`cosim check`. Whatever the value, the answer is exit 0 or 2 — never an exception, a
traceback, a numpy warning or a number printed as `np.float64(…)` — and a 2 is one line
naming the file. The fast budget runs by default; `-m slow` runs a bigger one.
"""

from __future__ import annotations

import random
import re
import tomllib
import warnings
from pathlib import Path

import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").rglob("*.toml"))

# TOML texts of the values: non-finite, signed zero, the float extremes, int64 edges and
# beyond, negatives, wrong types, empty containers, extreme delay/loss model tables
VALUES = [
    "inf", "-inf", "nan", "-0.0", "0", "-1", "1e308", "-1e308", "5e-324", "1e-300", "1e15",
    "9223372036854775807", "9223372036854775808", "-9223372036854775809", "99999999999999999999",
    '"x"', '""', "true", "[]", "{}", "[1e308]", "[inf, nan]", '["a", "b"]',
    '{ model = "jitter", mean = 1e308, std = 1e308 }',
    '{ model = "jitter", mean = 0.1, std = 1e300, max = 1e308 }',
    '{ model = "table", t = [0, 1e308], delay = [1e308, 0] }',
    '{ model = "function", expr = "1e308 * 10 ** t" }',
    '{ model = "function", expr = "np.exp(1e3 * (t + 1))" }',
    '{ model = "constant", delay = 5e-324 }',
    '{ model = "can", bus = "can0", id = 99999999999999999999 }',
    '{ model = "bernoulli", p = nan }',
    '{ model = "gilbert_elliott", p_gb = 1e308, p_bg = -0.0 }',
    '{ bitrate = 1e308 }', '{ bitrate = 9223372036854775807, data_bitrate = 0 }',
]
EDGE_VALUES = [
    "[[1, 2, 1e308]]", "[[1, 2, inf]]", "[[1, 2, -1]]", "[[1, 2, 5e-324]]",
    "[[1, 2, { delay = 1e308 }]]", "[[1, 2, { weight = inf }]]", "[[1, 9223372036854775807]]",
    "[[1, 2, 1e308, 1e308]]", "[[1, 2, nan, 0.1]]",
]
# keys a scenario may not have but a user may add
EXTRA_KEYS = [
    "simulation.tick", "simulation.flush_rows", "simulation.record_every", "simulation.seed",
    "network.delay", "network.loss", "network.timeout", "network.buses.can0",
    "network.buses.can0.bitrate", "network.zenoh.heartbeat", "network.can.bits",
    "network.can.base_id",
]
AGENT_KEYS = ["agents.n", "agents.graph.delay", "agents.graph.weight", "agents.graph.p",
              "agents.graph.edges", "agents.graph.schedule", "agents.plant.period",
              "agents.controller.period"]

_NUMPY_REPR = re.compile(r"np\.(float|int|uint|bool|complex|str)\w*\(")   # numpy scalar reprs


def scenario_keys(raw: dict) -> list[str]:
    """Every key of a scenario as `--set` addresses it (array entries by name or index)."""
    out: list[str] = []

    def walk(node, prefix):
        for k, v in node.items():
            path = f"{prefix}{k}"
            out.append(path)
            if isinstance(v, dict):
                walk(v, path + ".")
            elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
                for i, e in enumerate(v):
                    name = e.get("name")
                    walk(e, f"{path}.{name if isinstance(name, str) else i}.")
    walk(raw, "")
    return out


def cases(seed: int, count: int) -> list[tuple[Path, list[str]]]:
    rng = random.Random(seed)
    table = []
    for path in SCENARIOS:
        raw = tomllib.loads(path.read_text())
        keys = scenario_keys(raw) + EXTRA_KEYS + (AGENT_KEYS if "agents" in raw else [])
        table.append((path, keys))
    out = []
    for _ in range(count):
        path, keys = rng.choice(table)
        sets = []
        for _ in range(rng.choice((1, 1, 2))):
            key = rng.choice(keys)
            pool = EDGE_VALUES + VALUES[:4] if key.endswith("edges") else VALUES
            sets.append(f"{key}={rng.choice(pool)}")
        out.append((path, sets))
    return out


def check_one(path: Path, sets: list[str], capsys) -> None:
    argv = ["check", str(path)]
    for s in sets:
        argv += ["--set", s]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            code = main(argv)
        except BaseException as exc:  # noqa: BLE001 - the point: nothing escapes
            pytest.fail(f"cosim {' '.join(argv)} raised {type(exc).__name__}: {exc}")
    out, err = capsys.readouterr()
    what = f"cosim {' '.join(argv)}\n{err}"
    assert code in (0, 2), what
    assert "Traceback" not in out + err, what
    assert not _NUMPY_REPR.search(out + err), what
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], \
        what + "\n" + "\n".join(str(w.message) for w in caught)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"cosim: {path}"), what


def test_fuzz_shipped_scenarios(capsys):
    for path, sets in cases(seed=20261215, count=600):
        check_one(path, sets, capsys)


@pytest.mark.slow
def test_fuzz_shipped_scenarios_long(capsys):
    for seed in range(5):
        for path, sets in cases(seed=seed, count=2000):
            check_one(path, sets, capsys)


def test_every_value_on_every_simulation_key(capsys):
    """Not random: each value once on each [simulation] number of one scenario."""
    path = ROOT / "scenarios" / "pendulum.toml"
    for key in ("stop_time", "step", "tick", "seed", "record_every", "flush_rows"):
        for value in VALUES:
            check_one(path, [f"simulation.{key}={value}"], capsys)
