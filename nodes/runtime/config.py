"""Strict, typed configuration: YAML into frozen dataclasses.

One YAML file configures the stack: the namespace, the Zenoh endpoints, and a section
per node under ``nodes:``. Every section is read into a frozen dataclass; a key that the
dataclass does not declare is an error at start-up that names the key and the file,
because a misspelt ``max_speed_mps`` silently falling back to a default is how robots
hit walls. Relative paths in a config are relative to the current working directory.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file is unreadable, has an unknown key, or a value of the wrong type."""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(tp: Any, value: Any, where: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        member = _plugin_member(args, value, where, source)
        if member is not None:
            return from_mapping(member, value, source, where)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, where, source)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{source}: bad value for {where}: {value!r}")
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        # Enums are written by value in YAML ("rrtconnect", "lethal").
        try:
            return tp(value)
        except ValueError:
            allowed = [m.value for m in tp]
            raise ConfigError(f"{source}: {where} must be one of {allowed}, got {value!r}") from None
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{source}: {where} must be one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: {where} must be a mapping, got {type(value).__name__}")
        return from_mapping(tp, value, source, where)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: {where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]", source) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: {where} must have {len(args)} items, got {len(value)}")
        return tuple(
            _coerce(a, v, f"{where}[{i}]", source) for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: {where} must be a mapping, got {value!r}")
        kt = args[0] if len(args) == 2 else str
        vt = args[1] if len(args) == 2 else Any
        if kt is int:
            # YAML keys such as ``3:`` arrive as int; quoted ones as strings of digits.
            bad = [k for k in value if isinstance(k, bool) or not str(k).lstrip("-").isdigit()]
            if bad:
                raise ConfigError(f"{source}: {where} keys must be integers, got {bad[0]!r}")
            return {int(k): _coerce(vt, v, f"{where}.{k}", source) for k, v in value.items()}
        return {str(k): _coerce(vt, v, f"{where}.{k}", source) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {where} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: {where} must be a number, got {value!r}")
        try:
            return float(value)
        except OverflowError:
            raise ConfigError(f"{source}: {where} is out of range: {value}") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {where} must be a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {where} must be a path string, got {value!r}")
        return Path(value)
    raise ConfigError(f"{source}: {where} has an unsupported type {_type_name(tp)}")


def _plugin_name(cls: Any) -> str | None:
    """The registered name of a plugin config: its ``plugin: Literal["name"]`` field."""
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        return None
    hint = typing.get_type_hints(cls).get("plugin")
    if typing.get_origin(hint) is Literal and len(typing.get_args(hint)) == 1:
        name = typing.get_args(hint)[0]
        return name if isinstance(name, str) else None
    return None


def _plugin_member(args: tuple[Any, ...], value: Any, where: str, source: str) -> Any:
    """The member of a union of plugin configs that a mapping's ``plugin`` names (the
    first member when it names none), or None when the union is not one of plugin
    configs. Dispatching on the name, rather than trying each member, keeps the error
    about the chosen plugin's own keys."""
    members = [a for a in args if a is not type(None)]
    names = [_plugin_name(a) for a in members]
    if not members or any(n is None for n in names) or not isinstance(value, Mapping):
        return None
    chosen = value.get("plugin", names[0])
    for name, member in zip(names, members, strict=True):
        if name == chosen:
            return member
    raise ConfigError(f"{source}: {where}.plugin must be one of {names}, got {chosen!r}")


def from_mapping(cls: type[T], data: Mapping[str, Any], source: str, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``, refusing unknown keys.

    Args:
        source: the file the data came from, named in every error.
        where: the dotted path of this section inside the file, for the errors.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    for key in data:
        if key not in fields:
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}' (known keys here: {', '.join(sorted(fields))})"
            )
    kwargs = {k: _coerce(hints[k], v, f"{prefix}{k}", source) for k, v in data.items()}
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{source}: missing required key '{prefix}{missing[0]}'")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: bad value in {where or 'top level'}: {exc}") from exc


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; I/O and syntax errors become :class:`ConfigError`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML ({exc})") from exc
    except RecursionError:
        raise ConfigError(f"{path}: invalid YAML (nested too deeply)") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping")
    return data


@dataclass(frozen=True)
class SecurityConfig:
    """Who may join the stack's Zenoh network, and what each may do.

    Attributes:
        users_file: ``user:password`` lines (Zenoh's usrpwd dictionary). The router
            admits only these users; node ``N`` joins as user ``N`` with its line's
            password; other users are outside identities (``observer``, ``operator``).
        access_control: the router enforces the stack's access rules
            (:mod:`nodes.runtime.security`): each key is written only by the nodes that
            own it, e.g. ``{ns}/cmd_vel`` by the planner, ``{ns}/map/integrate`` by the
            mapper; anything not granted is denied.
        tls_ca_certificate: with TLS endpoints (``tls/host:port``), the CA every session
            checks the router's certificate against.
        tls_router_certificate, tls_router_private_key: the router's certificate chain
            and key (PEM).
    """

    users_file: str
    access_control: bool = True
    tls_ca_certificate: str | None = None
    tls_router_certificate: str | None = None
    tls_router_private_key: str | None = None

    def __post_init__(self) -> None:
        pair = (self.tls_router_certificate, self.tls_router_private_key)
        if (pair[0] is None) != (pair[1] is None):
            raise ValueError("give both tls_router_certificate and tls_router_private_key")


