"""The compiled kernels run without numba's run-time: numba compiles each once, the machine code is loaded after.

Why. Importing numba, setting up its compiler context on the first call (``refresh``: every typing and lowering
registry) and tearing it down at exit cost about 0.9 s per process, for a plant that then runs 0.6 s of the demo in
0.03 s. A short ``hcm run`` waited mostly for numba.

How. A kernel's first call with a new signature (the types of its arguments, as numba would type them) compiles a
C-callable wrapper with ``numba.cfunc``: it rebuilds each array from a pointer and its shape, calls the kernel's
njit dispatcher (which numba compiles and inlines as always) and writes the results to a buffer. The wrapper's
machine code, one object file holding the kernel and everything it calls, is saved in ``native_dir()`` as a record
(``<kernel>-<key>.kernel``: a line of JSON with its signature, results and entry symbol, then the object's bytes).
Every later call in this process, and every call in a later process, loads that object (:func:`loader`:
``plant_models.elf`` on x86-64 Linux, which needs no LLVM, else llvmlite's MCJIT; ``numba._helperlib`` and the NRT
supply the few C helpers the code refers to) and calls it through ctypes, which releases the GIL like
``nogil=True``. numba itself is imported only to compile, and for an argument the wrapper does not take
(``Fallback``): then the kernel's njit dispatcher runs.

The key. An object file is reused only by the same kernel sources (``jit.kernel_sources_digest``), the same numba and
llvmlite versions and the same CPU (triple, name and features): what numba's own cache checks. LLVM's description of
the CPU is kept per host in the version's folder, so that a process that loads without LLVM need not import it.
"""

import ctypes
import functools
import hashlib
import json
import os
import struct
import sys
import threading

import numpy as np

from plant_models import elf

ARRAY_DTYPES = {np.dtype(np.float64): "float64", np.dtype(np.int64): "int64", np.dtype(np.bool_): "boolean"}
"""Array element types a wrapper takes (numba's names); any other array makes the call a fallback."""

_WRAPPER = ctypes.CFUNCTYPE(None, *(ctypes.c_void_p,) * 6)      # (P, D, SF, SI, RF, RI): see _wrapper_source


class Fallback(Exception):
    """An argument the native wrapper does not take: the call goes to numba's dispatcher."""


class Mismatch(Exception):
    """The arguments do not fit this entry's signature: the kernel looks up (or compiles) the entry that fits."""


def signature(args):
    """The codes of ``args`` as numba types them: 'f' float64, 'i' int64, 'b' bool, 'float64:2' a C-contiguous,
    writeable, aligned 2-D float64 array. Raises Fallback for anything else (a tuple, a strided view, a read-only
    or 0-d array, float32, ...)."""
    return tuple(_code(a) for a in args)


SCALAR_TYPES = {"f": (float, np.float64), "i": (int, np.int64), "b": (bool, np.bool_)}
"""The Python types of each scalar code (exactly these: a bool is not taken for an int)."""


_SCALAR_CODES = {t: code for code, types in SCALAR_TYPES.items() for t in types}


def _code(a):
    t = type(a)
    code = _SCALAR_CODES.get(t)
    if code is not None:
        return code
    if t is np.ndarray:
        flags = a.flags
        dtype = ARRAY_DTYPES.get(a.dtype)
        if dtype is not None and a.ndim > 0 and flags.c_contiguous and flags.writeable and flags.aligned:
            return f"{dtype}:{a.ndim}"
    raise Fallback(t.__name__)


