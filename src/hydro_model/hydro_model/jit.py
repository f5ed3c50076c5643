"""The compiled kernels: numba's ``njit``, made on first use, or an ahead-of-time build of them.

:func:`compiled` marks a kernel (``njit(cache=True)``: machine code cached in ``__pycache__`` so
later processes skip compilation) and keeps the decorated function's signature for the type
checker, which numba's untyped decorator would erase.

numba itself is imported only when a kernel first runs through it: importing numba and loading
its compiled-kernel cache costs about a second of CPU per process, more than a 40 s run of the
compiled engine takes. ``make setup`` therefore also builds the kernels a ``hydro-sim`` run calls
from Python ahead of time, from the same source (``hydro_analysis.aot``, numba's ``pycc``), into a
C extension that needs neither numba nor a compiler at run time. A call whose argument types that
build holds runs there; any other call, and every call when the build is missing or older than
the sources (:func:`aot_status` says which), activates numba, and from then on numba runs every
kernel. Both run the same machine code from the same source: results are equal bit for bit
(``test/test_fast_engine.py``).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

#: Where ``hydro_analysis.aot`` writes the ahead-of-time build (ignored by git, as numba's cache).
AOT_DIR = Path(__file__).resolve().parent / "__pycache__"
AOT_MODULE = "hydro_aot"
AOT_MANIFEST = AOT_DIR / "hydro_aot.json"
#: Set to ``0`` to ignore the ahead-of-time build (numba then runs every kernel).
AOT_ENV = "HYDRO_AOT"
#: Every module that defines kernels (``test/test_fast_engine.py`` checks the list against the
#: sources). numba's cache notices a change of a kernel's own file only, not of a kernel it calls in
#: another file: its cache would keep the old callee inside. So the cache lives in a directory named
#: after a digest of all these files (:func:`kernel_digest`), and so does the ahead-of-time build's
#: validity: any change to any of them compiles everything afresh.
KERNEL_MODULES = ("hydro_model.jit", "hydro_model.kernels", "hydro_model.chain", "hydro_model.period",
                  "hydro_model.trajectories", "hydro_controller.rbfnn", "hydro_controller.law", "hydro_controller.fast",
                  "hydro_controller.fast_compensation",
                  "hydro_analysis.fastsim")

_kernels: list[Kernel] = []
_active = False  # numba imported and every kernel's dispatcher made
_recording: dict[str, dict[Any, Any]] | None = None  # kernel name -> {type key: argument types}
_aot: dict[str, dict[Any, Callable[..., Any]]] | None = None  # kernel name -> {type key: built function}
_aot_status: str | None = None


class Kernel:
    """A compiled kernel before numba is active: calls the ahead-of-time build where it has the call's
    argument types, else activates numba (:func:`activate`) and calls its dispatcher.

    Inside other kernels numba sees the dispatcher (``_numba_type_``), so kernels call each other in
    machine code as before; once numba is active, module globals that name a :class:`Kernel` are
    replaced by its dispatcher, so Python calls skip this wrapper too.
    """

    def __init__(self, fn: Callable[..., Any], inline: bool = False, counted: bool = True) -> None:
        self.py_func = fn
        self.inline = inline
        self.counted = counted
        self.name = f"{fn.__module__}.{fn.__qualname__}"
        self.dispatcher: Any = None
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__module__ = fn.__module__
        self.__doc__ = fn.__doc__
        self.__wrapped__ = fn

    def __call__(self, *args: Any) -> Any:
        if _recording is not None:
            return _record(self, args)
        table = _aot_table().get(self.name)
        if table is not None:
            built = table.get(type_key(args))
            if built is not None:
                return built(*args)
        activate()
        return self.dispatcher(*args)

    @property
    def _numba_type_(self) -> Any:
        activate()
        return self.dispatcher._numba_type_

    @property
    def targetoptions(self) -> dict[str, Any]:
        """The dispatcher's options: numba's inliner reads ``inline`` here, so a kernel compiled while
        its callees are still wrappers (the ahead-of-time build's recording) inlines them too."""
        activate()
        return cast(dict[str, Any], self.dispatcher.targetoptions)

    def __repr__(self) -> str:
        return f"<compiled kernel {self.name}>"


def bind(fn: F, *args: Any) -> F:
    """The machine code that runs the kernel ``fn`` for arguments of the types of ``args``: the
    ahead-of-time build's where it has them, else numba's dispatcher (numba activated).

    For a loop that calls ``fn`` from Python with arguments of the same types every time: the
    returned function skips the per-call look-up of the build by argument types (:func:`type_key`
    walks every array of the arguments; 50-80 us for the controller's compiled update, more than
    the update itself). While recording (``hydro_analysis.aot``) it is ``fn``, so the calls are seen.
    """
    if type(fn) is not Kernel or _recording is not None:
        return fn  # numba's dispatcher already (it types its arguments in C), or recording
    kernel = cast(Kernel, fn)
    table = _aot_table().get(kernel.name)
    built = table.get(type_key(args)) if table is not None else None
    if built is not None:
        return cast(F, built)
    activate()
    return cast(F, kernel.dispatcher)


def compiled(fn: F) -> F:
    """``numba.njit(cache=True)(fn)``, made on first use (:class:`Kernel`), typed as ``fn``."""
    if _active:
        return cast(F, _njit(fn))
    kernel = Kernel(fn)
    _kernels.append(kernel)
    return cast(F, kernel)


def inlined(fn: F) -> F:
    """:func:`compiled`, and inlined into every kernel that calls it (numba's ``inline="always"``).

    For the small accessors that take an array: a call that is not inlined counts a reference to
    each array it takes in and out (two atomic operations), which costs more than the accessor.
    """
    if _active:
        return cast(F, _njit(fn, inline=True))
    kernel = Kernel(fn, inline=True)
    _kernels.append(kernel)
    return cast(F, kernel)


def uncounted(fn: F) -> F:
    """:func:`compiled` without numba's reference counting of arrays (its NRT), for a hot kernel that
    only reads and writes the arrays it is given and allocates none (numba refuses to compile one
    that allocates): it and the kernels inlined into it count no references. Each array an
    inlined or called kernel takes otherwise costs two atomic operations, in and out."""
    if _active:
        return cast(F, _njit(fn, counted=False))
    kernel = Kernel(fn, counted=False)
    _kernels.append(kernel)
    return cast(F, kernel)


def _njit(fn: Callable[..., Any], inline: bool = False, counted: bool = True) -> Any:
    import numba
    numba.config.__dict__["CACHE_DIR"] = str(_cache_dir())  # read when a dispatcher sets up its cache
    # error_model "numpy": a division by zero gives inf or nan (which the engines' finiteness checks
    # catch) instead of raising, so numba drops a zero test before every division (the plant's
    # stage rates: 0.30 -> 0.12 us)
    options: dict[str, Any] = {} if counted else {"_nrt": False}
    return numba.njit(cache=True, error_model="numpy", inline="always" if inline else "never", **options)(fn)


def kernel_sources() -> list[str]:
    """The files of :data:`KERNEL_MODULES` that are installed (found without importing them)."""
    paths = []
    for name in KERNEL_MODULES:
        try:
            spec = importlib.util.find_spec(name)
        except ImportError:
            spec = None
        if spec is not None and spec.origin:
            paths.append(str(Path(spec.origin).resolve()))
    return paths


_digest: str | None = None


def kernel_digest() -> str:
    """sha256 over every kernel source file (:func:`kernel_sources`), hex."""
    global _digest
    if _digest is None:
        h = hashlib.sha256()
        for path, digest in source_digest(kernel_sources()).items():
            h.update(f"{path}\0{digest}\0".encode())
        _digest = h.hexdigest()
    return _digest


def _cache_dir() -> Path:
    """numba's cache for the current kernel sources; the caches of older sources are removed."""
    path = AOT_DIR / f"numba-{kernel_digest()[:16]}"
    if not path.exists():
        path.mkdir(parents=True, exist_ok=True)
        for old in AOT_DIR.glob("numba-*"):
            if old != path:
                shutil.rmtree(old, ignore_errors=True)
    return path


def activate() -> None:
    """Import numba and make every kernel's dispatcher (once per process); module globals naming a
    :class:`Kernel` then name its dispatcher (not while recording: the build needs the Python calls)."""
    global _active
    if _active:
        return
    for kernel in _kernels:
        kernel.dispatcher = _njit(kernel.py_func, kernel.inline, kernel.counted)
    _active = True
    if _recording is None:
        name_dispatchers()


def name_dispatchers() -> None:
    """Make every module global that names a :class:`Kernel` name its dispatcher instead (numba
    active): Python calls then skip the wrapper, and a kernel compiled afterwards sees its callees
    as dispatchers, so numba inlines those marked :func:`inlined` (it does not through a wrapper)."""
    for name, module in list(sys.modules.items()):
        if not name.startswith("hydro_"):
            continue
        namespace = getattr(module, "__dict__", {})
        for attr, value in list(namespace.items()):
            if type(value) is Kernel:
                namespace[attr] = value.dispatcher


def is_active() -> bool:
    """Whether numba has been imported and runs the kernels in this process."""
    return _active


# -- the ahead-of-time build ----------------------------------------------------------------------
def type_key(value: Any) -> Any:
    """A hashable key of ``value``'s numba type (dtype, dimensions, layout and writability of an
    array; the element keys of a tuple), without importing numba; ``None`` for other objects."""
    t = type(value)
    if t is tuple:
        return tuple(type_key(v) for v in value)
    if t is float:
        return "f8"
    if t is bool:
        return "b1"
    if t is int:
        return "i8"
    name = t.__name__
    if name == "ndarray":
        flags = value.flags
        layout = "C" if flags.c_contiguous else ("F" if flags.f_contiguous else "A")
        return (value.dtype.str, value.ndim, layout, bool(flags.writeable))
    if name in ("float64", "bool", "bool_", "int64"):
        return {"float64": "f8", "bool": "b1", "bool_": "b1", "int64": "i8"}[name]
    return None


def start_recording() -> None:
    """Record the argument types of every kernel call made from Python (for ``hydro_analysis.aot``)."""
    global _recording
    _recording = {}


def recorded() -> dict[str, dict[Any, Any]]:
    """Kernel name -> {:func:`type_key` of the arguments: numba's argument types} of the calls recorded."""
    return dict(_recording or {})


def kernel(name: str) -> Kernel:
    """The registered kernel of that dotted name."""
    for k in _kernels:
        if k.name == name:
            return k
    raise KeyError(name)


def _record(kernel: Kernel, args: tuple[Any, ...]) -> Any:
    activate()
    result = kernel.dispatcher(*args)
    key = type_key(args)
    if _recording is not None and _complete(key):
        typeof: Any = importlib.import_module("numba").typeof
        _recording.setdefault(kernel.name, {})[key] = tuple(typeof(a) for a in args)
    return result


def _complete(key: Any) -> bool:
    """Whether every argument has a type the build can hold (no ``None`` anywhere in the key)."""
    return key is not None and (not isinstance(key, tuple) or all(_complete(k) for k in key))


def source_digest(paths: list[str]) -> dict[str, str]:
    """sha256 of each file (the build is valid while every one is unchanged)."""
    out = {}
    for path in paths:
        try:
            out[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        except OSError:
            out[path] = ""
    return out


def aot_status() -> str:
    """``ahead-of-time build`` when this process uses it, else why not (missing, out of date, off)."""
    _aot_table()
    return _aot_status or "ahead-of-time build"


def _aot_table() -> dict[str, dict[Any, Callable[..., Any]]]:
    global _aot, _aot_status
    if _aot is not None:
        return _aot
    _aot = {}
    if os.environ.get(AOT_ENV, "1") == "0":
        _aot_status = f"numba JIT ({AOT_ENV}=0)"
        return _aot
    try:
        manifest = json.loads(AOT_MANIFEST.read_text())
    except (OSError, ValueError):
        _aot_status = "numba JIT (no ahead-of-time build: make setup builds it)"
        return _aot
    if manifest.get("python") != sys.implementation.cache_tag:
        _aot_status = f"numba JIT (the ahead-of-time build is for {manifest.get('python')})"
        return _aot
    if manifest.get("kernels") != kernel_digest():
        _aot_status = "numba JIT (the ahead-of-time build is older than the sources: make setup rebuilds it)"
        return _aot
    try:
        spec = importlib.util.spec_from_file_location(AOT_MODULE, AOT_DIR / manifest["file"])
        if spec is None or spec.loader is None:
            raise ImportError(manifest["file"])
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError, KeyError) as exc:
        _aot_status = f"numba JIT (cannot load the ahead-of-time build: {exc})"
        return _aot
    for entry in manifest["exports"]:
        _aot.setdefault(entry["kernel"], {})[_to_key(entry["key"])] = getattr(module, entry["export"])
    return _aot


def _to_key(value: Any) -> Any:
    """The JSON form of a :func:`type_key` back to the key (lists to tuples)."""
    if isinstance(value, list):
        return tuple(_to_key(v) for v in value)
    return value
