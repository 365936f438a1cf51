"""Validated settings for every service, from defaults < TOML file < TELEOP_* env < CLI flags.

Each service declares one pydantic-settings model (a subclass of `TeleopSettings`) and the
CLI derives its flags from that model, so `--help` always lists every field with its default
and the environment variable that overrides it. Nothing here knows about a particular service.

    class RobotSettings(TeleopSettings):
        model_config = SettingsConfigDict(env_prefix="TELEOP_ROBOT_")
        toml_table: ClassVar[str] = "robot"
        rate_hz: float = Field(50.0, gt=0, description="state publishing rate")
"""

from __future__ import annotations

import argparse
import contextvars
import difflib
import json
import logging
import os
import re
import tomllib
import types
import typing
import warnings
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from shared.keys import SESSION_PATTERN

log = logging.getLogger(__name__)

S = TypeVar("S", bound="TeleopSettings")

#: The --config file's source for the model load_settings is building (below the environment,
#: above the defaults). A context variable, not a class attribute: two threads or tasks loading
#: the same model at once never see each other's file.
_CONFIG_SOURCE: contextvars.ContextVar[ConfigFileSource | None] = contextvars.ContextVar(
    "teleop_config_source", default=None
)

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"

#: A zenoh endpoint `<proto>/<host>:<port>` (host a name, IPv4 or [IPv6]), optionally followed by
#: zenoh's `?metadata` / `#config`; or a unix socket `unixsock-stream/<path>`.
_ENDPOINT_RE = re.compile(
    r"(?:[a-z][a-z0-9]*/(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})|unixsock-stream/.+)"
    r"(?:[?#].*)?"
)


def check_endpoints(endpoints: list[str]) -> list[str]:
    """Refuse a malformed endpoint here, at start-up: zenoh only rejects it when the session opens,
    which a client would report as "router not reachable" and retry forever."""
    for ep in endpoints:
        m = _ENDPOINT_RE.fullmatch(ep)
        if m is None or (m.group("port") is not None and int(m.group("port")) > 65535):
            raise ValueError(
                f"endpoint {ep!r} is not of the form <proto>/<host>:<port>, e.g. {DEFAULT_ROUTER_ENDPOINT}"
            )
    return endpoints


def check_tls_endpoints(tls_dir: Path | None, field: str, endpoints: list[str]) -> None:
    """Secure mode speaks tls/ only: a tcp/ endpoint would be an unauthenticated way in (or out)."""
    if tls_dir is None:
        return
    plain = [ep for ep in endpoints if not ep.startswith("tls/")]
    if plain:
        raise FieldError(field, f"with tls_dir set every endpoint must be tls/<host>:<port>, got {plain}")
    if not Path(tls_dir).is_dir():
        raise FieldError(
            "tls_dir", f"TLS folder {tls_dir} does not exist; make one with `teleop certs --out {tls_dir}`"
        )


class SettingsError(ValueError):
    """A settings source (file, env, flag) held a value that does not validate."""


