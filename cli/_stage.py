"""What every stage command shares: ``-o/--output``, ``--config FILE``, ``--allow-empty``,
deprecated spellings, and turning flags + YAML into the stage's config.

A command collects the flags the user gave (None when not given) as a dict of config fields,
and `build_config` merges them over the ``--config`` YAML (flags win) and validates the result
through the stage's pydantic config: a bad value is one line naming the option (exit 2).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

import click

from toolkit.stages._base import StageConfig


def deprecation(old: str, new: str) -> None:
    click.echo(f"Warning: {old} is deprecated and will be removed in the next release; use {new}", err=True)


def deprecated_alias(old: str, new: str, dest: str, **kwargs) -> Callable:
    """A hidden option `old` that fills `dest` (the new option's parameter) with a deprecation note."""

    def callback(ctx: click.Context, param: click.Parameter, value):
        if value is None or value == () or value is False:
            return None
        deprecation(old, new)
        ctx.meta.setdefault("deprecated_values", {})[dest] = value
        return None

    return click.option(old, f"_deprecated_{dest}", hidden=True, expose_value=False, callback=callback,
                        help=f"Deprecated spelling of {new}.", **kwargs)


def stage_options(output_help: str) -> Callable:
    """Decorator: -o/--output (+ hidden deprecated --out), --config FILE and --allow-empty."""

    def deco(f: Callable) -> Callable:
        @functools.wraps(f)
        def wrapper(*args, **kwargs):
            ctx = click.get_current_context()
            for dest, value in ctx.meta.get("deprecated_values", {}).items():
                if kwargs.get(dest) in (None, (), False):
                    kwargs[dest] = value
            return f(*args, **kwargs)

        wrapper = click.option("--allow-empty", is_flag=True, default=None,
                               help="Accept an empty or all-NaN result (otherwise an error, exit 2).")(wrapper)
        wrapper = click.option("--config", "config_file", type=click.Path(dir_okay=False), default=None,
                               help="YAML with the same fields as the flags (paths relative to it); "
                                    "flags given on the command line override it.")(wrapper)
        wrapper = deprecated_alias("--out", "-o/--output", "output", type=click.Path())(wrapper)
        return click.option("-o", "--output", type=click.Path(), default=None, help=output_help)(wrapper)

    return deco


def build_config(cls: type[StageConfig], config_file: str | None, values: Mapping[str, Any],
                 names: dict[str, str] | None = None) -> StageConfig:
    """The stage config from ``--config`` (if given) with the given flags on top; output required."""
    given = {k: v for k, v in values.items() if v is not None and v != ()}
    names = {k: "--" + k.replace("_", "-") for k in cls.model_fields} | (names or {})
    if config_file is not None:
        cfg = cls.from_yaml(config_file, given, names)
    else:
        cfg = cls.build(given, "options", names)
    if cfg.output is None:
        raise click.UsageError("Missing option '-o' / '--output' (or an output field in --config).")
    return cfg


def model_options(model: type, prefix: str, help_texts: Mapping[str, str] | None = None,
                  renamed: Mapping[str, tuple[str, float]] | None = None, exclude: tuple[str, ...] = ()) -> Callable:
    """Decorator: one option per field of the pydantic `model`, default None (= the model's default).

    The option is ``--field-name`` (or ``renamed[field] = (option, factor)``, whose value is
    divided by `factor` into the field's unit); booleans become ``--x/--no-x``; Literal fields a
    choice. The values arrive as keyword arguments ``<prefix><field>``; `nested_values` collects
    them. The model's defaults and descriptions are the single source, so a field added to the
    model is an option at once.
    """
    import typing

    help_texts = dict(help_texts or {})
    renamed = dict(renamed or {})

    def deco(f: Callable) -> Callable:
        for name, field in reversed(list(model.model_fields.items())):
            if name in exclude:
                continue
            ann = field.annotation
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            if typing.get_origin(ann) is typing.Union and len(args) == 1:
                ann = args[0]
            opt, factor = renamed.get(name, ("--" + name.replace("_", "-"), 1.0))
            default = field.get_default(call_default_factory=True)
            if factor != 1.0 and isinstance(default, (int, float)):
                default = default * factor
            text = help_texts.get(name) or field.description or name.replace("_", " ")
            text = f"{text} [default {default}]"
            dest = prefix + name
            if ann is bool:
                f = click.option(f"{opt}/--no-{opt[2:]}", dest, default=None, help=text)(f)
            elif typing.get_origin(ann) is typing.Literal:
                f = click.option(opt, dest, type=click.Choice([str(a) for a in typing.get_args(ann)]),
                                 default=None, help=text)(f)
            elif ann in (int, float, str):
                f = click.option(opt, dest, type=ann, default=None, help=text)(f)
        return f

    return deco


def nested_values(kwargs: dict, prefix: str, renamed: Mapping[str, tuple[str, float]] | None = None) -> dict:
    """Pop the `model_options` values out of `kwargs`: {field: value} of those given."""
    renamed = dict(renamed or {})
    out = {}
    for key in [k for k in kwargs if k.startswith(prefix)]:
        v = kwargs.pop(key)
        name = key[len(prefix):]
        if v is not None:
            factor = renamed.get(name, ("", 1.0))[1]
            out[name] = v / factor if factor != 1.0 else v
    return out


def output_option(help_text: str, dest: str = "out", required: bool = True, default: str | None = None) -> Callable:
    """Decorator: ``-o/--output`` into parameter `dest`, with ``--out`` kept as a hidden deprecated
    spelling (for commands that are not stages: simulate, report, reproduce)."""

    def deco(f: Callable) -> Callable:
        @functools.wraps(f)
        def wrapper(*args, **kwargs):
            ctx = click.get_current_context()
            if kwargs.get(dest) is None:
                kwargs[dest] = ctx.meta.get("deprecated_values", {}).get(dest, default)
            if required and kwargs[dest] is None:
                raise click.UsageError("Missing option '-o' / '--output'.")
            return f(*args, **kwargs)

        wrapper = deprecated_alias("--out", "-o/--output", dest, type=click.Path(file_okay=False))(wrapper)
        shown = f"{help_text} [default {default}]" if default is not None else help_text
        return click.option("-o", "--output", dest, type=click.Path(file_okay=False), default=None, help=shown)(wrapper)

    return deco
