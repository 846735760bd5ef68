"""Generated C for affine arithmetic, the compiler cache, and the thread pool.

The C follows the soundness model of :mod:`dob_design.rigorous.affine` operation by operation
(compiled with ``-ffp-contract=off``, no fast-math).  Libraries are cached in a private per-user
directory by the hash of their source, compiler and flags; a failed build is recorded in
:data:`BUILD_LOG`.  The pool only ever partitions independent per-box work: results do not
depend on the number of threads (``DOB_DESIGN_THREADS``, default min(4, cores)).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import math
import os
import shutil
import stat
import subprocess
import tempfile

try:  # POSIX
    import fcntl
except ImportError:  # elsewhere each process builds what it needs
    fcntl = None

__all__ = ["build_library", "cache_dir", "BUILD_LOG", "c_source", "pool", "threads", "split_runs",
           "reset_pool", "DOUBLE_P", "INT_P", "as_double_p"]

_C_HELPERS = r"""
#include <math.h>
#include <string.h>
#define NF (D + 2)
static const double U2 = 0x1p-52, U8 = 0x1p-50, RU = 1.0 + 0x1p-46, TA = 1e-300;
static const double LREL = 4e-15, LABS = 1e-300;
static inline double ru(double x) { return x * RU + TA; }
static inline double slin(const double *a) { double s = 0; for (int i = 0; i < D; i++) s += fabs(a[1 + i]); return s; }
static inline void aa_add(double *z, const double *a, const double *b) {
  double t[NF]; t[0] = a[0] + b[0]; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] + b[i]; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] + b[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_sub(double *z, const double *a, const double *b) {
  double t[NF]; t[0] = a[0] - b[0]; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] - b[i]; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] + b[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_neg(double *z, const double *a) {
  double t[NF]; for (int i = 0; i <= D; i++) t[i] = -a[i]; t[D + 1] = a[D + 1]; memcpy(z, t, sizeof t); }
static inline void aa_twice(double *z, const double *a) {
  double t[NF]; for (int i = 0; i < NF; i++) t[i] = 2.0 * a[i]; memcpy(z, t, sizeof t); }
static inline void aa_mulc(double *z, const double *a, double k) {
  double t[NF]; t[0] = a[0] * k; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] * k; s += fabs(t[i]); }
  t[D + 1] = ru(fabs(k) * a[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_divc(double *z, const double *a, double k) {
  double t[NF]; t[0] = a[0] / k; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] / k; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] / fabs(k) + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_mul(double *z, const double *a, const double *b) {
  double t[NF]; double sa = slin(a), sb = slin(b), aa = fabs(a[0]), ab = fabs(b[0]);
  t[0] = a[0] * b[0];
  for (int i = 1; i <= D; i++) t[i] = a[0] * b[i] + b[0] * a[i];
  t[D + 1] = ru(aa * b[D + 1] + ab * a[D + 1] + (sa + a[D + 1]) * (sb + b[D + 1])
                + U2 * (fabs(t[0]) + aa * sb + ab * sa));
  memcpy(z, t, sizeof t); }
static inline void aa_sq(double *z, const double *a) {
  double t[NF]; double R = slin(a) + a[D + 1]; double h = 0.5 * R * R, s = 0;
  t[0] = a[0] * a[0] + h;
  for (int i = 1; i <= D; i++) { t[i] = (2.0 * a[0]) * a[i]; s += fabs(t[i]); }
  t[D + 1] = ru(2.0 * fabs(a[0]) * a[D + 1] + h + U2 * (fabs(t[0]) + h + s));
  memcpy(z, t, sizeof t); }
static inline void aa_inv(double *z, const double *a) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double m = fabs(x0) - R; m = m - fabs(m) * U8 - TA;
  int bad = !(m > 0);
  double s = 1.0 / x0, k = -(s * s);
  double rem = ru(R * R / (x0 * x0 * (bad ? 1.0 : m))), remh = 0.5 * rem;
  t[0] = s + (x0 > 0 ? remh : -remh);
  for (int i = 1; i <= D; i++) t[i] = k * a[i];
  double ak = fabs(k);
  t[D + 1] = ru(ak * a[D + 1] + remh + U8 * (fabs(s) + fabs(t[0]) + remh + ak * (sa + a[D + 1])));
  if (bad) t[D + 1] = INFINITY;
  memcpy(z, t, sizeof t); }
