"""The block: a pure description of a dynamic system with typed ports.

A block declares its input and output ports, the size of its continuous state, its numeric
parameters and, for each output, the inputs that output reads directly. Its behaviour is two
pure functions over flat float64 arrays:

* ``outputs(t, x, u, p)`` returns the concatenation of all outputs (in declaration order);
* ``derivatives(t, x, u, p)`` returns ``x'`` (length ``n_states``).

``x`` is the block's slice of the engine-owned state vector, ``u`` the concatenation of its
inputs (declaration order, each flattened), ``p`` the concatenation of its flattened numeric
parameters (declaration order). The functions must not keep Python-side state: that is what
lets the engine test, linearise, batch and compile them. Write them in the subset of numpy and
``math`` that numba accepts (arrays and floats in, tuples/arrays out, no dicts or exceptions),
so the same code serves the compiled path (:mod:`blocksim.backends.numba`). Prefer tuples over lists
when the number of values is fixed; when it depends on the instance, write the in-place form
``outputs_into(t, x, u, p, y)`` / ``derivatives_into(t, x, u, p, dx)`` instead (see
:attr:`Block.outputs_into`).

Two optional class attributes tell the backends more about the kernels: ``batch_forms`` maps a
kernel's attribute name to its explicit batch form (:mod:`blocksim.backends.batch.forms`), and
``compiled_aliases`` maps a plain-path accelerator the kernels call to the numba-compatible
function the compiled path calls instead (:mod:`blocksim.backends.numba.convert`).

Blocks are written as subclasses::

    class TD(Block):
        def __init__(self, Gamma=5.0, a1=3.0, a2=3.0, b1=1.0, b2=1.0):
            super().__init__(
                inputs={"r": Port()},
                outputs={"x1": Port(reads=()), "x2": Port(reads=())},
                n_states=2,
                params={"Gamma": Gamma, "a1": a1, "a2": a2, "b1": b1, "b2": b2},
            )

        @staticmethod
        def outputs(t, x, u, p):
            return x[0], x[1]

        @staticmethod
        def derivatives(t, x, u, p):
            G, a1, a2, b1, b2 = p[0], p[1], p[2], p[3], p[4]
            return x[1], -G * G * (a1 * asinh(b1 * (x[0] - u[0])) + a2 * asinh(b2 * x[1] / G))
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from blocksim.errors import DiagramError, suggest
from blocksim.model.params import ParamLayout, PortLayout, check_layout
from blocksim.model.ports import Port
from blocksim.model.sample import CONTINUOUS, SampleTime

Kernel = Callable[[float, np.ndarray, np.ndarray, np.ndarray], Any]
#: ``f(t, x, u, p, out) -> None``: writes its values into ``out``.
InPlaceKernel = Callable[[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _no_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return ()


def _no_derivatives(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return ()


def _no_guards(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return ()


def _returning(into: InPlaceKernel, size: int) -> Kernel:
    """The returning form of an in-place kernel: allocate ``size`` zeros, fill, return."""

    def kernel(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        out = np.zeros(size)
        into(t, x, u, p, out)
        return out

    kernel.__name__ = f"{getattr(into, '__name__', 'kernel')}_returning"
    kernel.__wrapped__ = into  # type: ignore[attr-defined]
    return kernel


class Block:
    """Base class of every block. See the module docstring for the contract.

    Attributes:
        input_ports: ordered mapping name -> :class:`Port`.
        output_ports: ordered mapping name -> :class:`Port`.
        n_states: size of the continuous state.
        params: ordered mapping name -> float64 array (scalars are 0-d arrays).
        x0: default initial state, shape ``(n_states,)``.
        state_names: one name per state element (used by linearisation and results).

    Class attributes for the backends (both optional, empty by default):
        batch_forms: kernel attribute name (``"outputs"``, ``"outputs_into"``,
            ``"derivatives"``, ``"derivatives_into"`` or a subset kernel such as
            ``"state_outputs"``) -> its explicit batch form, for kernels that branch on values
            or solve on whole arrays (see :mod:`blocksim.backends.batch.forms`; the engine still
            checks it against the kernel). Found through :meth:`batch_form`.
        compiled_aliases: plain-path accelerator (a function the kernels or their helpers
            call that numba cannot compile, e.g. one calling ``array.tolist()``) -> the
            numba-compatible function computing the same values, which the compiled path
            calls instead wherever this block's kernels refer to the accelerator.

    A subclass extends its parent's declarations with ``batch_forms = {**Parent.batch_forms,
    ...}``.
    """

    #: True when ``outputs``/``derivatives`` are written in the numba-compatible subset.
    compilable: bool = True
    #: True when the functions only index ``x``, ``u``, ``p`` and do scalar arithmetic (the
    #: ``math`` module, loops), returning a tuple or list. The plain path then passes Python
    #: lists, on which such code runs several times faster than on numpy scalars; arrays
    #: (the compiled path, the test harness, analysis) work unchanged.
    scalar_kernel: bool = False
    #: The declared layout of ``p`` (:class:`~blocksim.model.params.ParamLayout`), or ``None``. When
    #: set, ``__init__`` checks that ``params=`` has exactly those names, order and sizes.
    param_layout: ParamLayout | None = None
    #: The declared layout of ``u`` (:class:`~blocksim.model.params.PortLayout`), or ``None``; a
    #: block whose ports depend on the instance may set it on the instance before ``__init__``.
    input_layout: PortLayout | None = None
    #: Kernel attribute name -> explicit batch form (see the class docstring).
    batch_forms: ClassVar[Mapping[str, Callable[..., Any]]] = {}
    #: Plain-path accelerator -> numba-compatible original (see the class docstring).
    compiled_aliases: ClassVar[Mapping[Callable[..., Any], Callable[..., Any]]] = {}
    #: The block's rate (:mod:`blocksim.model.sample`). A discrete block sets
    #: ``self.sample_time = discrete(Ts)`` from its constructor arguments; its ``n_states``
    #: are then its discrete states, updated by :attr:`update` at its sample hits.
    sample_time: SampleTime = CONTINUOUS
    #: Whether a discrete block's outputs hold between its hits (the default: the engine
    #: latches them at each hit and copies them back in between). ``False``: its discrete
    #: states still change only at its hits, but its outputs are evaluated live in every
    #: evaluation, from those states, ``t`` and the inputs its ports read (a transport delay
    #: interpolating its buffer at ``t - delay``). Ignored for a continuous block.
    holds_outputs: bool = True
    #: Number of zero-crossing guards (:attr:`guards`); with their directions (+1 rising,
    #: -1 falling, 0 either), names, and whether each ends the run when it fires.
    n_guards: int = 0
    guard_directions: tuple[int, ...] = ()
    guard_names: tuple[str, ...] = ()
    terminal: tuple[bool, ...] = ()
    #: Parameters that are also the block's sample period (``Ts`` of a discrete integrator):
    #: structural, so a run may not set them (:func:`blocksim.run.context.assign_param`
    #: refuses): a new value would change the kernel's weight but not the rate.
    rate_params: ClassVar[tuple[str, ...]] = ()

    def __new__(cls, *args: Any, **kwargs: Any) -> Block:
        # Remember the constructor call so the block can be written back to a diagram file.
        obj = super().__new__(cls)
        obj._init_args = (args, kwargs)
        return obj

    def __init__(
        self,
        *,
        inputs: Mapping[str, Port] | None = None,
        outputs: Mapping[str, Port] | None = None,
        n_states: int = 0,
        params: Mapping[str, Any] | None = None,
        x0: Sequence[float] | np.ndarray | None = None,
        state_names: Sequence[str] | None = None,
    ) -> None:
        self.input_ports: dict[str, Port] = dict(inputs or {})
        self.output_ports: dict[str, Port] = dict(outputs or {})
        self.n_states = int(n_states)
        self.params: dict[str, np.ndarray] = {
            k: np.asarray(v, dtype=float) for k, v in (params or {}).items()
        }
        for name, port in (*self.input_ports.items(), *self.output_ports.items()):
            if not name.isidentifier():
                raise DiagramError(
                    f"{type(self).__name__}: port name {name!r} is not an identifier")
            if not isinstance(port, Port):
                raise DiagramError(f"{type(self).__name__}: port {name!r} is not a Port")
        for oname, port in self.output_ports.items():
            for r in port.reads or ():
                if r not in self.input_ports:
                    raise DiagramError(
                        f"{type(self).__name__}: output {oname!r} reads unknown input {r!r}"
                        + suggest(r, self.input_ports)
                    )
        check_layout(type(self).__name__, self.param_layout,
                     {k: v.shape for k, v in self.params.items()})
        check_layout(type(self).__name__, self.input_layout,
                     {k: port.shape for k, port in self.input_ports.items()})
        if x0 is None:
            x0 = np.zeros(self.n_states)
        self.x0 = np.array(x0, dtype=float).reshape(-1)
        if self.x0.shape != (self.n_states,):
            raise DiagramError(
                f"{type(self).__name__}: initial state has {self.x0.size} elements, "
                f"the block has {self.n_states} states"
            )
        if state_names is None:
            state_names = [f"x[{i}]" for i in range(self.n_states)]
        self.state_names = tuple(state_names)
        if len(self.state_names) != self.n_states:
            raise DiagramError(f"{type(self).__name__}: {len(self.state_names)} state names "
                               f"for {self.n_states} states")

    # -- the pure functions (override as @staticmethod) ------------------------------------
    outputs: Kernel = staticmethod(_no_outputs)
    derivatives: Kernel = staticmethod(_no_derivatives)
    #: Optional in-place form of ``outputs``: ``outputs_into(t, x, u, p, y)`` writes all
    #: outputs into ``y`` (length :meth:`output_size`) and returns nothing. Write a block this
    #: way instead of ``outputs`` when the number of values depends on the instance (a Sum over
    #: vectors, an LTI of any order): a returned list is allocated on every call, which costs
    #: about 100 ns compiled, whereas ``y`` is a view of the engine's own buffer. Size loops
    #: from ``len(y)``/``len(x)``/``len(u)``/``len(p)`` without integer division (compiled, one
    #: ``//`` costs more than the rest of a small kernel). The engine and the test harness
    #: derive the returning form (:meth:`output_function`) from it: the math stays in one place.
    outputs_into: InPlaceKernel | None = None
    #: Optional in-place form of ``derivatives``: ``derivatives_into(t, x, u, p, dx)``.
    derivatives_into: InPlaceKernel | None = None
    #: A discrete block's update ``x[k+1] = update(t_k, x[k], u[k], p)`` (``n_states``
    #: values), called at its sample hits; or the in-place ``update_into(t, x, u, p, xn)``.
    update: Kernel | None = None
    update_into: InPlaceKernel | None = None
    #: Zero-crossing guards ``guards(t, x, u, p)`` -> ``n_guards`` values (numba's subset), or
    #: the in-place ``guards_into(t, x, u, p, g)``. An event fires when guard ``k`` crosses
    #: zero in its direction (:attr:`guard_directions`); :meth:`reset` then gives the state.
    guards: Kernel = staticmethod(_no_guards)
    guards_into: InPlaceKernel | None = None

    def reset(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
              k: int) -> np.ndarray:
        """The block's new state after its guard ``k`` fired at ``t`` (plain Python, called
        only at events). Default: the state unchanged."""
        return np.array(x, dtype=float)

    def update_function(self) -> Kernel | None:
        """The returning update kernel of a discrete block (``None`` for other blocks)."""
        into = self.update_function_into()
        if into is not None:
            return _returning(into, self.n_states)
        return self.update

    def update_function_into(self) -> InPlaceKernel | None:
        """The in-place update kernel, or ``None`` (see :meth:`output_function_into`)."""
        return self.update_into

    def guard_function(self) -> Kernel:
        """The returning guard kernel (a wrapper over :attr:`guards_into` if given)."""
        if self.guards_into is not None:
            return _returning(self.guards_into, self.n_guards)
        return self.guards

    def check_hybrid(self, label: str) -> None:
        """Refuse inconsistent rate or guard declarations (called when a diagram is built);
        the message names the block ``label``."""
        st = self.sample_time
        if not isinstance(st, SampleTime):
            raise DiagramError(f"block '{label}': sample_time must be a SampleTime, got "
                               f"{st!r}")
        if st.is_discrete and self.update_function() is None and self.n_states \
                and not self.has_derivatives():
            raise DiagramError(f"block '{label}' ({self.type_name}) is discrete with "
                               f"{self.n_states} states but has no update kernel "
                               "(update or update_into)")
        n = int(self.n_guards)
        if n < 0:
            raise DiagramError(f"block '{label}': n_guards must be >= 0, got {n}")
        for attr in ("guard_directions", "guard_names", "terminal"):
            v = tuple(getattr(self, attr))
            if v and len(v) != n:
                raise DiagramError(f"block '{label}' ({self.type_name}): {attr} has {len(v)} "
                                   f"entries for {n} guards")
        if any(d not in (-1, 0, 1) for d in self.guard_directions):
            raise DiagramError(f"block '{label}': guard_directions must be +1, -1 or 0, got "
                               f"{tuple(self.guard_directions)}")
        if n and self.guards is _no_guards and self.guards_into is None:
            raise DiagramError(f"block '{label}' ({self.type_name}) declares {n} guards but "
                               "no guards kernel")

    def has_derivatives(self) -> bool:
        """Whether the block declares a derivative kernel (a continuous block; given a
        discrete ``sample_time`` it runs as a sampled continuous block)."""
        return (self.derivative_function_into() is not None
                or getattr(self.derivatives, "__func__", self.derivatives)
                is not _no_derivatives)

    def guard_label(self, k: int) -> str:
        """The name of guard ``k`` (``guard_names[k]``, else ``g{k}``)."""
        names = tuple(self.guard_names)
        return names[k] if k < len(names) else f"g{k}"

    def is_terminal(self, k: int) -> bool:
        """Whether guard ``k`` ends the run when it fires."""
        term = tuple(self.terminal)
        return bool(term[k]) if k < len(term) else False

    def output_function(self) -> Kernel:
        """The function the engine calls for this block's outputs (default ``outputs``).

        For a block written with :attr:`outputs_into`, a wrapper that allocates and returns
        the output array (used by analysis, diagnosis and the test harness).
        """
        into = self.output_function_into()
        if into is not None:
            return _returning(into, self.output_size())
        return self.outputs

    def output_function_into(self) -> InPlaceKernel | None:
        """The in-place output kernel the engine's generated code calls, or ``None``.

        A subclass that overrides :meth:`output_function` with a different kernel must
        override this too (return ``None``), so that both agree.
        """
        return self.outputs_into

    def output_function_for(self, ports: tuple[str, ...]) -> Kernel | None:
        """Optional cheaper kernel returning only ``ports`` (concatenated, declaration order).

        The engine asks for it when the schedule evaluates a block's outputs in groups (for
        example a plant's state output early and its feedthrough outputs later, or only the
        state output inside the right-hand side). ``None`` means: call the full kernel.
        """
        return None

    def derivative_function(self) -> Kernel:
        """The function the engine calls for this block's derivatives.

        For a block written with :attr:`derivatives_into`, a wrapper returning a new array.
        """
        into = self.derivative_function_into()
        if into is not None:
            return _returning(into, self.n_states)
        return self.derivatives

    def derivative_function_into(self) -> InPlaceKernel | None:
        """The in-place derivative kernel, or ``None`` (see :meth:`output_function_into`)."""
        return self.derivatives_into

    def batch_form(self, kernel: Callable[..., Any]) -> Callable[..., Any] | None:
        """The declared batch form of ``kernel`` (one of this block's kernels), or ``None``:
        the entry of :attr:`batch_forms` whose class attribute is ``kernel``."""
        fn = getattr(kernel, "__func__", kernel)
        cls = type(self)
        for name, form in self.batch_forms.items():
            attr = getattr(cls, name, None)
            if attr is not None and getattr(attr, "__func__", attr) is fn:
                return form
        return None

    def jacobian(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> dict | None:
        """Optional analytic Jacobian: a dict with any of ``dy_dx, dy_du, dx_dx, dx_du``."""
        return None

    def explain(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> str | None:
        """Optional words for a failure found at this block (e.g. "B has condition 1e17").

        Kernels cannot raise (they must stay compilable): a kernel that detects trouble
        returns NaN, the engine stops the run naming the block, and asks this method why.
        """
        return None

    def breakpoints(self, p: np.ndarray) -> Sequence[float]:
        """Times at which the block is discontinuous in time (integration restarts there)."""
        return ()

    # -- layout helpers ----------------------------------------------------------------------
    def param_vector(self) -> np.ndarray:
        """Parameters flattened in declaration order (the ``p`` the functions receive)."""
        if not self.params:
            return np.zeros(0)
        return np.concatenate([v.reshape(-1) for v in self.params.values()])

    def param_slices(self) -> dict[str, tuple[slice, tuple[int, ...]]]:
        """Name -> (slice into ``p``, shape)."""
        out, k = {}, 0
        for name, v in self.params.items():
            out[name] = (slice(k, k + v.size), v.shape)
            k += v.size
        return out

    def input_size(self) -> int:
        """Length of the flat ``u`` the functions receive."""
        return sum(p.size for p in self.input_ports.values())

    def output_size(self) -> int:
        """Length of the flat output vector."""
        return sum(p.size for p in self.output_ports.values())

    def input_slice(self, name: str) -> slice:
        """Where input ``name`` sits in the flat ``u``."""
        return _port_slice(self.input_ports, name)

    def output_slice(self, name: str) -> slice:
        """Where output ``name`` sits in the flat output vector."""
        return _port_slice(self.output_ports, name)

    def reads(self, output: str) -> tuple[str, ...]:
        """The inputs that output ``output`` reads directly."""
        r = self.output_ports[output].reads
        return tuple(self.input_ports) if r is None else r

    # -- description ---------------------------------------------------------------------------
    @property
    def type_name(self) -> str:
        """Registry name of the block type (class name unless registered otherwise)."""
        return getattr(type(self), "registry_name", type(self).__name__)

    def config(self) -> dict[str, Any]:
        """The constructor arguments, as plain data (used to write diagram files)."""
        args, kwargs = getattr(self, "_init_args", ((), {}))
        sig = inspect.signature(type(self).__init__)
        bound = sig.bind(None, *args, **kwargs)
        out = {}
        for k, v in bound.arguments.items():
            if k == "self" or k == next(iter(sig.parameters)):
                continue
            param = sig.parameters[k]
            if param.kind is inspect.Parameter.VAR_KEYWORD:
                out.update({kk: plain_value(vv) for kk, vv in v.items()})
            else:
                out[k] = plain_value(v)
        return out

    def __repr__(self) -> str:
        ins = ", ".join(self.input_ports)
        outs = ", ".join(self.output_ports)
        return f"<{self.type_name} in=({ins}) out=({outs}) states={self.n_states}>"


def _port_slice(ports: Mapping[str, Port], name: str) -> slice:
    k = 0
    for n, p in ports.items():
        if n == name:
            return slice(k, k + p.size)
        k += p.size
    raise KeyError(name)


def plain_value(v: Any) -> Any:
    """``v`` as plain data (lists, floats, dicts) for writing to a file."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return [plain_value(x) for x in v]
    if isinstance(v, list):
        return [plain_value(x) for x in v]
    if isinstance(v, dict):
        return {k: plain_value(x) for k, x in v.items()}
    return v
