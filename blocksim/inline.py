"""Source-level inlining of scalar block kernels into the plain path's generated code.

On the plain path most of a small diagram's time goes to calling the blocks' kernels
(argument lists, the call, storing the results), not to their arithmetic. This module turns
one call of a scalar kernel (:attr:`Block.scalar_kernel`) into straight-line statements for
the generated plan: the kernel's source is parsed with :mod:`ast` and partially evaluated
at build time with what is known then — the sizes of ``x``, ``u``, ``p`` and ``y``, the
parameter values, constant indices — so loops over ``range`` of known bounds unroll,
branches on parameters disappear, ``x[i]`` / ``u[i]`` become the plan's local variables and
``p[i]`` a literal. What is only known at run time stays an expression, written with the
same operations in the same order, so the numbers are those of the call it replaces.

Anything outside the supported subset raises :class:`NotInlinable`; the caller then keeps
the ordinary call (never an error). Supported: assignments (also tuple targets and ``+=``),
stores ``y[i] = ...`` / ``y[a:b] = ...`` into the in-place output buffer, arithmetic,
comparisons, ``and`` / ``or`` / ``not``, ``a if c else b``, ``if`` statements (folded when
their test is known, else emitted; a ``return`` inside one is allowed in the kernel's
top-level code), ``for ... in range(known)`` (unrolled), calls of globals (math functions,
helper functions: called, not inlined), ``len``, two-argument ``min`` / ``max`` (written as
conditional expressions with the builtins' exact semantics), constant-index subscripts and
slices of ``x``, ``u``, ``p``, ``y`` and of global tuples, and a final ``return`` of a
tuple (or of ``x``, ``u``, ``p`` or a slice of them).

Globals that are numbers, or tuples of numbers, are read once, at build time (module
constants such as a tuple of zeros); other globals (functions, modules) are bound as objects.
"""

from __future__ import annotations

import ast
import builtins
import inspect
import math
import operator
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


class NotInlinable(Exception):
    """The kernel uses something outside the inlinable subset (the plan keeps the call)."""


# -- values known while inlining --------------------------------------------------------------
@dataclass(frozen=True)
class K:
    """A value known at build time (a number, bool or None)."""

    v: Any


@dataclass(frozen=True)
class R:
    """A value known only at run time: the source of a side-effect-free expression.

    ``atom`` marks a local name or literal (cheap to repeat); ``neg`` is the operand's
    source when the expression is ``(-operand)``, so that ``a + (-b)`` can be written
    ``a - b`` (the same IEEE operation).
    """

    src: str
    atom: bool = False
    neg: str | None = None


@dataclass
class V:
    """A vector of scalar values (``x``, ``u``, ``p``, a tuple); ``buffer`` for ``y``/``dx``."""

    items: list
    buffer: bool = False


@dataclass(frozen=True)
class G:
    """A build-time object a kernel refers to by a global name: a module, function, class."""

    obj: Any


_UNSET = object()  # an output buffer element the kernel has not written (yet)
_UNDEFINED = K(_UNSET)  # a local assigned on one branch only

_BINOPS: dict[type, tuple[str, Callable[[Any, Any], Any]]] = {
    ast.Add: ("+", operator.add), ast.Sub: ("-", operator.sub),
    ast.Mult: ("*", operator.mul), ast.Div: ("/", operator.truediv),
    ast.FloorDiv: ("//", operator.floordiv), ast.Mod: ("%", operator.mod),
    ast.Pow: ("**", operator.pow), ast.RShift: (">>", operator.rshift),
    ast.LShift: ("<<", operator.lshift), ast.BitAnd: ("&", operator.and_),
    ast.BitOr: ("|", operator.or_), ast.BitXor: ("^", operator.xor),
}
_CMPOPS: dict[type, tuple[str, Callable[[Any, Any], Any]]] = {
    ast.Lt: ("<", operator.lt), ast.LtE: ("<=", operator.le), ast.Gt: (">", operator.gt),
    ast.GtE: (">=", operator.ge), ast.Eq: ("==", operator.eq), ast.NotEq: ("!=", operator.ne),
}
#: Callables whose result for known arguments may be computed at build time (pure).
_FOLDABLE = {abs, float, int, min, max, round, pow, bool}
#: Limits that keep a pathological kernel from generating huge code (then: keep the call).
MAX_LINES = 2000
MAX_UNROLL = 4096


