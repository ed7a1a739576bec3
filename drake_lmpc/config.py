"""Scenario configuration files: YAML mappings loaded into the typed scenario dataclasses.

A configuration file is one YAML mapping whose keys are fields of a scenario dataclass
(e.g. :class:`~drake_lmpc.scenarios.moving_target.MovingTargetScenario`); keys left out
keep their defaults::

    # moving-target.yaml
    static_s: 3.0
    hold_model: grip
    static_position: [0.45, 0.17, 0.30]

:func:`load_scenario` reads the file with PyYAML's safe loader (refusing an empty file
and a key given twice) and converts each value by the field's
type hint (``float``, ``int``, ``str``, ``bool``, ``tuple``, ``X | None``). A tuple-typed
field takes a YAML sequence shaped like its default: the same element kinds (numbers,
strings, nested sequences) and, for fixed-size vectors such as positions, the same
length; fields listed in ``variable_length`` may have any length. The range checks are
those of the dataclass's own ``__post_init__``. A field whose type is itself a dataclass
(e.g. ``realism``, a :class:`~drake_lmpc.station.realism.Realism`) takes the name of one
of its presets (the class's ``preset(name)``), or a mapping of its fields, with an
optional ``preset`` to start from; a dotted key sets one of its fields on top of
either::

    realism: lab
    realism.payload_kg: 1.2

A field typed :class:`Changes` (e.g. ``mpc`` and ``tsid`` of a scenario on the robot)
holds changes to a configuration the scenario builds itself: a mapping of its fields,
nested or dotted, down to the value to set, which the run applies on top of the
scenario's own MPC or TSID::

    mpc.horizon_steps: 10
    mpc.weights.pose: 2.0
    tsid:
      gains.kp: 200.0

Every refusal is a :class:`ConfigError` that names the file, the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from pathlib import Path

__all__ = [
    "Changes",
    "ConfigError",
    "load_mapping",
    "load_scenario",
    "require_positive",
    "scenario_from_mapping",
]


def require_positive(obj, *names: str) -> None:
    """Raise ``ValueError`` naming the first field of ``obj`` among ``names`` that is not a
    finite number > 0 (the dataclasses' ``__post_init__`` checks)."""
    for name in names:
        v = getattr(obj, name)
        real = isinstance(v, numbers.Real) and not isinstance(v, bool)
        if not (real and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")


class ConfigError(ValueError):
    """A configuration file or value that cannot become the scenario dataclass."""


@dataclasses.dataclass(frozen=True)
class Changes:
    """Changes to a configuration that a scenario builds itself: ``items`` are ``(dotted
    field, value)`` pairs, e.g. ``(("horizon_steps", 10), ("weights.pose", 2.0))``, set in
    order by :meth:`apply` on top of whatever the scenario would use. A subclass gives the
    configuration class (:meth:`target`, imported when first asked) and the prefix of its
    messages (``name``)."""

    items: tuple = ()
    name: typing.ClassVar[str] = "changes"

    @staticmethod
    def target() -> type:
        raise NotImplementedError("a subclass of Changes names its configuration class")

    def __post_init__(self):
        items = self.items.items() if isinstance(self.items, dict) else self.items
        pairs = tuple((str(k), v) for k, v in items)
        object.__setattr__(self, "items", pairs)

    def __bool__(self) -> bool:
        return bool(self.items)

    def apply(self, base):
        """``base`` with every change set (a ``ValueError`` names the field)."""
        for path, value in self.items:
            try:
                base = _set_path(base, path.split("."), value)
            except (ValueError, TypeError) as e:
                raise ValueError(f"{self.name}.{path}: {e}") from None
        return base


def _set_path(obj, path: list, value):
    head, *rest = path
    return dataclasses.replace(obj, **{head: _set_path(getattr(obj, head), rest, value)
                                       if rest else value})  # fmt: skip


def _kind(value) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple)):
        return "sequence"
    if value is None:
        return "null"
    return type(value).__name__


def _describe(default) -> str:
    """A human description of the shape of ``default`` (a tuple field's default)."""
    if isinstance(default, tuple):
        if not default:
            return "a sequence"
        inner = _describe(default[0])
        return f"a sequence of {len(default)} × {inner}"
    return {"number": "number", "string": "string", "bool": "boolean"}.get(
        _kind(default), _kind(default)
    )


