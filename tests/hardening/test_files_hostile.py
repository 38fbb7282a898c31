"""Hostile diagram files against the loader: structure, references, subsystems and paths.

Tried as a hostile user would: files nested hundreds deep, long and exploding ``${}`` chains,
hundreds of chained subsystem files or definitions, NUL bytes, symbolic-link loops, FIFOs,
files outside the diagram's folder and foreign files inside it. Each case must end in exit 2
from ``blocksim check`` and ``blocksim run`` (never a traceback), quickly, with a message
that names the file (and the line where one is known) and that quotes nothing of a refused
or foreign file. The commands run in this process (``blocksim.cli.main.main``) to save
interpreter start-ups.

The generator at the end draws random cases of these kinds (bounded sizes); set
``BLOCKSIM_HOSTILE_CASES=N`` for more of them.
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from blocksim.cli.main import main
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile, DiagramFileError, limits, load_diagram
from blocksim.files.document import FileContext, SourceLines
from blocksim.files.references import resolve_parameters

#: A block that makes a file a valid diagram (nothing to wire).
ONE_BLOCK = '[blocks.c]\ntype = "Constant"\nvalue = 1.0\n'
SOLVER = "[solver]\nt_end = 0.01\ndt = 0.001\n"
#: Written into files outside the tree or foreign to it; no message may show it.
SECRET = "hostile_secret_9c1e"
#: Seconds any one hostile case may take (the machine is shared; real cases take ms).
BOUND = 10.0


def cli(*argv: str) -> tuple[int, str]:
    """``blocksim *argv`` in this process: ``(exit code, stdout + stderr)``; any exception
    leaving ``main`` fails the test (that would be a traceback)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    text = out.getvalue() + err.getvalue()
    assert "Traceback" not in text, text
    return code, text


def both(path: Path, tmp_path: Path, *extra: str) -> list[tuple[int, str]]:
    """``check`` and ``run`` (plain path, short) on ``path``."""
    return [cli("check", str(path), *extra),
            cli("run", str(path), "--no-fast", "--t-end", "0.01", "--progress", "never",
                "--out", str(tmp_path / "out"), *extra)]


def refused(path: Path, tmp_path: Path, *words: str, line: int | None = None,
            extra: tuple[str, ...] = ()) -> str:
    """Both commands exit 2 quickly, naming ``path`` (and ``line``) and saying ``words``."""
    t0 = time.perf_counter()
    results = both(path, tmp_path, *extra)
    assert time.perf_counter() - t0 < 2 * BOUND
    for code, text in results:
        assert code == 2, text
        assert path.name in text, text
        if line is not None:
            assert f"line {line}" in text, text
        for w in words:
            assert w in text, text
        assert SECRET not in text, text
    assert not (tmp_path / "out").exists()
    return results[0][1]


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# -- defect 6: the structure of a file -----------------------------------------------------------

def nested_arrays(n: int) -> str:
    return f"[parameters]\nx = {'[' * n}{']' * n}\n" + ONE_BLOCK


def nested_tables(n: int) -> str:
    return "[parameters]\nx = " + "{a = " * n + "1" + " }" * n + "\n" + ONE_BLOCK


@pytest.mark.parametrize("n", [350, 500])
@pytest.mark.parametrize("make", [nested_arrays, nested_tables], ids=["arrays", "tables"])
def test_deep_nesting_is_refused_with_the_line(tmp_path, make, n):
    p = write(tmp_path / "deep.toml", make(n))
    refused(p, tmp_path, f"nested deeper than the limit of {limits.MAX_NESTING}", line=2)


def test_deep_nesting_in_strings_and_comments_is_not_counted(tmp_path):
    text = ('# [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[\n[parameters]\ns = "' + "[" * 100
            + "\"\nt = '" + "{" * 100 + "'\n" + ONE_BLOCK + SOLVER)
    code, out = cli("check", str(write(tmp_path / "ok.toml", text)))
    assert code == 0, out


