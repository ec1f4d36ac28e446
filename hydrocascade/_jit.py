"""One switch for compiled kernels.

Physics and observer kernels are written once, as plain Python over floats
and numpy arrays, and compiled with numba (``cache=True``) when it is
importable. ``NUMBA_DISABLE_JIT=1`` runs the very same source as plain
Python, which is how the tests compare the two forms.

On-disk cache and edits: numba checks only the source file of the cached
function itself, so a kernel that calls kernels of other modules (the plant
step calls friction and hydraulics; the compiled loop calls all of them) would
keep running stale code after one of those modules changed. Every kernel of this
package is therefore cached under one stamp: the SHA-256 of the sources of all
kernel modules (:data:`KERNEL_MODULES` and any module of the package or of its
``controllers`` folder that uses ``@jit``). Editing any of them recompiles every kernel
once (kernels of the subpackages, which call no other module's kernels, keep numba's
stamp of their own file).

Where the cache goes: one directory per version of the kernels' sources,
``<cache>/kernels/<stamp>-numba<version>/`` (:func:`cache_root`: under ``NUMBA_CACHE_DIR``
if set, else the user's cache directory), so that every copy of the same sources shares
one compile: the installed package, a checkout whose tests import it, a second virtual
environment. The :data:`KEEP_VERSIONS` most recently used versions are kept, older ones
removed. If that directory cannot be written, numba's own places (the package's
``__pycache__``, then numba's user-wide directory).

The first compile: with a cold cache (a fresh install, an edit of a kernel
module, another numba or CPU) the first run compiles the kernels before its
first step. The moment numba starts compiling the compiled loop (not when it
loads it from the cache; numba's ``numba:compile`` event) one line on stderr
says so, once per process (:data:`COMPILE_NOTICE`). :func:`warm_up` compiles (or loads) in this
process what a run uses; :func:`hydrocascade.batch.process_pool` calls it before
its workers start, so that they load the cache instead of each compiling the
same kernels, and ``hydrocascade simulate`` calls it on a cold cache. Meanwhile a
second process compiles what does not depend on the controller
(:func:`warm_up_plant`, then :func:`warm_up_logs`; :func:`hydrocascade.batch.start_beside`),
so that the first compile uses two cores.
"""

from __future__ import annotations

import hashlib
import os
import sys

import numpy as np

try:  # pragma: no cover - exercised implicitly
    from numba import njit as _njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

_HERE = os.path.dirname(os.path.abspath(__file__))
#: modules whose functions kernels compile (besides those that use ``@jit``)
KERNEL_MODULES = ("_jit.py", "_mjc.py", "_loop.py", "actuators.py", "controller.py",
                  "friction.py", "hydraulics.py", "trajectory.py")

#: what the first compile takes: ``hydrocascade simulate --duration 0.1`` with an empty
#: cache took 45-70 s on the 2-core development machine on 2026-12-24, with the plant's
#: and the logs' kernels compiled beside the controller's (:func:`warm_up_plant`); 58-106 s
#: on one core before, in the same hours (18-20 s a week earlier, before the second-order
#: plant and the stability monitor, on a machine then twice as fast)
COMPILE_TIME = "about 1 min"
#: the kernel whose compile is the first run's wait: the compiled loop, which compiles every
#: kernel it calls (a few small kernels called from Python compile in well under a second)
NOTICE_KERNEL = f"{__name__.rsplit('.', 1)[0]}._loop.run_steps"
#: the line on stderr when numba starts compiling :data:`NOTICE_KERNEL`
COMPILE_NOTICE = (f"compiling hydrocascade's kernels once ({COMPILE_TIME} on a "
                  "2-core machine; later runs start at once)")


#: folders whose kernels share the package stamp: the package and its controllers
KERNEL_DIRS = (_HERE, os.path.join(_HERE, "controllers"))