def _to_tuple(key: str, value, default, fixed_length: bool):
    """``value`` (a YAML sequence) as a tuple shaped like ``default``."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{key}: expected a sequence, got {_kind(value)} {value!r}")
    if fixed_length and default and len(value) != len(default):
        raise ConfigError(
            f"{key}: expected {len(default)} elements ({_describe(default)}), got {len(value)}"
        )
    # the element shape: the default's first element (a variable-length field keeps its kind)
    proto = default[0] if default else None
    out = []
    for i, item in enumerate(value):
        where = f"{key}[{i}]"
        like = default[i] if (fixed_length and default and i < len(default)) else proto
        if like is None:
            out.append(_plain(where, item))
        elif isinstance(like, tuple):
            out.append(_to_tuple(where, item, like, fixed_length=True))
        elif isinstance(like, bool):
            out.append(_scalar(where, item, bool))
        elif isinstance(like, (int, float)):
            out.append(_scalar(where, item, float))
        elif isinstance(like, str):
            out.append(_scalar(where, item, str))
        else:
            out.append(_plain(where, item))
    return tuple(out)


def _plain(key: str, value):
    if isinstance(value, list):
        return tuple(_plain(f"{key}[{i}]", v) for i, v in enumerate(value))
    if isinstance(value, dict):
        raise ConfigError(f"{key}: expected a value or a sequence, got a mapping")
    return value


def _scalar(key: str, value, typ):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected a boolean (true/false), got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {_kind(value)} {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {_kind(value)} {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {_kind(value)} {value!r}")
        return value
    raise ConfigError(f"{key}: fields of type {typ!r} cannot be set from a file")


def _preset(key: str, cls, name):
    if not hasattr(cls, "preset"):
        raise ConfigError(f"{key}: {cls.__name__} has no presets; give a mapping of its fields")
    try:
        return cls.preset(name)
    except ValueError as e:
        raise ConfigError(f"{key}: {e}") from None


def _nested(key: str, value, cls, base):
    """``value`` for the dataclass-typed field ``key``: a preset's name, or a mapping of
    ``cls`` fields (with an optional ``preset``) applied to ``base``."""
    if isinstance(value, str):
        return _preset(key, cls, value)
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a preset name or a mapping, got {_kind(value)}")
    value = dict(value)
    if "preset" in value:
        base = _preset(f"{key}.preset", cls, value.pop("preset"))
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    changes = {}
    for name, item in value.items():
        if name not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(f"{key}.{name}: unknown key for {cls.__name__}; allowed: {allowed}")
        changes[name] = _convert(f"{key}.{name}", item, hints[name], getattr(base, name),
                                 frozenset())  # fmt: skip
    try:
        return dataclasses.replace(base, **changes)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{key}: {e}") from None


def _changes(key: str, value, cls) -> Changes:
    """``value`` (a mapping of ``cls.target``'s fields, nested or dotted) as ``cls``,
    checked on the target's defaults."""
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a mapping of {cls.target().__name__} fields, "
                          f"got {_kind(value)}")  # fmt: skip
    items: list = []
    _change_items(key, "", value, cls.target(), items)
    changes = cls(tuple(items))
    try:
        changes.apply(cls.target()())
    except ValueError as e:  # names the field already
        raise ConfigError(str(e)) from None
    return changes


def _change_items(key: str, prefix: str, value: dict, target, items: list) -> None:
    """Append ``(dotted field, converted value)`` of ``value`` (fields of ``target``)."""
    fields = {f.name: f for f in dataclasses.fields(target) if f.init}
    hints = typing.get_type_hints(target)
    for name, item in value.items():
        head, dot, rest = str(name).partition(".")
        where = f"{key}.{prefix}{head}"
        if head not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(f"{where}: unknown key for {target.__name__}; allowed: {allowed}")
        hint = hints[head]
        nested = isinstance(hint, type) and dataclasses.is_dataclass(hint)
        if dot or (nested and isinstance(item, dict)):
            if not nested:
                raise ConfigError(f"{where}: {target.__name__}.{head} has no fields")
            _change_items(key, f"{prefix}{head}.", {rest: item} if dot else item, hint, items)
            continue
        if hint is object:  # a scalar or a vector, checked by the dataclass itself
            converted = _vector(where, item)
        else:
            f = fields[head]
            default = f.default if f.default is not dataclasses.MISSING else None
            converted = _convert(where, item, hint, default, frozenset())
        items.append((f"{prefix}{head}", converted))


