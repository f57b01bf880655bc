"""Compilation of the plant's kernels: numba, with an on-disk cache keyed by the sources' content.

The kernels (``pneumatics``, ``rom_kernel``, ``dirk``) are plain Python in the subset numba compiles. ``kernel``
decorates them. ``HCM_KERNEL`` picks the route, ``KERNEL`` says which one this process runs:

- ``compiled`` (the default, when numba is installed): a :class:`Kernel`. Called from Python it runs machine code
  that numba compiled once and llvmlite loads without importing numba (``plant_models/native.py``); inside another
  kernel numba sees its njit dispatcher. ``HCM_KERNEL=numba`` calls the njit dispatchers from Python too (numba's
  own route, for comparison).
- ``python``: the function unchanged, the reference (``tests/test_kernel.py`` holds the routes equal).

The cache. numba's own locators key a cache directory on the source file's *path*; the plant FMU carries these
sources in ``resources/`` and is unzipped to a new temporary folder at every instantiation, so it would compile
(seconds) every time. And numba keys a function's cache on its own file only: a kernel compiled with a callee from
another file keeps its stale copy when only the callee's file changes. :class:`ContentCacheLocator` keys the
directory on the content of *every* kernel source of the package instead, under ``HCM_CACHE_DIR`` (default
``~/.cache/hcm-gripper-bench``): a change to any kernel recompiles them all, and the installed package and any FMU
built from the same code share one compiled copy, per Python, numba version and CPU, as numba's index checks. The
native objects live beside it, keyed the same way (``native_dir``).
"""

import functools
import hashlib
import importlib.util
import json
import os
import re
import threading

from plant_models import native

_CHOICE = os.environ.get("HCM_KERNEL", "compiled").strip().lower()
if _CHOICE not in ("compiled", "numba", "python"):
    raise ImportError(f"HCM_KERNEL = {_CHOICE!r} is not allowed: 'compiled' (numba's machine code, loaded by "
                      "llvmlite), 'numba' (numba's dispatchers) or 'python' (the reference)")

if _CHOICE == "python":
    KERNEL, WHY_PYTHON = "python", "HCM_KERNEL=python"
elif importlib.util.find_spec("numba") is None or importlib.util.find_spec("llvmlite") is None:
    KERNEL, WHY_PYTHON = "python", "numba is not installed"
else:
    KERNEL, WHY_PYTHON = "compiled", ""