class Entry:
    """One compiled signature of one kernel, loaded: ``entry(args)`` runs it. The pointer, shape and scalar buffers
    are per thread (ctypes releases the GIL during the call). An array passed again as the same object keeps the
    pointer and shape read when it was first passed (a numpy array's data and shape are fixed: nothing here resizes
    one in place)."""

    def __init__(self, address, codes, returns, as_tuple):
        self.codes = codes
        self.returns = returns
        self.as_tuple = as_tuple
        self._fn = _WRAPPER(address)
        self._arrays = [k for k, c in enumerate(codes) if ":" in c]
        self._ndims = [int(codes[k].split(":")[1]) for k in self._arrays]
        self._floats = [k for k, c in enumerate(codes) if c == "f"]
        self._ints = [k for k, c in enumerate(codes) if c in ("i", "b")]
        self._bools = [slot for slot, k in enumerate(self._ints) if codes[k] == "b"]
        self._scalar_types = [(k, SCALAR_TYPES[c]) for k, c in enumerate(codes) if c in SCALAR_TYPES]
        self._pack_floats = struct.Struct(f"{len(self._floats)}d").pack_into
        self._pack_ints = struct.Struct(f"{len(self._ints)}q").pack_into
        n_float_ret = sum(r == "f" for r in returns)
        self._n_returns = (n_float_ret, len(returns) - n_float_ret)
        self._unpack_floats = struct.Struct(f"{n_float_ret}d").unpack_from
        self._unpack_ints = struct.Struct(f"{len(returns) - n_float_ret}q").unpack_from
        self._local = threading.local()

    def _buffers(self):
        b = self._local.__dict__.get("b")
        if b is None:
            b = _Buffers(self._ndims, len(self._floats), len(self._ints), *self._n_returns)
            self._local.b = b
        return b

    def __call__(self, args):
        """Run on ``args``; raises Mismatch (nothing run) when they do not have this entry's signature."""
        if len(args) != len(self.codes):
            raise Mismatch(len(args))
        b = self._buffers()
        seen = b.seen
        for slot, k in enumerate(self._arrays):
            a = args[k]
            if a is not seen[slot]:                    # a new array object: check it, take its pointer and shape
                self._check(a, k)
                seen[slot] = a
                b.P[slot] = a.ctypes.data
                d = b.dim_at[slot]
                for j, n in enumerate(a.shape):
                    b.D[d + j] = n
        for k, allowed in self._scalar_types:          # what _code checks, for scalars
            if type(args[k]) not in allowed:
                raise Mismatch(k)
        if self._floats:
            self._pack_floats(b.SF, 0, *[args[k] for k in self._floats])
        if self._ints:
            ints = [args[k] for k in self._ints]
            for slot in self._bools:
                ints[slot] = 1 if ints[slot] else 0
            self._pack_ints(b.SI, 0, *ints)
        self._fn(b.P_addr, b.D_addr, b.SF_addr, b.SI_addr, b.RF_addr, b.RI_addr)
        return self._results(b)

    def _check(self, a, k):
        """Raise Mismatch unless argument ``a`` has the code of argument ``k`` of this signature."""
        try:
            fits = _code(a) == self.codes[k]
        except Fallback:
            fits = False
        if not fits:
            raise Mismatch(k)

    def _results(self, b):
        floats, ints = iter(self._unpack_floats(b.RF)), iter(self._unpack_ints(b.RI))
        out = [next(floats) if r == "f" else (bool(next(ints)) if r == "b" else next(ints)) for r in self.returns]
        if self.as_tuple:
            return tuple(out)
        return out[0] if out else None


class _Buffers:
    """ctypes arrays a wrapper reads its arguments from and writes its results to, and the arrays last passed."""

    def __init__(self, ndims, n_floats, n_ints, n_float_ret, n_int_ret):
        self.P = (ctypes.c_void_p * max(len(ndims), 1))()
        self.D = (ctypes.c_int64 * max(sum(ndims), 1))()
        self.SF = (ctypes.c_double * max(n_floats, 1))()
        self.SI = (ctypes.c_int64 * max(n_ints, 1))()
        self.RF = (ctypes.c_double * max(n_float_ret, 1))()
        self.RI = (ctypes.c_int64 * max(n_int_ret, 1))()
        self.seen = [None] * len(ndims)
        self.dim_at = [sum(ndims[:k]) for k in range(len(ndims))]
        self.P_addr, self.D_addr = ctypes.addressof(self.P), ctypes.addressof(self.D)
        self.SF_addr, self.SI_addr = ctypes.addressof(self.SF), ctypes.addressof(self.SI)
        self.RF_addr, self.RI_addr = ctypes.addressof(self.RF), ctypes.addressof(self.RI)


