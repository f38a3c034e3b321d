"""Valid scenarios mutated at random (hypothesis): never a traceback.

Each example takes a valid scenario (the packaged one, every file in tests/scenarios/, each
also with the two avoidance methods), changes one thing in it (a value of another type or
size, a key removed, an unknown key, an option that was not there) and runs
``wholearm simulate`` on it in process. Every file must end in one of three ways:

* exit 0, and a run folder with ``completed: true``;
* exit 2, one line ``wholearm: error: KEY: ...`` naming a scenario key, and no run folder;
* exit 1, one line saying where the run stopped, and a run folder with ``completed: false``
  and the reason.

The examples are derandomized (the same every run) and their number is fixed. On a failure
hypothesis prints the failing example; the mutated file is printed with it (``note``).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import re
import tempfile
import tomllib
from pathlib import Path

import tomli_w
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from wholearm.cli import main
from wholearm.paper import paper_scenario
from wholearm.scenario import TOP

HERE = Path(__file__).parent / "scenarios"
DURATION = 0.05  # [s] 26 control steps: every part of the loop runs, in milliseconds
EXAMPLES = 150

#: Keys a mutation may add where the base scenario does not have them, by table.
OPTIONAL = {
    (): ["name", "seed", "settle_s"],
    ("robot",): ["armature", "gravity", "tip_frame", "link_frames", "task_axes", "q0"],
    ("master",): ["dk", "l2", "l3", "waypoints", "font", "width", "hold_start", "hold_end",
                  "lift", "text"],
    ("mapping",): ["scale", "rotation_deg", "offset", "axes"],
    ("camera",): ["rate_hz", "latency_s", "noise_px", "dropout", "width_px", "height_px",
                  "center", "distance", "focal_px"],
    ("controller",): ["rate_hz", "kp", "kd", "ki", "anti_windup", "gravity_compensation",
                      "joint_damping", "avoidance"],
    ("controller", "gradient_flow"): [
        "preset", "gamma", "alpha", "rho", "mu", "q_star", "distance", "gradient",
        "tracking_weight", "forgetting", "tau_o_max", "tau_o_leak", "start_s", "sensitivity",
        "whole_arm_form", "joint_limits"],
    ("controller", "potential_field"): ["eta", "influence", "mu", "q_star", "null_space",
                                        "tau_max"],
    ("simulation",): ["plant_substeps"],
}

#: Strings the schema knows, so that mutations also reach the values behind a valid choice.
WORDS = ["planar3r", "erd:panda", "none", "gradient-flow", "potential-field", "paper",
         "recommended", "full", "link-ends", "whole-arm", "implicit-euler", "explicit-euler",
         "linear", "squared", "q_star", "model", "consistent", "printed", "parallel3",
         "scripts", "tip", "link1_end", "link2_end", "link3_end", "waypoints", "constant",
         "circle", "meca", "", " ", "x.urdf", "/nonexistent/r.urdf"]


def base_scenarios() -> list[dict]:
    """Return valid scenarios, made short.

    The packaged one and every test scenario, each as it is and with each avoidance method
    (the gradient flow with a few per-joint options set).
    """
    raws = [paper_scenario()] + [tomllib.loads(p.read_text())
                                 for p in sorted(HERE.glob("*.toml"))]
    out = []
    for raw in raws:
        raw = {**raw, "duration": DURATION, "settle_s": 0.01}
        out.append(raw)
        for avoid, table in (("gradient-flow", {"preset": "recommended", "gamma": [20.0] * 3,
                                                "tau_o_leak": [5.0, 4.0, 3.0],
                                                "start_s": 0.0}),
                             ("potential-field", {"eta": 2e-4})):
            v = copy.deepcopy(raw)
            sub = avoid.replace("-", "_")
            v["controller"] = {**v.get("controller", {}), "avoidance": avoid, sub: table}
            out.append(v)
    return out


BASES = base_scenarios()

numbers = st.one_of(
    st.integers(-3, 10),
    st.sampled_from([0.0, -0.0, -1.0, 1e-9, 0.02, 0.5, 1.0, 2.618, 1e3, 1e9, -1e9,
                     math.nan, math.inf, -math.inf, 2**63 - 1, -(2**63)]),
    st.floats(-10.0, 10.0),
)
scalars = st.one_of(numbers, st.booleans(), st.sampled_from(WORDS), st.text(max_size=6))
#: Values a user might plausibly write: small positive numbers, short lists of them, words.
plausible = st.one_of(
    st.floats(0.0, 3.0),
    st.sampled_from([0.0, 0.001, 0.01, 0.1, 1.0, 2.0, 5.0, 20.0]),
    st.lists(st.floats(0.0, 3.0), min_size=1, max_size=4),
    st.sampled_from(WORDS),
    st.booleans(),
)
values = st.one_of(
    plausible,
    plausible,
    scalars,
    st.lists(numbers, max_size=5),
    st.lists(st.lists(numbers, max_size=4), max_size=3),
    st.lists(scalars, max_size=3),
    st.dictionaries(st.sampled_from(["radius", "x", "gamma", "waypoints"]), scalars,
                    max_size=2),
)


def key_of(path) -> str:
    """Name a path as the scenario's error messages do: ``obstacle[0].radius``."""
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def paths(d, prefix=()):
    """Every (path, value) in a nested scenario: table keys and list indices."""
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        yield prefix + (k,), v
        if isinstance(v, dict | list):
            yield from paths(v, prefix + (k,))