class FieldError(ValueError):
    """Raised by a model validator about one field: pydantic reports a model validator's error
    with no location, so load_settings could name neither the field nor the layer that set it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


#: Strings that give an optional field (help "default: none") its None back from env or a flag,
#: which cannot otherwise express "unset" over a value from the TOML file.
_NONE_TEXT = ("", "none")


class _SettingsMeta(type(BaseSettings)):  # type: ignore[misc]
    """A field may be named `json` (a command's --json flag): it shadows BaseModel.json(),
    pydantic's deprecated serialiser, which nothing here calls, so that one warning is not shown."""

    def __new__(mcs, *args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message=r'Field name "json" in ".*" shadows', category=UserWarning
            )
            return super().__new__(mcs, *args, **kwargs)


class TeleopSettings(BaseSettings, metaclass=_SettingsMeta):
    """Base for every service's settings: env prefix TELEOP_, unknown keys rejected."""

    model_config = SettingsConfigDict(
        env_prefix="TELEOP_", extra="forbid", validate_default=True, enable_decoding=False
    )
    toml_table: ClassVar[str] = ""

    @model_validator(mode="before")
    @classmethod
    def _split_lists(cls, data: Any) -> Any:
        """List fields from the environment or flags: 'a,b' or a JSON list '["a", "b"]'; an
        optional field given "none" or "" is None."""
        if not isinstance(data, dict):
            return data
        for name, info in cls.model_fields.items():
            value = data.get(name)
            if isinstance(value, str) and _is_optional(info.annotation):
                if value.strip().lower() in _NONE_TEXT:
                    data[name] = None
                    continue
            if isinstance(value, str) and _is_list(info.annotation):
                text = value.strip()
                if text.startswith("["):
                    try:
                        data[name] = json.loads(text)
                        continue
                    except json.JSONDecodeError:
                        pass
                data[name] = [v.strip() for v in text.split(",") if v.strip()]
        return data

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        config = _CONFIG_SOURCE.get()
        if config is None or config.settings_cls is not settings_cls:  # a model built from code
            return (init_settings, env_settings)
        return (init_settings, env_settings, config)


class NetworkSettings(TeleopSettings):
    """How a process joins the Zenoh network; shared by every service."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_NET_")
    toml_table: ClassVar[str] = "network"

    session_id: str = Field(
        "default",
        pattern=SESSION_PATTERN,
        description="namespace of this operator-robot pair: keys are teleop/<session_id>/...",
    )
    mode: Literal["client", "peer"] = Field("client", description="zenoh mode of a service")
    connect: list[str] = Field(
        default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT],
        description="zenoh endpoints to connect to (comma-separated)",
    )
    listen: list[str] = Field(default_factory=list, description="zenoh endpoints to listen on")
    multicast_scouting: bool = Field(False, description="enable UDP multicast scouting (leaves loopback)")
    # Bounded: an infinite pause overflows the retry loop's wait, a tiny one floods the log with
    # retries, an infinite rate spins the heartbeat loop.
    connect_retry_s: float = Field(
        0.5,
        ge=0.01,
        le=60,
        allow_inf_nan=False,
        description="pause between attempts to reach the router, s (0.01 to 60)",
    )
    heartbeat_hz: float = Field(
        2.0,
        gt=0,
        le=100,
        allow_inf_nan=False,
        description="rate of the service's Heartbeat message (at most 100)",
    )
    impair: str = Field(
        "",
        description="synthetic network impairment, e.g. 'robot/command=latency:150ms,jitter:30ms,loss:0.05'"
        " (see docs/protocol.md)",
    )
    impair_seed: int = Field(0, description="seed of the impairment's random draws")
    tls_dir: Path | None = Field(
        None,
        description="secure mode: folder made by `teleop certs` (mutual TLS, tls/ endpoints, the router's ACL);"
        " the default endpoint becomes " + DEFAULT_TLS_ENDPOINT,
    )
    tls_identity: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_-]+$",
        description="secure mode: which certificate of --tls-dir to present (default: the service's name)",
    )

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints_are_well_formed(cls, endpoints: list[str]) -> list[str]:
        return check_endpoints(endpoints)

    @field_validator("impair")
    @classmethod
    def _impair_spec_parses(cls, spec: str) -> str:
        """A bad spec is a settings error at start-up, before any session is opened."""
        if spec:
            from shared.impairment import parse_spec

            parse_spec(spec)  # ImpairmentSpecError is a ValueError: pydantic reports it on this field
        return spec

    @model_validator(mode="after")
    def _secure_endpoints(self) -> NetworkSettings:
        if self.tls_dir is not None and "connect" not in self.model_fields_set:
            self.connect = [DEFAULT_TLS_ENDPOINT]
        check_tls_endpoints(self.tls_dir, "connect", self.connect)
        check_tls_endpoints(self.tls_dir, "listen", self.listen)
        return self

    @model_validator(mode="after")
    def _client_has_a_router(self) -> NetworkSettings:
        # `--connect ''` left a client retrying for ever against no endpoint at all ("-").
        if self.mode == "client" and not self.connect:
            raise FieldError(
                "connect",
                f"a client needs at least one endpoint to connect to, e.g. {DEFAULT_ROUTER_ENDPOINT}",
            )
        return self


class RouterSettings(TeleopSettings):
    """The embedded Zenoh router (a zenoh-python session in router mode)."""

    model_config = SettingsConfigDict(env_prefix="TELEOP_ROUTER_")
    toml_table: ClassVar[str] = "router"

    listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT], description="endpoints the router listens on"
    )
    multicast_scouting: bool = Field(False, description="enable UDP multicast scouting")
    tls_dir: Path | None = Field(
        None,
        description="secure mode: folder made by `teleop certs`; listen on tls/ only, require client"
        " certificates and enforce the ACL (docs/protocol.md, Security); default endpoint "
        + DEFAULT_TLS_ENDPOINT,
    )

    @model_validator(mode="after")
    def _secure_endpoints(self) -> RouterSettings:
        if self.tls_dir is not None and "listen" not in self.model_fields_set:
            self.listen = [DEFAULT_TLS_ENDPOINT]
        check_tls_endpoints(self.tls_dir, "listen", self.listen)
        return self

    @field_validator("listen")
    @classmethod
    def _endpoints_are_well_formed(cls, endpoints: list[str]) -> list[str]:
        # `--listen ''` printed "router ready on " and listened on nothing
        if not endpoints:
            raise ValueError(
                f"the router needs at least one endpoint to listen on, e.g. {DEFAULT_ROUTER_ENDPOINT}"
            )
        return check_endpoints(endpoints)


# --------------------------------------------------------------------------- CLI derivation


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _is_list(annotation: Any) -> bool:
    """A list or tuple field, optional or not (flags and env give it as 'a,b')."""
    return any(typing.get_origin(a) in (list, tuple) for a in _union_parts(annotation)[0])


def _union_parts(annotation: Any) -> tuple[list[Any], bool]:
    """The types of an annotation other than None, and whether None is one of them."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        return [a for a in args if a is not type(None)], type(None) in args
    return [annotation], False


def _is_optional(annotation: Any) -> bool:
    return _union_parts(annotation)[1]


def _is_bool(annotation: Any) -> bool:
    return _union_parts(annotation)[0] == [bool]


def _default_text(info: FieldInfo) -> str:
    if info.default_factory is not None:
        value = info.default_factory()  # type: ignore[call-arg]
    else:
        value = info.default
    if isinstance(value, list | tuple):
        return ",".join(map(str, value)) or "none"
    if isinstance(value, Path):
        return str(value)
    if value is None or value == "":
        return "none"
    return str(value)


def add_settings_arguments(parser: argparse.ArgumentParser, model: type[TeleopSettings], title: str) -> None:
    """Add one flag per field of `model`; flags default to None so unset ones don't override env/TOML."""
    group = parser.add_argument_group(title)
    prefix = model.model_config.get("env_prefix", "TELEOP_")
    for name, info in model.model_fields.items():
        env = (prefix + name).upper()
        unset = "; 'none' unsets it" if _is_optional(info.annotation) else ""
        default = "required" if info.is_required() else f"default: {_default_text(info)}"
        helptext = f"{info.description or name} ({default}{unset}; env {env})"
        helptext = helptext.replace("%", "%%")
        dest = f"{model.__name__}.{name}"
        if _is_bool(info.annotation):
            group.add_argument(
                _flag(name), dest=dest, action=argparse.BooleanOptionalAction, default=None, help=helptext
            )
        else:
            extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
            metavar = extra.get("metavar") or ("A,B" if _is_list(info.annotation) else name.upper())
            group.add_argument(_flag(name), dest=dest, default=None, metavar=str(metavar), help=helptext)


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="TOML file with a table per settings model: " + ", ".join(f"[{t}]" for t in TOML_TABLES),
    )


