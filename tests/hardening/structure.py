"""Structure mutations: parse a shipped file, change the data, write it back as TOML.

Each takes ``(rng, source)`` and returns a :class:`~tests.hardening.cases.Mutated`; the
catalogue of tricky values they draw from is at the top.
"""

from __future__ import annotations

import random
from typing import Any

from tests.hardening.cases import (
    OUTSIDE_MARK,
    Mutated,
    Source,
    blocks_of,
    copy_doc,
    dotted,
    get,
    leaves,
    paths,
    set_value,
    structure,
    wire_ends,
)
from tests.hardening.tomlw import Raw, dumps

EXTREME_NUMBERS: tuple[Any, ...] = (
    0, -0.0, 1e308, -1e308, 5e-324, -5e-324, 1e-300, float("nan"), float("inf"),
    float("-inf"), 2**63 - 1, -(2**63), 2**64, 10**400, -1, -1.5, 1e300, 9223372036854775807)
UNICODE_TEXTS = (
    "ｅｘｐ", "e\u0301", "\u202eevil", "a\u200bb", "\U0001f600", "\u0000", "a\nb", "\t",
    "名前", "Ω", "\ufeffx", "..", "/", "a/b", "", " ", "${", "}", "\\", '"')
EXPRESSIONS = (
    "__import__('os').system('touch @ROOT@/PWNED')", "open('@ROOT@/PWNED', 'w')",
    "().__class__.__bases__[0].__subclasses__()", "(lambda: 1)()", "f'{t}'", "(x := 1)",
    "ｅｘｐ(t)", "min()", "clip(e)", "e[0]", "u[5]", "sin(exp(1000*t))", "1/0", "t**-1",
    "(" * 400 + "t" + ")" * 400, "t" + "+t" * 20000, "9**9**9", "exp(1e308)", "", "t t",
    "t +", "sqrt(-1)", "log(0)", "e.real", "[t, t]", "{t}", "t if t else 1", "import os",
    "\ufefft", "t\n+1", "nan", "inf",
    # indexing, tables and logic: refused at build, or clamped / NaN at run time
    "u[99999999999999999999]", "u[-4]", "not u", "u[u]", "u[0:2]", "u[1.5]", "u[(x := 0)]",
    "u[1e308*1e308*t]", "u[sqrt(-1 + 0*t)]", "interp(t, u, u)", "0 < t < 1 and not t or t",
    "not " * 1000 + "t")
WIRE_STRINGS = (
    "", "->", "a.y ->", "-> b.u", "nope.y -> nope.u", "{src} -> {dst}", "{src}.nope -> {dst}",
    "{srcb}.y[99] -> {dst}", "{srcb}.y[-1] -> {dst}", "{srcb}.y[1:0] -> {dst}",
    "{src} => {dst}", "{src} -> {dst} -> {dst}", "{src} \u2192 {dst}", "{dstb}.y -> {dst}",
    "{src} -> {src}", "..y -> {dst}", "{src}[0][0] -> {dst}", "{srcb}.y[99999999999999999999] "
    "-> {dst}")
PATHS = (
    "/etc/passwd", "/etc", "/dev/zero", "../" * 12 + "etc/passwd", "lib/../../../etc/hostname",
    "lib/pi.toml\u0000x", "lib", "", "~/.bashrc", "a/" * 2000 + "x.toml", OUTSIDE_MARK,
    "../outside/secret.toml", "lib/evil.toml", "lib/loop_a.toml", "lib/missing.toml",
    "\\\\server\\share\\x.toml", "file:///etc/passwd", "lib/./pi.toml", "lib//pi.toml")
NAMES = ("..", ".", "/", "../../x", "", "a/b", "\u0000", "x" * 5000, "con", "-rf", "~",
         "out/../..", "\\..\\..", " ")



# -- structure mutations ---------------------------------------------------------------------
@structure
def drop_key(rng, doc, src):
    """Delete a key or a whole table."""
    p = rng.choice(paths(doc))
    del get(doc, p[:-1])[p[-1]]
    return f"deleted {dotted(p)}"


@structure
def retype(rng, doc, src):
    """Replace a value with one of another type."""
    p = rng.choice(paths(doc))
    old = get(doc, p)
    choices = ["text", 7, 2.5, True, [], [1, "a"], {}, {"x": 1}, [[1.0, 2.0], [3.0]]]
    new = rng.choice([c for c in choices if type(c) is not type(old)])
    set_value(doc, p, new)
    return f"{dotted(p)} = {new!r} (was {type(old).__name__})"


