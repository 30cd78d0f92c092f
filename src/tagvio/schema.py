"""Configuration schemas: nested frozen dataclasses read from YAML, validated, echoed, overridden, documented.

A configuration class is a frozen dataclass whose fields are declared with :func:`setting` (a
:func:`dataclasses.field` carrying the key's documentation and its allowed values). A field whose
type is itself such a dataclass is a nested section (``estimator``, ``frontend.visual.klt``). From
the classes alone, generic code here

- reads a mapping (parsed YAML) into an instance: :func:`parse`. Missing keys keep the default of
  the enclosing instance (so a section's defaults may differ from its class's, e.g. the visual
  frontend's KLT); unknown keys are errors naming the file and the dotted key with the nearest
  known key; values are checked against the field's type (``bool``, ``int``, ``float``, ``str``,
  :class:`~pathlib.Path`, ``X | None``, ``tuple[X, ...]``, ``Mapping[K, V]``, nested sections),
  its ``choices`` and its range ``lo``..``hi``; a field with a ``parse`` hook reads its own value.
  The dataclass' own ``__post_init__`` still checks what couples several fields; a class with
  ``__schema_checks_values__ = False`` checks every value itself (lists become tuples first);
- writes an instance back to a plain mapping: :func:`to_dict` (``parse(cls, to_dict(x)) == x``);
- applies dotted overrides ``section.key=VALUE`` (VALUE read as YAML): :func:`apply_overrides`;
- generates the reference tables of docs/config.md: :func:`reference_markdown`.

Errors are :class:`~tagvio.errors.ConfigError` with one line: ``FILE: 'dotted.key' ...``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from tagvio.errors import ConfigError

__all__ = [
    "Context",
    "Key",
    "apply_overrides",
    "iter_keys",
    "parse",
    "parse_assignment",
    "reference_markdown",
    "setting",
    "to_dict",
    "unknown_key_message",
]

T = TypeVar("T")
_META = "tagvio.schema"
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


@dataclasses.dataclass(frozen=True)
class Context:
    """Where the values come from: ``source`` (a file name, ``--set ...``) opens every error
    message; ``base_dir`` resolves relative paths (the configuration file's folder)."""

    source: str = "<config>"
    base_dir: Path | None = None


def setting(
    default: Any = dataclasses.MISSING,
    doc: str = "",
    *,
    default_factory: Any = dataclasses.MISSING,
    lo: float | None = None,
    hi: float | None = None,
    gt: float | None = None,
    choices: Sequence[str] | None = None,
    kind: str | None = None,
    shown_default: str | None = None,
    parse: Callable[[Any, Context, str], Any] | None = None,
    dump: Callable[[Any], Any] | None = None,
    key: bool = True,
    compare: bool = True,
) -> Any:
    """A dataclass field that is a configuration key.

    ``doc``: its meaning (one paragraph, Markdown; the docs/config.md table). ``lo``/``hi``:
    inclusive bounds of a number, ``gt`` an exclusive lower bound (``gt=0``: positive);
    ``choices``: the allowed strings. ``kind``/``shown_default``: the type and default as the
    reference shows them (default: derived). ``parse(value, ctx,
    dotted_key)`` / ``dump(value)``: own reading and writing of a value the generic rules do not
    cover (rules, poses). ``key=False``: a field that is not a configuration key (set by code)."""
    meta = {
        _META: {
            "doc": doc, "lo": lo, "hi": hi, "gt": gt,
            "choices": tuple(choices) if choices is not None else None,
            "kind": kind, "shown_default": shown_default, "parse": parse, "dump": dump, "key": key,
        }
    }
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta, compare=compare)
    return dataclasses.field(default=default, metadata=meta, compare=compare)


def _meta(f: dataclasses.Field[Any]) -> dict[str, Any]:
    m = f.metadata.get(_META)
    return dict(m) if m is not None else {"doc": "", "lo": None, "hi": None, "gt": None, "choices": None,
                                            "kind": None, "shown_default": None, "parse": None, "dump": None,
                                            "key": True}


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _key_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if _meta(f)["key"]]


def _is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True); anything else -> (tp, False)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


# --- reading ----------------------------------------------------------------------------------------