def test_deep_table_headers_are_refused(tmp_path):
    # Dotted headers nest without a bracket: caught after parsing, without recursion.
    p = write(tmp_path / "dotted.toml", ONE_BLOCK + "[parameters." + ".".join(["a"] * 600)
              + "]\nx = 1\n")
    refused(p, tmp_path, "nested deeper than the limit")


def test_deep_set_value_is_refused(tmp_path):
    p = write(tmp_path / "ok.toml", "[parameters]\nK = 1.0\n" + ONE_BLOCK + SOLVER)
    for code, text in both(p, tmp_path, "--set", "K=" + "[" * 600 + "]" * 600):
        assert code == 2 and "nested deeper" in text and len(text) < 400, text


def test_chained_references_past_the_limit_are_refused(tmp_path):
    lines = ["[parameters]", "p0 = 1.0"] + [f'p{i} = "${{p{i - 1}}}"' for i in range(1, 251)]
    p = write(tmp_path / "chain.toml", "\n".join(lines) + "\n" + ONE_BLOCK)
    refused(p, tmp_path, "chained deeper than the limit of 64", "p0")
    # In the other order, and inside strings: the same limit (no recursion either way).
    lines = ["[parameters]"] + [f'p{i} = "x${{p{i + 1}}}"' for i in range(250)] + ['p250 = "a"']
    p = write(tmp_path / "chain2.toml", "\n".join(lines) + "\n" + ONE_BLOCK)
    refused(p, tmp_path, "chained deeper than the limit of 64")


def test_a_chain_at_the_limit_resolves(tmp_path):
    n = limits.MAX_REFERENCE_DEPTH
    lines = ["[parameters]"] + [f'p{i} = "${{p{i + 1}}}"' for i in range(n)] + [f"p{n} = 2.5"]
    text = "\n".join(lines) + "\n" + '[blocks.c]\ntype = "Constant"\nvalue = "${p0}"\n' + SOLVER
    f = DiagramFile.parse(text)
    assert f.parameter_values()["p0"] == 2.5


def test_nul_byte_in_a_subsystem_path(tmp_path):
    p = write(tmp_path / "nul.toml", '[blocks.s]\ntype = "subsystem"\nfile = "a\\u0000b.toml"\n')
    refused(p, tmp_path, "NUL byte", line=3)


def test_symlink_loop_as_subsystem_file(tmp_path):
    os.symlink("loop_b.toml", tmp_path / "loop_a.toml")
    os.symlink("loop_a.toml", tmp_path / "loop_b.toml")
    p = write(tmp_path / "top.toml", '[blocks.s]\ntype = "subsystem"\nfile = "loop_a.toml"\n')
    refused(p, tmp_path, "loop of symbolic links", line=3)
    refused(tmp_path / "loop_a.toml", tmp_path, "symbolic links")


def test_fifo_and_devices_are_not_read(tmp_path):
    os.mkfifo(tmp_path / "pipe.toml")
    p = write(tmp_path / "top.toml", '[blocks.s]\ntype = "subsystem"\nfile = "pipe.toml"\n')
    refused(p, tmp_path, "not a regular file", line=3)
    refused(tmp_path / "pipe.toml", tmp_path, "not a regular file")


def chained_files(root: Path, n: int) -> Path:
    for i in range(n):
        body = (f'[blocks.s]\ntype = "subsystem"\nfile = "c{i + 1}.toml"\n'
                if i + 1 < n else ONE_BLOCK)
        write(root / "chain" / f"c{i}.toml", body)
    return write(root / "top.toml", '[blocks.h]\ntype = "subsystem"\nfile = "chain/c0.toml"\n'
                 + SOLVER)


def test_400_chained_subsystem_files(tmp_path):
    top = chained_files(tmp_path, 400)
    text = refused(top, tmp_path, f"nested deeper than the limit of {limits.MAX_SUBSYSTEM_DEPTH}")
    assert text.count("(subsystem ") <= 4  # a few levels up, and the top file


