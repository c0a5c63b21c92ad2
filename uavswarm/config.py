"""Typed, validated configuration: the one config mechanism of uavswarm.

Every user-facing component (scenario, replay, MADDPG, meta-trainer, recipes) describes its
settings as a dataclass deriving from :class:`Config`. Construction type-checks every field
against its annotation and then calls :meth:`Config.check`, where a component states its value
ranges with :func:`check_range` / :func:`check_choice`. Recipes are TOML files whose tables map
onto nested configs through :meth:`Config.from_dict`, which rejects unknown keys. Every float
must be a number (NaN never is: every comparison with it is false, so it would slip past any
range check) and finite unless the config names the field in ``infinite_ok``. Every error is
a :class:`ConfigError` with one line naming the offending key, raised before any work starts.
:func:`run_main` runs a script's ``main`` so that such an error (or a
:class:`~uavswarm.checkpoint.CheckpointError`) ends it with that one line on stderr, not a
traceback.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Callable, ClassVar, Literal, Mapping, TypeVar, Union, get_args, get_origin, get_type_hints

__all__ = ["Config", "ConfigError", "check_range", "check_choice", "check_device", "load_toml", "run_main"]

C = TypeVar("C", bound="Config")


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range (one-line message)."""


def check_range(
    name: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise :class:`ConfigError` unless ``low <= value <= high`` (bounds optional, open if asked).

    NaN is always out of range (it compares false with every bound, so without this check it
    would pass any of them).

    Args:
        name: the key, as the user wrote it (used in the message).
        value: the value to check.
        low, high: inclusive bounds, ``None`` for unbounded.
        low_open, high_open: make the corresponding bound exclusive.

    Examples:
        >>> check_range("gamma", 0.95, 0.0, 1.0)
        >>> check_range("psi", -1, 0)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: psi=-1 is out of range: must be >= 0
        >>> check_range("gamma", float("nan"), 0.0, 1.0)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: gamma=nan is out of range: must be a number, not NaN
    """
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(f"{name}={value!r} is out of range: must be a number, not NaN")
    if low is not None and (value <= low if low_open else value < low):
        raise ConfigError(f"{name}={value!r} is out of range: must be {'>' if low_open else '>='} {low}")
    if high is not None and (value >= high if high_open else value > high):
        raise ConfigError(f"{name}={value!r} is out of range: must be {'<' if high_open else '<='} {high}")


def check_choice(name: str, value: Any, choices: typing.Iterable[Any]) -> None:
    """Raise :class:`ConfigError` unless ``value`` is one of ``choices``.

    Examples:
        >>> check_choice("replay", "uniform", ("rtd", "per", "uniform"))
    """
    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{name}={value!r} is not one of {', '.join(map(repr, choices))}")


def check_device(name: str, value: str) -> None:
    """Raise :class:`ConfigError` unless ``value`` names a torch device (``cpu``, ``cuda[:N]``, ``mps``).

    Only the spelling is checked here: whether CUDA is present is torch's business when the
    device is first used, so a config written for a GPU machine still validates on a laptop.

    Examples:
        >>> check_device("device", "cuda:0")
        >>> check_device("device", "gpu")
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: device='gpu' is not a torch device ('cpu', 'cuda', 'cuda:N', 'mps')
    """
    if not (value == "cpu" or value == "mps" or value.startswith("cuda")):
        raise ConfigError(f"{name}={value!r} is not a torch device ('cpu', 'cuda', 'cuda:N', 'mps')")


def _type_ok(value: Any, tp: Any) -> bool:
    """Whether ``value`` conforms to the annotation ``tp`` (the subset of typing configs use)."""
    if tp is Any:
        return True
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return any(_type_ok(value, arg) for arg in get_args(tp))
    if origin is Literal:
        return value in get_args(tp)
    if origin in (tuple, list):
        if not isinstance(value, origin):
            return False
        args = get_args(tp)
        if not args:
            return True
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return len(value) == len(args) and all(_type_ok(v, a) for v, a in zip(value, args))
        return all(_type_ok(v, args[0]) for v in value)
    if origin is dict:
        if not isinstance(value, dict):
            return False
        args = get_args(tp)
        return not args or all(_type_ok(k, args[0]) and _type_ok(v, args[1]) for k, v in value.items())
    if tp is type(None):
        return value is None
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(tp, type):
        return isinstance(value, tp)
    return True


def _non_finite(value: Any) -> float | None:
    """The first NaN or infinite float inside ``value`` (tuples, lists, dict values), else ``None``."""
    if isinstance(value, float):
        return None if math.isfinite(value) else value
    if isinstance(value, (tuple, list)):
        items = value
    elif isinstance(value, dict):
        items = value.values()
    else:
        return None
    for item in items:
        bad = _non_finite(item)
        if bad is not None:
            return bad
    return None


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


@dataclasses.dataclass
class Config:
    """Base class of every config: a dataclass that validates itself on construction.

    Subclasses are ``@dataclasses.dataclass`` classes with annotated fields and real defaults
    (the paper's numbers, cited by table or equation) and override :meth:`check` for ranges.
    Before :meth:`check` runs, every float of every field (inside tuples, lists and dicts too)
    must be a number: NaN is refused everywhere, ``±inf`` everywhere but in the fields a
    subclass names in its class attribute ``infinite_ok`` (where infinity means "no limit").

    Examples:
        >>> import dataclasses
        >>> @dataclasses.dataclass
        ... class OptimCfg(Config):
        ...     lr: float = 1e-4
        ...     def check(self):
        ...         check_range("lr", self.lr, 0.0, low_open=True)
        >>> OptimCfg(lr=3e-4).lr
        0.0003
        >>> OptimCfg.from_dict({"lr": -1.0})
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: OptimCfg: lr=-1.0 is out of range: must be > 0.0
        >>> OptimCfg.from_dict({"lr": 1e-3, "momentum": 0.9})
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: unknown key 'momentum' in OptimCfg (known: lr)
        >>> OptimCfg(lr=float("nan"))
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: lr=nan is out of range: must be a number, not NaN
    """

    #: names of float fields that may be ``±inf`` (NaN is refused in every field)
    infinite_ok: ClassVar[frozenset[str]] = frozenset()

    def __post_init__(self) -> None:
        hints = get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            tp = hints.get(f.name, Any)
            if not _type_ok(value, tp):
                raise ConfigError(
                    f"{f.name}={value!r} has type {type(value).__name__}, expected {_type_name(tp)}"
                )
            # Promote ints given for float fields so downstream arithmetic and dumps are uniform.
            if tp is float and isinstance(value, int):
                object.__setattr__(self, f.name, float(value))
            if isinstance(value, list) and get_origin(tp) is tuple:
                object.__setattr__(self, f.name, tuple(value))
            bad = _non_finite(value)
            if bad is not None and (math.isnan(bad) or f.name not in self.infinite_ok):
                what = "a number, not NaN" if math.isnan(bad) else "finite"
                if not isinstance(value, float):
                    what = "numbers, not NaN" if math.isnan(bad) else "finite numbers"
                raise ConfigError(f"{f.name}={value!r} is out of range: must be {what}")
        self.check()

    def check(self) -> None:
        """Validate value ranges; raise :class:`ConfigError` naming the key. Override in subclasses."""

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any], *, where: str | None = None) -> C:
        """Build a config from a (possibly nested) mapping, rejecting unknown keys.

        Nested fields whose annotation is a :class:`Config` subclass are built recursively
        from sub-mappings; error messages carry the dotted path (``maddpg.actor_lr``).

        Args:
            data: the mapping, e.g. a table of a TOML recipe.
            where: the dotted prefix for messages (defaults to the class name).
        """
        where = where or cls.__name__
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where} must be a table/mapping, got {type(data).__name__}")
        hints = get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls) if f.init]
        unknown = [k for k in data if k not in names]
        if unknown:
            raise ConfigError(f"unknown key {unknown[0]!r} in {where} (known: {', '.join(names)})")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            tp = hints.get(key)
            if isinstance(tp, type) and issubclass(tp, Config) and isinstance(value, Mapping):
                value = tp.from_dict(value, where=f"{where}.{key}")
            kwargs[key] = value
        try:
            return cls(**kwargs)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from None

    def to_dict(self) -> dict[str, Any]:
        """A plain nested dict (TOML/JSON-serializable for the usual field types)."""
        return dataclasses.asdict(self)

    def replace(self: C, **changes: Any) -> C:
        """A validated copy with some fields changed; unknown names raise :class:`ConfigError`."""
        names = {f.name for f in dataclasses.fields(self)}
        for key in changes:
            if key not in names:
                raise ConfigError(
                    f"unknown key {key!r} in {type(self).__name__} (known: {', '.join(sorted(names))})"
                )
        return dataclasses.replace(self, **changes)


def load_toml(path: str | Path, cls: type[C]) -> C:
    """Read a TOML recipe file into a validated config of type ``cls``.

    Args:
        path: the ``.toml`` file.
        cls: the top-level :class:`Config` subclass.

    Examples:
        >>> # cfg = load_toml("recipes/maddpg_train1.toml", RecipeConfig)
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"recipe file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return cls.from_dict(data, where=path.stem)


def run_main(main: Callable[[list[str] | None], Any], argv: list[str] | None = None, *, prog: str | None = None) -> int:
    """Run an entry point's ``main(argv)``; a bad setting or checkpoint ends it in one line.

    A :class:`ConfigError` or :class:`~uavswarm.checkpoint.CheckpointError` raised anywhere in
    the run is printed as ``<prog>: error: <message>`` (its first line) on stderr, and the exit
    status is 2 instead of a traceback; every other exception propagates. Scripts end with
    ``sys.exit(run_main(main))``.

    Args:
        main: the script's ``main``, called with ``argv``.
        argv: the arguments (``None``: ``sys.argv[1:]``, as argparse reads them).
        prog: the name in the message (default: the script's file name).

    Returns:
        0 when ``main`` returns (whatever it returns), 2 after such an error.

    Examples:
        >>> def main(argv):
        ...     raise ConfigError("gamma=nan is out of range: must be a number, not NaN")
        >>> run_main(main, [], prog="train.py")  # prints the line on stderr
        2
    """
    from uavswarm.checkpoint import CheckpointError  # torch-side; keeps this module light

    try:
        main(argv)
    except (ConfigError, CheckpointError) as err:
        text = str(err).strip()
        line = text.splitlines()[0] if text else type(err).__name__
        name = prog if prog is not None else (sys.argv[0].rsplit("/", 1)[-1] or "uavswarm")
        print(f"{name}: error: {line}", file=sys.stderr)
        return 2
    return 0