def parse(cls: type[T], data: Any, ctx: Context | None = None, prefix: str = "", base: T | None = None) -> T:
    """``data`` (a mapping, or None for all defaults) as an instance of ``cls``.

    ``prefix``: the dotted path of this section (``"frontend.visual."``), for messages; ``base``:
    the instance whose values missing keys keep (default: ``cls()``)."""
    ctx = ctx or Context()
    base_obj: Any = base if base is not None else cls()
    section = prefix.rstrip(".")
    if data is None:
        return base_obj  # type: ignore[no-any-return]
    if not isinstance(data, Mapping):
        what = f"{section!r}" if section else "a run configuration"
        if section:
            raise ConfigError(f"{ctx.source}: {what} must be a mapping, got {type(data).__name__} {data!r}")
        raise ConfigError(f"{ctx.source}: {what} is a mapping of keys, got {type(data).__name__}")
    fields = {f.name: f for f in _key_fields(cls)}
    for k in data:
        if k not in fields:
            raise ConfigError(unknown_key_message(ctx.source, prefix, str(k), list(fields)))
    hints = _hints(cls)
    loose = not getattr(cls, "__schema_checks_values__", True)
    changes: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        own = _meta(f)["parse"] is not None or _is_section(_optional(hints[name])[0])
        if loose and not own:
            changes[name] = _loose(hints[name], value)
            continue
        changes[name] = _value(hints[name], value, _meta(f), ctx, prefix + name, getattr(base_obj, name))
    try:
        return dataclasses.replace(base_obj, **changes)  # type: ignore[no-any-return]
    except ConfigError as exc:  # a check of the class itself (several fields together)
        msg = str(exc)
        if msg.startswith(ctx.source + ":"):
            raise
        if section and not msg.startswith(section):
            msg = f"{section}: {msg}"
        raise ConfigError(f"{ctx.source}: {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{ctx.source}: invalid {section or 'configuration'} setting: {exc}") from None


def _loose(tp: Any, value: Any) -> Any:
    """A value for a class that checks its own values (``__schema_checks_values__ = False``):
    lists become tuples, numbers written as strings (``1e-4``) numbers; the class does the rest."""
    inner, _ = _optional(tp)
    if inner is float and isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        return float(value)
    return tuple(value) if isinstance(value, list) else value


def unknown_key_message(source: str, prefix: str, key: str, known: Sequence[str]) -> str:
    """``FILE: unknown key 'a.b'; did you mean 'a.c'? (known keys under a: ...)``."""
    close = difflib.get_close_matches(key, list(known), n=1)
    hint = f"; did you mean {prefix + close[0]!r}?" if close else ""
    return (f"{source}: unknown key {prefix + key!r}{hint} (known keys under "
            f"{prefix.rstrip('.') or 'the top level'}: {', '.join(known)})")


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float (YAML reads 1000...0 as an int)
        return False


def _value(tp: Any, value: Any, meta: Mapping[str, Any], ctx: Context, key: str, base: Any) -> Any:
    if meta.get("parse") is not None:
        return meta["parse"](value, ctx, key)
    inner, optional = _optional(tp)
    if value is None:
        if optional:
            return None
        if _is_section(inner):
            return base
        raise ConfigError(f"{ctx.source}: {key!r} must not be null{_allowed(inner, meta)}")
    if _is_section(inner):
        return parse(inner, value, ctx, key + ".", base if base is not None else None)
    return _scalar(inner, value, meta, ctx, key)


def _allowed(tp: Any, meta: Mapping[str, Any]) -> str:
    kind = _kind(tp, meta, False)
    return f" (allowed: {kind})" if kind else ""


