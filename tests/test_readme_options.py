"""The README's option tables agree with the schema, which states each option once.

The gradient-flow table has one row per option (or per few options, values separated by
commas), a column per preset; a cell is the value the preset resolves to (its first word:
units follow), or ``-`` where the option does not act with that preset (its ``when``
condition does not hold). The scenario-file example lists every option, with the choices
of each string option and which ones take one value per joint or per link frame.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from wholearm.avoidance.gradient_flow import GradientFlowOptions
from wholearm.avoidance.potential_field import PotentialFieldOptions
from wholearm.schema import Spec

README = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
PRESETS = ("recommended", "spatial", "gradient", "paper")  # the table's columns


def options_table() -> dict[str, dict[str, str]]:
    """``{option: {preset: cell}}`` of the table under the gradient-flow parameters."""
    head = "| key | recommended | spatial | gradient | paper | meaning and reason |"
    assert head in README
    lines = README[README.index(head):].splitlines()[2:]
    rows: dict[str, dict[str, str]] = {}
    for line in lines:
        if not line.startswith("|"):
            break
        keys_cell, *cells, _meaning = [c.strip() for c in line.strip("|").split(" | ")]
        keys = re.findall(r"`([a-z_]+)`", keys_cell)
        assert len(cells) == len(PRESETS), line
        split = [[v.strip() for v in c.split(",")] if c != "-" else ["-"] * len(keys)
                 for c in cells]
        for i, k in enumerate(keys):
            assert k not in rows, f"{k} has two rows"
            rows[k] = {p: split[j][i] for j, p in enumerate(PRESETS)}
    return rows


def acts(spec: Spec, resolved: dict) -> bool:
    if spec.when is None:
        return True
    other, value = spec.when
    return resolved[other] > 0 if value == ">0" else resolved[other] == value


def test_the_table_has_one_row_per_option():
    options = set(GradientFlowOptions.specs()) - {"preset"}
    assert set(options_table()) == options


@pytest.mark.parametrize("preset", PRESETS)
def test_the_table_shows_what_each_preset_resolves_to(preset):
    resolved = GradientFlowOptions.from_table({"preset": preset}, "").to_dict()
    specs = GradientFlowOptions.specs()
    for k, cells in options_table().items():
        cell = cells[preset]
        if cell == "-":
            assert not acts(specs[k], resolved), f"{k} acts with preset {preset}: show it"
            continue
        word = cell.split()[0]
        want = resolved[k]
        if isinstance(want, list | tuple):  # a list: its numbers, space-separated
            assert [float(w) for w in cell.split()[: len(want)]] == list(want), (k, preset)
        elif isinstance(want, bool):
            assert word == str(want).lower(), (k, preset, cell)
        elif isinstance(want, str):
            assert word == want, (k, preset, cell)
        else:
            assert float(word) == want, (k, preset, cell)


def comment_block() -> str:
    start = README.index("# any key below overrides the preset:")
    end = README.index("\n\n", start)
    return README[start:end]


def test_the_example_lists_every_option_with_its_choices():
    block = comment_block()
    listing, sizes = block.split("\n# gamma, mu, q_star, tau_o_max, tau_o_leak:")
    listing = listing.split(":", 1)[1]
    named = re.findall(r"(?:^|[,\n#]\s*)([a-z][a-z_]*)(?=\s*(?:,|\(|$|\n))", listing, re.M)
    specs = GradientFlowOptions.specs()
    assert sorted(named) == sorted(set(specs) - {"preset"})
    for k, choices in re.findall(r"([a-z_]+) \(([^)]*)\)", listing):
        given = re.findall(r'"([^"]+)"', choices)
        assert tuple(given) == tuple(specs[k].valid_choices() or ()), k


def test_the_example_says_which_options_are_per_joint_and_per_link():
    block = comment_block()
    m = re.search(r"# ([a-z_, ]+): a number or one per joint; ([a-z_, ]+): a number\n"
                  r"# or one per link frame; the others: a number", block)
    assert m, block
    assert tuple(m.group(1).split(", ")) == GradientFlowOptions.per("joint")
    assert tuple(m.group(2).split(", ")) == GradientFlowOptions.per("link")


def test_the_example_states_the_default_preset():
    m = re.search(r'\[controller.gradient_flow\].*\npreset = "([a-z]+)"', README)
    assert m and m.group(1) == GradientFlowOptions.defaults()["preset"]


def test_the_potential_fields_stated_defaults():
    d = PotentialFieldOptions.defaults()
    m = re.search(r"Its parameters are `eta` \(([0-9.e-]+) N m\^3\) and `influence` c0 "
                  r"\(([0-9.]+) m\)", README)
    assert m and (float(m.group(1)), float(m.group(2))) == (d["eta"], d["influence"])


@pytest.mark.parametrize("table, cls", [("null_space", "NullSpaceOptions"),
                                        ("cbf_qp", "CbfQpOptions")])
def test_the_baselines_tables_state_every_option_and_its_default(table, cls):
    from wholearm.avoidance import cbf_qp, null_space

    options = {"NullSpaceOptions": null_space.NullSpaceOptions,
               "CbfQpOptions": cbf_qp.CbfQpOptions}[cls]
    head = f"| `[controller.{table}]` key | default | meaning |"
    assert head in README
    rows = {}
    for line in README[README.index(head):].splitlines()[2:]:
        if not line.startswith("|"):
            break
        k, default, _ = [c.strip() for c in line.strip("|").split(" | ")]
        rows[k.strip("`")] = default
    defaults = options.defaults()
    assert set(rows) == set(defaults)
    for k, cell in rows.items():
        want = defaults[k]
        assert (cell == want) if isinstance(want, str) else (float(cell) == want), (k, cell)
