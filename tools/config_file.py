"""``--config FILE.toml``: the settings a lab keeps constant, for every command at once.

The keys are the commands' long option names without the dashes; a top-level key applies
to every command that has the option, a ``[command]`` table to that command only::

    voxel = 0.02              # reconstruct, describe, train (and track: must equal the bank's)
    feature = "volume"
    volume-norm = "stature"
    particles = 800           # track, demo

    [track]
    method = "M4"

Precedence: the command line, then the command's table, then the top level, then the
built-in defaults. Every option of a command is settable except positional arguments,
paths (``type=Path``: a config holds settings, not where this run's files are), repeatable
options (``--action``), the members of a mutually exclusive group (``synth``'s source),
required options, and the house flags the CLI excludes (``--config``, ``-q``, ``-v``,
``--debug``). A value is checked as the command line checks it (choices, ranges, the
option's type function): an unknown key, an unknown table or a wrong type is one
``ConfigError`` line naming the file and the key.
"""

from __future__ import annotations

import argparse
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from hulltrack.tools.io.errors import UserError

__all__ = ["ConfigError", "command_defaults", "key_of", "load_config", "settable"]

# what a TOML value of an option must be, by the option's ``type`` (a type function can say
# its own with a ``config_types`` attribute; any other type function takes a string)
_TOML_TYPES: dict[Any, tuple[type, ...]] = {int: (int,), float: (int, float), str: (str,),
                                            None: (str,)}
_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
               list: "a list"}


class ConfigError(UserError):
    """A config file that cannot be used; the message names the file and the key."""


def key_of(action: argparse.Action) -> str:
    """The config key of an option: its first long name without the dashes."""
    longs = [s for s in action.option_strings if s.startswith("--")]
    return (longs[0] if longs else action.option_strings[0]).lstrip("-")


def settable(parser: argparse.ArgumentParser,
             exclude: Iterable[str] = ()) -> dict[str, argparse.Action]:
    """The options of ``parser`` a config file may set (module docstring), by key."""
    exclude = set(exclude)
    grouped = {id(a) for g in parser._mutually_exclusive_groups for a in g._group_actions}
    out = {}
    for a in parser._actions:
        if (not a.option_strings or a.dest in exclude or id(a) in grouped or a.required
                or a.type is Path or isinstance(a, (argparse._HelpAction, argparse._VersionAction,
                                                    argparse._AppendAction,
                                                    argparse._CountAction))):
            continue
        out[key_of(a)] = a
    return out


def load_config(path: str | Path) -> dict[str, Any]:
    """The TOML document of ``path``; a missing or malformed file is a ``ConfigError``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such config file") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 TOML file") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def _is_flag(action: argparse.Action) -> bool:
    return isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction,
                               argparse.BooleanOptionalAction))


def _convert_one(action: argparse.Action, value: Any, where: str) -> Any:
    kinds = getattr(action.type, "config_types", None) or _TOML_TYPES.get(action.type, (str,))
    if isinstance(value, bool) or not isinstance(value, kinds):
        want = " or ".join(dict.fromkeys(_TYPE_NAMES.get(k, k.__name__) for k in kinds))
        raise ConfigError(f"{where} must be {want}, got {value!r} ({type(value).__name__})")
    if action.type is not None and action.type is not str:
        try:
            value = action.type(value if isinstance(value, str) else str(value))
        except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    if action.choices is not None and value not in action.choices:
        raise ConfigError(f"{where} must be one of {', '.join(map(str, action.choices))}, "
                          f"got {value!r}")
    return value


def _convert(action: argparse.Action, value: Any, where: str) -> Any:
    """``value`` of the TOML file as the option's parsed value, or a ConfigError."""
    if _is_flag(action):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value if not isinstance(action, argparse._StoreFalseAction) else not value
    if action.nargs in (None, "?"):
        return _convert_one(action, value, where)
    if not isinstance(value, list):
        raise ConfigError(f"{where} must be a list, got {value!r}")
    if isinstance(action.nargs, int) and len(value) != action.nargs:
        raise ConfigError(f"{where} must be a list of {action.nargs}, got {len(value)} values")
    return [_convert_one(action, v, f"{where}[{i}]") for i, v in enumerate(value)]


def _suggest(key: str, known: Iterable[str]) -> str:
    alt = key.replace("_", "-")
    return f" (did you mean {alt!r}?)" if alt != key and alt in set(known) else ""


def command_defaults(doc: Mapping[str, Any], path: str | Path, command: str,
                     parsers: Mapping[str, argparse.ArgumentParser],
                     exclude: Iterable[str] = ()) -> dict[str, Any]:
    """The defaults ``doc`` (a ``load_config`` document) gives the subcommand ``command``,
    by option dest, after checking the whole file against every command in ``parsers``."""
    exclude = tuple(exclude)
    options = {name: settable(p, exclude) for name, p in parsers.items()}
    anywhere = {k for opts in options.values() for k in opts}
    top, tables = {}, {}
    for key, value in doc.items():
        if isinstance(value, dict):
            if key not in parsers:
                raise ConfigError(f"{path}: unknown table [{key}] (the commands are "
                                  f"{', '.join(parsers)})")
            tables[key] = value
        elif key not in anywhere:
            raise ConfigError(f"{path}: unknown key {key!r}{_suggest(key, anywhere)} (keys: "
                              f"{', '.join(sorted(anywhere))})")
        else:
            top[key] = value
    out: dict[str, Any] = {}
    for key, value in top.items():  # checked for every command that has the option
        for name, opts in options.items():
            if key in opts:
                converted = _convert(opts[key], value, f"{path}: {key!r}")
                if name == command:
                    out[opts[key].dest] = converted
    for name, table in tables.items():
        opts = options[name]
        for key, value in table.items():
            if key not in opts:
                raise ConfigError(f"{path}: unknown key {key!r} in [{name}]"
                                  f"{_suggest(key, opts)} (keys of {name}: "
                                  f"{', '.join(sorted(opts)) or 'none'})")
            converted = _convert(opts[key], value, f"{path}: [{name}] {key!r}")
            if name == command:
                out[opts[key].dest] = converted
    return out