def _scalar(tp: Any, value: Any, meta: Mapping[str, Any], ctx: Context, key: str) -> Any:
    src = ctx.source
    lo, hi, gt, choices = meta.get("lo"), meta.get("hi"), meta.get("gt"), meta.get("choices")
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{src}: {key!r} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{src}: {key!r} must be an integer, got {value!r}")
        if lo is not None and value < lo:
            raise ConfigError(f"{src}: {key!r} = {value} must be at least {lo}")
        if hi is not None and value > hi:
            raise ConfigError(f"{src}: {key!r} = {value} must be at most {hi}")
        if gt is not None and value <= gt:
            raise ConfigError(f"{src}: {key!r} = {value} must be greater than {gt}")
        return value
    if tp is float:
        if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
            value = float(value)  # YAML 1.1 reads 1e-4 (no dot) as a string; YAML 1.2 and users: a number
        if isinstance(value, bool) or not isinstance(value, int | float) or not _finite(value):
            digits = len(str(value)) if isinstance(value, int) else 0
            shown = value if not isinstance(value, int) else f"{str(value)[:20]}... ({digits} digits)"
            raise ConfigError(f"{src}: {key!r} must be a finite number, got {shown}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            lo_s = lo if lo is not None else -math.inf
            hi_s = hi if hi is not None else math.inf
            raise ConfigError(f"{src}: {key!r} = {value} is out of range [{lo_s}, {hi_s}]")
        if gt is not None and value <= gt:
            raise ConfigError(f"{src}: {key!r} = {value} must be greater than {gt}")
        return float(value)
    if tp is str:
        if choices is not None:
            if value not in choices:
                raise ConfigError(f"{src}: {key!r} = {value!r} is not one of: {', '.join(choices)}")
            return str(value)
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{src}: {key!r} must be a non-empty string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{src}: {key!r} must be a path (a non-empty string), got {value!r}")
        p = Path(value).expanduser()
        return ctx.base_dir / p if not p.is_absolute() and ctx.base_dir is not None else p
    if origin is tuple:
        args = typing.get_args(tp)
        if args[-1] is Ellipsis:
            if isinstance(value, str) and args[0] is str:  # a comma-separated list of names
                value = [v.strip() for v in value.split(",") if v.strip()]
            if not isinstance(value, list | tuple):
                raise ConfigError(f"{src}: {key!r} must be a list, got {type(value).__name__} {value!r}")
            elem = {"choices": choices, "lo": lo, "hi": hi, "gt": gt}
            return tuple(_scalar(args[0], v, elem, ctx, f"{key}[{i}]")
                         for i, v in enumerate(value))
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(f"{src}: {key!r} must be a list of {len(args)} values, got {value!r}")
        return tuple(_scalar(a, v, {}, ctx, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (Mapping, dict, typing.Mapping) or tp is dict:
        kt, vt = typing.get_args(tp) or (str, Any)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{src}: {key!r} must be a mapping, got {type(value).__name__} {value!r}")
        return {_scalar(kt, k, {}, ctx, f"{key} key"): _scalar(vt, v, {"lo": lo, "hi": hi, "gt": gt}, ctx,
                                                                f"{key}.{k}")
                for k, v in value.items()}
    if tp is Any:
        return value
    raise TypeError(f"schema: no rule for the type {tp!r} of {key} (give the setting a parse hook)")


# --- writing ----------------------------------------------------------------------------------------


def to_dict(obj: Any) -> dict[str, Any]:
    """The configuration keys of ``obj`` as a plain mapping (YAML/JSON-ready, parses back equal)."""
    out: dict[str, Any] = {}
    for f in _key_fields(type(obj)):
        v = getattr(obj, f.name)
        dump = _meta(f)["dump"]
        out[f.name] = dump(v) if dump is not None else _plain(v)
    return out


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_dict(v)
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    if hasattr(v, "item") and callable(v.item):  # numpy scalars
        return v.item()
    return v


# --- overrides --------------------------------------------------------------------------------------


def parse_assignment(item: str, option: str = "--set") -> tuple[str, Any]:
    """``KEY=VALUE`` -> (``KEY``, VALUE read as YAML: ``16``, ``true``, ``[cam0, cam1]``, ``null``)."""
    import yaml

    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"{option}: {item!r} is not KEY=VALUE with a dotted KEY "
                          "(e.g. estimator.batch_size=16, frontend.quad_decimate=2)")
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0]
        raise ConfigError(f"{option}: {item!r}: the value is not valid YAML ({first})") from None
    return key, value


def apply_overrides(obj: T, items: Sequence[str], option: str = "--set",
                    reparse: Callable[[dict[str, Any], Context], T] | None = None,
                    dump: Callable[[T], dict[str, Any]] | None = None) -> T:
    """``obj`` with each ``KEY=VALUE`` of ``items`` applied in turn (errors name the item).

    ``reparse(mapping, ctx)``/``dump(obj)``: the class' own reading and writing where it has more
    than the generic rules (default: :func:`parse` and :func:`to_dict`)."""
    cls = type(obj)
    read = reparse or (lambda d, c: parse(cls, d, c))
    write = dump or to_dict
    for item in items:
        key, value = parse_assignment(item, option)
        ctx = Context(source=f"{option} {item}")
        d = write(obj)
        node: dict[str, Any] = d
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:  # not a key (parse names it and the nearest one) or an empty section
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                where = ".".join(parts[: i + 1])
                raise ConfigError(f"{ctx.source}: {where!r} is a value, not a section: set it with "
                                  f"{option} {where}=VALUE")
            node = nxt
        node[parts[-1]] = value
        obj = read(d, ctx)
    return obj


# --- documentation ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Key:
    """One configuration key: ``dotted`` name, the field's Python type, its value in the default
    configuration and its metadata (``doc``, ``choices``, ``lo``, ``hi``, ...)."""

    dotted: str
    type: Any
    default: Any
    meta: Mapping[str, Any]

    @property
    def is_section(self) -> bool:
        return _is_section(_optional(self.type)[0])


def iter_keys(obj: Any, prefix: str = "") -> Iterator[Key]:
    """Every key of ``obj``'s configuration, sections before their keys, in declaration order."""
    hints = _hints(type(obj))
    for f in _key_fields(type(obj)):
        v = getattr(obj, f.name)
        k = Key(prefix + f.name, hints[f.name], v, _meta(f))
        yield k
        if k.is_section and v is not None:
            yield from iter_keys(v, k.dotted + ".")


def _num(x: float) -> str:
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}" if isinstance(x, float) else str(x)