class Namer:
    """Unique local names for one generated function, and the globals it needs bound.

    ``env`` is the generated module's namespace: objects a kernel refers to (``math.sin``,
    a helper function, a non-finite constant) are put there under mangled names, once each.
    """

    def __init__(self, env: dict[str, Any]):
        self.env = env
        self._n = 0
        self._bound: dict[int, str] = {}

    def local(self, hint: str) -> str:
        """A fresh local variable name."""
        self._n += 1
        return f"_{hint}{self._n}"

    def bind(self, obj: Any, hint: str = "g") -> str:
        """The global name under which ``obj`` is reachable from the generated code."""
        key = id(obj)
        name = self._bound.get(key)
        if name is None:
            base = "".join(c if c.isalnum() else "_" for c in getattr(obj, "__name__", hint))
            name = f"_G{len(self._bound)}_{base[:24]}"
            self.env[name] = obj
            self._bound[key] = name
        return name


def literal(v: Any, namer: Namer) -> str:
    """Source for a build-time constant (negative numbers in parentheses, inf/nan bound)."""
    if isinstance(v, bool) or v is None:
        return repr(v)
    if isinstance(v, float) and not math.isfinite(v):
        return namer.bind(v, "nonfinite")
    if isinstance(v, (int, float)):
        s = repr(v)
        return f"({s})" if s.startswith("-") else s
    raise NotInlinable(f"constant {v!r}")


def _tree_of(fn: Callable) -> ast.FunctionDef:
    """The parsed definition of ``fn`` (from ``__inline_source__`` or its source file)."""
    cached = _TREES.get(fn.__code__)
    if cached is not None:
        return cached
    src = getattr(fn, "__inline_source__", None)
    if src is None:
        try:
            src = inspect.getsource(fn)
        except (OSError, TypeError) as exc:
            raise NotInlinable("no source") from exc
    mod = ast.parse(textwrap.dedent(src))
    defs = [n for n in mod.body if isinstance(n, ast.FunctionDef)]
    if len(defs) != 1 or defs[0].name != fn.__name__:
        raise NotInlinable("source is not one plain function definition")
    fdef = defs[0]
    a = fdef.args
    if a.vararg or a.kwarg or a.kwonlyargs or a.defaults or a.posonlyargs:
        raise NotInlinable("signature")
    if any(not (isinstance(d, ast.Name) and d.id == "staticmethod") for d in
           fdef.decorator_list):
        raise NotInlinable("decorated")
    _TREES[fn.__code__] = fdef
    return fdef


_TREES: dict[Any, ast.FunctionDef] = {}