@structure
def extreme_number(rng, doc, src):
    """Replace a leaf (a number when there is one) with an extreme number."""
    leafs = leaves(doc)
    numeric = [p for p in leafs if isinstance(get(doc, p), int | float)
               and not isinstance(get(doc, p), bool)]
    p = rng.choice(numeric if numeric and rng.random() < 0.8 else leafs)
    v = rng.choice(EXTREME_NUMBERS)
    set_value(doc, p, v)
    return f"{dotted(p)} = {v!r}"


@structure
def long_string(rng, doc, src):
    """Replace a string (or a name) with a very long one."""
    strings = [p for p in leaves(doc) if isinstance(get(doc, p), str)]
    n = rng.choice((5_000, 100_000, 1_000_000))
    if not strings:
        doc["diagram"] = {"name": ""}
        strings = [("diagram", "name")]
    p = rng.choice(strings)
    set_value(doc, p, rng.choice("x${ ") * n)
    return f"{dotted(p)} = <{n} characters>"


@structure
def unicode_text(rng, doc, src):
    """Replace a string value, or rename a key, with tricky unicode."""
    u = rng.choice(UNICODE_TEXTS)
    strings = [p for p in leaves(doc) if isinstance(get(doc, p), str)]
    if strings and rng.random() < 0.5:
        p = rng.choice(strings)
        set_value(doc, p, u if rng.random() < 0.5 else get(doc, p) + u)
        return f"{dotted(p)} = {get(doc, p)!r}"
    keyed = [p for p in paths(doc) if isinstance(p[-1], str)]
    p = rng.choice(keyed)
    parent = get(doc, p[:-1])
    parent[p[-1] + u if rng.random() < 0.5 else u] = parent.pop(p[-1])
    return f"renamed key {dotted(p)} with {u!r}"


@structure
def deep_nesting(rng, doc, src):
    """An array or inline table nested 350-500 deep as a value somewhere."""
    depth = rng.choice((350, 400, 500, 2000))
    if rng.random() < 0.5:
        text = "[" * depth + "1" + "]" * depth
    else:
        text = "{a = " * depth + "1" + "}" * depth
    tables = [p for p in paths(doc) if isinstance(get(doc, p), dict)]
    p = rng.choice(tables) if tables else ()
    get(doc, p)[rng.choice(("deep", "k", "value", "x0", "params"))] = Raw(text)
    return f"nested {depth} deep under {dotted(p) or 'top level'}"


@structure
def ref_chain(rng, doc, src):
    """Long, cyclic, doubling or malformed ``${}`` references in [parameters]."""
    params = doc.setdefault("parameters", {})
    if not isinstance(params, dict):
        params = doc["parameters"] = {}
    how = rng.choice(("chain", "cycle", "doubling", "self", "missing", "malformed", "wide"))
    n = {"chain": rng.choice((250, 1000, 5000)), "wide": rng.choice((60, 250))}.get(how, 29)
    if how == "chain":
        params["r0"] = 1.0
        for i in range(1, n):
            params[f"r{i}"] = f"${{r{i - 1}}}"
    elif how == "cycle":
        for i in range(n):
            params[f"r{i}"] = f"${{r{(i + 1) % n}}}"
    elif how == "doubling":
        params["r0"] = "xx"
        for i in range(1, n):
            params[f"r{i}"] = f"${{r{i - 1}}}${{r{i - 1}}}"
    elif how == "self":
        params[f"r{n - 1}"] = f"${{r{n - 1}}}"
    elif how == "missing":
        params[f"r{n - 1}"] = "${nowhere}"
    elif how == "malformed":
        params[f"r{n - 1}"] = rng.choice(("${", "${}", "${${r0}}", "$${r0}", "${r0", "${ r0 }",
                                          "${r0}}", "${\u0000}"))
    else:
        params["r0"] = 1.0
        for i in range(1, n):
            params[f"r{i}"] = [f"${{r{j}}}" for j in range(max(0, i - 40), i)]
    last = f"r{n - 1}"
    blocks = [b for b in blocks_of(doc).values() if isinstance(b, dict)]
    if blocks:
        b = rng.choice(blocks)
        keys = [k for k in b if k not in ("type", "use", "file")]
        b[rng.choice(keys) if keys else "k"] = f"${{{last}}}"
    return f"{how} of {n} references, used by a block"