def _vector(key: str, value):
    """A number, a sequence of numbers or null, for a field the dataclass checks itself."""
    if value is None:
        return None
    if isinstance(value, (list, tuple)):
        return tuple(_scalar(f"{key}[{i}]", v, float) for i, v in enumerate(value))
    return _scalar(key, value, float)


def _convert(key: str, value, hint, default, variable_length: frozenset):
    if isinstance(hint, type) and issubclass(hint, Changes):
        return _changes(key, value, hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _nested(key, value, hint, default if default is not None else hint())
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(f"{key}: may not be null")
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _convert(key, value, rest[0], default, variable_length)
        errors = []
        for a in rest:
            try:
                return _convert(key, value, a, default, variable_length)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError("; ".join(errors))
    if hint is tuple or origin is tuple:
        proto = default if isinstance(default, tuple) else ()
        return _to_tuple(key, value, proto, fixed_length=key not in variable_length)
    if value is None:
        raise ConfigError(f"{key}: may not be null (expected {_describe(default)})")
    if hint in (bool, int, float, str):
        return _scalar(key, value, hint)
    raise ConfigError(f"{key}: fields of type {hint!r} cannot be set from a file")


def scenario_from_mapping(cls, data, *, variable_length=(), source: str = "configuration"):
    """An instance of the dataclass ``cls`` from ``data`` (a mapping of field names)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: expected a mapping of {cls.__name__} fields, got {_kind(data)}"
        )
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    var = frozenset(variable_length)
    values = {}
    dotted = {}
    for key, value in data.items():
        head, dot, rest = str(key).partition(".")
        if dot and head in fields and dataclasses.is_dataclass(hints[head]):
            dotted.setdefault(head, {})[rest] = value
            continue
        if key not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(
                f"{source}: unknown key {key!r} for {cls.__name__}; allowed keys: {allowed}"
            )
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else None
        if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        try:
            values[key] = _convert(key, value, hints[key], default, var)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
    for head, changes in dotted.items():  # on top of the field's preset or mapping
        f = fields[head]
        if issubclass(hints[head], Changes):
            given = values.get(head) or hints[head]()
            merged = {**dict(given.items), **changes}
            try:
                values[head] = _changes(head, merged, hints[head])
            except ConfigError as e:
                raise ConfigError(f"{source}: {e}") from None
            continue
        base = values.get(head)
        if base is None:
            base = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        try:
            values[head] = _nested(head, changes, hints[head], base)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
    try:
        return cls(**values)
    except (ValueError, TypeError) as e:  # the dataclass's own range checks
        raise ConfigError(f"{source}: {e}") from None


def _strict_yaml(text: str, source: str):
    """The YAML document of ``text``, refusing a key given twice in one mapping (PyYAML and
    Drake's reader keep the last one silently)."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def mapping(loader, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                line = key_node.start_mark.line + 1
                raise ConfigError(
                    f"{source}: key {key!r} given twice (lines {seen[key]} and {line})"
                )
            seen[key] = key_node.start_mark.line + 1
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    return yaml.load(text, Loader=Loader)  # noqa: S506 (a SafeLoader)


def load_mapping(path, what: str = "scenario") -> dict:
    """The YAML mapping of the file ``path`` (not yet a dataclass); an empty file, or one
    that sets a key twice, is refused."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: no such configuration file")
    try:
        data = _strict_yaml(p.read_text(), str(path))
    except ConfigError:
        raise
    except Exception as e:  # YAML syntax errors come from PyYAML under different types
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        raise ConfigError(
            f"{path}: the file is empty; give at least one {what} field, or leave --config "
            "out for the defaults"
        )
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of {what} fields, got {_kind(data)}")
    return data


def load_scenario(cls, path, *, variable_length=()):
    """Load the YAML file ``path`` into the scenario dataclass ``cls`` (see the module doc).
    An empty file, or one that sets a key twice, is refused."""
    data = load_mapping(path, cls.__name__)
    return scenario_from_mapping(cls, data, variable_length=variable_length, source=str(path))