def _kind(tp: Any, meta: Mapping[str, Any], with_null: bool = True) -> str:
    if meta.get("kind"):
        return str(meta["kind"])
    inner, optional = _optional(tp)
    lo, hi, gt, choices = meta.get("lo"), meta.get("hi"), meta.get("gt"), meta.get("choices")
    null = ", or null" if optional and with_null else ""
    if choices:
        return ", ".join(f"`{c}`" for c in choices) + null
    if inner is bool:
        return "bool" + null
    if inner in (int, float):
        name = "integer" if inner is int else "number"
        if lo is not None and hi is not None:
            return f"{name}, {_num(lo)}..{_num(hi)}{null}"
        if lo is not None:
            return f"{name} >= {_num(lo)}{null}"
        if gt is not None:
            return f"{name} > {_num(gt)}{null}"
        if hi is not None:
            return f"{name} <= {_num(hi)}{null}"
        return name + null
    if inner is str:
        return "string" + null
    if inner is Path:
        return "path" + null
    origin = typing.get_origin(inner)
    if origin is tuple:
        args = typing.get_args(inner)
        if args[-1] is Ellipsis:
            elem = {str: "names", int: "integers", float: "numbers"}.get(args[0], "values")
            return f"list of {elem}{null}"
        return f"list of {len(args)}{null}"
    if origin in (Mapping, dict) or inner is dict:
        return "mapping" + null
    return "value" + null


def _shown(value: Any, meta: Mapping[str, Any]) -> str:
    import json

    if meta.get("shown_default"):
        return str(meta["shown_default"])
    dump = meta.get("dump")
    v = dump(value) if dump is not None else _plain(value)
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f"`{v}`"
    if isinstance(v, float):
        return f"`{v!r}`" if abs(v) >= 1e-3 or v == 0 else f"`{v:g}`"
    return f"`{json.dumps(v)}`"


def reference_markdown(obj: Any, sections: Mapping[str, str] | None = None, level: int = 2) -> str:
    """The reference of ``obj``'s configuration (normally the defaults) as Markdown: a table of the
    top-level keys, then one heading and table per section (nested sections get their own, with
    their dotted name). ``sections``: an introduction per section's dotted name, under its
    heading (default: the section field's ``doc``)."""
    sections = sections or {}
    out: list[str] = []

    def table(o: Any, prefix: str, title: str, intro: str, depth: int) -> None:
        keys = [k for k in iter_keys(o, prefix) if "." not in k.dotted[len(prefix):]]
        out.append(f"{'#' * depth} {title}\n")
        if intro.strip():
            text = intro.strip()
            out.append(text[0].upper() + text[1:] + "\n")
        plain = [k for k in keys if not k.is_section]
        if plain:
            out.append("| key | type | default | meaning |\n|---|---|---|---|")
            for k in plain:
                doc = " ".join(str(k.meta.get("doc", "")).split())
                out.append(f"| `{k.dotted[len(prefix):]}` | {_kind(k.type, k.meta)} | "
                           f"{_shown(k.default, k.meta)} | {doc} |")
            out.append("")
        for k in keys:
            if k.is_section and k.default is not None:
                sub_intro = sections.get(k.dotted, str(k.meta.get("doc", "")))
                table(k.default, k.dotted + ".", f"`{k.dotted}`", sub_intro, min(depth + 1, 4) if prefix
                      else depth)

    table(obj, "", "Top level", sections.get("", ""), level)
    return "\n".join(out).rstrip() + "\n"