def test_chained_subsystem_files_within_the_limit_build(tmp_path):
    top = chained_files(tmp_path, 20)
    code, text = cli("check", str(top))
    assert code == 0, text


def chained_definitions(n: int, fan: int = 1) -> str:
    lines = ['[blocks.s]', 'type = "subsystem"', 'use = "d0"']
    for i in range(n):
        if i + 1 < n:
            for j in range(fan):
                lines += [f"[subsystems.d{i}.blocks.s{j}]", 'type = "subsystem"',
                          f'use = "d{i + 1}"']
        else:
            lines += [f"[subsystems.d{i}.blocks.c]", 'type = "Constant"', "value = 1.0"]
    return "\n".join(lines) + "\n" + SOLVER


def test_1500_chained_inline_definitions(tmp_path):
    p = write(tmp_path / "inline.toml", chained_definitions(1500))
    refused(p, tmp_path, "nested deeper than the limit")


def test_exploding_definitions_hit_the_block_limit(tmp_path, monkeypatch):
    # 2**20 blocks from 40 lines: refused once the build passes the limit (patched small so
    # that the test is fast; the real one is 50,000).
    monkeypatch.setattr("blocksim.files.builder.MAX_BLOCKS", 300)
    p = write(tmp_path / "fan.toml", chained_definitions(20, fan=2))
    refused(p, tmp_path, "more than the limit of 300 blocks")


@pytest.mark.parametrize("text", ["", "\n", "   \n\t\n", "# only a comment\n# another\n",
                                  "\ufeff", "[diagram]\nname = \"x\"\n", "wires = []\n",
                                  "[blocks]\n", SOLVER])
def test_empty_or_comments_only_file_has_no_blocks(tmp_path, text):
    p = write(tmp_path / "empty.toml", text)
    refused(p, tmp_path, "no blocks")


def test_file_size_limit(tmp_path, monkeypatch):
    monkeypatch.setattr("blocksim.files.document.MAX_FILE_BYTES", 1000)
    p = write(tmp_path / "big.toml", ONE_BLOCK + "# " + "x" * 2000 + "\n")
    refused(p, tmp_path, "larger than the limit of 1000 bytes")


# -- defect 7: bounded parameter expansion ------------------------------------------------------

def doubling(n: int, start: str = '"ab"', step: str = '"${{p{j}}}${{p{j}}}"') -> str:
    lines = ["[parameters]", f"p0 = {start}"]
    lines += [f"p{i} = " + step.format(j=i - 1) for i in range(1, n)]
    return "\n".join(lines) + "\n" + ONE_BLOCK + SOLVER


def test_doubling_string_fails_fast_with_the_limit(tmp_path):
    # 2.9 KB that doubled a string through 29 references took 6.8 s and 2.2 GB.
    p = write(tmp_path / "double.toml", doubling(30))
    assert p.stat().st_size < 3000
    t0 = time.perf_counter()
    refused(p, tmp_path, f"grows past the limit of {limits.MAX_EXPANDED_SIZE}")
    assert time.perf_counter() - t0 < BOUND


def test_doubling_list_fails_with_the_limit(tmp_path, monkeypatch):
    monkeypatch.setattr("blocksim.files.references.MAX_EXPANDED_SIZE", 5000)
    p = write(tmp_path / "double.toml", doubling(30, "[1.0]", '["${{p{j}}}", "${{p{j}}}"]'))
    refused(p, tmp_path, "grows past the limit of 5000")


def test_substitution_budget_of_a_build(tmp_path, monkeypatch):
    # Each value is small; a thousand blocks using it are not.
    monkeypatch.setattr("blocksim.files.limits.MAX_TOTAL_EXPANSION", 20_000)
    blocks = "".join(f'[blocks.c{i}]\ntype = "Constant"\nvalue = "${{v}}"\n' for i in range(1000))
    p = write(tmp_path / "fan.toml", "[parameters]\nv = [" + "1.0, " * 99 + "1.0]\n" + blocks)
    refused(p, tmp_path, "substitute more than the limit of 20000")