# --- the object files: where they are kept, and what makes one reusable ---------------------------------------

def native_dir(cache_root, digest):
    """The folder of this code's object files under the kernel cache."""
    return os.path.join(cache_root, "native", digest)


def _machine():
    """What an object file is valid for besides the sources: this CPU and these numba and llvmlite versions. LLVM's
    answer, kept per host fingerprint (:func:`_host`) in ``folder``'s ``machine-*.json`` where there is one: asking
    LLVM means importing llvmlite.binding (0.05 s)."""
    import llvmlite
    import llvmlite.binding as ll

    return {"triple": ll.get_process_triple(), "cpu": ll.get_host_cpu_name(),
            "features": ll.get_host_cpu_features().flatten(), "llvmlite": llvmlite.__version__,
            "numba": _numba_version(), "python": sys.version.split()[0]}


def _host():
    """A fingerprint of what :func:`_machine` depends on, read without LLVM: the first CPU's identification and flags
    in /proc/cpuinfo (LLVM reads the same CPUID), the architecture and the Python, numba and llvmlite versions.
    None where /proc/cpuinfo cannot be read: then LLVM is asked every time."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            first = f.read().split("\n\n", 1)[0]
    except OSError:
        return None
    keep = ("vendor_id", "cpu family", "model", "model name", "stepping", "flags")
    cpu = [line.split(":", 1)[1].strip() for line in first.splitlines() if line.split(":", 1)[0].strip() in keep]
    key = [cpu, platform.machine(), sys.version, _numba_version(), _package_version("llvmlite")]
    return hashlib.sha256(json.dumps(key).encode()).hexdigest()[:20]


def _machine_of_host(folder):
    """:func:`_machine`, read from ``folder/machine-<host>.json`` when that host's answer was kept, else asked and
    kept."""
    host = _host()
    if host is None:
        return _machine()
    path = os.path.join(folder, f"{_MACHINE_RECORD}-{host}.json")
    record = read_record(path, "triple")
    if record is None:
        record = _machine()
        try:
            os.makedirs(folder, exist_ok=True)
            write_atomically(path, json.dumps(record).encode())
        except OSError:                      # a read-only cache: ask again next time
            pass
    return record


@functools.cache
def _numba_folder():
    """The installed numba package's folder, found without importing it (once: finding it walks sys.path)."""
    import importlib.util

    return os.path.dirname(importlib.util.find_spec("numba").origin)


def _numba_version():
    """numba's installed version (importlib.metadata costs 0.03 s to import)."""
    return _package_version("numba")


@functools.cache
def _package_version(name):
    """The installed version of the package ``name`` beside numba, from its dist-info folder's name."""
    site = os.path.dirname(_numba_folder())
    names = [n for n in os.listdir(site) if n.startswith(f"{name}-") and n.endswith((".dist-info", ".egg-info"))]
    if len(names) == 1:
        return names[0].removesuffix(".dist-info").removesuffix(".egg-info").split("-")[1]
    from importlib.metadata import version
    return version(name)


_MACHINE_RECORD = "machine"


def is_kernel_record(name):
    """Whether the file ``name`` in a version's folder is a kernel's record (not a host's machine record)."""
    return name.endswith(KERNEL_SUFFIX)


KERNEL_SUFFIX = ".kernel"
_KERNEL_MAGIC = b"HCM-KERNEL 1\n"


def kernel_record_path(folder, kernel_name, codes, machine):
    """Where the record of ``kernel_name`` at ``codes`` on ``machine`` is kept in ``folder``."""
    return os.path.join(folder, _stem(kernel_name, codes, machine) + KERNEL_SUFFIX)


