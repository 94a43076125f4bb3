"""Loading and validating configs/bus.toml (the zenoh bus: endpoint, users, access control).

`load_bus_config(path=None)` returns a frozen `BusConfig`; a bad file raises `ConfigError`
naming the file, the key and what is allowed. The default path is $ROVSHIELD_BUS_CONFIG when
set (so one launcher can hand every child process the same bus, e.g. on a free test port),
else configs/bus.toml of the repository.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "BUS_CONFIG_ENV",
    "DEFAULT_BUS_CONFIG",
    "BusConfig",
    "ConfigError",
    "load_bus_config",
    "load_toml",
    "repo_root",
]

BUS_CONFIG_ENV = "ROVSHIELD_BUS_CONFIG"


def repo_root() -> Path:
    """The repository root (the folder holding configs/)."""
    return Path(__file__).resolve().parent.parent


DEFAULT_BUS_CONFIG = repo_root() / "configs" / "bus.toml"
_ENDPOINT = re.compile(r"^tcp/(?P<host>[^:/\s]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


class ConfigError(ValueError):
    """A config file is missing, unreadable or holds a bad value (message names file and key)."""


@dataclass(frozen=True)
class BusConfig:
    """The bus of one vehicle.

    vehicle: name in the keys; router_endpoint: "tcp/<host>:<port>" the router listens on and
    clients connect to; connect_timeout_s: how long a client retries while the router starts;
    auth_enabled + users (user name -> password; a node logs in as its own name); acl_enabled +
    command_writers (the only users that may put on rov/*/shield/command); path: the file.
    """

    vehicle: str = "rov0"
    router_endpoint: str = "tcp/127.0.0.1:7447"
    connect_timeout_s: float = 10.0
    auth_enabled: bool = True
    users: Mapping[str, str] = dataclasses.field(default_factory=dict)
    acl_enabled: bool = True
    command_writers: tuple[str, ...] = ("shield",)
    path: str = ""

    def with_endpoint(self, endpoint: str) -> BusConfig:
        """A copy on another router endpoint (tests: a free port)."""
        _check_endpoint(endpoint, self.path or "<BusConfig>", "bus.router_endpoint")
        return dataclasses.replace(self, router_endpoint=endpoint)

    def password_of(self, user: str) -> str:
        """The password of `user` (ConfigError if the user is not in [auth.users])."""
        try:
            return self.users[user]
        except KeyError:
            raise ConfigError(
                f"{self.path}: [auth.users] has no user {user!r} "
                f"(known: {', '.join(sorted(self.users))})"
            ) from None


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file; ConfigError naming the file when it is missing or malformed."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None


def _get(table: Mapping[str, Any], key: str, kind: type, where: str, default: Any) -> Any:
    value = table.get(key.rsplit(".", 1)[-1], default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(f"{where}: key {key} must be a {kind.__name__}, got {value!r}")
    return value


def _check_endpoint(endpoint: str, where: str, key: str) -> None:
    match = _ENDPOINT.match(endpoint)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise ConfigError(
            f"{where}: key {key} = {endpoint!r}; allowed: 'tcp/<host>:<port>', port 1..65535"
        )


def load_bus_config(path: str | os.PathLike[str] | None = None) -> BusConfig:
    """Read and validate a bus config (default: $ROVSHIELD_BUS_CONFIG or configs/bus.toml)."""
    if path is None:
        path = os.environ.get(BUS_CONFIG_ENV) or DEFAULT_BUS_CONFIG
    where = str(path)
    data = load_toml(path)
    unknown = sorted(set(data) - {"bus", "auth", "acl"})
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {unknown}; allowed: bus, auth, acl")
    bus = data.get("bus", {})
    auth = data.get("auth", {})
    acl = data.get("acl", {})
    vehicle = _get(bus, "bus.vehicle", str, where, "rov0")
    if not _NAME.match(vehicle):
        raise ConfigError(f"{where}: key bus.vehicle = {vehicle!r}; allowed: [A-Za-z0-9_.-]+")
    endpoint = _get(bus, "bus.router_endpoint", str, where, "tcp/127.0.0.1:7447")
    _check_endpoint(endpoint, where, "bus.router_endpoint")
    timeout = _get(bus, "bus.connect_timeout_s", float, where, 10.0)
    if not 0.1 <= timeout <= 600.0:
        raise ConfigError(f"{where}: key bus.connect_timeout_s = {timeout}; allowed 0.1..600")
    auth_enabled = _get(auth, "auth.enabled", bool, where, True)
    users_table = auth.get("users", {})
    if not isinstance(users_table, Mapping):
        raise ConfigError(f'{where}: [auth.users] must be a table of user = "password"')
    users = {}
    for user, password in users_table.items():
        if not _NAME.match(user):
            raise ConfigError(
                f"{where}: auth.users: bad user name {user!r}; allowed [A-Za-z0-9_.-]+"
            )
        if not isinstance(password, str) or not password or ":" in password or "\n" in password:
            raise ConfigError(
                f"{where}: key auth.users.{user}: password must be a non-empty string "
                "without ':' or newlines"
            )
        users[user] = password
    if auth_enabled and not users:
        raise ConfigError(f"{where}: auth.enabled = true needs at least one user in [auth.users]")
    acl_enabled = _get(acl, "acl.enabled", bool, where, True)
    writers = acl.get("command_writers", ["shield"])
    if not isinstance(writers, list) or not all(isinstance(w, str) for w in writers):
        raise ConfigError(f"{where}: key acl.command_writers must be a list of user names")
    if acl_enabled and not auth_enabled:
        raise ConfigError(
            f"{where}: acl.enabled = true needs auth.enabled = true (the ACL matches user names)"
        )
    missing = [w for w in writers if auth_enabled and w not in users]
    if missing:
        raise ConfigError(f"{where}: acl.command_writers {missing} are not in [auth.users]")
    return BusConfig(
        vehicle=vehicle,
        router_endpoint=endpoint,
        connect_timeout_s=timeout,
        auth_enabled=auth_enabled,
        users=users,
        acl_enabled=acl_enabled,
        command_writers=tuple(writers),
        path=where,
    )
