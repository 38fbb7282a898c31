"""The block catalogue: docs/blocks.md is generated from the registry and kept in sync;
``blocksim types`` lists the library and ``blocksim types --doc NAME`` prints one entry."""

from __future__ import annotations

from pathlib import Path

import pytest

from blocksim.cli.main import main
from blocksim.files import registry
from blocksim.files.catalogue import block_entry, render_catalogue

DOCS = Path(__file__).resolve().parents[2] / "docs" / "blocks.md"
#: The names of issue 15 this part of the library provides.
NAMES = ["LookupTable1D", "LookupTable2D", "LookupTableND", "RateLimiter", "DeadZone",
         "Quantizer", "MinMax", "Abs", "Sign", "Sine", "Pulse", "Square", "Ramp", "Chirp",
         "PiecewiseLinear", "FromFile", "PID", "Actuator"]


def test_docs_blocks_md_is_the_generated_catalogue():
    assert DOCS.read_text(encoding="utf-8") == render_catalogue(), (
        "docs/blocks.md is out of date: run python -m blocksim.files.catalogue docs/blocks.md")


def test_every_builtin_type_has_an_entry_with_its_parameters():
    text = render_catalogue()
    for name, bt in registry.block_types().items():
        if bt.origin != "blocksim":
            continue
        entry = block_entry(name)
        assert f"\n## {name}\n" in "\n" + text
        for p in bt.params:
            assert f"| `{p}` |" in entry, (name, p)


def test_entries_show_ports_units_and_states():
    clock = block_entry("Clock")
    assert "| `y` | out | scalar | `s` | none |" in clock
    pid = block_entry("PID")
    assert "| `u` | out | scalar | - | `r`, `y` |" in pid
    assert "States: `i`, `d`." in pid and "```text" in pid
    assert "| `u` | in | (3,) |" in block_entry("LookupTableND")


def test_types_lists_the_library(capsys):
    assert main(["types"]) == 0
    listed = {line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()}
    missing = [n for n in NAMES if n not in listed]
    assert not missing


def test_types_doc_prints_one_entry(capsys):
    assert main(["types", "--doc", "RateLimiter"]) == 0
    assert capsys.readouterr().out == block_entry("RateLimiter")


def test_types_doc_of_an_unknown_type_is_bad_input(capsys):
    assert main(["types", "--doc", "RateLimitr"]) == 2
    err = capsys.readouterr().err
    assert "unknown block type 'RateLimitr'" in err and "RateLimiter" in err


@pytest.mark.parametrize("name", NAMES)
def test_entry_first_line_is_the_maths_in_one_sentence(name):
    first = block_entry(name).splitlines()[2]
    assert first and len(first) <= 100 and not first.endswith(",")
