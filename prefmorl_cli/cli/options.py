"""Command-line options generated from the config dataclasses, so that every setting has a flag.

The field docstrings of `config.py` become the options' help, and the flag values are turned back
into one frozen `TrainConfig`; the dataclasses stay the single source of names, defaults and help.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import typing
from collections.abc import Callable
from functools import cache
from typing import Any, Literal

import typer

from prefmorl_cli import config as cfg
from prefmorl_cli.cli.errors import SettingError
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.tasks import TaskError, check_config, find_task, resolve, unalias
from prefmorl_cli.tasks.delivery import OBJECTIVE_SETS

#: (dataclass, flag prefix, TrainConfig attribute holding it or None for TrainConfig itself); the
#: `env` section is Efficient Delivery's world, its env kwargs spelled `--env-SETTING`.
SECTIONS: tuple[tuple[type, str, str | None], ...] = (
    (cfg.TrainConfig, "", None),
    (cfg.TaskConfig, "", "task"),
    (cfg.DQNConfig, "", "dqn"),
    (cfg.LearnerConfig, "w-", "learner"),
    (EnvConfig, "env-", "env"),
)
#: Flags renamed from their field names for the user's sake.
RENAMED = {"total_steps": "steps", "name": "task", "env_id": "env"}
#: Plain-typed fields that take only a few values: the flag offers them as choices, as a Literal does.
CHOICES: dict[tuple[str | None, str], Any] = {}
#: Efficient Delivery's own spellings that are no config field (`tasks.delivery.alias`): flag, type,
#: default (never given unless typed) and help.
ALIAS_FLAGS: tuple[tuple[str, Any, Any, str], ...] = (
    (
        "objectives",
        Literal[tuple(OBJECTIVE_SETS)],  # type: ignore[valid-type]
        3,
        "Efficient Delivery's objectives given to pmorl and expert: 3 = all, 2 = delivery + charging, "
        "1 = delivery only (its --helpers 1,2 / 1 / none); refused on other tasks.",
    ),
)
PANELS = {
    None: "Run",
    "task": "Task",
    "dqn": "DQN",
    "learner": "Weight learner (W) and trajectory buffer",
    "env": "Environment",
}


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (the string literal right after it)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, following in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


@dataclasses.dataclass(frozen=True)
class Flag:
    param: str  # Python parameter name of the generated command
    section: str | None
    field: str
    hint: Any
    default: Any


def flags() -> list[Flag]:
    out = [Flag(name, None, name, hint, default) for name, hint, default, _ in ALIAS_FLAGS]
    for cls, prefix, section in SECTIONS:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                continue
            name = prefix.replace("-", "_") + RENAMED.get(f.name, f.name)
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            hint = CHOICES.get((section, f.name), hints[f.name])
            out.append(Flag(name, section, f.name, hint, default))
    return out


def _option(flag: Flag, docs: dict[str, str]) -> inspect.Parameter:
    hint, default = flag.hint, flag.default
    aliases = {name: text for name, _, _, text in ALIAS_FLAGS}
    help_text = (
        aliases.get(flag.field)
        if flag.section is None and flag.field in aliases
        else docs.get(flag.field, "")
    )
    cli_name = "--" + flag.param.replace("_", "-")
    panel = PANELS[flag.section]
    if hint is bool:
        option = typer.Option(
            default, f"{cli_name}/--no-{cli_name[2:]}", help=help_text, rich_help_panel=panel
        )
        annotation: Any = bool
    elif typing.get_origin(hint) is dict:
        option = typer.Option(json.dumps(default), cli_name, help=help_text, rich_help_panel=panel)
        annotation = str
    elif typing.get_origin(hint) is Literal:
        # Typer offers a Literal's values as choices, lists them in --help, refuses any other with a
        # usage error, and hands the command the plain value: the config (and so the run id) is as before.
        option = typer.Option(default, cli_name, help=help_text, rich_help_panel=panel)
        annotation = hint
    elif typing.get_origin(hint) is tuple or _is_optional(hint):
        shown = _show(default)
        option = typer.Option(shown, cli_name, help=help_text, rich_help_panel=panel)
        annotation = str
    else:
        option = typer.Option(default, cli_name, help=help_text, rich_help_panel=panel)
        annotation = hint
    return inspect.Parameter(
        flag.param, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation
    )


def _is_optional(hint: Any) -> bool:
    return type(None) in typing.get_args(hint)


def _show(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def _parse(flag: Flag, raw: Any) -> Any:
    hint = flag.hint
    if not isinstance(raw, str) or hint is str:
        return raw
    try:
        if typing.get_origin(hint) is dict:
            value = json.loads(raw)
            if not isinstance(value, dict):
                raise ValueError(raw)
            return value
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        if _is_optional(hint) and inner and typing.get_origin(inner[0]) is tuple:
            if raw.strip().lower() == "none":
                return None
            kind = typing.get_args(inner[0])[0]
            return tuple(kind(part) for part in raw.split(",") if part.strip())
        if typing.get_origin(hint) is tuple:
            kind = typing.get_args(hint)[0]
            return tuple(kind(part) for part in raw.split(",") if part.strip())
        if _is_optional(hint):
            if raw.strip().lower() in ("none", "skip", ""):
                return None
            kind = next(a for a in typing.get_args(hint) if a is not type(None))
            return kind(raw)
    except ValueError:
        raise typer.BadParameter(f"--{flag.param.replace('_', '-')}: cannot read {raw!r}") from None
    return raw


def _flag_path(flag: Flag) -> str:
    return flag.field if flag.section is None else f"{flag.section}.{flag.field}"


@cache
def _flag_names() -> dict[str, str]:
    return {_flag_path(flag): "--" + flag.param.replace("_", "-") for flag in flags()}


def flag_name(path: str) -> str:
    """The CLI flag of the setting at a dotted config path (`dqn.gamma` -> `--gamma`); a task's env
    kwarg is named inside `--env-kwargs` (`task.env_kwargs.size` -> `--env-kwargs size`)."""
    if path.startswith("task.env_kwargs."):
        return f"--env-kwargs {path.removeprefix('task.env_kwargs.')}"
    return _flag_names().get(path, path)


def with_config_options(extra: list[inspect.Parameter]) -> Callable[[Callable], Callable]:
    """Give a command one option per config field (after its own `extra` parameters).

    The wrapped function receives `config=TrainConfig(...)` plus its own parameters. `--preset`
    picks the settings the flags start from; a flag given on the command line overrides it.
    """
    all_flags = flags()

    def decorate(func: Callable) -> Callable:
        context_param = inspect.Parameter("ctx", inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context)
        params = [context_param, *extra, _preset_option()]
        for flag in all_flags:
            cls = next(c for c, _, s in SECTIONS if s == flag.section)
            params.append(_option(flag, field_docs(cls)))

        def command(**kwargs: Any) -> Any:
            own = {p.name: kwargs.pop(p.name) for p in extra}
            preset, context = kwargs.pop("preset"), kwargs.pop("ctx")
            # By name: Typer carries its own copy of click, whose enum is not click's.
            given = {
                name
                for name in kwargs
                if getattr(context.get_parameter_source(name), "name", None) not in ("DEFAULT", "DEFAULT_MAP")
            }
            renamed: dict[str, str] = {}
            try:
                # --objectives and --env-* given on another task are refused, whatever their value.
                config = build_config(all_flags, kwargs, preset, given, renamed)
                config = resolve(config)  # what the config leaves open (None) is the task's
                check_config(config)  # before the command touches the runs folder or a lock
            except cfg.ConfigError as error:
                raise SettingError(error.render(lambda path: renamed.get(path) or flag_name(path))) from None
            except TaskError as error:
                raise SettingError(str(error)) from None
            return func(config=config, **own)

        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        command.__doc__ = func.__doc__
        command.__name__ = func.__name__
        return command

    return decorate


def _preset_option() -> inspect.Parameter:
    option = typer.Option(
        cfg.DEFAULT_PRESET,
        "--preset",
        help="Settings to start from; flags given as well override them.",
        rich_help_panel=PANELS[None],
        # Shown as the enumerated options are; checked by `preset_settings`, whose one-line error
        # names the presets, so that a preset registered at run time is accepted as well.
        metavar=f"<{'|'.join(cfg.PRESETS)}>",
    )
    return inspect.Parameter("preset", inspect.Parameter.KEYWORD_ONLY, default=option, annotation=str)


def build_config(
    all_flags: list[Flag],
    values: dict[str, Any],
    preset: str = cfg.DEFAULT_PRESET,
    given: set[str] | None = None,
    renamed: dict[str, str] | None = None,
) -> cfg.TrainConfig:
    """The config of the flag `values` over `preset`; only the flags in `given` (default: all) count.
    A task's own spellings (`--objectives`, `--env-SETTING`) become its settings; `renamed` gets the
    flag each such setting was given by, to name it by in a message."""
    try:
        start = cfg.with_settings(cfg.TrainConfig(), cfg.preset_settings(preset))
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--preset") from None
    settings = {}
    for flag in all_flags:
        if given is None or flag.param in given:
            path = flag.field if flag.section is None else f"{flag.section}.{flag.field}"
            settings[path] = _parse(flag, values[flag.param])
    if settings.get("task.env_id") and "task.name" not in settings:
        settings["task.name"] = cfg.GYM_TASK  # --env ID alone names the task
    config_paths = unalias(settings)
    if renamed is not None:
        owner = find_task(config_paths.get("task.name", cfg.DEFAULT_TASK))
        for flag in all_flags:
            path = _flag_path(flag)
            translated = owner.alias(path, flag.default) if owner is not None and owner.alias else None
            if translated is not None and (flag.param in (given or ()) or "." in path):
                renamed[translated[0]] = "--" + flag.param.replace("_", "-")
    kwargs = config_paths.pop("task.env_kwargs", None)
    config = cfg.with_settings(start, config_paths)
    if kwargs is not None:
        config = cfg.with_settings(config, {"task.env_kwargs": {**config.task.env_kwargs, **kwargs}})
    return config
