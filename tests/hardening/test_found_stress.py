"""Found by the 200-case stress run of this round: a layout position too large for a float
(a traceback in ``check`` and ``run``), and a refused command-line argument counted as an
exit 2 that names nothing (argparse names the argument, which is where the bad input is)."""

from __future__ import annotations

from pathlib import Path

from blocksim.cli import main


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_huge_integer_layout_position_is_refused_at_its_line(tmp_path, capsys):
    text = ('[blocks.g]\ntype = "Gain"\nk = 2.0\n\n[layout]\ng = [0, ' + "1" + "0" * 400
            + "]\n")
    f = write(tmp_path, "big.toml", text)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "big.toml: [layout] (line 6): layout position of 'g' must be [column, row]" in err


def test_a_refused_argument_counts_as_named():
    from tests.hardening.driver import names_an_argument

    assert names_an_argument("blocksim run: error: argument --t-end: 'nan' is not a finite "
                              "number\n")
    assert not names_an_argument("blocksim: error: something went wrong\n")