def _kernel_sources_digest(folders=KERNEL_DIRS, modules=KERNEL_MODULES) -> bytes:
    """SHA-256 over the ``modules`` of the package and every module of ``folders`` that
    uses ``@jit``, by their paths in the package and their contents."""
    h = hashlib.sha256()
    names = {os.path.join(_HERE, n) for n in modules}
    for folder in folders:
        try:
            listing = os.listdir(folder)
        except OSError:
            continue
        for n in listing:
            path = os.path.join(folder, n)
            if n.endswith(".py") and path not in names:
                try:
                    with open(path, "rb") as f:
                        if b"@jit" in f.read():
                            names.add(path)
                except OSError:
                    pass
    for path in sorted(names):
        h.update(os.path.relpath(path, _HERE).encode())
        try:
            with open(path, "rb") as f:
                h.update(f.read())
        except OSError:
            h.update(b"<missing>")
    return h.digest()


_FOLDER_DIGESTS: dict = {}


def _folder_digest(folder: str) -> bytes:
    """:func:`_kernel_sources_digest` of one folder's kernels alone (once per process)."""
    d = _FOLDER_DIGESTS.get(folder)
    if d is None:
        d = _FOLDER_DIGESTS[folder] = _kernel_sources_digest((folder,), ())
    return d


#: versions of the kernels' sources whose compiled kernels stay in the shared cache
KEEP_VERSIONS = 8