def read_kernel_record(path):
    """A kernel's record: its header (kernel, codes, returns, tuple, symbol) with ``object``, the object file's bytes
    (None when the kernel's results are not scalars); None if the file is missing, not a whole record or damaged.
    The object is stored as it is, after one line of JSON: reading it is one read, not a JSON string and base64."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return None
    if not data.startswith(_KERNEL_MAGIC):
        return None
    end = data.find(b"\n", len(_KERNEL_MAGIC))
    if end < 0:
        return None
    try:
        record = json.loads(data[len(_KERNEL_MAGIC):end])
    except ValueError:
        return None
    if not isinstance(record, dict) or "returns" not in record:
        return None
    obj = data[end + 1:]
    if len(obj) != record.get("size", 0):
        return None                               # cut short (or grown) since it was written whole
    return _with_object(record, obj)


def _with_object(header, obj):
    """The record as it is read: the header and ``object`` (None when the results are not scalars)."""
    return dict(header, object=obj if header["returns"] is not None else None)


def _write_kernel_record(path, record, obj):
    """Write ``record`` (its header) and ``obj`` to ``path``; returns the record as :func:`read_kernel_record`
    reads it."""
    header = dict(record, size=len(obj))
    write_atomically(path, _KERNEL_MAGIC + json.dumps(header).encode() + b"\n" + obj)
    return _with_object(header, obj)


def _stem(name, codes, machine):
    h = hashlib.sha256(json.dumps([name, list(codes), machine], sort_keys=True).encode()).hexdigest()[:20]
    return f"{name}-{h}"


LOADERS = ("elf", "llvmlite")
"""How an object file is loaded (``HCM_NATIVE_LOADER``): ``elf`` (default on x86-64 Linux) places it with
``plant_models.elf``, without LLVM, and hands an object it does not take to ``llvmlite``, MCJIT (everywhere else)."""


def loader():
    """The loader ``HCM_NATIVE_LOADER`` asks for (default ``elf``), ``llvmlite`` where ``elf`` cannot apply."""
    import platform

    asked = os.environ.get("HCM_NATIVE_LOADER", "elf")
    if asked not in LOADERS:
        raise ValueError(f"HCM_NATIVE_LOADER = {asked!r} is not allowed: one of {', '.join(LOADERS)}")
    if asked == "elf" and not (sys.platform.startswith("linux") and platform.machine() == "x86_64"):
        return "llvmlite"
    return asked


class Library:
    """The object files of one cache folder: loaded on demand (:func:`loader`), compiled with numba when missing."""

    def __init__(self, folder):
        self.folder = folder
        self._machine = None
        self._engines = []            # kept alive: the loaded code lives in them
        self._lock = threading.Lock()
        self.loaded_by = []           # the loader of each object loaded, in order ("elf", "llvmlite")

    def entry(self, kernel, codes):
        """The loaded Entry of ``kernel`` for ``codes``: from its record, compiled first if there is none (or one
        that does not load). Raises Fallback when the kernel's results at this signature are not scalars."""
        with self._lock:
            if self._machine is None:
                self._machine = _machine_of_host(self.folder)
            path = kernel_record_path(self.folder, kernel.qualified_name, codes, self._machine)
            record = read_kernel_record(path)
            for attempt in (1, 2):
                if record is None:
                    record = _compile(kernel, codes, path)
                if record["returns"] is None:
                    raise Fallback("results")
                try:
                    address = self._load(record["object"], record["symbol"])
                    break
                except (RuntimeError, ValueError, KeyError, TypeError):
                    if attempt == 2:
                        raise
                    record = None                # a damaged record: compiled again
            return Entry(address, codes, tuple(record["returns"]), record["tuple"])

    def _load(self, obj, symbol):
        if loader() == "elf":
            try:
                address = elf.load(obj, _resolve, (symbol,)).get(symbol)
            except elf.Unsupported:
                address = None
            if address is not None:
                self.loaded_by.append("elf")
                return address
        return self._load_with_llvmlite(obj, symbol)

    def _load_with_llvmlite(self, obj, symbol):
        import llvmlite.binding as ll

        _runtime()
        target = ll.Target.from_default_triple()
        machine = target.create_target_machine(cpu=self._machine["cpu"], features=self._machine["features"], opt=3,
                                               codemodel="jitdefault")
        engine = ll.create_mcjit_compiler(ll.parse_assembly(""), machine)
        engine.add_object_file(ll.ObjectFileRef.from_data(obj))
        engine.finalize_object()
        address = engine.get_function_address(symbol)
        if not address:
            raise RuntimeError(f"{symbol} is missing from its object file")
        self._engines.append(engine)
        self.loaded_by.append("llvmlite")
        return address


