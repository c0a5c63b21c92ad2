"""Atomic, code-free checkpoints for training runs (SPEC §6).

A checkpoint is a directory ``<root>/ckpt_<step>/`` holding ``state.pt`` (tensors and plain
containers only: networks, optimisers, RNG states, counters — written with ``torch.save`` and
read back with ``torch.load(weights_only=True)``) and, optionally, ``buffer/`` (a TorchRL replay
buffer's storage, sampler and writer as TorchRL's own JSON + memory-map dumps). It is built in
a temporary sibling directory, every file is fsynced, and it becomes visible through one
``os.replace``; the ``LATEST`` pointer is itself replaced atomically afterwards. A process
killed mid-save therefore leaves the previous checkpoint and pointer untouched.

Loading never executes code from disk: ``state.pt`` goes through ``weights_only=True`` (a
pickle that would build arbitrary objects is refused with :class:`CheckpointError`), and the
buffer folder may only contain ``.json`` and ``.memmap`` files and ``.pt`` files that
themselves pass ``weights_only=True`` (the Reward-TD sampler's state) — TorchRL's loaders would
unpickle a ``prefetch.pkl``/``pickle.pkl``, so any other file makes the checkpoint refused
(:class:`UnsafeCheckpointError`). Used by :mod:`uavswarm.maddpg.trainer` and the meta-trainer.

Resuming takes :meth:`CheckpointManager.latest_readable`: the newest checkpoint that can be
read, skipping newer unreadable ones (truncated, half-deleted) with a one-line warning each. An
unsafe checkpoint is not skipped: it stops the resume, since someone has written code into the
run's folder.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

__all__ = [
    "CheckpointError",
    "UnsafeCheckpointError",
    "CheckpointManager",
    "atomic_save",
    "safe_load",
    "get_rng_state",
    "set_rng_state",
    "dump_buffer",
    "check_buffer",
    "load_buffer",
    "tensordict_to_plain",
    "tensordict_from_plain",
]

_ALLOWED_BUFFER_SUFFIXES = {".json", ".memmap"}


_log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or contains something other than plain data."""