def cache_root() -> str:
    """The directory that holds this package's compiled kernels, one subdirectory per
    version of their sources: ``$NUMBA_CACHE_DIR/hydrocascade`` if that is set, else
    ``hydrocascade`` in the user's cache directory (``$XDG_CACHE_HOME`` or ``~/.cache``
    on Linux; numba's choice of the platform's place elsewhere)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return os.path.join(env, "hydrocascade")
    try:
        from numba.misc.appdirs import AppDirs

        return AppDirs(appname="hydrocascade", appauthor=False).user_cache_dir
    except ImportError:  # pragma: no cover - numba without it
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                ".cache")
        return os.path.join(base, "hydrocascade")


def _prune_versions(kernels: str, current: str, keep: int, prefix: str = "") -> None:
    """Remove all but the ``keep`` most recently used version directories under
    ``kernels`` whose names start with ``prefix`` (``current``, this process's, counts as
    used now). Best effort: another process may be removing or using them too."""
    import shutil

    try:
        os.utime(os.path.join(kernels, current))
        names = [n for n in os.listdir(kernels) if n != current and n.startswith(prefix)
                 and os.path.isdir(os.path.join(kernels, n))]
    except OSError:
        return
    dated = []
    for n in names:
        try:
            dated.append((os.stat(os.path.join(kernels, n)).st_mtime, n))
        except OSError:
            continue
    for _t, n in sorted(dated, reverse=True)[max(0, keep - 1):]:
        shutil.rmtree(os.path.join(kernels, n), ignore_errors=True)


def _install_package_locators() -> None:
    """Cache this package's kernels under the package-wide stamp, in one directory that
    every copy of the same sources shares (:func:`cache_root`), else wherever numba would.

    numba tries its locators in order and takes the first that applies: here the shared
    directory first, then package versions of numba's own (the source's
    ``__pycache__``, the user-wide cache directory), all ahead of numba's.
    """
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover
        return
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    if impl is None or not hasattr(impl, "_locator_classes"):
        return  # pragma: no cover - a numba without these internals: per-file stamps
    bases = [getattr(caching, n, None) for n in ("UserProvidedCacheLocator",
                                                 "InTreeCacheLocator",
                                                 "UserWideCacheLocator")]
    if bases[1] is None:  # pragma: no cover - older numba
        bases[1] = getattr(caching, "_InTreeCacheLocator", None)
    bases = [b for b in bases if b is not None]
    if not bases or any(getattr(c, "_hydrocascade", False) for c in impl._locator_classes):
        return

    digest = _kernel_sources_digest()
    try:
        import numba

        version = f"{digest.hex()[:16]}-numba{numba.__version__}"
    except ImportError:  # pragma: no cover
        return

    def package_locator(base):
        class Locator(base):
            _hydrocascade = True

            @classmethod
            def from_function(cls, py_func, py_file):
                folder = os.path.dirname(os.path.abspath(py_file))
                if folder != _HERE and not folder.startswith(_HERE + os.sep):
                    return None
                loc = super().from_function(py_func, py_file)
                if loc is not None:
                    loc._package_stamp = folder in KERNEL_DIRS
                    # a variant (:func:`variant`) adds the stamp of its callees
                    loc._extra_stamp = getattr(py_func, "__hydrocascade_stamp__", b"")
                return loc

            def get_source_stamp(self):
                if not self._package_stamp:  # a subpackage's kernel: its own file's
                    return super().get_source_stamp()
                extra = self._extra_stamp
                return digest + extra if extra else digest

        Locator.__name__ = Locator.__qualname__ = f"Package{base.__name__.lstrip('_')}"
        return Locator

    mixin = getattr(caching, "_SourceFileBackedLocatorMixin", None)
    locator_base = getattr(caching, "_CacheLocator", None)
    shared = []
    if mixin is not None and locator_base is not None:
        class SharedCacheLocator(mixin, locator_base):
            """``cache_root()/kernels/<version>/<folder in the package>``; a folder whose
            kernels the version does not cover (the recorders') gets a directory per
            version of its own sources, ``<folder>-<digest>``: numba keeps one index per
            kernel and directory, so two copies of the package that differ there would
            otherwise recompile each other's kernels at every run."""

            pruned = False
            pruned_folders: set = set()

            def __init__(self, py_func, py_file):
                self._py_file = py_file
                self._lineno = py_func.__code__.co_firstlineno
                folder = os.path.dirname(os.path.abspath(py_file))
                rel = os.path.relpath(folder, _HERE)
                self._kernels = os.path.join(cache_root(), "kernels")
                self._own = None
                if rel != os.curdir and folder not in KERNEL_DIRS:
                    self._own = rel
                    rel = f"{rel}-{_folder_digest(folder).hex()[:12]}"
                self._cache_path = os.path.join(self._kernels, version,
                                                "" if rel == os.curdir else rel)

            def get_cache_path(self):
                return self._cache_path

            @classmethod
            def from_function(cls, py_func, py_file):
                loc = super().from_function(py_func, py_file)
                if loc is not None and not SharedCacheLocator.pruned:
                    SharedCacheLocator.pruned = True
                    _prune_versions(loc._kernels, version, KEEP_VERSIONS)
                if (loc is not None and loc._own is not None
                        and loc._own not in SharedCacheLocator.pruned_folders):
                    SharedCacheLocator.pruned_folders.add(loc._own)
                    path = loc.get_cache_path()
                    _prune_versions(os.path.dirname(path), os.path.basename(path),
                                    KEEP_VERSIONS, prefix=os.path.basename(loc._own) + "-")
                return loc

        shared = [SharedCacheLocator]

    impl._locator_classes = [*map(package_locator, shared + bases), *impl._locator_classes]


def jit_enabled() -> bool:
    """Whether kernels run compiled (numba importable and ``NUMBA_DISABLE_JIT`` unset)."""
    if not HAVE_NUMBA:
        return False
    from numba.core import config

    return not config.DISABLE_JIT


class _Notice:
    """Whether this process has said :data:`COMPILE_NOTICE` (or must not say it)."""

    said = False


def silence_compile_notice() -> None:
    """This process does not say :data:`COMPILE_NOTICE`: a helper that compiles beside the
    process that says it (:func:`hydrocascade.batch.start_beside`)."""
    _Notice.said = True


def say_compile_notice() -> None:
    """Say :data:`COMPILE_NOTICE` on stderr now, unless this process has said it (or is a
    helper that must not): when numba starts compiling :data:`NOTICE_KERNEL`, or sooner,
    when a command knows that its cache is cold (:func:`hydrocascade.batch.start_beside`:
    the controller's kernels compile before the loop)."""
    if _Notice.said:
        return
    _Notice.said = True
    try:
        err = sys.stderr
        # on a terminal, a line of its own even if a progress bar is being drawn
        clear = "\r\x1b[2K" if err.isatty() else ""
        err.write(f"{clear}{COMPILE_NOTICE}\n")
        err.flush()
    except (AttributeError, OSError, ValueError):  # no stderr, or closed
        pass


def _install_compile_notice() -> None:
    """Say :data:`COMPILE_NOTICE` when numba starts compiling :data:`NOTICE_KERNEL`."""
    try:
        from numba.core import event
    except ImportError:  # pragma: no cover - numba without the event API: no notice
        return

    class CompileNotice(event.Listener):
        def on_start(self, ev) -> None:
            if _Notice.said:
                return
            fn = getattr((ev.data or {}).get("dispatcher"), "py_func", None)
            if f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', '')}" \
                    == NOTICE_KERNEL:
                say_compile_notice()

        def on_end(self, ev) -> None:
            pass

    event.register("numba:compile", CompileNotice())


def _skip_blas_probe() -> None:
    """numba's first compile or cache load imports its array registries, and one of them
    (``numba.np.arraymath``) imports scipy.linalg, about 0.3 s, only to decide whether
    ``np.correlate`` and ``np.convolve`` may call BLAS. No kernel of this package uses
    them (nor any BLAS): the registry is imported here with that probe answered "no" (the
    two fall back to numba's own loops). Everything else is unchanged: ``np.dot`` and
    ``np.linalg`` in a kernel still find BLAS, and code that imports scipy gets it."""
    import sys

    key = "scipy.linalg.cython_blas"
    if "numba.np.arraymath" in sys.modules or key in sys.modules:
        return
    sys.modules[key] = None  # "import scipy.linalg.cython_blas" fails at once
    try:
        import numba.np.arraymath  # noqa: F401
    except ImportError:  # pragma: no cover - numba without this module: nothing to skip
        pass
    finally:
        if key in sys.modules and sys.modules[key] is None:
            del sys.modules[key]


if HAVE_NUMBA:
    _install_package_locators()
    _install_compile_notice()
    _skip_blas_probe()


def _compile(fn, **options):
    """``fn`` compiled in nopython mode with an on-disk cache and the package's options
    (identity without numba)."""
    if not HAVE_NUMBA:
        return fn
    return _njit(cache=True, nogil=True, fastmath=False, **options)(fn)


def jit(fn):
    """Compile ``fn`` in nopython mode with an on-disk cache (identity without numba), with
    numba's reference counting (stated, so that a call from a :func:`jit_hot` kernel, which
    would otherwise pass its own setting on, still compiles it with it)."""
    return _compile(fn, _nrt=True)


def jit_hot(fn):
    """As :func:`jit`, without numba's reference counting in the function: for a per-step
    kernel that allocates nothing and returns no array. Such a kernel only borrows the
    arrays of the records it is given (its caller holds them), so counting their
    references is pure cost: every record it unpacks would otherwise increment and
    decrement the count of each of its arrays, an atomic operation each, at every call."""
    return _compile(fn, _nrt=False)


def jit_inline(fn):
    """As :func:`jit`, and inlined into its callers by numba (its body, not a call): for a
    kernel that takes a large record, whose every array would otherwise be passed (and
    reference-counted) at each call."""
    return _compile(fn, inline="always")


# ------------------------------------------------------------- kernels as arguments
# A compiled function passed to another compiled function as an argument (the loop calls
# the controller's kernel this way) is typed by numba as ``types.Dispatcher(function)``,
# whose name holds the function's address: the caller's cache entry never matches in a new
# process, so the whole loop would be compiled again in every process (seconds). A
# KernelType names the function by module, qualified name and a stamp of its source
# instead, so the caller's cache entry is found again. Types are interned by name:
# an entry read back from the cache index resolves to the live type of the same name.

_KERNEL_TYPE = None


def _kernel_type_class():
    global _KERNEL_TYPE
    if _KERNEL_TYPE is not None:
        return _KERNEL_TYPE
    from numba.core import types
    from numba.core.datamodel import register_default
    from numba.core.datamodel.models import OpaqueModel
    from numba.core.extending import NativeValue, unbox

    class KernelType(types.Dispatcher):
        """A compiled kernel passed as an argument, typed by a stable name."""

        def __init__(self, dispatcher, name: str):
            if dispatcher is not None:
                self._store_object(dispatcher)
            else:  # read back from a cache index: resolves to the live type of this name
                self._wr = lambda: None
            types.Type.__init__(self, name)

        @property
        def key(self):
            return self.name

        def __eq__(self, other):
            return type(self) is type(other) and self.name == other.name

        def __hash__(self):
            return hash((type(self).__name__, self.name))

        def __reduce__(self):
            return (_kernel_type_from_name, (self.name,))

    register_default(KernelType)(OpaqueModel)

    @unbox(KernelType)
    def _unbox_kernel(typ, obj, c):
        return NativeValue(obj)

    _KERNEL_TYPE = KernelType
    return KernelType


def _kernel_type_from_name(name: str):
    return _kernel_type_class()(None, name)


class KernelArg:
    """A compiled kernel to pass to another compiled function as an argument (callable
    from Python as well). ``stamp``: what changes when its code does (a hash of its
    sources), part of the name numba types it by."""

    def __init__(self, dispatcher, stamp: str = ""):
        self.dispatcher = dispatcher
        f = dispatcher.py_func
        name = f"kernel({f.__module__}.{f.__qualname__}@{stamp})" if stamp else \
            f"kernel({f.__module__}.{f.__qualname__})"
        typ = _kernel_type_class()(dispatcher, name)
        if typ._wr() is None:  # an interned stub from a cache index: give it the function
            typ._store_object(dispatcher)
        self._numba_type_ = typ

    def __call__(self, *args):
        return self.dispatcher(*args)


def kernel_arg(fn, stamp: str = ""):
    """``fn`` (a compiled kernel) as an argument of another compiled function: a
    :class:`KernelArg` when kernels are compiled, the plain function otherwise."""
    if fn is None or not jit_enabled():
        return fn
    return KernelArg(fn, stamp)


def is_compiled_kernel(fn) -> bool:
    """Whether ``fn`` is a numba-compiled (nopython) function."""
    return hasattr(fn, "py_func") and hasattr(fn, "compile")


#: numba type of an argument by its :func:`_type_key` (:func:`argument_type`)
_TYPES: dict = {}
_TYPES_MAX = 256
_INT64 = (-(1 << 63), 1 << 63)


def _type_key(v):
    """What numba's ``typeof`` of ``v`` depends on, for numpy arrays, numbers and (named)
    tuples of them: the array's class, dtype, dimensions, layout, writability and alignment;
    the number's class (and whether an int fits int64); the tuple's class and items.
    ``None`` for anything else (typed afresh every time)."""
    t = type(v)
    if t is np.ndarray:
        f = v.flags
        return (t, v.dtype, v.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if t is float or t is bool:
        return t
    if t is int:
        return (t, _INT64[0] <= v < _INT64[1])
    if isinstance(v, tuple):
        items = []
        for x in v:
            k = _type_key(x)
            if k is None:
                return None
            items.append(k)
        return (t, tuple(items))
    if isinstance(v, np.generic):
        return (t, v.dtype)
    return None


def argument_type(fn, value):
    """numba's type of the argument ``value`` of the compiled ``fn``
    (``fn.typeof_pyval``), remembered by what it depends on (:func:`_type_key`): the
    records of a run hold a hundred arrays, which numba types in Python (about 2.5 ms for
    the cascade controller's), and every run of a process passes records of the same
    types. The same type as ``fn.typeof_pyval(value)``, always."""
    key = _type_key(value)
    if key is None:
        return fn.typeof_pyval(value)
    ty = _TYPES.get(key)
    if ty is None:
        ty = fn.typeof_pyval(value)
        if len(_TYPES) >= _TYPES_MAX:
            _TYPES.clear()
        _TYPES[key] = ty
    return ty


class Specialised:
    """``fn`` called through the entry point of its compilation for the types of the first
    call's arguments (loaded from the cache, or compiled, as a call would); every later
    call must pass arguments of those same types. A call through numba's dispatcher types
    every argument anew (for the loop's records, some hundred arrays: about 60 us a call,
    ``scripts/block_cost.py``), the entry point only unboxes them. Without numba (or for a
    plain function): ``fn`` itself."""

    __slots__ = ("fn", "_entry")

    def __init__(self, fn):
        self.fn = fn
        self._entry = None

    def __call__(self, *args):
        entry = self._entry
        if entry is None:
            fn = self.fn
            if is_compiled_kernel(fn) and jit_enabled():
                fn = fn.compile(tuple(argument_type(fn, a) for a in args))
            entry = self._entry = fn
        return entry(*args)


def variant(fn, tag: str, stamp: bytes = b""):
    """A separately cached compilation of the kernel ``fn`` (a function of this package):
    the same code under the name ``<name>__<tag>``, with its own cache index whose stamp
    adds ``stamp`` to the package's. The loop has one per controller module outside the
    package, so that a cache index never names types of a module another process has not
    imported."""
    import types as _pytypes

    py = getattr(fn, "py_func", fn)
    new = _pytypes.FunctionType(py.__code__, py.__globals__, py.__name__, py.__defaults__,
                                py.__closure__)
    new.__qualname__ = f"{py.__qualname__}__{tag}"
    new.__doc__ = py.__doc__
    new.__module__ = py.__module__
    new.__hydrocascade_stamp__ = stamp
    if not jit_enabled():
        return new
    # compiled as fn is (with or without reference counting), cached on its own
    options = {k: v for k, v in fn.targetoptions.items() if k != "nopython"}
    return _njit(cache=True, **options)(new)


def _kernel_shape(cfg) -> tuple:
    """What decides which kernel signatures a run of ``cfg`` compiles.

    A controller with a compiled form runs inside the compiled loop when the sensors are
    ideal; a controller without one, or any sensor model, is called from Python at each
    sample (a different loop signature, other kernels); each controller kind and each
    trajectory kind has kernels of its own.
    """
    from .sensors import Sensors

    ideal = Sensors(cfg.sensors, 1.0 / cfg.controller.rate, 1, 1).ideal
    return (cfg.controller.kind, cfg.trajectory.kind, bool(ideal))


def _run_kinds(configs, limit: int) -> dict:
    """The first configuration of each distinct :func:`_kernel_shape`, at most ``limit``."""
    from .config import Config

    if isinstance(configs, Config):
        configs = [configs]
    kinds: dict = {}
    for cfg in configs:
        try:
            key = _kernel_shape(cfg)
        except Exception:  # noqa: BLE001 - a bad configuration: its own run says why
            continue
        kinds.setdefault(key, cfg)
        if len(kinds) >= limit:
            break
    return kinds


#: :func:`_folder_digest` of a folder without kernels
_NO_KERNELS = hashlib.sha256().digest()


def _sources_digest() -> str:
    """SHA-256 over every module of the package (subpackages too) that defines kernels.

    A folder without kernels adds nothing, so that an installed copy, which carries the
    bundled models as a folder of data, and its source checkout have the same digest."""
    h = hashlib.sha256(_kernel_sources_digest())
    for root, dirs, _files in os.walk(_HERE):
        dirs[:] = sorted(d for d in dirs if not d.startswith((".", "__")))
        if root not in KERNEL_DIRS:  # those are in the package-wide digest already
            d = _folder_digest(root)
            if d != _NO_KERNELS:
                h.update(d)
    return h.hexdigest()


def _marker(kind: tuple, logs: bool = True) -> str | None:
    """The file that says a warm-up of ``kind`` compiled into the cache that runs load now
    (``logs``: with the log side's kernels; a warm-up with them covers runs without).

    It lives beside the compiled loop's cached index (wherever numba caches it) and is
    named after everything that invalidates the cache: the kernels' sources, numba's
    version, the CPU, and the kind of run. None if there is no such cache.
    """
    try:
        import llvmlite.binding as ll
        import numba

        from ._loop import run_steps

        path = run_steps.stats.cache_path
        cpu = (os.environ.get("NUMBA_CPU_NAME") or ll.get_host_cpu_name(),
               os.environ.get("NUMBA_CPU_FEATURES") or ll.get_host_cpu_features().flatten())
        key = repr((_sources_digest(), numba.__version__, cpu, kind)) + (
            "" if logs else ", without logs")
    except Exception:  # noqa: BLE001 - no cache to find: warm up every time
        return None
    if not path:
        return None
    return os.path.join(path, f"hydrocascade-warm-{hashlib.sha256(key.encode()).hexdigest()[:20]}")


def _is_warm(kind: tuple, logs: bool = True) -> bool:
    import glob

    for m in [_marker(kind)] + ([] if logs else [_marker(kind, logs=False)]):
        if m and os.path.isfile(m) and glob.glob(
                os.path.join(glob.escape(os.path.dirname(m)), "_loop.run_steps-*.nbi")):
            return True
    return False


def cold(configs, limit: int = 4, logs: bool = True) -> list:
    """The configurations among ``configs`` (one per kind of run) that :func:`warm_up` would
    compile for: those whose kinds have not been warmed up with this code, numba and CPU
    (``logs``: with the log side's kernels; empty when the kernels run as plain Python)."""
    if not jit_enabled():
        return []
    return [cfg for kind, cfg in _run_kinds(configs, limit).items()
            if not _is_warm(kind, logs)]


class _ValvesHeld:
    """A controller in plain Python that holds every valve at 0 V: the one
    :func:`warm_up_plant` and :func:`warm_up_logs` build their runs with, so that they
    compile no controller kernel."""

    def __init__(self, ctx):
        self._u = np.zeros(len(ctx.cylinder_names))

    def reset(self, t, meas):
        pass

    def update(self, t, meas):
        return self._u


def _held(cfg):
    """``cfg`` with its controller replaced by :class:`_ValvesHeld` (no kernel of its own)."""
    import dataclasses

    return dataclasses.replace(cfg, controller=dataclasses.replace(
        cfg.controller, kind=f"{__name__}:_ValvesHeld", params={}))


def warm_up_plant(configs, limit: int = 4) -> int:
    """Compile (or load) the compiled loop's kernels that do not depend on the controller,
    for the runs of ``configs``: the plant's step and its coupling to MuJoCo, the sensors'
    sample, the arm's mobility, the log row. One short run of each kind (at most
    ``limit``), built with a controller in plain Python and without logs: no controller
    kernel is compiled, and the loop it compiles besides is the one for a controller called
    from Python. A process beside :func:`warm_up` runs it on a cold cache
    (:func:`hydrocascade.batch.compiling_beside`) while that one compiles the controller's
    kernels, so that the loop's compile there finds these in the cache: their argument
    types are the same whatever the controller. Returns the number of runs; errors are
    left to the real runs."""
    if not jit_enabled():
        return 0
    from .sim import Simulation

    n = 0
    for cfg in _run_kinds(configs, limit).values():
        try:
            _shortened(Simulation(_held(cfg))).run([], pipeline=False, block_size=2)
        except Exception:  # noqa: BLE001 - the real run reports it
            continue
        n += 1
    return n


def warm_up_logs(configs, limit: int = 4) -> int:
    """Compile (or load) the kernels that take the log blocks of the runs of ``configs``
    (:meth:`hydrocascade.sim.Simulation.compile_log_kernels`: the envelope checks and the
    MCAP encoder), one run of each kind at most ``limit``, built with a controller in
    plain Python: no controller kernel and no loop is compiled. A process beside
    :func:`warm_up` runs it on a cold cache after :func:`warm_up_plant`
    (:func:`hydrocascade.batch.start_beside`), so that the first compile uses two cores.
    Returns the number of runs it compiled for; errors are left to the real runs."""
    if not jit_enabled():
        return 0
    from .sim import Simulation

    n = 0
    for cfg in _run_kinds(configs, limit).values():
        try:
            Simulation(_held(cfg)).compile_log_kernels()
        except Exception:  # noqa: BLE001 - the real run reports it
            continue
        n += 1
    return n


def warm_up(configs, limit: int = 4, load: bool = False, logs: bool = True) -> int:
    """Compile (or load from numba's cache) in this process every kernel the runs use.

    ``configs``: a Config or an iterable of them. For each distinct kind of run among them
    (at most ``limit``; :func:`cold`: not already warmed up, or every kind with ``load``,
    which loads the cached kernels into this process, as a pool does before it forks its
    workers), a short run: a few milliseconds simulated, logged to a temporary MCAP file
    (its encoder is a kernel too); then a marker beside the cache says so. ``logs``
    false: runs that write no logs, whose warm-up leaves the MCAP encoder out (its marker
    says so: the kind is not warm for runs with logs). Returns the number of warm-up
    runs (0 when the kernels run as plain Python). Errors are left to the real runs,
    which report them.

    The order of a cold kind's compile: the controller's kernels (building the run), the
    loop, which compiles every kernel it calls that is not in the cache, and the log
    side's at the end of the first block. A helper beside
    (:func:`hydrocascade.batch.start_beside`) compiles the loop's plant side meanwhile
    (:func:`warm_up_plant`, about as long as the controller's kernels on the paper's rig),
    then the log side, so that this process finds both in the cache.
    """
    if not jit_enabled():
        return 0
    from .model import check_reference_in_stroke
    from .sim import Simulation

    n = 0
    for kind, cfg in _run_kinds(configs, limit).items():
        if not load and _is_warm(kind, logs):
            continue
        try:
            sim = Simulation(cfg)
            # the stroke check of every run written to a directory (run_to_directory), and
            # its kernels, which the gain note after the run calls too
            check_reference_in_stroke(sim.arm, cfg, sim.trajectory)
            sim = _shortened(sim)
            if not logs:
                sim.run([], pipeline=False, block_size=2)
            else:
                with sim.scratch_mcap() as rec:
                    sim.run([rec], pipeline=False, block_size=2)
        except Exception:  # noqa: BLE001 - the real run reports it
            continue
        n += 1
        _mark_warm(kind, logs)
    return n


def _shortened(sim):
    """``sim`` cut to what a warm-up runs: two controller samples and two log rows at least,
    so that every kernel is called."""
    sim.n_steps = min(sim.n_steps, max(2 * sim.ctrl_every, 2 * sim.log_every, 16))
    return sim


def _mark_warm(kind: tuple, logs: bool) -> None:
    """Write the marker of ``kind`` (:func:`_marker`): its runs (with ``logs``: logs
    included) find every kernel in the cache."""
    m = _marker(kind, logs)
    if m:
        try:
            with open(m, "w", encoding="utf-8") as f:
                f.write(f"{kind!r}\n")
        except OSError:
            pass
