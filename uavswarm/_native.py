"""Optional C kernels of the package: compiled on first use with the system compiler and cached.

Three parts of uavswarm have a C twin of a PyTorch reference, bit for bit the same results: the
observations (:mod:`uavswarm.scenario.native`), the Reward-TD sampler's rank/draw engine
(:mod:`uavswarm.replay._order`) and the networks' egocentric input columns
(:mod:`uavswarm.maddpg.ego_native`). Each builds its one-file C source here: with ``cc`` (or
``$CC``) into ``$XDG_CACHE_HOME/uavswarm`` (default ``~/.cache/uavswarm``; a per-user folder of
the temporary directory where that is not writable), under a name that hashes the source and
the command, loaded with :mod:`ctypes`. A :class:`Kernel` tries the build once per process; if
it fails it warns once (``RuntimeWarning``) and its users run their PyTorch code. The
environment variable ``UAVSWARM_NATIVE=0`` (or ``false``, ``no``, ``off``) disables every kernel.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path
from typing import Callable

__all__ = ["FLAGS", "Kernel", "build_library", "cache_dirs", "compile_library", "enabled"]

# -ffp-contract=off: no fused multiply-adds, so float results round like PyTorch's separate ops.
FLAGS = ("-O3", "-shared", "-fPIC", "-ffp-contract=off", "-fno-math-errno", "-std=c99")


def enabled() -> bool:
    """Whether ``UAVSWARM_NATIVE`` allows the kernels (anything but ``0``, ``false``, ``no``, ``off``).

    Examples:
        >>> isinstance(enabled(), bool)
        True
    """
    return os.environ.get("UAVSWARM_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


def cache_dirs() -> list[Path]:
    """Where built kernels are kept: the user's cache, then (if that is not writable) a per-user
    folder in the temporary directory."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    user = os.getuid() if hasattr(os, "getuid") else "user"
    return [Path(root) / "uavswarm", Path(tempfile.gettempdir()) / f"uavswarm-{user}"]


def compile_library(command: list[str], source: Path, target: Path) -> None:
    """Compile ``source`` with ``command`` into the shared library ``target``.

    The library is written under a temporary name and renamed, so that concurrent processes
    never load a partial file.

    Raises:
        RuntimeError: the compiler failed (its first 500 characters of stderr in the message).
        PermissionError: ``target``'s folder is not writable.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        done = subprocess.run([*command, str(source), "-o", tmp, "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{command[0]} failed: {done.stderr.strip()[:500]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def build_library(
    source: Path,
    name: str,
    flags: tuple[str, ...] = FLAGS,
    compile: Callable[[list[str], Path], None] | None = None,
) -> ctypes.CDLL:
    """Compile ``source`` (unless a build of this source and command is cached) and load it.

    Args:
        source: the C file.
        name: stem of the cached library's file name (``{name}-{hash}.so``).
        flags: compiler flags.
        compile: ``compile(command, target)`` builds the library (default: :func:`compile_library`
            of ``source``).

    Returns:
        The loaded library.

    Raises:
        RuntimeError: no compiler, or the compiler failed.

    Examples:
        >>> import uavswarm.scenario.native as native
        >>> try:
        ...     lib = build_library(native._SOURCE, "native_observe")
        ... except RuntimeError:  # no C compiler on this machine
        ...     lib = None
        >>> lib is None or hasattr(lib, "uavswarm_observe")
        True
    """
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if not cc:
        raise RuntimeError("no C compiler found (set CC or install cc)")
    if compile is None:
        def compile(command: list[str], target: Path) -> None:
            compile_library(command, source, target)
    command = [*shlex.split(cc), *flags]  # CC may carry flags of its own ("gcc -m64")
    tag = hashlib.sha256(Path(source).read_bytes() + " ".join(command).encode()).hexdigest()[:16]
    targets = [folder / f"{name}-{tag}.so" for folder in cache_dirs()]
    target = next((t for t in targets if t.exists()), None)
    if target is None:
        target = targets[0]
        try:
            compile(command, target)
        except PermissionError:  # a read-only cache: the temporary directory instead
            target = targets[1]
            compile(command, target)
    return ctypes.CDLL(str(target))


class Kernel:
    """One C source, built and loaded at most once per process, with one warning if it fails.

    Args:
        build: returns the loaded library (typically :func:`build_library` plus the
            ``argtypes``/``restype`` of its functions); raises ``RuntimeError`` or ``OSError``.
        description: what the kernel is, for the warning ("the C observation kernel").

    Examples:
        >>> def fail():
        ...     raise RuntimeError("cc failed")
        >>> k = Kernel(fail, "a test kernel")
        >>> import warnings
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("ignore")
        ...     k.load() is None, k.error
        (True, 'cc failed')
    """

    def __init__(self, build: Callable[[], ctypes.CDLL], description: str) -> None:
        self._build = build
        self.description = description
        self._lib: ctypes.CDLL | None = None
        self.error: str | None = None
        self._tried = False
        self._lock = threading.Lock()

    def load(self) -> ctypes.CDLL | None:
        """The library, building it on the first call; ``None`` if that failed (warned once)."""
        if self._tried:
            return self._lib
        with self._lock:
            if not self._tried:
                try:
                    self._lib = self._build()
                except (OSError, RuntimeError) as exc:
                    self.error = str(exc)
                    warnings.warn(f"uavswarm: {self.description} is unavailable, using PyTorch ({self.error})",
                                  RuntimeWarning, stacklevel=3)
                self._tried = True
        return self._lib

    def available(self) -> bool:
        """Whether the kernel is enabled and built (building it now if it was not tried yet)."""
        return enabled() and self.load() is not None