static inline void aa_div(double *z, const double *a, const double *b) {
  double t[NF]; aa_inv(t, b); aa_mul(z, a, t); }
static inline void aa_sqrt(double *z, const double *a) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double m = x0 - R; m = m - fabs(m) * U8 - TA;
  int bad = !(m > 0);
  double s = sqrt(bad ? 1.0 : x0), k = 0.5 / s, mm = bad ? 1.0 : m;
  double rem = ru(R * R / (8.0 * mm * sqrt(mm))), remh = 0.5 * rem;
  t[0] = s - remh;
  for (int i = 1; i <= D; i++) t[i] = k * a[i];
  t[D + 1] = ru(k * a[D + 1] + remh + U8 * (s + fabs(t[0]) + remh + k * (sa + a[D + 1])));
  if (bad) t[D + 1] = INFINITY;
  memcpy(z, t, sizeof t); }
static inline void aa_trig(double *z, const double *a, int cosine) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double s0 = sin(x0), c0 = cos(x0);
  double v0 = cosine ? c0 : s0, d0 = cosine ? -s0 : c0;
  double M2 = fmin(1.0, fabs(v0) + R + 2 * LREL);
  double rem = ru(0.5 * R * R * M2), s = 0, ad = fabs(d0);
  t[0] = v0;
  for (int i = 1; i <= D; i++) { t[i] = d0 * a[i]; s += fabs(t[i]); }
  t[D + 1] = ru(ad * a[D + 1] + rem + LREL * fabs(v0) + LABS + (LREL * ad + LABS) * (sa + a[D + 1])
                + U2 * s);
  if (!(sa * (1 + U2) + t[D + 1] <= 2.0)) { for (int i = 0; i <= D; i++) t[i] = 0.0; t[D + 1] = 1.0; }
  memcpy(z, t, sizeof t); }
