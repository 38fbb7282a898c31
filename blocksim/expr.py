"""A safe expression grammar: whitelisted math of ``t``, inputs and named parameters.

Expressions such as ``0.02*sin(0.04*t)`` or ``k*asinh(u[0]/G)`` are parsed with :mod:`ast`,
checked node by node against a whitelist, and translated to Python source that is compiled
once. Nothing is ever passed to ``eval``: attribute access, calls of anything but the listed
functions, names other than ``t``, the declared inputs and parameters, comprehensions, lambdas
and string literals are all refused with a message naming what was refused and where.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from blocksim.errors import DiagramError, suggest

#: Functions an expression may call, and what each maps to.
FUNCTIONS: dict[str, Any] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
    "atan": np.arctan, "atan2": np.arctan2, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
    "asinh": np.arcsinh, "acosh": np.arccosh, "atanh": np.arctanh, "exp": np.exp,
    "log": np.log, "log10": np.log10, "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign,
    "floor": np.floor, "ceil": np.ceil, "min": np.minimum, "max": np.maximum,
    "hypot": np.hypot, "where": np.where, "clip": np.clip,
}
CONSTANTS = {"pi": math.pi, "e": math.e, "inf": math.inf}
#: How many arguments each function takes (``min``/``max`` compare two values).
ARITY: dict[str, int] = {**dict.fromkeys(FUNCTIONS, 1), "atan2": 2, "hypot": 2, "min": 2,
                         "max": 2, "where": 3, "clip": 3, "interp": 3}


# Scalar counterparts for expressions of scalars. They keep numpy's IEEE behaviour (NaN or
# infinity rather than an exception outside the domain), so both give the same numbers, and
# run on Python floats without numpy's per-call dispatch cost.
def _log(x: float) -> float:
    return math.log(x) if x > 0 else (-math.inf if x == 0 else math.nan)


def _log10(x: float) -> float:
    return math.log10(x) if x > 0 else (-math.inf if x == 0 else math.nan)


def _sqrt(x: float) -> float:
    return math.sqrt(x) if x >= 0 else math.nan


def _asin(x: float) -> float:
    return math.asin(x) if -1.0 <= x <= 1.0 else math.nan


def _acos(x: float) -> float:
    return math.acos(x) if -1.0 <= x <= 1.0 else math.nan


def _acosh(x: float) -> float:
    return math.acosh(x) if x >= 1.0 else math.nan


def _atanh(x: float) -> float:
    if -1.0 < x < 1.0:
        return math.atanh(x)
    return math.copysign(math.inf, x) if abs(x) == 1.0 else math.nan


def _exp(x: float) -> float:
    return math.exp(x) if x < 709.78 else math.inf


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def _where(c: float, a: float, b: float) -> float:
    return a if c else b


def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _floor(x: float) -> float:
    return float(math.floor(x))


def _ceil(x: float) -> float:
    return float(math.ceil(x))


def power(a: float, b: float) -> float:
    """``a ** b`` of an expression, with IEEE results instead of Python's exceptions: NaN
    for a negative base and a non-integer exponent (Python gives a complex number), an
    infinity where the result overflows and for 0 to a negative power. The plain and the
    compiled path run this same function, so both give the same value.

    A square is ``a * a``: the compiled path's LLVM rewrites ``pow(a, 2.0)`` so (and numpy's
    ``power`` of an array does the same), while the C library's ``pow`` is 1 ulp off for about
    one argument in a thousand; a stiff run (Radau on Van der Pol) amplified that into
    differences of 1e-9 between the paths.
    """
    if b == 2.0:
        return a * a
    if a == 0.0:
        if b < 0.0:
            odd = math.isfinite(b) and b % 2.0 == 1.0
            return -math.inf if (math.copysign(1.0, a) < 0.0 and odd) else math.inf
        return a ** b
    if -math.inf < a < 0.0 and math.isfinite(b) and b % 1.0 != 0.0:
        return math.nan
    if a == a and b == b and b * math.log(abs(a)) > 709.78:
        odd = math.isfinite(b) and b % 2.0 == 1.0
        return -math.inf if (a < 0.0 and odd) else math.inf
    return a ** b


def element_at(s: Any, a: int, n: int, i: float) -> float:
    """``s[a + k]`` for a computed index ``i`` into a vector of ``n`` elements at ``a``.

    ``k`` is ``i`` rounded down and clamped to ``0 .. n - 1`` (so a negative computed index
    is the first element, not Python's count from the end); a NaN index gives NaN. Written
    for lists and arrays alike: the plain path, the compiled path (numba) and the harness
    call this very function.
    """
    if math.isnan(i):
        return math.nan
    if i <= 0.0:
        return s[a]
    if i >= n - 1:
        return s[a + n - 1]
    return s[a + int(i)]  # 0 < i < n - 1: truncation is rounding down


def interp_table(x: float, s: Any, a: int, r: Any, b: int, n: int) -> float:
    """Linear interpolation of ``x`` in the table ``xs = s[a:a+n]``, ``ys = r[b:b+n]``.

    The values of :func:`numpy.interp`: ``ys[0]`` below the first breakpoint, ``ys[-1]``
    above the last, NaN for a NaN ``x``; ``xs`` must increase (the Expression block checks
    its parameter values at build). A bisection, no allocation: the same function serves
    the plain and the compiled path.
    """
    if math.isnan(x):
        return math.nan
    if x <= s[a]:
        return r[b]
    if x >= s[a + n - 1]:
        return r[b + n - 1]
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if s[a + mid] <= x:
            lo = mid
        else:
            hi = mid
    x0 = s[a + lo]
    if x == x0:
        return r[b + lo]
    slope = (r[b + hi] - r[b + lo]) / (s[a + hi] - x0)
    return slope * (x - x0) + r[b + lo]


def _interp_np(x: Any, s: Any, a: int, r: Any, b: int, n: int) -> Any:
    return np.interp(x, np.asarray(s[a:a + n], dtype=float), np.asarray(r[b:b + n], dtype=float))


SCALAR_FUNCTIONS: dict[str, Any] = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": _asin, "acos": _acos,
    "atan": math.atan, "atan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh,
    "tanh": math.tanh, "asinh": math.asinh, "acosh": _acosh, "atanh": _atanh, "exp": _exp,
    "log": _log, "log10": _log10, "sqrt": _sqrt, "abs": abs, "sign": _sign,
    "floor": _floor, "ceil": _ceil, "min": min, "max": max, "hypot": math.hypot,
    "where": _where, "clip": _clip, "interp": interp_table,
}
FUNCTIONS["interp"] = _interp_np
assert SCALAR_FUNCTIONS.keys() == FUNCTIONS.keys()

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**",
           ast.Mod: "%", ast.FloorDiv: "//"}
_UNARY = {ast.UAdd: "+", ast.USub: "-"}
_CMP = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}


_BOOLOPS = {ast.And: "and", ast.Or: "or"}


class ExpressionError(DiagramError):
    """An expression uses something outside the whitelist, or does not parse."""


class Vector(NamedTuple):
    """A vector name of an expression: elements ``array[offset] .. array[offset + size - 1]``
    of one of the kernel's arguments (``"u"`` or ``"p"``).

    ``values`` are a parameter's values (a table :func:`interp` may use, checked at build);
    ``None`` for an input.
    """

    array: str
    offset: int
    size: int
    values: tuple[float, ...] | None = None


def translate(expr: str, names: Mapping[str, str], where: str = "",
              vectors: Mapping[str, Vector] | None = None) -> str:
    """Check ``expr`` and return equivalent Python source over the mapped ``names``.

    ``names`` maps each scalar variable to the source it becomes (``"v" -> "u[3]"``);
    ``vectors`` describes the vector ones (:class:`Vector`). Every value of an expression is
    a scalar: a vector is indexed (``q[2]``: an integer literal, negative from the end,
    checked against its size here; or a computed index, see :func:`element_at`) or given as
    a table to ``interp(x, xs, ys)``. Each function must get its number of arguments
    (:data:`ARITY`). Comparisons (also chained), ``and``, ``or`` and ``not`` give 1.0 or 0.0.
    """
    vectors = dict(vectors or {})
    if not isinstance(expr, str):
        raise ExpressionError(f"{where}: expression must be a string, got {type(expr).__name__}")
    prefix = f"{where}: " if where else ""
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as e:
        raise ExpressionError(f"{prefix}expression {expr!r} does not parse: {e.msg} "
                              f"(column {e.offset})") from None
    except (RecursionError, MemoryError):
        raise ExpressionError(f"{prefix}expression {expr[:80]!r}... is nested too deeply "
                              "to parse") from None

    def bad(node: ast.AST, what: str) -> ExpressionError:
        col = getattr(node, "col_offset", None)
        at = f" at column {col + 1}" if col is not None else ""
        return ExpressionError(f"{prefix}expression {expr!r}: {what}{at} is not allowed; "
                               "expressions may use numbers, t, the block's inputs and "
                               "parameters (vectors indexed: q[2]), + - * / ** %, comparisons, "
                               "and, or, not, 'a if c else b' and the functions "
                               f"{', '.join(sorted(FUNCTIONS))}")

    def col(node: ast.AST) -> str:
        return f"(at column {node.col_offset + 1})"

    def subscript(node: ast.Subscript) -> str:
        if not isinstance(node.value, ast.Name):
            raise bad(node, "indexing anything but an input or a parameter")
        if node.value.id not in names and node.value.id not in vectors:
            go(node.value)  # an unknown name or a function: say so
        name, idx = node.value.id, node.slice
        i: int | None = None
        if isinstance(idx, ast.Constant) and not isinstance(idx.value, bool) and isinstance(
                idx.value, int):
            i = idx.value
        elif (isinstance(idx, ast.UnaryOp) and isinstance(idx.op, ast.USub)
                and isinstance(idx.operand, ast.Constant)
                and isinstance(idx.operand.value, int)
                and not isinstance(idx.operand.value, bool)):
            i = -idx.operand.value
        elif isinstance(idx, ast.Constant) and isinstance(idx.value, float):
            raise ExpressionError(f"{prefix}expression {expr!r}: the index {idx.value!r} of "
                                  f"{name!r} is not a whole number {col(node)}")
        elif isinstance(idx, ast.Slice):
            raise bad(node, f"a slice of {name!r}")
        vec = vectors.get(name)
        if vec is None:
            shown = i if i is not None else "..."
            raise ExpressionError(f"{prefix}expression {expr!r}: {name}[{shown}] indexes "
                                  f"{name!r}, which is a scalar {col(node)}")
        if i is None:  # computed at run time: rounded down, clamped (element_at)
            return f"_f_at({vec.array}, {vec.offset}, {vec.size}, {go(idx)})"
        if not -vec.size <= i < vec.size:
            raise ExpressionError(f"{prefix}expression {expr!r}: index {i} of {name!r} is "
                                  f"out of range: it has {vec.size} element"
                                  f"{'s' if vec.size != 1 else ''} {col(node)}")
        return f"{vec.array}[{vec.offset + i % vec.size}]"

    def table(node: ast.AST, which: str) -> Vector:
        vec = vectors.get(node.id) if isinstance(node, ast.Name) else None
        if vec is None or vec.values is None:
            raise ExpressionError(f"{prefix}expression {expr!r}: the {which} of interp(x, xs, "
                                  "ys) must be the name of a vector parameter (a list of "
                                  f"numbers in params) {col(node)}")
        return vec

    def interp(node: ast.Call) -> str:
        xs, ys = table(node.args[1], "breakpoints xs"), table(node.args[2], "values ys")
        if xs.size != ys.size or xs.size < 2:
            raise ExpressionError(f"{prefix}expression {expr!r}: interp() needs tables of "
                                  f"equal size, at least 2: {node.args[1].id!r} has "
                                  f"{xs.size}, {node.args[2].id!r} has {ys.size} {col(node)}")
        v = np.asarray(xs.values, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.diff(v) > 0)):
            raise ExpressionError(f"{prefix}expression {expr!r}: the breakpoints "
                                  f"{node.args[1].id!r} of interp() must be finite and "
                                  f"strictly increasing, got {list(xs.values)[:8]} {col(node)}")
        return (f"_f_interp({go(node.args[0])}, {xs.array}, {xs.offset}, {ys.array}, "
                f"{ys.offset}, {xs.size})")

    def is_logical(node: ast.AST) -> bool:
        return ((isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not))
                or (isinstance(node, ast.Compare) and all(type(op) in _CMP for op in node.ops))
                or (isinstance(node, ast.BoolOp) and type(node.op) in _BOOLOPS))

    def test(node: ast.AST) -> str:
        """Source of a truth value: a comparison (also chained), and, or, not, or any value
        (true when not 0.0; NaN is true, as in Python)."""
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return f"(not {test(node.operand)})"
        if isinstance(node, ast.Compare) and all(type(op) in _CMP for op in node.ops):
            chain = " ".join(f"{_CMP[type(op)]} {go(c)}"
                             for op, c in zip(node.ops, node.comparators, strict=True))
            return f"({go(node.left)} {chain})"
        if isinstance(node, ast.BoolOp) and type(node.op) in _BOOLOPS:
            return "(" + f" {_BOOLOPS[type(node.op)]} ".join(test(v) for v in node.values) + ")"
        return f"({go(node)} != 0.0)"

    def go(node: ast.AST) -> str:
        if isinstance(node, ast.Expression):
            return go(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise bad(node, f"the literal {node.value!r}")
            return repr(float(node.value))
        if isinstance(node, ast.Name):
            if node.id in names:
                return names[node.id]
            if node.id in vectors:
                n = vectors[node.id].size
                raise ExpressionError(
                    f"{prefix}expression {expr!r}: {node.id!r} is a vector of {n} element"
                    f"{'s' if n != 1 else ''}, and every value of an expression is a number: "
                    f"index it ({node.id}[0]) or give it as a table to interp() {col(node)}")
            if node.id in CONSTANTS:
                return repr(CONSTANTS[node.id])
            if node.id in FUNCTIONS:
                raise bad(node, f"the function name '{node.id}' used as a value")
            raise ExpressionError(f"{prefix}expression {expr!r}: unknown name {node.id!r}"
                                  + suggest(node.id, [*names, *CONSTANTS]))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            return f"_f_pow({go(node.left)}, {go(node.right)})"  # IEEE results: power()
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return f"({go(node.left)} {_BINOPS[type(node.op)]} {go(node.right)})"
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            return f"({_UNARY[type(node.op)]}{go(node.operand)})"
        if is_logical(node):
            return f"(1.0 if {test(node)} else 0.0)"
        if isinstance(node, ast.IfExp):
            return f"({go(node.body)} if {test(node.test)} else {go(node.orelse)})"
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise bad(node, "calling something other than a plain function name")
            if node.func.id not in FUNCTIONS:
                raise bad(node, f"calling {node.func.id!r}")
            if node.keywords:
                raise bad(node, "keyword arguments")
            want = ARITY[node.func.id]
            if len(node.args) != want:
                raise ExpressionError(
                    f"{prefix}expression {expr!r}: {node.func.id}() takes {want} argument"
                    f"{'s' if want > 1 else ''}, got {len(node.args)} (at column "
                    f"{node.col_offset + 1})")
            if node.func.id == "interp":
                return interp(node)
            return f"_f_{node.func.id}({', '.join(go(a) for a in node.args)})"
        if isinstance(node, ast.Subscript):
            return subscript(node)
        if isinstance(node, ast.Attribute):
            raise bad(node, f"attribute access '.{node.attr}'")
        raise bad(node, f"a {type(node).__name__} node")

    try:
        return go(tree)
    except RecursionError:
        raise ExpressionError(f"{prefix}expression {expr[:80]!r}... is nested too deeply")\
            from None


def compile_function(args: Sequence[str], body: str, name: str = "expr", *,
                     scalar: bool = False) -> Any:
    """Compile translated source ``body`` into ``def name(*args): return body``.

    ``scalar=True`` binds the functions to their scalar (math-module) versions, for bodies
    that only ever see scalars.
    """
    table = SCALAR_FUNCTIONS if scalar else FUNCTIONS
    env = {f"_f_{k}": v for k, v in table.items()}
    env["_f_at"] = element_at
    env["_f_pow"] = power if scalar else np.power
    env["__builtins__"] = {}
    env["inf"] = math.inf  # repr(math.inf) is the bare name 'inf' in the translated source
    src = f"def {name}({', '.join(args)}):\n    return {body}\n"
    try:
        code = compile(src, f"<expression {name}>", "exec")
    except (SyntaxError, RecursionError, MemoryError) as e:  # Python's limits on nesting
        raise ExpressionError(f"{name}: the expression is nested too deeply to compile "
                              f"({type(e).__name__}: {getattr(e, 'msg', e)})") from None
    exec(code, env)  # translated, whitelisted source
    return env[name]


def time_function(expr: str, params: Mapping[str, float] | None = None, where: str = ""):
    """A function of ``t`` alone from ``expr`` (parameters bound as constants)."""
    params = dict(params or {})
    names = {"t": "t", **{k: repr(float(v)) for k, v in params.items()}}
    return compile_function(["t"], translate(expr, names, where), "time_expr")