@dataclass(frozen=True)
class ZenohConfig:
    """How a node reaches the others.

    Attributes:
        mode: "client" (through the router, the default) or "peer".
        router_listen: where ``fremen-nav up`` opens its embedded router.
        connect: endpoints nodes connect to; empty means the router's.
        listen: extra endpoints a node listens on (peer mode).
        multicast_scouting: off by default; the robot's network is not ours to flood.
        connect_timeout_s: how long a client waits for the router at start-up (the
            launcher starts nodes right after the router; a robot may boot in any order).
        security: authentication and access control (None: an open loopback network).
        router_connect: other routers the embedded router connects to (the server's,
            from the robot's onboard PC, say), so that the nodes behind each reach the
            others'; it keeps retrying while they are down.
    """

    mode: Literal["client", "peer"] = "client"
    router_listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    connect_timeout_s: float = 30.0
    security: SecurityConfig | None = None
    router_connect: tuple[str, ...] = ()

    def endpoints(self) -> tuple[str, ...]:
        return self.connect or self.router_listen


@dataclass(frozen=True)
class NodeEntry:
    """The launcher's part of a node section, stripped before the node reads it.

    Attributes:
        enabled: start this node with ``fremen-nav up``.
        implementation: which built-in implementation of the node's role runs
            (:mod:`nodes.runtime.registry`; None: the role's default), e.g.
            ``ground_truth`` for the localiser in simulation.
        command: run this argv instead of a built-in node (a program of one's own that
            speaks the role's keys); ``{config}`` is replaced by the config path.
    """

    enabled: bool = True
    implementation: str | None = None
    command: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.implementation is not None and self.command:
            raise ValueError("give either implementation or command, not both")


LAUNCHER_KEYS = ("enabled", "implementation", "command")


@dataclass(frozen=True)
class StackConfig:
    """The top level of a stack config file.

    Attributes:
        namespace: the robot's key prefix, ``{ns}``.
        robot: the robot description file (``configs/robots/*.yaml``); None: the
            SCITOS-G5 description shipped with the stack.
        utc_offset_s: the robot's (the world's) time zone, east of UTC. A naive ISO 8601
            time anywhere in the config, in a query or on the command line means this
            zone, in every node.
        use_sim_time: nodes run on ``{ns}/clock``.
        max_message_bytes: per key suffix (e.g. ``map``), the largest payload a node
            accepts, overriding the key registry's limit.
        stamp_window_s: (past, future): a sensor message (:attr:`keys.Topic.live`)
            stamped more than this far behind or ahead of the node's clock is dropped,
            e.g. ``[60, 5]`` on a robot; null (default): no check. Off by default
            because a simulator's warps move the clock hours at once, and a laser
            stamped by its device's counter takes a while to follow such a jump.
    """

    namespace: str = "robot"
    robot: str | None = None
    utc_offset_s: float = 0.0
    use_sim_time: bool = False
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    nodes: dict[str, Any] = field(default_factory=dict)
    max_message_bytes: dict[str, int] = field(default_factory=dict)
    stamp_window_s: tuple[float, float] | None = None
    source: str = field(default="<defaults>", compare=False)

    def __post_init__(self) -> None:
        ns = self.namespace
        if not (-14 * 3600 <= self.utc_offset_s <= 14 * 3600):
            raise ValueError(f"utc_offset_s {self.utc_offset_s} is not a time zone offset")
        if not ns or ns != ns.strip("/") or any(c in ns for c in "*$?#@ ") or "//" in ns:
            raise ValueError(f"namespace {ns!r} is not a valid Zenoh key prefix")
        if any(v <= 0 for v in self.max_message_bytes.values()):
            raise ValueError("max_message_bytes must be positive")
        if self.stamp_window_s is not None and not all(
                math.isfinite(v) and v > 0 for v in self.stamp_window_s):
            raise ValueError("stamp_window_s must be two positive numbers of seconds")

    def node_section(self, name: str) -> dict[str, Any]:
        raw = self.nodes.get(name)
        if raw is None:
            return {}
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{self.source}: nodes.{name} must be a mapping")
        return {k: v for k, v in raw.items() if k not in LAUNCHER_KEYS}

    def node_entry(self, name: str) -> NodeEntry:
        raw = self.nodes.get(name) or {}
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{self.source}: nodes.{name} must be a mapping")
        part = {k: v for k, v in raw.items() if k in LAUNCHER_KEYS}
        return from_mapping(NodeEntry, part, self.source, f"nodes.{name}")

    def node_config(self, name: str, cls: type[T]) -> T:
        """The typed config of node ``name``: unknown keys are an error."""
        return from_mapping(cls, self.node_section(name), self.source, f"nodes.{name}")


def load_stack(path: str | Path) -> StackConfig:
    data = read_yaml(path)
    if "source" in data:
        raise ConfigError(f"{path}: unknown key 'source'")
    data = dict(data)
    stack = from_mapping(StackConfig, data, str(path))
    return dataclasses.replace(stack, source=str(path))