def tables(d, prefix=()):
    """Every table (dict) in a nested scenario, with its path."""
    if isinstance(d, dict):
        yield prefix, d
        for k, v in d.items():
            yield from tables(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from tables(v, prefix + (i,))


@st.composite
def mutated(draw):
    """Draw a base scenario with one mutation; returns (scenario, (kind, key))."""
    sc = copy.deepcopy(draw(st.sampled_from(BASES)))
    kind = draw(st.sampled_from(["replace", "replace", "perturb", "perturb", "remove",
                                 "unknown", "add", "add", "resize"]))
    if kind in ("replace", "perturb", "remove", "resize"):
        choices = list(paths(sc))
        if kind == "perturb":  # a number of the file, scaled or shifted
            choices = [(p, v) for p, v in choices
                       if isinstance(v, int | float) and not isinstance(v, bool)]
        path, value = draw(st.sampled_from(choices))
        parent = sc
        for k in path[:-1]:
            parent = parent[k]
        if kind == "replace":
            parent[path[-1]] = draw(values)
        elif kind == "perturb":
            f = draw(st.sampled_from([0.0, -1.0, 0.5, 2.0, 10.0, 1e3, 1e-3]))
            parent[path[-1]] = type(value)(value * f) + draw(st.sampled_from([0, 0, 1, -1]))
        elif kind == "remove":
            del parent[path[-1]]
        elif isinstance(value, list):
            n = draw(st.integers(0, len(value) + 2))
            parent[path[-1]] = (value * 3)[:n] if value else draw(st.lists(numbers, max_size=3))
        else:
            parent[path[-1]] = [value] * draw(st.integers(0, 4))
        return sc, (kind, key_of(path))
    where, table = draw(st.sampled_from(list(tables(sc))))
    if kind == "unknown":
        key = draw(st.from_regex(r"[a-z][a-z_]{0,7}", fullmatch=True))
    else:
        section = tuple(k for k in where if isinstance(k, str))
        options = OPTIONAL.get(section, [])
        if not options:
            return sc, ("none", "")
        key = draw(st.sampled_from(options))
    table[key] = draw(values)
    return sc, (kind, key_of(where + (key,)))


def _cheap(sc: dict) -> None:
    """Keep a valid file cheap to run, without changing whether it is valid.

    A duration, rates, substeps and an image size that the schema accepts are brought down
    to small ones.
    """
    def lower(table, key, most):
        if isinstance(table, dict):
            v = table.get(key)
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) \
                    and v > most:
                table[key] = type(v)(most)

    lower(sc, "duration", DURATION)
    lower(sc.get("controller"), "rate_hz", 2000.0)
    lower(sc.get("camera"), "rate_hz", 100.0)
    lower(sc.get("camera"), "width_px", 160)
    lower(sc.get("camera"), "height_px", 120)
    lower(sc.get("simulation"), "plant_substeps", 8)


KEY = re.compile(r"^(?P<key>[a-z_]+(\[\d+\])*(\.[a-z_0-9]+(\[\d+\])*)*|--[a-z]+): ")


@settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
          print_blob=True, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_a_mutated_scenario_runs_or_is_refused_in_one_line(case):
    sc, what = case
    _cheap(sc)
    text = tomli_w.dumps(sc)
    note(f"mutation: {what[0]} {what[1]}\n--- scenario.toml ---\n{text}")
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "s.toml", Path(tmp) / "run"
        path.write_text(text)
        err, std = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
            code = main(["simulate", str(path), "--out", str(out), "--no-progress"])
        lines = err.getvalue().strip().splitlines()
        note(f"exit {code}; stderr: {err.getvalue()!r}")
        assert code in (0, 1, 2)
        if code == 0:
            assert not lines
            assert json.loads((out / "metrics.json").read_text())["completed"] is True
            return
        assert len(lines) == 1 and lines[0].startswith("wholearm: error: "), lines
        msg = lines[0][len("wholearm: error: "):]
        if code == 2:  # refused before the run: names the key, writes nothing
            m = KEY.match(msg)
            assert m, msg
            if what[0] == "unknown":  # an unknown key is named as it is
                assert m["key"] == what[1], (what, msg)
            else:
                assert m["key"].split(".")[0].split("[")[0] in TOP, msg
            assert not out.exists()
        else:  # failed half way: a partial run folder and the reason
            assert msg.startswith("the run stopped ") and str(out) in msg, msg
            metrics = json.loads((out / "metrics.json").read_text())
            assert metrics["completed"] is False and metrics["error"], metrics
            assert (out / "run.npz").is_file() and (out / "scenario.toml").is_file()


def test_the_mutations_start_from_valid_scenarios():
    """Unmutated, each base scenario runs to the end (exit 0)."""
    for sc in BASES:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "s.toml"
            path.write_text(tomli_w.dumps(sc))
            with contextlib.redirect_stdout(io.StringIO()):
                assert main(["simulate", str(path), "--out", str(Path(tmp) / "run"),
                             "--no-progress"]) == 0