def test_a_value_without_references_is_not_limited(tmp_path, monkeypatch):
    monkeypatch.setattr("blocksim.files.references.MAX_EXPANDED_SIZE", 10)
    text = "[parameters]\nv = [" + "1.0, " * 50 + "1.0]\n" + ONE_BLOCK + SOLVER
    assert len(DiagramFile.parse(text).parameter_values()["v"]) == 51


def _resolve_time(n: int) -> float:
    raw = {"q0": 1.0}
    for i in range(1, n):
        # Chains of 40, then a fresh start: every parameter refers to the one before.
        raw[f"q{i}"] = f"${{q{i - 1}}}" if i % 40 else float(i)
    ctx = FileContext("<many>", SourceLines(""), Path("."))
    best = float("inf")
    # This process's CPU time, best of three: other processes (the suite's other worker, a
    # compile) do not enter it, so the ratio below measures the algorithm, not the machine.
    for _ in range(3):
        t0 = time.process_time()
        out = resolve_parameters(raw, ctx, ("parameters",))
        best = min(best, time.process_time() - t0)
    assert out[f"q{n - 1}"] == float((n - 1) // 40 * 40)
    return best


def test_resolution_is_linear():
    # The old resolver copied every parameter table once per parameter: 40,000 parameters
    # took 11.8 s. Four times the parameters must take about four times as long, not sixteen.
    small, large = _resolve_time(4000), _resolve_time(16000)
    assert large < 2.0
    assert large / small < 10, (small, large)


def test_cycle_and_undefined_messages_stay_short():
    ctx = FileContext("f.toml", SourceLines(""), Path("."))
    raw = {f"u{i}": 1.0 for i in range(5000)} | {"a": "${b}", "b": "${c}", "c": "${a}"}
    with pytest.raises(DiagramFileError, match="cycle: a -> b -> c -> a"):
        resolve_parameters(raw, ctx, ("parameters",))
    raw = {f"u{i}": 1.0 for i in range(5000)} | {"a": "${nope}"}
    with pytest.raises(DiagramFileError, match=r"5001 in all") as e:
        resolve_parameters(raw, ctx, ("parameters",))
    assert len(str(e.value)) < 500


# -- defect 8: paths stay inside the diagram's tree --------------------------------------------

PI = ('wires = ["kp.y -> s.u1", "ki.y -> s.u2"]\n[parameters]\nKp = 1.0\n'
      '[inputs]\ne = ["kp.u", "ki.u"]\n[outputs]\nu = "s.y"\n'
      '[blocks.kp]\ntype = "Gain"\nk = "${Kp}"\n[blocks.ki]\ntype = "Gain"\nk = 0.5\n'
      '[blocks.s]\ntype = "Sum"\nsigns = "++"\n')


def top_using(ref: str) -> str:
    return ('wires = ["c.y -> ctrl.e"]\n' + ONE_BLOCK
            + f'[blocks.ctrl]\ntype = "subsystem"\nfile = "{ref}"\n' + SOLVER)


@pytest.fixture
def tree(tmp_path: Path) -> dict[str, Path]:
    """``tmp_path/tree`` (the diagram's folder, with lib/pi.toml) and ``tmp_path/outside``
    (a valid subsystem file holding the secret in a key and a value)."""
    root = tmp_path / "tree"
    write(root / "lib" / "pi.toml", PI)
    write(tmp_path / "outside" / "pi.toml", PI.replace("[parameters]\n", f"[parameters]\n"
                                                    f'{SECRET} = "{SECRET}"\n'))
    return {"root": root, "outside": tmp_path / "outside"}


def test_a_subsystem_file_inside_the_tree_is_read(tree, tmp_path):
    p = write(tree["root"] / "top.toml", top_using("lib/pi.toml"))
    code, text = cli("check", str(p))
    assert code == 0, text
    # ``..`` that stays inside the top diagram's folder is fine...
    write(tree["root"] / "sub" / "uses_lib.toml", top_using("../lib/pi.toml").replace(
        SOLVER, "") + '[outputs]\ny = "ctrl.u"\n')
    p = write(tree["root"] / "top2.toml", ONE_BLOCK.replace("c]", "d]")
              + '[blocks.m]\ntype = "subsystem"\nfile = "sub/uses_lib.toml"\n' + SOLVER)
    code, text = cli("check", str(p))
    assert code == 0, text
    # ... but the same file as the top diagram has sub/ as its tree, and lib/ is outside.
    code, text = cli("check", str(tree["root"] / "sub" / "uses_lib.toml"))
    assert code == 2 and "outside the diagram's folder" in text, text


@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink", "symlinked_folder"])
def test_a_file_outside_the_tree_is_refused(tree, tmp_path, how):
    root, outside = tree["root"], tree["outside"]
    if how == "dotdot":
        ref = "../outside/pi.toml"
    elif how == "absolute":
        ref = str(outside / "pi.toml")
    elif how == "symlink":
        os.symlink(outside / "pi.toml", root / "lib" / "evil.toml")
        ref = "lib/evil.toml"
    else:
        os.symlink(outside, root / "ext")
        ref = "ext/pi.toml"
    p = write(root / "top.toml", top_using(ref))
    text = refused(p, tmp_path, "outside the diagram's folder", "--allow-path", line=7)
    # Allowed explicitly, the same file is read (and its secret is an ordinary parameter).
    code, text = cli("check", str(p), "--allow-path", str(outside))
    assert code == 0, text
    assert load_diagram(p, allow_paths=[outside]).blocks["ctrl"] is not None
    with pytest.raises(DiagramFileError, match="outside the diagram's folder"):
        load_diagram(p)


def test_refused_files_are_not_even_looked_at(tree, tmp_path):
    # Whether /etc/shadow or a missing file: the same refusal, before any stat or read.
    for ref in ("/etc/shadow", "/nonexistent/x.toml", "../../../../../../etc/passwd"):
        p = write(tree["root"] / "top.toml", top_using(ref))
        code, text = cli("check", str(p))
        assert code == 2 and "outside the diagram's folder" in text, text


@pytest.mark.parametrize("content", [
    f"[{SECRET}]\nkey = \"{SECRET}\"\n",                         # foreign tables
    f"{SECRET} = 1\n{SECRET} = 2\n",                             # a syntax error naming keys
    f"[{SECRET}]\nx = 1\n[{SECRET}]\ny = 1\n",                    # "Cannot declare (...) twice"
    f"[parameters]\n{SECRET} = \"{SECRET}\"\n",                   # no [blocks]
    None,                                                        # binary
])
def test_foreign_files_are_not_quoted(tree, tmp_path, content):
    target = tree["root"] / "lib" / "secret.toml"
    if content is None:
        target.write_bytes(b"\x89PNG\r\n\x1a\n" + SECRET.encode() + b"\xff\xfe")
    else:
        write(target, content)
    p = write(tree["root"] / "top.toml", top_using("lib/secret.toml"))
    refused(p, tmp_path, "secret.toml")


def test_allow_path_must_exist(tree, tmp_path):
    p = write(tree["root"] / "top.toml", top_using("lib/pi.toml"))
    code, text = cli("check", str(p), "--allow-path", str(tmp_path / "nope"))
    assert code == 2 and "--allow-path" in text
    with pytest.raises(DiagramError, match="no such file or folder"):
        load_diagram(p, allow_paths=[tmp_path / "nope"])


CAMPAIGN = """[campaign]
diagram = "{ref}"
t_end = 0.01
[sets.gains]
vary = {{ "c.value" = {{ linspace = [1.0, 2.0, 2] }} }}
[metrics.m]
fn = "final"
signal = "c.y"
"""


def test_a_campaign_diagram_outside_the_tree_is_refused(tree, tmp_path):
    write(tree["outside"] / "d.toml", ONE_BLOCK + SOLVER)
    camp = write(tree["root"] / "camp.toml", CAMPAIGN.format(ref="../outside/d.toml"))
    code, text = cli("sweep", str(camp), "--workers", "0", "--progress", "never",
                     "--out", str(tmp_path / "sw"), "--no-plots")
    assert code == 2, text
    assert "camp.toml" in text and "line 2" in text and "outside" in text, text
    assert not (tmp_path / "sw").exists()
    # The linspace of a "final" metric: allowed explicitly, the plan is made.
    from blocksim.campaign.spec import Campaign

    plan = Campaign.read(camp, allow_paths=[tree["outside"]]).plan()
    assert len(plan.cases) >= 2


# -- the generator: random hostile files of the kinds above --------------------------------------

def _gen_nesting(rng: random.Random, root: Path) -> tuple[Path, str]:
    n = rng.randint(limits.MAX_NESTING + 1, 700)
    opener, inner, closer = rng.choice([("[", "", "]"), ("{a = ", "1", "}"),
                                        ("[{a = ", "1", "}]")])
    text = ONE_BLOCK + "[parameters]\nx = " + opener * n + inner + closer * n + "\n"
    return write(root / "nest.toml", text), "nested deeper"


def _gen_chain(rng: random.Random, root: Path) -> tuple[Path, str]:
    n = rng.randint(limits.MAX_REFERENCE_DEPTH + 1, 400)
    order = list(range(n))
    rng.shuffle(order)
    wrap = rng.choice(["${{p{}}}", "x${{p{}}}", "${{p{}}}-${{p{}}}"])
    lines = [f'p{i} = "{wrap.format(i + 1, i + 1)}"' for i in order] + [f'p{n} = "e"']
    # Two references a level double the value too: either limit may come first.
    words = "chained deeper" if wrap.count("$") == 1 else "the limit of"
    return write(root / "chain.toml", "[parameters]\n" + "\n".join(lines) + "\n" + ONE_BLOCK), \
        words


def _gen_expansion(rng: random.Random, root: Path) -> tuple[Path, str]:
    n = rng.randint(18, 40)
    k = rng.randint(2, 4)
    step = '"' + "${{p{j}}}" * k + '"'
    return write(root / "boom.toml", doubling(n, '"abc"', step)), "grows past the limit"


def _gen_subsystems(rng: random.Random, root: Path) -> tuple[Path, str]:
    if rng.random() < 0.5:
        return chained_files(root, rng.randint(limits.MAX_SUBSYSTEM_DEPTH + 2, 120)), \
            "nested deeper"
    n = rng.randint(limits.MAX_SUBSYSTEM_DEPTH + 2, 600)
    return write(root / "defs.toml", chained_definitions(n)), "nested deeper"


def _gen_path(rng: random.Random, root: Path) -> tuple[Path, str]:
    ref = rng.choice(["../" * rng.randint(1, 12) + "etc/passwd", "/etc/passwd", "/dev/zero",
                      "/proc/self/environ", "lib/../../x.toml", "~/x.toml", "\\u0000",
                      "lib/\\u0000.toml", "//etc//passwd", "./../" + "a/" * 5])
    p = write(root / "path.toml", top_using(ref))
    return p, ""


GENERATORS: dict[str, Callable[[random.Random, Path], tuple[Path, str]]] = {
    "nesting": _gen_nesting, "chain": _gen_chain, "expansion": _gen_expansion,
    "subsystems": _gen_subsystems, "path": _gen_path,
}


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generated_hostile_files(tmp_path, kind):
    count = int(os.environ.get("BLOCKSIM_HOSTILE_CASES", "3"))
    rng = random.Random(f"hostile-{kind}")
    for i in range(count):
        root = tmp_path / f"case{i}"
        path, words = GENERATORS[kind](rng, root)
        t0 = time.perf_counter()
        code, text = cli("check", str(path))
        assert time.perf_counter() - t0 < BOUND, (kind, i)
        assert code == 2, (kind, i, text)
        assert text.startswith("blocksim: error: ") and path.name in text, (kind, i, text)
        assert words in text, (kind, i, text)
        assert "root:" not in text and len(text) < 2000, (kind, i, text)