"""


def c_source(ops, name, d, sz_w, n_out):
    """Straight-line C for one SX function: forms of the outputs over N boxes.

    ``C``, ``R``: (d, N) centres and radii (column k is box k); ``out``: (N, n_out, d + 2).
    """
    lines = [f"#define D {d}", _C_HELPERS,
             f"void {name}(long N, const double *C, const double *R, double *out) {{",
             f"  double w[{max(1, sz_w)}][NF];",
             "  for (long k = 0; k < N; k++) {",
             f"    double *o = out + k * {n_out} * NF;"]
    for op in ops:
        kind, w = op[0], op[1]
        if kind == "out":
            lines.append(f"    memcpy(o + {op[2]} * NF, w[{op[3]}], sizeof w[0]);")
        elif kind == "in":
            j = op[3]
            lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][0] = C[{j} * N + k]; "
                         f"w[{w}][{1 + j}] = R[{j} * N + k];")
        elif kind == "const":
            c = op[2]
            if math.isfinite(c):
                lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][0] = {c!r};")
            else:
                lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][D + 1] = INFINITY;")
        elif kind == "copy":
            lines.append(f"    memcpy(w[{w}], w[{op[2]}], sizeof w[0]);")
        elif kind in ("mulc", "divc"):
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}], {op[3]!r});")
        elif kind in ("add", "sub", "mul", "div"):
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}], w[{op[3]}]);")
        elif kind in ("sin", "cos"):
            lines.append(f"    aa_trig(w[{w}], w[{op[2]}], {1 if kind == 'cos' else 0});")
        else:
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}]);")
    lines += ["  }", "}"]
    return "\n".join(lines) + "\n"

#: the compiler flags of every generated library (strict IEEE double arithmetic: no
#: contraction to fused multiply-adds, no fast-math reassociation, so that every optimisation
#: level computes the same numbers)
CFLAGS = ["-O2", "-std=gnu11", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math",
           "-fno-unsafe-math-optimizations"]
#: sources longer than this (characters) are compiled at -O1: they build in about half the
#: time of -O2 and run as fast (gcc 12, the planar 3-link's second-order J, 520 kB of C: 11.1 s
#: and 0.42 GB against 22.9 s and 1.9 GB, and the stage that runs it 4.5 s against 5.6 s);
#: below it -O2 costs a few seconds at most (the 3-link's forms of g, 111 kB: 4.1 s against 2.6 s)
MEDIUM_SOURCE = 200_000
#: sources longer than this (characters) are compiled at -O0: measured on the UR5 example's
#: kappa2 evaluator in the inertia metric (77,000 operations, 2.9 MB of C) on 2 loaded cores,
#: -O0 builds in 77 s and evaluates 2.2 times faster than the numpy fallback, while -O1 and
#: -O2 (also with -fno-inline) ran past 15 minutes and the build's time limit
LARGE_SOURCE = 1_000_000


def flags_for(source: str) -> list:
    """The compiler flags for ``source``: -O2, -O1 above MEDIUM_SOURCE characters, -O0 above
    LARGE_SOURCE."""
    n = len(source)
    level = "-O0" if n > LARGE_SOURCE else "-O1" if n > MEDIUM_SOURCE else CFLAGS[0]
    return [level, *CFLAGS[1:]]

#: the libraries loaded in this process, by key (source, compiler and flags), None where none
#: could be built
LOADED: dict = {}
#: what happened to each generated library, by tag: "compiled", "cached" or why none was
#: built ("no C compiler", "compile failed: ...", "cache ... not private: ...")
BUILD_LOG: dict = {}


def _compiler():
    if os.environ.get("DOB_DESIGN_NO_CC"):
        return None
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


#: version banners asked of each compiler, by (path, size, modification time) of its file
_VERSIONS: dict = {}


def _compiler_version(cc: str) -> str:
    """The compiler's own version banner (part of the cache key: a new compiler rebuilds).
    Asked once per process and compiler file (a replaced file is asked again): a kappa2 search
    builds several libraries, and each ``cc --version`` is a process of its own."""
    try:
        st = os.stat(cc)
        key = (cc, st.st_size, st.st_mtime_ns)
    except OSError:
        key = None
    if key is not None and key in _VERSIONS:
        return _VERSIONS[key]
    try:
        r = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        out = r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    if key is not None:
        _VERSIONS[key] = out
    return out


def cache_dir() -> str:
    """The private per-user directory of compiled libraries.

    ``DOB_DESIGN_CACHE``, else ``$XDG_CACHE_HOME/dob-design/cc``, else ``~/.cache/dob-design/cc``;
    created with mode 0700.  It must be a real directory (no symlink) owned by this user and
    closed to group and others, else :class:`OSError` says why: code that computes a certified
    bound is never loaded from a place another user could write to.
    """
    base = os.environ.get("DOB_DESIGN_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "dob-design", "cc")
    os.makedirs(base, mode=0o700, exist_ok=True)
    _check_private(base, directory=True)
    return base


def _check_private(path: str, directory: bool) -> None:
    st = os.lstat(path)
    kind = "directory" if directory else "file"
    if stat.S_ISLNK(st.st_mode):
        raise OSError(f"cache {kind} {path} is a symbolic link")
    if directory != stat.S_ISDIR(st.st_mode):
        raise OSError(f"cache {kind} {path} is not a {kind}")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise OSError(f"cache {kind} {path} is owned by uid {st.st_uid}, not by this user")
    if st.st_mode & (0o077 if directory else 0o022):
        raise OSError(f"cache {kind} {path} has mode {stat.S_IMODE(st.st_mode):o}: "
                      "group or others may write to it")


def build_library(source: str, tag: str):
    """Compile ``source`` into a shared library (cached by content) and load it.

    The cache key hashes the source, the compiler's path and version banner and the flags;
    libraries live in :func:`cache_dir`, whose ownership and mode are checked before every load.
    None when no C compiler is available, compilation fails, the cache is not private or
    DOB_DESIGN_NO_CC is set; the callers then use the numpy implementation of the same
    arithmetic, and :data:`BUILD_LOG` records why (certificates name the fallback).
    """
    cc = _compiler()
    if cc is None:
        BUILD_LOG[tag] = "no C compiler (DOB_DESIGN_NO_CC or none on PATH)"
        return None
    flags = flags_for(source)
    key = hashlib.sha256("\0".join([source, cc, _compiler_version(cc), *flags])
                         .encode()).hexdigest()[:32]
    if key in LOADED:
        return LOADED[key]
    lib = None
    try:
        base = cache_dir()
        so = os.path.join(base, f"{tag}_{key}.so")
        with _build_lock(so):
            status = _build(source, cc, flags, base, so, tag)
        _check_private(so, directory=False)
        lib = ctypes.CDLL(so)
        BUILD_LOG[tag] = status
    except (OSError, subprocess.SubprocessError) as err:
        BUILD_LOG[tag] = f"numpy fallback: {err}"
        lib = None
    LOADED[key] = lib
    return lib


@contextlib.contextmanager
def _build_lock(so: str):
    """An exclusive lock on ``so``'s build (a ``.lock`` file beside it in the private cache):
    processes that need the same library at once (the suite's, forked tasks, two tunes) build
    it once; the others wait for it and load it.  (Without ``fcntl``: no lock.)"""
    if fcntl is None:
        yield
        return
    fd = os.open(so + ".lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _build(source: str, cc: str, flags: list, base: str, so: str, tag: str) -> str:
    """Compile ``source`` into ``so`` unless it is there: "compiled" or "cached"."""
    if os.path.exists(so):
        return "cached"
    with tempfile.TemporaryDirectory(dir=base) as tmp:
        src = os.path.join(tmp, f"{tag}.c")
        with open(src, "w") as fh:
            fh.write(source)
        out = os.path.join(tmp, f"{tag}.so")
        r = subprocess.run([cc, *flags, src, "-o", out, "-lm"], capture_output=True,
                           text=True, timeout=600)
        if r.returncode != 0:
            first = (r.stderr.strip().splitlines() or ["(no message)"])[0]
            raise OSError(f"compile failed ({cc} exit {r.returncode}): {first}")
        os.chmod(out, 0o700)
        os.replace(out, so)
    return "compiled"


#: the ctypes type of a double array argument of a generated kernel
DOUBLE_P = ctypes.POINTER(ctypes.c_double)
#: the ctypes type of an int array argument
INT_P = ctypes.POINTER(ctypes.c_int)


def as_double_p(a):
    """A contiguous float64 array as a kernel's double array argument."""
    return a.ctypes.data_as(DOUBLE_P)


_POOL = None


def content_key(*functions) -> str:
    """A key of CasADi functions by content: the hash of their serialisations (equal keys,
    the same expressions, operation for operation)."""
    return hashlib.sha256("\0".join(f.serialize() for f in functions).encode()).hexdigest()


def memo(store: dict, key, make, limit: int = 64):
    """``store[key]``, made by ``make()`` the first time: a cache for the life of this
    process, emptied when it reaches ``limit`` entries."""
    if key not in store:
        if len(store) >= limit:
            store.clear()
        store[key] = make()
    return store[key]


def count_from_env(name: str) -> int:
    """A worker count: the environment variable ``name`` if it holds an integer (at least 1),
    else min(4, cores)."""
    v = os.environ.get(name)
    if v:
        try:
            return max(1, int(v))
        except ValueError:
            pass
    return max(1, min(4, os.cpu_count() or 1))


def threads() -> int:
    """Worker threads for per-box work: ``DOB_DESIGN_THREADS`` or min(4, cores)."""
    return count_from_env("DOB_DESIGN_THREADS")


def pool():
    """The shared thread pool (created on first use with :func:`threads` workers)."""
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor
        _POOL = ThreadPoolExecutor(max_workers=threads())
    return _POOL


def reset_pool() -> None:
    """Forget the thread pool (in a forked child, whose copy has no threads)."""
    global _POOL
    _POOL = None


def split_runs(run, N: int, min_chunk: int = 256):
    """Call ``run(a, b)`` on contiguous slices covering range(N), over the pool's threads.

    The slices are independent per-box work, so the result does not depend on their number."""
    parts = min(threads(), max(1, N // min_chunk))
    if parts <= 1:
        if N:
            run(0, N)
        return
    cuts = [N * i // parts for i in range(parts + 1)]
    list(pool().map(lambda i: run(cuts[i], cuts[i + 1]), range(parts)))