def path_trick(rng: random.Random, src: Source) -> Mutated:
    """A subsystem file (or a campaign's diagram) outside the tree, through symlinks, NUL..."""
    doc = copy_doc(src.doc)
    path = rng.choice(PATHS)
    refused = (2,) if path not in ("lib/./pi.toml", "lib//pi.toml") else (0, 1, 2)
    if src.kind == "campaign":
        doc.setdefault("campaign", {})["diagram"] = path
        detail = f"[campaign] diagram = {path[:80]!r}"
    else:
        blocks = doc.setdefault("blocks", {})
        subs = [n for n, b in blocks.items()
                if isinstance(b, dict) and b.get("type") == "subsystem"]
        name = rng.choice(subs) if subs else "intruder"
        blocks[name] = {"type": "subsystem", "file": path}
        detail = f"blocks.{name}.file = {path[:80]!r}"
    return Mutated(dumps(doc).encode(), detail, expect=refused)


@structure
def miswire(rng, doc, src):
    """Unknown blocks and ports, wrong sizes and indices, doubled drivers, bad wire text."""
    ends = wire_ends(doc, rng)
    text = rng.choice(WIRE_STRINGS).format(**ends)
    wires = doc.get("wires") if isinstance(doc.get("wires"), list) else []
    how = rng.choice(("add", "replace", "not a list"))
    if how == "not a list":
        doc["wires"] = rng.choice((text, 5, {"a": text}, [[text]], [5]))
    elif how == "replace" and wires:
        wires[rng.randrange(len(wires))] = text
    else:
        doc["wires"] = [*wires, text]
    return f"wires ({how}): {text[:80]!r}"


@structure
def expression(rng, doc, src):
    """A Clock -> Expression -> Integrator chain with an attack or a malformed expression."""
    expr = rng.choice(EXPRESSIONS)
    blocks = doc.setdefault("blocks", {}) if isinstance(doc.get("blocks", {}), dict) else {}
    blocks["h_clock"] = {"type": "Clock"}
    blocks["h_expr"] = {"type": "Expression", "expr": expr,
                        "inputs": rng.choice(({"u": 1}, {"e": 1}, {"u": 3}))}
    blocks["h_int"] = {"type": "Integrator"}
    port = next(iter(blocks["h_expr"]["inputs"]))
    wires = doc.get("wires") if isinstance(doc.get("wires"), list) else []
    doc["wires"] = [*wires, f"h_clock.y -> h_expr.{port}", "h_expr.y -> h_int.u"]
    return f"Expression expr = {expr[:80]!r}"


SOLVER_VALUES = {
    "dt": (1e-300, 5e-324, 0.0, -1e-3, 10.0, 1e300, float("nan")),
    "log_dt": (5e-324, 1e-300, 0.0, -1.0, 1e308),
    "t_start": (-1e308, 1e308, float("nan"), 9223372036854775807),
    "t_end": (1e-300, 1e308, 0.0, -1.0, 9223372036854775807),
    "max_step": (1e-300, 5e-324, 0.0, -1.0),
    "rtol": (0.0, -1.0, 1e308, float("nan")), "atol": (0.0, -1.0, 5e-324),
    "method": ("nope", "", "rk4 ", "RK45\u0000", 4, "__import__"),
    "first_step": (1e-300, -1.0), "unknown_key": (1,)}
RUN_ARGS = (["--t-end", "1e308", "--dt", "1e300"], ["--dt", "10"], ["--dt", "1e-300"],
            ["--log-dt", "5e-324"], ["--t-end", "1e-300"], ["--solver", "RK45"],
            ["--solver", "nope"], ["--t-end", "-1"], ["--t-end", "nan"], [])