def inline_kernel(fn: Callable, namer: Namer, args: Sequence[Any], n_out: int,
                  into: bool) -> tuple[list[str], list[K | R]]:
    """Statements that compute one call of kernel ``fn``, and its outputs' values.

    Args:
        fn: the kernel, ``f(t, x, u, p)`` returning a tuple, or with ``into`` the in-place
            form ``f(t, x, u, p, y)``.
        namer: names and globals of the generated function the statements go into.
        args: the values of ``t, x, u, p``: :class:`R` for ``t``, :class:`V` of
            :class:`K` / :class:`R` for the vectors (parameters as :class:`K`).
        n_out: the number of values the call produces.
        into: whether ``fn`` writes an output buffer of ``n_out`` elements.

    Returns:
        The statements (unindented source lines) and one :class:`K` or :class:`R` per
        output element, in order.

    Raises:
        NotInlinable: the kernel is outside the supported subset; keep the call.
    """
    fdef = _tree_of(fn)
    params = [a.arg for a in fdef.args.args]
    if len(params) != len(args) + (1 if into else 0):
        raise NotInlinable("argument count")
    k = _Kernel(fn, namer)
    for name, val in zip(params, args, strict=False):
        k.vars[name] = val
    if into:
        k.buf = V([_UNSET] * n_out, buffer=True)
        k.vars[params[-1]] = k.buf
    out = k.tail(fdef.body)
    if out is None:
        raise NotInlinable("falls off the end without a value")
    if len(out) != n_out or any(v is _UNSET or not isinstance(v, (K, R)) for v in out):
        raise NotInlinable("output count")
    for v in out:
        if isinstance(v, K) and not isinstance(v.v, (int, float)):
            raise NotInlinable("non-numeric output")
    return k.lines, list(out)