def read_record(path, key):
    """The JSON record at ``path`` (a host's machine, the sources' digests), or None if it is missing, does not parse
    or lacks ``key``.
    Records are replaced whole (:func:`write_atomically`): a reader never pairs one compile's symbol with another's
    object."""
    try:
        with open(path) as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and key in record else None


def write_atomically(path, data):
    """Replace ``path`` with the bytes ``data`` whole: a reader sees the old file or the new one, never a part."""
    tmp = f"{path}.{os.getpid()}.{threading.get_ident()}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


# --- compiling: numba, once per kernel, signature and machine ---------------------------------------------------

def _numba_type(numba, code):
    if code == "f":
        return numba.float64
    if code == "i":
        return numba.int64
    if code == "b":
        return numba.boolean
    dtype, ndim = code.split(":")
    return numba.types.Array(getattr(numba, dtype), int(ndim), "C")


def _return_codes(numba, rtype):
    """(codes, as_tuple) of a kernel's result type: codes 'f', 'i', 'b' of a scalar or of a tuple's elements, []
    for None; codes None for anything else (an array: numba's route returns it)."""
    types = numba.types
    if isinstance(rtype, types.NoneType):
        return [], False
    parts = list(rtype) if isinstance(rtype, types.BaseTuple) else [rtype]
    codes = []
    for t in parts:
        if isinstance(t, types.Boolean):
            codes.append("b")
        elif isinstance(t, types.Integer):
            codes.append("i")
        elif isinstance(t, types.Float):
            codes.append("f")
        else:
            return None, False
    return codes, isinstance(rtype, types.BaseTuple)


def _wrapper_source(codes, returns, as_tuple):
    """``w(P, D, SF, SI, RF, RI)``: arrays from the pointers P and shapes D, scalars from SF (floats) and SI (ints
    and bools); calls ``fn``; its float results into RF, its int and bool results into RI, in order."""
    lines = ["def w(P, D, SF, SI, RF, RI):"]
    p = d = f = i = 0
    for k, code in enumerate(codes):
        if code == "f":
            lines.append(f"    a{k} = SF[{f}]")
            f += 1
        elif code in ("i", "b"):
            lines.append(f"    a{k} = SI[{i}]" + (" != 0" if code == "b" else ""))
            i += 1
        else:
            dtype, ndim = code.split(":")
            shape = "".join(f"D[{d + j}], " for j in range(int(ndim)))
            lines.append(f"    a{k} = carray(P[{p}], ({shape}), {dtype})")
            p += 1
            d += int(ndim)
    call = f"fn({', '.join(f'a{k}' for k in range(len(codes)))})"
    if not returns:
        lines.append(f"    {call}")
        return "\n".join(lines) + "\n"
    lines.append(f"    r = {call}")
    f = i = 0
    for k, r in enumerate(returns):
        value = f"r[{k}]" if as_tuple else "r"
        if r == "f":
            lines.append(f"    RF[{f}] = {value}")
            f += 1
        else:
            lines.append(f"    RI[{i}] = {value}")
            i += 1
    return "\n".join(lines) + "\n"