def solver(rng: random.Random, src: Source) -> Mutated:
    """Extreme [solver] settings (a campaign's [solver] too) and extreme run arguments."""
    doc = copy_doc(src.doc)
    table = doc.setdefault("solver", {}) if isinstance(doc.get("solver", {}), dict) else {}
    parts = []
    for key in rng.sample(sorted(SOLVER_VALUES), rng.choice((1, 1, 2))):
        table[key] = rng.choice(SOLVER_VALUES[key])
        parts.append(f"{key} = {table[key]!r}")
    doc["solver"] = table
    args = list(rng.choice(RUN_ARGS)) if src.kind == "diagram" and rng.random() < 0.4 else []
    if src.kind == "campaign" and rng.random() < 0.4:
        doc.setdefault("campaign", {})["t_end"] = rng.choice(SOLVER_VALUES["t_end"])
        parts.append(f"[campaign] t_end = {doc['campaign']['t_end']!r}")
    return Mutated(dumps(doc).encode(), "[solver] " + ", ".join(parts) +
                   (f"; run {' '.join(args)}" if args else ""), run_args=args)


#: [run] values and whether a file holding them must be refused (exit 2).
RUN_VALUES = (
    ("lambdas", ["x"], True), ("lambdas", 5, True), ("lambdas", [], False),
    ("lambdas", [float("nan")], False), ("lambdas", [1e308], False), ("lambdas", [-5.0], False),
    ("figures", "no", True), ("figures", 0, True), ("unknown", 1, True),
    ("runner", "nope", True), ("runner", 5, True), ("runner", "ahv.main_job", False),
    ("runner", "os.system", True), ("lambdas", [[5.0]], True))


def run_table(rng: random.Random, src: Source) -> Mutated:
    """Bad [run] tables: lambdas of the wrong type, figures = "no", unknown keys, runners."""
    doc = copy_doc(src.doc)
    table = doc.setdefault("run", {}) if isinstance(doc.get("run", {}), dict) else {}
    doc["run"] = table
    key, value, refused = rng.choice(RUN_VALUES)
    table[key] = value
    return Mutated(dumps(doc).encode(), f"[run] {key} = {value!r}",
                   expect=(2,) if refused else (0, 1, 2))


def names(rng: random.Random, src: Source) -> Mutated:
    """Diagram, campaign, block and set names that would leave the output folder."""
    doc = copy_doc(src.doc)
    name = rng.choice(NAMES)
    where = "campaign" if src.kind == "campaign" else "diagram"
    table = doc.setdefault(where, {}) if isinstance(doc.get(where, {}), dict) else {}
    doc[where] = table
    if rng.random() < 0.7:
        table["name"] = name
        detail = f"[{where}] name = {name[:40]!r}"
    else:
        group = "sets" if src.kind == "campaign" else "blocks"
        items = doc.setdefault(group, {})
        if isinstance(items, dict) and items:
            old = rng.choice(sorted(items))
            items[name] = items.pop(old)
            detail = f"{group}.{old} renamed {name[:40]!r}"
        else:
            table["name"] = name
            detail = f"[{where}] name = {name[:40]!r}"
    return Mutated(dumps(doc).encode(), detail + " (default output folder)", default_out=True)


def empty(rng: random.Random, src: Source) -> Mutated:
    """Empty, blank, comments-only or nearly empty files."""
    text = rng.choice(("", "\n", "   \n\t\n", "# only a comment\n# another\n", "[diagram]\n",
                       "[diagram]\nname = \"x\"\n", "wires = []\n", "[blocks]\n",
                       "[campaign]\n", "\ufeff"))
    return Mutated(text.encode(), f"file is {text!r}", expect=(2,))


def subsystem_chain(rng: random.Random, src: Source) -> Mutated:
    """400 chained subsystem files, a file including itself, or 1,500 chained inline ones."""
    doc = copy_doc(src.doc)
    how = rng.choice(("files", "self", "inline", "loop"))
    extra: list[tuple[str, bytes]] = []
    links: list[tuple[str, str]] = []
    blocks = doc.setdefault("blocks", {}) if isinstance(doc.get("blocks", {}), dict) else {}
    doc["blocks"] = blocks
    if how == "files":
        n = rng.choice((100, 400))
        for i in range(n):
            body = {"blocks": {"g": {"type": "Gain", "k": 1.0}}}
            if i + 1 < n:
                body["blocks"]["s"] = {"type": "subsystem", "file": f"c{i + 1}.toml"}
            extra.append((f"chain/c{i}.toml", dumps(body).encode()))
        blocks["h_chain"] = {"type": "subsystem", "file": "chain/c0.toml"}
        detail = f"{n} chained subsystem files"
    elif how == "self":
        blocks["h_self"] = {"type": "subsystem", "file": src.rel.rsplit("/", 1)[-1]}
        detail = "a subsystem that is the file itself"
    elif how == "loop":
        links = [("lib/loop_a.toml", "loop_b.toml"), ("lib/loop_b.toml", "loop_a.toml")]
        blocks["h_loop"] = {"type": "subsystem", "file": "lib/loop_a.toml"}
        detail = "a symlink loop as subsystem file"
    else:
        n = rng.choice((200, 1500))
        subs = {}
        for i in range(n):
            b = {"g": {"type": "Gain", "k": 1.0}}
            if i + 1 < n:
                b["s"] = {"type": "subsystem", "use": f"d{i + 1}"}
            subs[f"d{i}"] = {"blocks": b}
        doc["subsystems"] = subs
        blocks["h_chain"] = {"type": "subsystem", "use": "d0"}
        detail = f"{n} chained inline definitions"
    return Mutated(dumps(doc).encode(), detail, extra, links)