ROUTE = {"compiled": "native", "numba": "numba"}.get(_CHOICE) if KERNEL == "compiled" else "python"
"""How a compiled kernel is called from Python: 'native' (llvmlite, no numba import), 'numba' or 'python'."""

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def cache_root():
    """The bench's cache folder: ``HCM_CACHE_DIR``, default ``~/.cache/hcm-gripper-bench``."""
    return os.environ.get("HCM_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "hcm-gripper-bench")


def cache_dir():
    """Where numba keeps its compiled kernels (created on first use)."""
    return os.path.join(cache_root(), "numba")


def native_dir():
    """Where the native route keeps its object files for this code (created on first use)."""
    return native.native_dir(cache_root(), kernel_sources_digest())


ENTRY_KERNELS = ("stepper.plant_step", "stepper.plant_steps")
"""The kernels a plant calls from Python (one step, a span of steps); compiling either compiles all it calls."""


def cache_is_warm():
    """Whether this code's kernels were compiled on this machine before: the first run after an install or an edit
    compiles them, about a minute of CPU. On the native route the test is for the record written last, once an
    object file is saved (an interrupted compile leaves none); on numba's, for the index file numba writes once each
    entry kernel's compilation is saved (numba creates the folders before)."""
    if KERNEL != "compiled":
        return True
    if ROUTE == "native":
        return _has_records(native_dir())
    digest = kernel_sources_digest()
    try:
        for entry in ENTRY_KERNELS:
            module = entry.split(".")[0]
            names = os.listdir(os.path.join(cache_dir(), f"{module}-{digest}"))
            if not any(n.startswith(entry + "-") and n.endswith(".nbi") for n in names):
                return False
        return True
    except OSError:
        return False


def _has_records(folder):
    """Whether the native route's ``folder`` holds a kernel record."""
    try:
        return any(native.is_kernel_record(n) for n in os.listdir(folder))
    except OSError:
        return False


def kernel_sources_digest():
    """SHA-256 (hex, 20 digits) of every source file of this package that defines kernels, and of the native
    route's wrapper writer. Read again only when a file's size or modification time changed (a start-up asks
    several times); the digest the native route last used for the same files is read from the cache instead of
    hashing them (``_kept_digest``)."""
    names = sorted(n for n in os.listdir(_PACKAGE_DIR) if n.endswith(".py"))
    stats = [os.stat(os.path.join(_PACKAGE_DIR, n)) for n in names]
    stamp = [[n, st.st_size, st.st_mtime_ns] for n, st in zip(names, stats)]
    if _SOURCES.get("folder") != _PACKAGE_DIR or _SOURCES.get("stamp") != stamp:
        kept = _kept_digest(stamp)
        _SOURCES.clear()
        _SOURCES.update(folder=_PACKAGE_DIR, stamp=stamp, digest=kept or _hash_sources(names), kept=kept is not None)
    return _SOURCES["digest"]


_SOURCES = {}
"""This process's digest of the package's sources: their ``folder``, ``stamp`` (each file's name, size and time stamp
in ns), ``digest``, and whether the cache holds it (``kept``)."""


KEEP_DIGESTS = 8
"""Package folders whose sources' digest the cache keeps (the installed one, a checkout or two, the FMU's unzipped
copies), the most recently hashed first: one small record, whatever number of folders comes and goes."""


def _keep_digest():
    """Keep the digest this process hashed for the next one, when the native route first uses the cache (asking
    for the digest writes nothing)."""
    if not _SOURCES or _SOURCES["kept"]:
        return
    entries = [e for e in _kept_digests() if e.get("folder") != _SOURCES["folder"]]
    entries.insert(0, {k: _SOURCES[k] for k in ("folder", "stamp", "digest")})
    try:
        os.makedirs(cache_root(), exist_ok=True)
        native.write_atomically(_digest_record(), json.dumps({"entries": entries[:KEEP_DIGESTS]}).encode())
        _SOURCES["kept"] = True
    except OSError:                          # a read-only cache: hash again next time
        pass


def _hash_sources(names):
    h = hashlib.sha256()
    for name in names:
        with open(os.path.join(_PACKAGE_DIR, name), "rb") as f:
            text = f.read()
        if b"@kernel" in text or name == "native.py":     # native.py writes the wrappers
            h.update(name.encode() + b"\0" + text)
    return h.hexdigest()[:20]


def _digest_record():
    """Where the sources' digests are kept (KEEP_DIGESTS package folders)."""
    return os.path.join(cache_root(), "source-digests.json")


def _kept_digests():
    entries = (native.read_record(_digest_record(), "entries") or {}).get("entries")
    return [e for e in entries if isinstance(e, dict)] if isinstance(entries, list) else []


def _kept_digest(stamp):
    """The digest kept for this package folder if it was computed from sources with exactly ``stamp`` (each file's
    name, size and modification time in ns), else None. Hashing the 0.3 MB of sources took 1.4 ms of every
    process's first plant. A file edited since has another stamp; one rewritten with other bytes of the same size
    and the same nanosecond time stamp is not noticed, as Python's own bytecode cache does not notice it (it
    compares the size and the second), and then the process runs stale bytecode anyway."""
    for e in _kept_digests():
        if e.get("folder") == _PACKAGE_DIR and e.get("stamp") == stamp and isinstance(e.get("digest"), str):
            return e["digest"]
    return None


def _install_locator():
    from numba.core import caching

    digest = kernel_sources_digest()

    class ContentCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        """Cache directory named by the source file's name and the digest of all kernel sources (this package only)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            name = os.path.splitext(os.path.basename(py_file))[0]
            self._cache_path = os.path.join(cache_dir(), f"{name}-{digest}")

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return digest

        @classmethod
        def from_function(cls, py_func, py_file):
            # this package's kernels, wherever the package lies (site-packages, a checkout, an FMU's resources/)
            if os.path.dirname(os.path.abspath(py_file)) != _PACKAGE_DIR:
                return None
            if not hasattr(py_func, "__hcm_kernel__"):
                return None
            return super().from_function(py_func, py_file)

    impl = caching.CacheImpl
    if not any(c.__name__ == "ContentCacheLocator" for c in impl._locator_classes):
        impl._locator_classes = [ContentCacheLocator] + list(impl._locator_classes)


def _skip_blas_probe():
    """Load numba's array-math module without its BLAS probe. At the first call of any compiled function numba
    imports ``numba.np.arraymath``, which imports scipy.linalg (0.2-0.4 s, a fifth of a short run's whole wait) only
    to learn whether np.convolve may call BLAS; the kernels use no BLAS routine. With the probe answered "no", that
    one function takes numba's own loop; np.dot and the rest still import scipy when they are compiled."""
    import sys

    probe = "scipy.linalg.cython_blas"
    if "numba.np.arraymath" in sys.modules or probe in sys.modules:
        return
    sys.modules[probe] = None                # makes `import scipy.linalg.cython_blas` raise ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        del sys.modules[probe]


_NUMBA = []
_NUMBA_LOCK = threading.RLock()


class NumbaUnavailable(ImportError):
    """numba is installed but does not import: the kernels that are not compiled yet run as Python."""


def numba_module():
    """numba, imported on first need (to compile, or on numba's route) and taught to see a :class:`Kernel` as its
    njit dispatcher, with this package's cache locator and without its BLAS probe."""
    with _NUMBA_LOCK:
        if not _NUMBA:
            try:
                import numba
            except ImportError as exc:           # installed but broken (e.g. against an unsupported numpy)
                raise NumbaUnavailable(str(exc)) from exc
            from numba.core import types
            from numba.core.typing.typeof import typeof_impl

            typeof_impl.register(Kernel)(lambda val, c: types.Dispatcher(val.dispatcher))
            try:
                _install_locator()
            except (ImportError, AttributeError):   # another numba layout: fall back on numba's own locators
                pass
            try:
                _skip_blas_probe()
            except ImportError:
                pass
            for register in _EXTENSIONS:
                register(numba)
            _NUMBA.append(numba)
        return _NUMBA[0]


_EXTENSIONS = []


def numba_extension(register):
    """Decorator: ``register(numba)`` runs when numba is imported (at once if it is), to teach numba a module's own
    functions that its kernels call (``plant_models.chipmunk``: loads and stores at an address). The module imports
    no numba itself."""
    with _NUMBA_LOCK:
        _EXTENSIONS.append(register)
        if _NUMBA:
            register(_NUMBA[0])
    return register


_LIBRARIES = {}
_NATIVE_FAILED = []
_SAID = set()


def _say_once(what, message, stacklevel):
    """A RuntimeWarning, once per process for each ``what``; ``stacklevel`` as warnings.warn's, from the caller."""
    if what not in _SAID:
        import warnings

        _SAID.add(what)
        warnings.warn(message, RuntimeWarning, stacklevel=stacklevel + 1)


def _library():
    """The native object files of this code, per cache root (HCM_CACHE_DIR may change between tests); the sources'
    digest is read once for each. The first use in a process marks this code's folder used, and a code version
    seen for the first time (a compile ahead) prunes the cache to :data:`KEEP_VERSIONS`."""
    root = cache_root()
    lib = _LIBRARIES.get(root)
    if lib is None:
        digest = kernel_sources_digest()
        _keep_digest()
        folder = native.native_dir(root, digest)
        if not _has_records(folder):
            prune_versions(root, digest)
        try:
            os.utime(folder)
        except OSError:                  # not made yet: its first compile makes it
            pass
        lib = _LIBRARIES.setdefault(root, native.Library(folder))
    return lib


KEEP_VERSIONS = 4
"""Code versions (kernel-source digests) whose compiled kernels the cache keeps: this one and the most recently used
others (an A/B benchmark against a baseline needs two; switching between a few branches compiles nothing again).
About 8 MB each."""

_DIGEST = re.compile(r"(?:(?P<module>\w+)-)?(?P<digest>[0-9a-f]{20})")
_OWN_FILES = {
    # native's kernel records (.kernel; .json before), its machine records, and their interrupted writes
    "native": re.compile(r"[\w.]+-[0-9a-f]{20}\.(?:kernel|json)(?:\.\d+\.\d+\.tmp)?"),
    "numba": re.compile(r"[\w.]+-\d+\.py\d+(?:\.\d+)?\.nb[ic]"),               # numba's index and data files
}
"""The files this cache writes in a version's folders: nothing else is removed from them."""


def prune_versions(root, current, keep=KEEP_VERSIONS):
    """Remove from the cache at ``root`` the compiled kernels of all code versions but ``current`` (a digest) and the
    ``keep - 1`` most recently used others. Only this cache's own folders are looked at, ``native/<digest>`` and
    ``numba/<module>-<digest>``, and in them only the files it writes (:data:`_OWN_FILES`); a folder goes once it is
    empty. A version's last use is the newest modification time among its folders. Returns the digests pruned."""
    folders = {}
    for kind in ("native", "numba"):
        try:
            names = os.listdir(os.path.join(root, kind))
        except OSError:
            continue
        for name in names:
            match = _DIGEST.fullmatch(name)
            path = os.path.join(root, kind, name)
            if match and (match["module"] is None) == (kind == "native") and os.path.isdir(path):
                folders.setdefault(match["digest"], []).append((kind, path))

    removed = beyond_most_recent({d: [path for _, path in found] for d, found in folders.items()}, current, keep)
    for digest in removed:
        for kind, path in folders[digest]:
            _remove_own_files(path, _OWN_FILES[kind])
    return removed


def beyond_most_recent(versions, current, keep=KEEP_VERSIONS):
    """The cache's keeping policy, for its kernels and its FMU builds: of ``versions`` ({version: [its paths]}), the
    ones to remove, all but ``current`` and the ``keep - 1`` most recently used others. A version's last use is the
    newest modification time among its paths."""
    def last_use(version):
        return max(os.stat(path).st_mtime for path in versions[version])

    others = sorted((v for v in versions if v != current), key=last_use, reverse=True)
    return others[max(keep - 1, 0):]


def _remove_own_files(folder, own):
    """Delete the files in ``folder`` whose names ``own`` matches, then the folder if that emptied it."""
    try:
        for name in os.listdir(folder):
            path = os.path.join(folder, name)
            if own.fullmatch(name) and os.path.isfile(path) and not os.path.islink(path):
                os.unlink(path)
        os.rmdir(folder)
    except OSError:                       # not empty (a file that is not ours), gone, or not ours to delete
        pass


class Kernel:
    """A compiled kernel (see the module docstring). ``py_func`` is the Python function, ``dispatcher`` its njit
    dispatcher (made on first use), ``qualified_name`` its module and name (``stepper.plant_step``)."""

    def __init__(self, fn, inline):
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self.inline = inline
        self.qualified_name = f"{fn.__module__.rsplit('.', 1)[-1]}.{fn.__name__}"
        self._dispatcher = None
        self._entries = {}
        self._last = None
        fn.__hcm_kernel__ = True

    @property
    def dispatcher(self):
        if self._dispatcher is None:
            numba = numba_module()
            with _NUMBA_LOCK:
                if self._dispatcher is None:
                    self._dispatcher = numba.njit(cache=True, nogil=True, error_model="numpy",
                                                  inline="always" if self.inline else "never")(self.py_func)
        return self._dispatcher

    @property
    def targetoptions(self):
        """The njit options: numba's inlining pass reads ``inline`` here."""
        return self.dispatcher.targetoptions

    def __call__(self, *args, **kwargs):
        if kwargs or ROUTE != "native":
            return self._by_numba(*args, **kwargs)
        entry = self._last
        if entry is not None:
            try:
                return entry(args)
            except native.Mismatch:
                pass
        entry = self._entry(args)
        if entry is None:
            return self._by_numba(*args)
        self._last = entry
        return entry(args)

    def bind(self, *args):
        """A callable that runs this kernel on ``args`` later, its compiled code found (and loaded) now: a thread
        given it runs the kernel taking the GIL only to pass the arguments, with no loading to do (Python, which
        holds the GIL while the thread that called ``bind`` goes on)."""
        entry = self._entry(args) if ROUTE == "native" else None
        if entry is None:
            return functools.partial(self._by_numba, *args)
        return functools.partial(entry, args)

    def _entry(self, args):
        """The native entry of ``args``' signature, loaded on first use; None where numba's route runs it."""
        try:
            codes = native.signature(args)
        except native.Fallback:
            return None
        if codes not in self._entries:
            try:
                self._entries[codes] = None if _NATIVE_FAILED else _library().entry(self, codes)
            except (native.Fallback, NumbaUnavailable):     # an array result; or nothing to compile with
                self._entries[codes] = None
            except (ImportError, OSError, RuntimeError) as exc:     # this platform's llvmlite or numba layout
                _NATIVE_FAILED.append(str(exc))          # numba's route for the rest of the process
                _say_once("native", f"hcm: the compiled kernels cannot be loaded without numba here ({exc}); numba "
                                    "runs them (correct, about 0.9 s more per process)", stacklevel=3)
                self._entries[codes] = None
        return self._entries[codes]

    def _by_numba(self, *args, **kwargs):
        """numba's dispatcher; where numba does not import, the Python function (said once)."""
        try:
            dispatcher = self.dispatcher
        except NumbaUnavailable as exc:
            _say_once("numba", f"hcm: numba does not import ({exc}): the kernels not compiled yet run as plain "
                               "Python (correct, one to two orders slower)", stacklevel=3)
            return self.py_func(*args, **kwargs)
        return dispatcher(*args, **kwargs)

    def __reduce__(self):
        return _kernel_named, (self.__module__, self.__name__)

    def __repr__(self):
        return f"<kernel {self.qualified_name}>"


def _kernel_named(module, name):
    import importlib

    return getattr(importlib.import_module(module), name)


def bind(fn, *args):
    """``fn`` (a kernel, or on the reference path the plain function) bound to ``args``: see :meth:`Kernel.bind`."""
    return fn.bind(*args) if isinstance(fn, Kernel) else functools.partial(fn, *args)


def kernel(fn=None, *, inline=False):
    """Make ``fn`` a :class:`Kernel`, or return it unchanged on the reference path.

    ``inline=True`` for small helpers: numba inlines them into the kernels that call them instead of compiling them
    on their own (a cold compile of the plant then takes a fraction of the time). The Python function stays
    reachable as ``fn.py_func`` either way.
    """
    if fn is None:
        return lambda f: kernel(f, inline=inline)
    if KERNEL != "compiled":
        fn.py_func = fn
        return fn
    return Kernel(fn, inline)