class _Kernel:
    """The partial evaluator for one kernel call."""

    def __init__(self, fn: Callable, namer: Namer):
        self.fn = fn
        self.namer = namer
        self.globals = fn.__globals__
        self.builtins = self.globals.get("__builtins__", builtins)
        if isinstance(self.builtins, type(builtins)):
            self.builtins = vars(self.builtins)
        code = fn.__code__
        self.free = {n: c.cell_contents for n, c in
                     zip(code.co_freevars, fn.__closure__ or (), strict=True)}
        self.vars: dict[str, Any] = {}
        self.buf: V | None = None
        self.lines: list[str] = []
        self.unrolled = 0

    # -- statements -----------------------------------------------------------------------------
    def emit(self, line: str) -> None:
        self.lines.append(line)
        if len(self.lines) > MAX_LINES:
            raise NotInlinable("too long")

    def tail(self, stmts: list[ast.stmt]) -> list | None:
        """Run ``stmts`` as the rest of the function; the returned values, or None."""
        for i, s in enumerate(stmts):
            if isinstance(s, ast.Return):
                return self.returned(s)
            if isinstance(s, ast.If) and _has_return(s):
                test = self.ev(s.test)
                rest = stmts[i + 1:]
                if isinstance(test, K):
                    return self.tail((s.body if test.v else s.orelse) + rest)
                return self.split(test, s.body + rest, s.orelse + rest)
            self.stmt(s)
        if self.buf is not None:
            return list(self.buf.items)
        return None

    def returned(self, s: ast.Return) -> list:
        if s.value is None:
            if self.buf is None:
                raise NotInlinable("bare return")
            return list(self.buf.items)
        if self.buf is not None:
            raise NotInlinable("value returned by an in-place kernel")
        v = self.ev(s.value)
        if not isinstance(v, V):
            raise NotInlinable("returns a scalar")
        return list(v.items)

    def split(self, test: R, body: list[ast.stmt], orelse: list[ast.stmt]) -> list:
        """A run-time branch whose arms both end the function: emit ``if``/``else``."""
        saved = self.save()
        outer = self.lines
        self.lines = []
        a = self.tail(body)
        lines_a, state_a = self.lines, self.save()
        self.restore(saved)
        self.lines = []
        b = self.tail(orelse)
        lines_b = self.lines
        self.lines = outer
        if a is None or b is None or len(a) != len(b):
            raise NotInlinable("branches return different shapes")
        merged = [self.merge(x, y, lines_a, lines_b) for x, y in zip(a, b, strict=True)]
        self.restore(state_a)
        self.emit_if(test, lines_a, lines_b)
        return merged

    def stmt(self, s: ast.stmt) -> None:
        if isinstance(s, ast.Assign):
            val = self.ev(s.value)
            for target in s.targets:
                self.assign(target, val)
        elif isinstance(s, ast.AugAssign):
            if not isinstance(s.target, ast.Name):
                raise NotInlinable("augmented assignment to a subscript")
            left = self.lookup(s.target.id)
            self.bind(s.target.id, self.binop(s.op, left, self.ev(s.value)))
        elif isinstance(s, ast.For):
            self.loop(s)
        elif isinstance(s, ast.If):
            test = self.ev(s.test)
            if isinstance(test, K):
                for t in (s.body if test.v else s.orelse):
                    self.stmt(t)
            else:
                self.branch(test, s.body, s.orelse)
        elif isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant):
            pass  # a docstring
        elif isinstance(s, ast.Pass):
            pass
        else:
            raise NotInlinable(type(s).__name__)

    def assign(self, target: ast.expr, val: Any) -> None:
        if isinstance(target, ast.Name):
            self.bind(target.id, val)
        elif isinstance(target, (ast.Tuple, ast.List)):
            if not isinstance(val, V) or len(val.items) != len(target.elts):
                raise NotInlinable("unpacking")
            items = [self.atomize(v) for v in val.items]  # all read before any is bound
            for t, v in zip(target.elts, items, strict=True):
                self.assign(t, v)
        elif isinstance(target, ast.Subscript):
            buf = self.ev(target.value)
            if not (isinstance(buf, V) and buf.buffer):
                raise NotInlinable("store into something other than the output buffer")
            sl = target.slice
            if isinstance(sl, ast.Slice):
                lo, hi = self.bounds(sl, len(buf.items))
                if not isinstance(val, V) or len(val.items) != hi - lo:
                    raise NotInlinable("slice store of another length")
                buf.items[lo:hi] = [self.atomize(v) for v in val.items]
            else:
                i = self.index(sl, len(buf.items))
                buf.items[i] = self.atomize(self.scalar(val))
        else:
            raise NotInlinable("assignment target")

    def bind(self, name: str, val: Any) -> None:
        if isinstance(val, V) and val.buffer:
            raise NotInlinable("alias of the output buffer")
        self.vars[name] = self.atomize(val) if isinstance(val, R) else val

    def atomize(self, v: Any) -> Any:
        """``v`` as a local name or literal (an expression is assigned to a fresh local)."""
        if isinstance(v, R) and not v.atom:
            name = self.namer.local("v")
            self.emit(f"{name} = {v.src}")
            return R(name, atom=True)
        return v

    def loop(self, s: ast.For) -> None:
        if s.orelse or not isinstance(s.target, ast.Name):
            raise NotInlinable("loop form")
        it = s.iter
        if not (isinstance(it, ast.Call) and isinstance(it.func, ast.Name)
                and self.lookup(it.func.id) == G(range) and not it.keywords):
            raise NotInlinable("loop over something other than range()")
        bounds = [self.ev(a) for a in it.args]
        if not all(isinstance(b, K) and isinstance(b.v, int) for b in bounds):
            raise NotInlinable("range() bounds not known at build time")
        rng = range(*(b.v for b in bounds))
        self.unrolled += len(rng)
        if self.unrolled > MAX_UNROLL:
            raise NotInlinable("loop too long to unroll")
        for i in rng:
            self.vars[s.target.id] = K(i)
            for t in s.body:
                if isinstance(t, (ast.Break, ast.Continue, ast.Return)):
                    raise NotInlinable("break / continue / return in a loop")
                self.stmt(t)

    def branch(self, test: R, body: list[ast.stmt], orelse: list[ast.stmt]) -> None:
        """A run-time ``if`` that does not return: emit it, merge what the arms bound."""
        saved = self.save()
        outer = self.lines
        self.lines = []
        for t in body:
            self.stmt(t)
        lines_a, state_a = self.lines, self.save()
        self.restore(saved)
        self.lines = []
        for t in orelse:
            self.stmt(t)
        lines_b, state_b = self.lines, self.save()
        self.lines = outer
        vars_a, buf_a = state_a
        vars_b, buf_b = state_b
        merged: dict[str, Any] = {}
        for name in vars_a.keys() | vars_b.keys():
            a, b = vars_a.get(name, _UNDEFINED), vars_b.get(name, _UNDEFINED)
            if a is _UNDEFINED or b is _UNDEFINED:
                merged[name] = _UNDEFINED
            elif _same(a, b):
                merged[name] = a
            else:
                merged[name] = self.merge(a, b, lines_a, lines_b)
        items = None
        if buf_a is not None and buf_b is not None:
            items = [a if _same(a, b) else
                     _UNSET if (a is _UNSET or b is _UNSET) else
                     self.merge(a, b, lines_a, lines_b) for a, b in zip(buf_a, buf_b,
                                                                           strict=True)]
        self.vars = merged
        if self.buf is not None and items is not None:
            self.buf.items[:] = items
        self.emit_if(test, lines_a, lines_b)

    def merge(self, a: Any, b: Any, lines_a: list[str], lines_b: list[str]) -> Any:
        """One name holding ``a`` after one arm and ``b`` after the other."""
        if _same(a, b):
            return a
        if not (isinstance(a, (K, R)) and isinstance(b, (K, R))):
            raise NotInlinable("arms bind different vectors")
        name = self.namer.local("m")
        lines_a.append(f"{name} = {self.src(a)}")
        lines_b.append(f"{name} = {self.src(b)}")
        return R(name, atom=True)

    def emit_if(self, test: R, lines_a: list[str], lines_b: list[str]) -> None:
        self.emit(f"if {test.src}:")
        for line in lines_a or ["pass"]:
            self.emit("    " + line)
        if lines_b:
            self.emit("else:")
            for line in lines_b:
                self.emit("    " + line)

    def save(self) -> tuple[dict[str, Any], list | None]:
        return dict(self.vars), (list(self.buf.items) if self.buf is not None else None)

    def restore(self, state: tuple[dict[str, Any], list | None]) -> None:
        self.vars = dict(state[0])
        if self.buf is not None and state[1] is not None:
            self.buf.items[:] = state[1]

    # -- expressions ------------------------------------------------------------------------------
    def lookup(self, name: str) -> Any:
        if name in self.vars:
            v = self.vars[name]
            if v is _UNDEFINED:
                raise NotInlinable(f"{name} bound on one branch only")
            return v
        if name in self.free:
            return _classify(self.free[name])
        if name in self.globals:
            return _classify(self.globals[name])
        if name in self.builtins:
            return G(self.builtins[name])
        raise NotInlinable(f"unknown name {name}")

    def src(self, v: Any) -> str:
        if isinstance(v, K):
            return literal(v.v, self.namer)
        if isinstance(v, R):
            return v.src
        raise NotInlinable("vector or object used as a number")

    def scalar(self, v: Any) -> K | R:
        if not isinstance(v, (K, R)) or v is _UNDEFINED:
            raise NotInlinable("not a scalar")
        return v

    def ev(self, n: ast.expr) -> Any:  # noqa: C901 - one case per node type, flat on purpose
        if isinstance(n, ast.Constant):
            if isinstance(n.value, (bool, int, float)) or n.value is None:
                return K(n.value)
            raise NotInlinable("literal")
        if isinstance(n, ast.Name):
            return self.lookup(n.id)
        if isinstance(n, ast.Attribute):
            base = self.ev(n.value)
            if not isinstance(base, G):
                raise NotInlinable("attribute of a value")
            try:
                return _classify(getattr(base.obj, n.attr))
            except AttributeError as exc:
                raise NotInlinable("missing attribute") from exc
        if isinstance(n, ast.BinOp):
            return self.binop(n.op, self.ev(n.left), self.ev(n.right))
        if isinstance(n, ast.UnaryOp):
            v = self.scalar(self.ev(n.operand))
            if isinstance(n.op, ast.USub):
                if isinstance(v, K):
                    return K(-v.v)
                return R(f"(-{v.src})", neg=v.src)
            if isinstance(n.op, ast.UAdd):
                return K(+v.v) if isinstance(v, K) else R(f"(+{v.src})")
            if isinstance(n.op, ast.Not):
                return K(not v.v) if isinstance(v, K) else R(f"(not {v.src})")
            raise NotInlinable("unary operator")
        if isinstance(n, ast.Compare):
            vals = [self.scalar(self.ev(n.left))] + [self.scalar(self.ev(c))
                                                      for c in n.comparators]
            ops = [_CMPOPS.get(type(o)) for o in n.ops]
            if None in ops:
                raise NotInlinable("comparison operator")
            if all(isinstance(v, K) for v in vals):
                ok = all(f(vals[i].v, vals[i + 1].v) for i, (_, f) in enumerate(ops))
                return K(ok)
            parts = [self.src(vals[0])]
            for (sym, _), v in zip(ops, vals[1:], strict=True):
                parts += [sym, self.src(v)]
            return R("(" + " ".join(parts) + ")")
        if isinstance(n, ast.BoolOp):
            vals = [self.scalar(self.ev(v)) for v in n.values]
            is_and = isinstance(n.op, ast.And)
            keep: list[Any] = []
            for v in vals:
                if isinstance(v, K) and not keep:
                    if bool(v.v) != is_and:  # decides the whole expression
                        return v
                    continue  # a neutral leading constant
                keep.append(v)
            if not keep:
                return vals[-1]
            if len(keep) == 1:
                return keep[0]
            sep = " and " if is_and else " or "
            return R("(" + sep.join(self.src(v) for v in keep) + ")")
        if isinstance(n, ast.IfExp):
            test = self.scalar(self.ev(n.test))
            if isinstance(test, K):
                return self.ev(n.body if test.v else n.orelse)
            a, b = self.scalar(self.ev(n.body)), self.scalar(self.ev(n.orelse))
            return R(f"({self.src(a)} if {test.src} else {self.src(b)})")
        if isinstance(n, (ast.Tuple, ast.List)):
            if any(isinstance(e, ast.Starred) for e in n.elts):
                raise NotInlinable("starred")
            return V([self.scalar(self.ev(e)) for e in n.elts])
        if isinstance(n, ast.Subscript):
            base = self.ev(n.value)
            if not isinstance(base, V):
                raise NotInlinable("subscript of a non-vector")
            if isinstance(n.slice, ast.Slice):
                lo, hi = self.bounds(n.slice, len(base.items))
                items = base.items[lo:hi]
                if any(v is _UNSET for v in items):
                    raise NotInlinable("read of an unwritten output")
                return V(list(items))
            v = base.items[self.index(n.slice, len(base.items))]
            if v is _UNSET:
                raise NotInlinable("read of an unwritten output")
            return v
        if isinstance(n, ast.Call):
            return self.call(n)
        raise NotInlinable(type(n).__name__)

    def index(self, node: ast.expr, size: int) -> int:
        i = self.ev(node)
        if not (isinstance(i, K) and isinstance(i.v, int) and not isinstance(i.v, bool)):
            raise NotInlinable("index not known at build time")
        if not -size <= i.v < size:
            raise NotInlinable("index out of range")  # the call raises IndexError itself
        return i.v % size

    def bounds(self, sl: ast.Slice, size: int) -> tuple[int, int]:
        if sl.step is not None:
            raise NotInlinable("slice step")
        parts = []
        for node in (sl.lower, sl.upper):
            if node is None:
                parts.append(None)
                continue
            b = self.ev(node)
            if not (isinstance(b, K) and isinstance(b.v, int)):
                raise NotInlinable("slice bound not known at build time")
            parts.append(b.v)
        lo, hi, _ = slice(parts[0], parts[1]).indices(size)
        return lo, max(lo, hi)

    def binop(self, op: ast.operator, a: Any, b: Any) -> K | R:
        sym, f = _BINOPS.get(type(op), (None, None))
        if sym is None or f is None:
            raise NotInlinable("operator")
        a, b = self.scalar(a), self.scalar(b)
        if isinstance(a, K) and isinstance(b, K):
            try:
                return K(f(a.v, b.v))
            except Exception:  # noqa: BLE001 - raises at run time as it did in the kernel
                pass
        # Exact identities only (for every float, NaN, infinity and signed zero alike).
        if sym == "*":
            if _is(a, 1.0):
                return b
            if _is(b, 1.0):
                return a
            if _is(a, -1.0) and isinstance(b, R):
                return R(f"(-{b.src})", neg=b.src)
            if _is(b, -1.0) and isinstance(a, R):
                return R(f"(-{a.src})", neg=a.src)
        if sym == "/" and _is(b, 1.0):
            return a
        if sym in ("+", "-") and isinstance(b, R) and b.neg is not None:
            sym = "-" if sym == "+" else "+"  # x + (-y) is x - y, bit for bit
            return R(f"({self.src(a)} {sym} {b.neg})")
        return R(f"({self.src(a)} {sym} {self.src(b)})")

    def call(self, n: ast.Call) -> Any:
        func = self.ev(n.func)
        if not isinstance(func, G) or n.keywords:
            raise NotInlinable("call form")
        if any(isinstance(a, ast.Starred) for a in n.args):
            raise NotInlinable("starred argument")
        fn = func.obj
        if fn is len and len(n.args) == 1:
            v = self.ev(n.args[0])
            if not isinstance(v, V):
                raise NotInlinable("len of a scalar")
            return K(len(v.items))
        args = [self.scalar(self.ev(a)) for a in n.args]
        if all(isinstance(a, K) for a in args) and (
                fn in _FOLDABLE or getattr(fn, "__module__", None) == "math"
                or (isinstance(fn, type(math.sin)) and getattr(fn, "__self__", None) is math)):
            try:
                return K(fn(*(a.v for a in args)))
            except Exception:  # noqa: BLE001 - raises at run time as it did in the kernel
                pass
        if fn in (min, max) and len(args) == 2:
            # The builtins keep the first argument unless the second compares strictly
            # below (min) or above (max) it: the same choice, without the call.
            a, b = args
            cmp = ">" if fn is min else "<"
            if isinstance(a, R) and not a.atom:
                ta = self.namer.local("a")
                sa, a_first = ta, f"({ta} := {a.src})"
            else:
                sa = a_first = self.src(a)
            if isinstance(b, R) and not b.atom:
                tb = self.namer.local("b")
                sb, b_first = tb, f"({tb} := {b.src})"
            else:
                sb = b_first = self.src(b)
            return R(f"({sb} if {a_first} {cmp} {b_first} else {sa})")
        if not callable(fn):
            raise NotInlinable("call of a non-callable")
        name = self.namer.bind(fn)
        return R(f"{name}({', '.join(self.src(a) for a in args)})")


def _same(a: Any, b: Any) -> bool:
    """Whether two values are the same for the generated code (0.0 and -0.0 differ)."""
    if a is b:
        return True
    if isinstance(a, K) and isinstance(b, K):
        return type(a.v) is type(b.v) and repr(a.v) == repr(b.v)
    return isinstance(a, R) and isinstance(b, R) and a.src == b.src


def _is(v: Any, c: float) -> bool:
    return isinstance(v, K) and type(v.v) is float and v.v == c


def _has_return(s: ast.stmt) -> bool:
    return any(isinstance(n, ast.Return) for n in ast.walk(s))


def _classify(obj: Any) -> Any:
    """A global's value as the inliner sees it."""
    if isinstance(obj, bool):
        return K(obj)
    if isinstance(obj, (int, float)) and type(obj) in (int, float):
        return K(obj)
    if isinstance(obj, tuple) and all(type(e) in (int, float) for e in obj):
        return V([K(e) for e in obj])
    return G(obj)