def symlink_out(rng: random.Random, src: Source) -> Mutated:
    """Symlinks into /etc or out of the tree, named like the subsystem file it uses."""
    doc = copy_doc(src.doc)
    dest = rng.choice(("/etc/passwd", "/etc/hostname", OUTSIDE_MARK, "/dev/zero", "/etc"))
    if src.kind == "campaign":
        doc.setdefault("campaign", {})["diagram"] = "lib/evil.toml"
    else:
        doc.setdefault("blocks", {})["h_evil"] = {"type": "subsystem", "file": "lib/evil.toml"}
    return Mutated(dumps(doc).encode(), f"lib/evil.toml -> {dest}",
                   links=[("lib/evil.toml", dest)], expect=(2,))


CAMPAIGN_VALUES = (
    ("sets.draws.count", (10**9, 2**63 - 1, -1, 0, 1.5, "3", 10**400)),
    ("campaign.chunk_size", (0, -1, 10**12, 1.5, "x")),
    ("campaign.seed", (-1, 2**64, 1.5, float("nan"), "s")),
    ("campaign.t_end", (9223372036854775807, 1e-300, -1.0, float("inf"), 0)),
    ("sets.gains.vary.kp.k", ({"linspace": [1.0, 12.0, 10**9]}, {"linspace": [1.0]},
                              {"uniform": [1.0, 0.0]}, {"normal": [0.0, -1.0]},
                              {"uniform": [float("nan"), 1.0]}, {"nope": 1}, {})),
    ("metrics.e_late", ({"fn": "nope", "signal": "err.y"}, {"fn": "max_abs", "signal": "no.y"},
                        {"fn": "max_abs", "signal": "err.y", "window": [20.0, 5.0]},
                        {"fn": "max_abs", "signal": "err.y", "window": [float("nan"), 1.0]})),
    ("criteria.x", ({"metric": "nope", "op": "<", "value": 1.0},
                    {"metric": "ise", "op": "~", "value": 1.0},
                    {"metric": "ise", "op": "<", "value": "one"})),
    ("report.worst", (["nope"], "e_late", 5)), ("report.n_worst", (-1, 10**12, 0)),
    ("campaign.overrides", ({"nope": 1.0}, {"kp.k": "x"}, {"..": 1})),
    ("traces.err", ({"signal": "err.y", "window": 0.0}, {"signal": "err.y", "window": -1.0},
                    {"signal": "err.y", "window": 5e-324})))


def campaign_values(rng: random.Random, src: Source) -> Mutated:
    """Bad campaign settings: huge counts, bad distributions, metrics, criteria, chunk sizes."""
    doc = copy_doc(src.doc)
    key, values = rng.choice(CAMPAIGN_VALUES)
    value = rng.choice(values)
    path = key.split(".")
    if path[0] == "sets" and "sets" in doc and path[1] not in doc["sets"]:
        path[1] = rng.choice(sorted(doc["sets"]))
    node = doc
    for k in path[:-1]:
        nxt = node.get(k) if isinstance(node, dict) else None
        if not isinstance(nxt, dict):
            nxt = node[k] = {}
        node = nxt
    if path[-1] == "k" and path[-2] == "kp":          # the quoted key "kp.k"
        node = get(doc, tuple(path[:-2]))
        node["kp.k"] = value
        node.pop("kp", None)
    else:
        node[path[-1]] = value
    return Mutated(dumps(doc).encode(), f"{'.'.join(path)} = {value!r}")