def _compile(kernel, codes, path):
    """Compile ``kernel`` at ``codes`` with numba and write its record to ``path``; returns the record (as
    :func:`read_kernel_record` reads it)."""
    from plant_models import jit

    numba = jit.numba_module()
    types = numba.types
    dispatcher = kernel.dispatcher
    argtypes = tuple(_numba_type(numba, c) for c in codes)
    dispatcher.compile(argtypes)
    returns, as_tuple = _return_codes(numba, dispatcher.overloads[argtypes].signature.return_type)
    record = {"kernel": kernel.qualified_name, "codes": list(codes), "returns": returns, "tuple": as_tuple}
    if returns is not None:
        namespace = {"fn": dispatcher, "carray": numba.carray, "float64": numba.float64, "int64": numba.int64,
                     "boolean": numba.boolean}
        exec(compile(_wrapper_source(codes, returns, as_tuple), f"<native wrapper of {kernel.qualified_name}>",
                     "exec"), namespace)
        sig = types.void(types.CPointer(types.voidptr), types.CPointer(types.int64), types.CPointer(types.float64),
                         types.CPointer(types.int64), types.CPointer(types.float64), types.CPointer(types.int64))
        wrapper = numba.cfunc(sig, nopython=True, error_model="numpy")(namespace["w"])
        obj, _bitcode = wrapper._library.serialize_using_object_code()[2]
        record["symbol"] = wrapper.native_name
    else:
        obj = b""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return _write_kernel_record(path, record, obj)


# --- the run-time the loaded code calls: numba's C helpers, without numba --------------------------------------

_RUNTIME = []
_SYMBOLS = {}


def _runtime_symbols():
    """{name: address} of the symbols numba's generated code refers to beyond the process's own (as numba registers
    them at its start): its C helpers (``numba._helperlib``, ``numba._dynfunc``), the NRT's allocator
    (``_nrt_python``, set to CPython's raw allocator), None and the built-in exceptions (their objects, not the C
    variables pointing to them). The extension modules are loaded from numba's folder without importing the numba
    package; a later ``import numba`` finds and reuses them."""
    if _SYMBOLS:
        return _SYMBOLS
    import builtins

    helperlib = _extension("numba._helperlib")
    dynfunc = _extension("numba._dynfunc")
    nrt = _extension("numba.core.runtime._nrt_python")
    nrt.memsys_use_cpython_allocator()
    symbols = {"_Py_NoneStruct": id(None)}
    for helpers in (helperlib.c_helpers, dynfunc.c_helpers):
        for name, address in helpers.items():
            symbols["numba_" + name] = address
    for obj in builtins.__dict__.values():
        if isinstance(obj, type) and issubclass(obj, BaseException):
            symbols[f"PyExc_{obj.__name__}"] = id(obj)
    for name, address in nrt.c_helpers.items():
        symbols[name if name.startswith("_") else "NRT_" + name] = address
    _SYMBOLS.update(symbols)
    return _SYMBOLS


def _resolve(name):
    """The address of a symbol a loaded object uses: numba's run-time's (:func:`_runtime_symbols`) first, as MCJIT
    looks up the symbols registered with it before the process's; then the process's (libc, libm, the C API). Kept
    once found: every kernel's object asks for much the same few dozen."""
    address = _RESOLVED.get(name)
    if address is None:
        address = _runtime_symbols().get(name)
        if address is None:
            address = elf.process_symbol(name)
        if address is not None:
            _RESOLVED[name] = address
    return address


_RESOLVED = {}


def _runtime():
    """Register :func:`_runtime_symbols` with llvmlite, for MCJIT."""
    if _RUNTIME:
        return
    import llvmlite.binding as ll

    ll.initialize_native_target()
    ll.initialize_native_asmprinter()
    for name, address in _runtime_symbols().items():
        ll.add_symbol(name, address)
    _RUNTIME.append(True)


def _extension(name):
    """The C extension module ``name`` of the numba package, imported without running numba's ``__init__``."""
    if name in sys.modules:
        return sys.modules[name]
    import importlib.machinery
    import importlib.util

    *folders, leaf = name.split(".")[1:]
    folder = os.path.join(_numba_folder(), *folders)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, leaf + suffix)
        if os.path.exists(path):
            loader = importlib.machinery.ExtensionFileLoader(name, path)
            spec = importlib.util.spec_from_file_location(name, path, loader=loader)
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            sys.modules[name] = module
            return module
    raise ImportError(f"numba's extension {name} is not in {folder}")