def _cli_overrides(model: type[TeleopSettings], args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in model.model_fields:
        value = getattr(args, f"{model.__name__}.{name}", None)
        if value is not None:
            out[name] = value  # list fields are split by TeleopSettings._split_lists
    return out


#: Every settings model's [table] (a test checks each TeleopSettings subclass is here): a table
#: not in this list is a typo in the file, e.g. [operater], and is refused instead of ignored.
TOML_TABLES = (
    "network",
    "router",
    "robot",
    "recognizer",
    "perception",
    "operator",
    "detector_synth",
    "detector_train",
    "recorder",
    "replay",
    "intera_run",
    # the offline jobs and tools (their settings.py; services/certs.py)
    "train",
    "calibrate",
    "eval",
    "gate",
    "adapt",
    "ablate",
    "robustness",
    "synth",
    "demo",
    "certs",
    "detector_install",
    "detector_eval",
    "detector_negatives",
    "extract",
)


class ConfigFileSource(TomlConfigSettingsSource):
    """pydantic-settings' TOML source on one [table] of the --config file, with what it does not do:
    a file that is missing or unreadable, or holds a table no model has (a typo such as
    [operater]), is refused naming the file, where the library would read nothing and go on."""

    def __init__(self, settings_cls: type[TeleopSettings], path: Path) -> None:
        self.path, self.table = Path(path), settings_cls.toml_table
        if not self.path.exists():
            raise SettingsError(f"config file {path} not found")
        if not self.path.is_file():  # the library skips what is not a file
            raise SettingsError(f"config file {path} cannot be read (not a file)")
        super().__init__(settings_cls, toml_file=self.path)

    def _read_file(self, file_path: Path | Any) -> dict[str, Any]:
        path, table = self.path, self.table
        try:
            data = tomllib.loads(Path(file_path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:  # no permission, not UTF-8
            raise SettingsError(f"config file {path} cannot be read ({exc})") from exc
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"config file {path}: {exc}") from exc
        unknown = sorted(set(data) - set(TOML_TABLES))
        if unknown:
            raise SettingsError(
                f"config file {path}: unknown table(s) {unknown}; tables are {list(TOML_TABLES)}"
            )
        section = data.get(table, {}) if table else {}
        if not isinstance(section, dict):
            raise SettingsError(f"config file {path}: [{table}] must be a table")
        return section


def _env_prefix(model: type[TeleopSettings]) -> str:
    return str(model.model_config.get("env_prefix", "")).upper()


def _env_var(model: type[TeleopSettings], name: str) -> str | None:
    """The environment variable that sets field `name`, if one is set (pydantic-settings reads
    them case-insensitively)."""
    want = _env_prefix(model) + name.upper()
    return next((k for k in os.environ if k.upper() == want), None)


def _layer(
    model: type[TeleopSettings], name: str, flags: set[str], toml: dict[str, Any], config_path: Path | None
) -> str:
    """Which layer set field `name`: the highest-precedence source that holds it, by source rather
    than by comparing values (a list or a string split into one, NaN, a validator's whole-model
    input never compared equal to what the file held)."""
    if name in flags:
        return f" (flag {_flag(name)})"
    env = _env_var(model, name)
    if env is not None:
        return f" (env {env})"
    if name in toml:
        return f" (config file {config_path} [{model.toml_table}])"
    return ""


def _missing(model: type[TeleopSettings], name: str) -> str:
    """Where a required field can be given: its flag, its variable or its key in the file."""
    table = f" or {name} in [{model.toml_table}] of --config" if model.toml_table else ""
    return f"required: give {_flag(name)}, env {_env_prefix(model)}{name.upper()}{table}"


def _describe_errors(
    model: type[TeleopSettings],
    exc: ValidationError,
    flags: set[str],
    toml: dict[str, Any],
    config_path: Path | None,
) -> str:
    problems = []
    for e in exc.errors():
        loc, value = tuple(e["loc"]), e.get("input")
        cause = (e.get("ctx") or {}).get("error")
        if not loc and isinstance(cause, FieldError):  # a model validator's, about one field
            loc = (cause.field,)
            value = value.get(cause.field) if isinstance(value, dict) else getattr(value, cause.field, value)
        name = ".".join(map(str, loc)) or "?"
        if e["type"] == "missing" and len(loc) == 1:
            problems.append(f"{name}: {_missing(model, name)}")
            continue
        layer = _layer(model, str(loc[0]), flags, toml, config_path) if loc else ""
        problems.append(f"{name}{layer}: {e['msg']} (got {value!r})")
    return "; ".join(problems)


#: The root of every settings model's env prefix: a model with just this prefix (the base class,
#: a test's) cannot tell its typos from other services' and internal variables
#: (services/cli.py's TELEOP_DIE_WITH_PARENT, shared/logs.py's TELEOP_LOG_NAME).
_ENV_FAMILY = "TELEOP_"


def _subclasses(cls: type) -> list[type]:
    return [c for sub in cls.__subclasses__() for c in (sub, *_subclasses(sub))]


def _warn_unknown_env(model: type[TeleopSettings]) -> None:
    """Warn about TELEOP_<MODEL>_* variables that set nothing: a misspelt one (TELEOP_ROBOT_WATCHDOG)
    was silently ignored while the same typo in the TOML file is refused. Only warned, not
    refused: an environment is shared with other programs and versions of this one."""
    prefix = _env_prefix(model)
    if not prefix.startswith(_ENV_FAMILY) or prefix == _ENV_FAMILY:
        return
    known = {prefix + name.upper() for name in model.model_fields}
    # another model's longer prefix (none today; e.g. TELEOP_ROBOT_ and a TELEOP_ROBOT_CAMERA_)
    others = {_env_prefix(c) for c in _subclasses(TeleopSettings)}
    others = {o for o in others if len(o) > len(prefix) and o.startswith(prefix)}
    for key in sorted(os.environ):
        upper = key.upper()
        if not upper.startswith(prefix) or upper in known or any(upper.startswith(o) for o in others):
            continue
        closest = difflib.get_close_matches(upper, sorted(known), n=1, cutoff=0.0)
        log.warning(
            "environment variable %s sets no %s setting and is ignored (did you mean %s?)",
            key,
            model.__name__,
            closest[0] if closest else "?",
        )


def load_settings(model: type[S], args: argparse.Namespace | None = None, **overrides: Any) -> S:
    """Build `model` from defaults, the TOML file named by --config, TELEOP_* env and CLI flags."""
    config_path = getattr(args, "config", None) if args is not None else None
    config = ConfigFileSource(model, config_path) if config_path is not None else None
    toml = config.toml_data if config is not None else {}
    cli = _cli_overrides(model, args) if args is not None else {}
    flags = set(cli)  # `overrides` come from code, not from a layer a user could fix
    cli.update(overrides)
    flags -= set(overrides)
    _warn_unknown_env(model)
    token = _CONFIG_SOURCE.set(config)
    try:
        return model(**cli)
    except ValidationError as exc:
        problems = _describe_errors(model, exc, flags, toml, config_path)
        raise SettingsError(f"invalid {model.__name__}: {problems}") from None
    finally:
        _CONFIG_SOURCE.reset(token)


def dump_settings(settings: TeleopSettings) -> str:
    """One-line JSON of the effective settings, for the start-up log."""
    return json.dumps(settings.model_dump(mode="json"), sort_keys=True)


def add_settings_command(
    sub: argparse._SubParsersAction,
    name: str,
    help: str,
    description: str | None,
    groups: list[tuple[type[TeleopSettings], str]],
    func: Any,
) -> argparse.ArgumentParser:
    """A subcommand whose flags are `--config` plus one group per settings model."""
    p = sub.add_parser(
        name, help=help, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_argument(p)
    for model, title in groups:
        add_settings_arguments(p, model, title)
    p.set_defaults(func=func)
    return p
