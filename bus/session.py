"""Opening zenoh sessions for the rovshield bus (configs/bus.toml, see bus.config).

    open_session(bus_config, user="observer")          a client of the vehicle's router
    open_session(bus_config, user="router", router=True) the router itself (the `router` node)

Why client mode and one router: zenoh enforces access control in the session that accepts a
connection. With every node a client of one router, every message passes that router, which
checks each client's user/password and applies the ACL; peers that connected to each other
directly would bypass it. Multicast and gossip scouting are off: endpoints are explicit.

The ACL (zenoh 1.x `access_control`): default allow; a rule denying ingress `put` on
rov/*/shield/command for a subject with no conditions (= every authenticated client), and a
rule allowing it for the subject of the command writers' user names. Measured with zenoh
1.10.2: the writers' puts pass, anyone else's are dropped at the router. Do not declare
subjects that no policy references: with an extra unused subject the deny rule stopped
matching (observed with 1.10.2).

zenoh reads the router's password dictionary from a file: it is written to a private
(0600) temporary file for the open call and removed right after.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from typing import TYPE_CHECKING, Any

from bus.config import BusConfig
from bus.keys import ROOT, SHIELD_COMMAND

if TYPE_CHECKING:
    import zenoh

__all__ = ["BusConnectError", "acl_block", "client_config", "open_session", "router_config"]

COMMAND_KEY_PATTERN = f"{ROOT}/*/{SHIELD_COMMAND}"


class BusConnectError(RuntimeError):
    """The session could not be opened (router not reachable in time, bad credentials)."""


def _scouting_off() -> dict[str, Any]:
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def acl_block(bus: BusConfig) -> dict[str, Any]:
    """The router's zenoh `access_control` block for this bus."""
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": "deny_command_put",
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": [COMMAND_KEY_PATTERN],
            },
            {
                "id": "allow_command_put",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": [COMMAND_KEY_PATTERN],
            },
        ],
        "subjects": [
            {"id": "everyone"},
            {"id": "command_writers", "usernames": list(bus.command_writers)},
        ],
        "policies": [
            {"rules": ["deny_command_put"], "subjects": ["everyone"]},
            {"rules": ["allow_command_put"], "subjects": ["command_writers"]},
        ],
    }


def router_config(bus: BusConfig, dictionary_file: str | None) -> dict[str, Any]:
    """zenoh config (as a dict) of the listening router session."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [bus.router_endpoint]},
        "connect": {"endpoints": []},
        "scouting": _scouting_off(),
    }
    if bus.auth_enabled:
        config["transport"] = {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}}
    if bus.acl_enabled:
        config["access_control"] = acl_block(bus)
    return config


def client_config(bus: BusConfig, user: str) -> dict[str, Any]:
    """zenoh config (as a dict) of a node's client session logging in as `user`."""
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [bus.router_endpoint]},
        "scouting": _scouting_off(),
    }
    if bus.auth_enabled:
        config["transport"] = {
            "auth": {"usrpwd": {"user": user, "password": bus.password_of(user)}}
        }
    return config


def _open(config: dict[str, Any]) -> zenoh.Session:
    import zenoh

    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh=debug shows zenoh's own log on stderr
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def _open_router(bus: BusConfig) -> zenoh.Session:
    if not bus.auth_enabled:
        return _open(router_config(bus, None))
    fd, path = tempfile.mkstemp(prefix="rovshield-bus-users-", suffix=".txt")
    try:
        with os.fdopen(fd, "w") as handle:  # mkstemp creates it 0600
            handle.writelines(f"{user}:{password}\n" for user, password in bus.users.items())
        return _open(router_config(bus, path))
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


def open_session(
    bus_config: BusConfig, user: str = "observer", *, router: bool = False
) -> zenoh.Session:
    """Open a zenoh session on the bus: a client logging in as `user`, or the router.

    A client retries for bus_config.connect_timeout_s while the router is not up yet; then
    BusConnectError (also for wrong credentials, which the router refuses the same way).
    Use the session in a `with` block (zenoh.Session is a context manager).
    """
    import zenoh

    if router:
        try:
            return _open_router(bus_config)
        except zenoh.ZError as error:
            raise BusConnectError(
                f"cannot listen on {bus_config.router_endpoint} ({error}); is another router "
                "running on that port?"
            ) from None
    config = client_config(bus_config, user)
    deadline = time.monotonic() + bus_config.connect_timeout_s
    while True:
        try:
            return _open(config)
        except zenoh.ZError as error:
            if time.monotonic() >= deadline:
                raise BusConnectError(
                    f"user {user!r} cannot connect to the router at {bus_config.router_endpoint} "
                    f"within {bus_config.connect_timeout_s} s ({error}); is the router node "
                    "running, and is the password right?"
                ) from None
            time.sleep(0.2)