class UnsafeCheckpointError(CheckpointError):
    """A checkpoint holds something other than plain data, which could execute code: refused,
    and never skipped over silently (see :meth:`CheckpointManager.latest_readable`)."""


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save(obj, path)`` atomically: temp file in the same dir, fsync, ``os.replace``.

    Args:
        obj: tensors, numbers, strings and containers of them (what ``weights_only`` loads).
        path: destination file.

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> atomic_save({"x": torch.ones(2)}, os.path.join(d, "s.pt"))
        >>> safe_load(os.path.join(d, "s.pt"))["x"]
        tensor([1., 1.])
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def safe_load(path: str | Path, map_location: str | torch.device | None = None) -> Any:
    """Load a file written by :func:`atomic_save` without ever running code from it.

    Raises:
        CheckpointError: the file is missing or cannot be read (e.g. truncated).
        UnsafeCheckpointError: the plain-data unpickler refuses it: it references anything
            but tensors and plain containers (e.g. a tampered file whose unpickling would call
            a function), or is a pickle of a form ``torch.save`` does not write.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint file {str(path)!r} does not exist")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        raise UnsafeCheckpointError(
            f"refusing to load {str(path)!r}: it contains objects other than tensors and plain "
            f"containers, which could execute code ({_first_line(err)})"
        ) from None
    except Exception as err:  # noqa: BLE001 - a truncated or garbled file fails in many ways
        raise CheckpointError(f"cannot read checkpoint {str(path)!r}: {_first_line(err)}") from None


# ---------------------------------------------------------------------------- RNG states
def get_rng_state() -> dict:
    """torch (CPU and every CUDA device), numpy and Python ``random`` states as plain data."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(np_state[0]),
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": _py_state_to_plain(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping) -> None:
    """Inverse of :func:`get_rng_state`."""
    torch.set_rng_state(state["torch"])
    npst = state["numpy"]
    np.random.set_state(
        (npst["kind"], npst["keys"].numpy().astype(np.uint32), npst["pos"], npst["has_gauss"], npst["cached_gaussian"])
    )
    random.setstate(_py_state_from_plain(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _py_state_to_plain(st):
    version, internal, gauss = st
    return {"version": version, "internal": torch.tensor(internal, dtype=torch.int64), "gauss": gauss}


def _py_state_from_plain(d):
    return (d["version"], tuple(int(x) for x in d["internal"].tolist()), d["gauss"])


# ---------------------------------------------------------------------------- tensordicts
def tensordict_to_plain(td) -> dict:
    """A (nested) TensorDict as plain containers of tensors, loadable with ``weights_only``.

    Keeps every leaf and the batch size of every sub-tensordict (``TensorDict.state_dict``
    cannot be loaded into a tensordict that lacks the keys).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"a": TensorDict({"b": torch.zeros(3, 2)}, [3, 2])}, [3])
        >>> tensordict_from_plain(tensordict_to_plain(td))["a"].batch_size
        torch.Size([3, 2])
    """
    from tensordict import TensorDictBase

    sizes = {"": list(td.batch_size)}
    keys, values = [], []
    for key, value in td.items(include_nested=True):
        key = (key,) if isinstance(key, str) else tuple(key)
        if isinstance(value, TensorDictBase):
            sizes["/".join(key)] = list(value.batch_size)
        else:
            keys.append(list(key))
            values.append(value.detach().cpu().clone())
    return {"batch_sizes": sizes, "keys": keys, "values": values}


def tensordict_from_plain(plain: Mapping, device=None):
    """Inverse of :func:`tensordict_to_plain`."""
    from tensordict import TensorDict

    sizes = plain["batch_sizes"]
    td = TensorDict(batch_size=sizes[""], device=device)
    for sub in sorted((k for k in sizes if k), key=lambda k: k.count("/")):
        td.set(tuple(sub.split("/")), TensorDict(batch_size=sizes[sub], device=device))
    for key, value in zip(plain["keys"], plain["values"]):
        td.set(tuple(key), value.to(device) if device is not None else value)
    return td


# ---------------------------------------------------------------------------- replay buffers
def dump_buffer(buffer, path: str | Path) -> None:
    """Write a TorchRL replay buffer's storage, sampler and writer with their ``dumps``.

    Transforms are not saved (the trainer's buffers have none).
    """
    path = Path(path)
    for name in ("storage", "sampler", "writer"):
        (path / name).mkdir(parents=True, exist_ok=True)
        getattr(buffer, name).dumps(path / name)


def check_buffer(path: str | Path) -> None:
    """Check what :func:`dump_buffer` wrote without loading it into a buffer: only ``.json``
    (which must parse), ``.memmap`` and plain-data ``.pt`` files, and the three folders.

    Raises:
        UnsafeCheckpointError: a file that is not ``.json`` / ``.memmap`` or a ``.pt`` that is
            not plain data.
        CheckpointError: a missing folder, or a file that cannot be read.
    """
    path = Path(path)
    for file in path.rglob("*"):
        if not file.is_file():
            continue
        if file.suffix == ".pt":
            # e.g. the Reward-TD sampler's state: accepted only if it is plain data, so that
            # whichever loader reads it afterwards cannot run code from it.
            safe_load(file)
        elif file.suffix == ".json":
            try:
                json.loads(file.read_text())
            except (ValueError, OSError) as err:
                raise CheckpointError(f"cannot read replay buffer file {str(file)!r}: {_first_line(err)}") from None
        elif file.suffix not in _ALLOWED_BUFFER_SUFFIXES:
            raise UnsafeCheckpointError(
                f"refusing to load replay buffer {str(path)!r}: unexpected file {str(file.relative_to(path))!r} "
                "(only .json, .memmap and plain-data .pt files are accepted; pickles could execute code)"
            )
    for name in ("storage", "sampler", "writer"):
        if not (path / name).is_dir():
            raise CheckpointError(f"replay buffer checkpoint {str(path)!r} lacks its {name!r} folder")


def load_buffer(buffer, path: str | Path) -> None:
    """Restore what :func:`dump_buffer` wrote, refusing anything that could hold code.

    Raises:
        UnsafeCheckpointError: the folder holds a file that is not ``.json`` / ``.memmap`` or a
            ``.pt`` that is not plain data.
        CheckpointError: a folder is missing or a file cannot be read.
    """
    path = Path(path)
    check_buffer(path)
    buffer.storage.loads(path / "storage")
    buffer.sampler.loads(path / "sampler")
    buffer.writer.loads(path / "writer")


def _fsync_tree(path: Path) -> None:
    for file in path.rglob("*"):
        if file.is_file():
            with open(file, "rb") as f:
                os.fsync(f.fileno())
    for folder in sorted({p.parent for p in path.rglob("*")} | {path}, key=lambda p: len(p.parts), reverse=True):
        _fsync_dir(folder)


# ---------------------------------------------------------------------------- manager
class CheckpointManager:
    """Numbered, atomically published checkpoints in one folder, keeping the newest ``keep``.

    Args:
        root: the folder (created on first save).
        keep: number of complete checkpoints to keep.

    Examples:
        >>> import tempfile
        >>> mgr = CheckpointManager(tempfile.mkdtemp())
        >>> _ = mgr.save({"step": 3, "w": torch.zeros(2)}, step=3)
        >>> mgr.load()["state"]["step"]
        3
    """

    POINTER = "LATEST"

    def __init__(self, root: str | Path, keep: int = 2) -> None:
        if keep < 1:
            raise ValueError(f"keep={keep} must be >= 1")
        self.root = Path(root)
        self.keep = keep

    def _name(self, step: int) -> str:
        return f"ckpt_{step:010d}"

    def save(self, state: Mapping, *, step: int, buffer=None, name: str | None = None) -> Path:
        """Write ``state`` (and ``buffer``) as checkpoint ``step``; publish it atomically.

        Args:
            state: plain data (tensors, numbers, strings, containers).
            step: the step number naming the folder ``ckpt_<step>``.
            buffer: a TorchRL replay buffer to dump alongside.
            name: a folder name to use instead of ``ckpt_<step>`` (not pruned).

        Returns:
            The checkpoint's folder.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        final = self.root / (name or self._name(step))
        tmp = self.root / f".{final.name}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        with open(tmp / "state.pt", "wb") as f:
            torch.save(dict(state), f)
        if buffer is not None:
            dump_buffer(buffer, tmp / "buffer")
        _fsync_tree(tmp)
        if final.exists():  # re-saving the same step (e.g. after a resume): replace it
            trash = self.root / f".{final.name}.old-{os.getpid()}"
            os.replace(final, trash)
            os.replace(tmp, final)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(self.root)
        pointer_tmp = self.root / f".{self.POINTER}.tmp-{os.getpid()}"
        with open(pointer_tmp, "w") as f:
            f.write(final.name + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(pointer_tmp, self.root / self.POINTER)
        _fsync_dir(self.root)
        self._prune()
        return final

    def _prune(self) -> None:
        done = sorted(p for p in self.root.glob("ckpt_*") if p.is_dir())
        for old in done[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
        for stale in self.root.glob(".ckpt_*"):  # leftovers of killed saves
            if not stale.name.endswith(f"-{os.getpid()}"):
                shutil.rmtree(stale, ignore_errors=True)

    def latest(self) -> Path | None:
        """The newest published checkpoint folder, or ``None`` (whether readable or not)."""
        pointer = self.root / self.POINTER
        if not pointer.is_file():
            return None
        try:
            path = self.root / pointer.read_text().strip()
        except (OSError, UnicodeDecodeError):
            return None
        return path if path.is_dir() and path != self.root else None

    def checkpoints(self) -> list[Path]:
        """Every published checkpoint folder, newest first: the one ``LATEST`` names, then the
        other ``ckpt_<step>`` folders by step, highest first."""
        found = sorted((p for p in self.root.glob("ckpt_*") if p.is_dir()), reverse=True)
        latest = self.latest()
        return ([latest] if latest is not None else []) + [p for p in found if p != latest]

    @staticmethod
    def check(path: str | Path) -> None:
        """Read checkpoint ``path`` through without keeping it: its ``state.pt`` must load as
        plain data and its ``buffer/`` (if any) pass :func:`check_buffer`.

        Raises:
            UnsafeCheckpointError: it holds something that could execute code.
            CheckpointError: it cannot be read (missing or truncated file, missing folder).
        """
        path = Path(path)
        safe_load(path / "state.pt")
        if (path / "buffer").is_dir():
            check_buffer(path / "buffer")

    def latest_readable(self) -> Path | None:
        """The newest checkpoint that can be read, or ``None`` if there is no checkpoint.

        Newer checkpoints that cannot be read (a truncated ``state.pt``, a missing file) are
        skipped, each with a one-line warning naming it and the reason (logger
        ``uavswarm.checkpoint``). An unsafe one is not skipped: it raises, because a file that
        would run code on loading means the run's folder was tampered with.

        Raises:
            UnsafeCheckpointError: a checkpoint newer than the first readable one holds more
                than plain data.
            CheckpointError: there are checkpoints, but none can be read.

        Examples:
            >>> import tempfile
            >>> mgr = CheckpointManager(tempfile.mkdtemp())
            >>> first = mgr.save({"step": 1}, step=1); second = mgr.save({"step": 2}, step=2)
            >>> data = (second / "state.pt").read_bytes()
            >>> _ = (second / "state.pt").write_bytes(data[: len(data) // 2])  # truncated
            >>> mgr.latest_readable() == first
            True
        """
        candidates = self.checkpoints()
        for path in candidates:
            try:
                self.check(path)
            except UnsafeCheckpointError:
                raise
            except CheckpointError as err:
                _log.warning("skipping checkpoint %s, which cannot be read (%s); trying the one before",
                             path, _first_line(err))
                continue
            return path
        if candidates:  # resuming from scratch would silently throw the run away
            raise CheckpointError(f"none of the {len(candidates)} checkpoints in {str(self.root)!r} can be read "
                                  f"(newest: {candidates[0].name})")
        return None

    def load(self, path: str | Path | None = None, *, buffer=None, map_location=None) -> dict:
        """Load a checkpoint (default: :meth:`latest_readable`), restoring ``buffer`` in place if given.

        Returns:
            ``{"state": <the saved mapping>, "path": <folder>}``.

        Raises:
            CheckpointError: nothing to load, or the checkpoint cannot be read.
            UnsafeCheckpointError: the checkpoint is not plain data.
        """
        path = Path(path) if path is not None else self.latest_readable()
        if path is None:
            raise CheckpointError(f"no checkpoint in {str(self.root)!r}")
        state = safe_load(path / "state.pt", map_location=map_location)
        if buffer is not None:
            if not (path / "buffer").is_dir():
                raise CheckpointError(f"checkpoint {str(path)!r} has no replay buffer")
            load_buffer(buffer, path / "buffer")
        return {"state": state, "path": path}
