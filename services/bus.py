"""Zenoh session configuration shared by every service, and the locked bus (TLS, users, access control).

Multicast scouting is off by default: opening drops from ~500 ms to ~1 ms, and multicast does not
cross a Docker bridge network anyway. Peers find each other through explicit endpoints.

Locking the bus uses what Zenoh itself provides:

* TLS transport: ``tls/host:port`` endpoints and :class:`TlsConfig` (the CA that signed the router's
  certificate; the router's own certificate and key when listening; optionally client certificates).
* User/password authentication: ``user`` with ``password_file`` (or ``password``) on every process, and
  ``users_file`` (``user:password`` lines) on whatever accepts connections, normally the router.
* Access control on the router, keyed by user name (:func:`access_control`): a vehicle ``v`` may publish
  only its own camera, state, episode, command and description keys and subscribe only to ``sgnav/v/**``
  (its own results among them); the grounding service may read every camera and description and write
  every result. :func:`router_config` builds a whole locked router configuration, and
  ``services/zenoh/router-secure.json5`` is that configuration for the compose fleet.

On a locked bus every service connects to the router in ``client`` mode: peers gossip and connect to each
other directly, and a direct peer-to-peer link would bypass the router's access control.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator

from services.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: How long a session waits for a peer to come up before failing (ms); -1 waits forever.
DEFAULT_CONNECT_TIMEOUT_MS = 3000
#: Largest message a session accepts from the network (Zenoh's default is 1 GiB): a raw rgb8 frame of the
#: largest image (4096 x 4096 x 3 bytes, ``services.images.MAX_IMAGE_PIXELS``) and its header fit.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024
#: User name of the grounding service on a locked bus.
GROUNDING_USER = "grounding"
_SECURE_SCHEMES = ("tls/", "quic/")


class TlsConfig(BaseModel):
    """TLS files of one process (PEM). Paths are read by Zenoh when the session opens."""

    model_config = ConfigDict(extra="forbid")

    root_ca_certificate: Path = Field(
        description="CA certificate that signed the certificates of the other side"
    )
    listen_certificate: Path | None = Field(default=None, description="This process's certificate, to listen")
    listen_private_key: Path | None = Field(default=None, description="Its private key")
    connect_certificate: Path | None = Field(default=None, description="Client certificate (mutual TLS)")
    connect_private_key: Path | None = Field(default=None, description="Its private key")
    enable_mtls: bool = Field(default=False, description="Listening: require client certificates")
    verify_name_on_connect: bool = Field(
        default=True, description="Check the router's name against its certificate"
    )

    @model_validator(mode="after")
    def _pairs(self) -> TlsConfig:
        for kind in ("listen", "connect"):
            certificate, key = getattr(self, f"{kind}_certificate"), getattr(self, f"{kind}_private_key")
            if (certificate is None) != (key is None):
                raise ValueError(f"tls: give {kind}_certificate and {kind}_private_key together")
        return self


class BusConfig(BaseModel):
    """How a process joins the Zenoh bus."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=list, description="Endpoints to listen on (tcp/127.0.0.1:7447)")
    connect: list[str] = Field(default_factory=list, description="Endpoints to connect to")
    multicast_scouting: bool = False
    connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS
    max_message_bytes: int = Field(
        default=MAX_MESSAGE_BYTES, ge=64 * 1024, description="Largest message received"
    )
    tls: TlsConfig | None = Field(default=None, description="TLS files (with tls/ endpoints)")
    user: str | None = Field(
        default=None, min_length=1, max_length=64, description="User name on a locked bus"
    )
    password: SecretStr | None = Field(default=None, description="Its password (prefer password_file)")
    password_file: Path | None = Field(
        default=None, description="File holding the password on its first line"
    )
    users_file: Path | None = Field(
        default=None, description="'user:password' lines: the users this process lets connect to it"
    )

    @model_validator(mode="after")
    def _consistent(self) -> BusConfig:
        if self.user is not None and self.password is None and self.password_file is None:
            raise ValueError(f"bus user {self.user!r} has no password: give password_file (or password)")
        if self.user is None and (self.password is not None or self.password_file is not None):
            raise ValueError("a bus password without a user: give user too")
        endpoints = [*self.listen, *self.connect]
        secure = [e for e in endpoints if e.startswith(_SECURE_SCHEMES)]
        if secure and self.tls is None:
            raise ValueError(f"endpoint {secure[0]!r} needs tls: at least tls.root_ca_certificate")
        if self.tls is not None:
            plain = [e for e in endpoints if not e.startswith(_SECURE_SCHEMES)]
            if plain:
                raise ValueError(
                    f"tls is set but endpoint {plain[0]!r} is not tls/: it would carry plain text"
                )
            if (
                any(e.startswith(_SECURE_SCHEMES) for e in self.listen)
                and self.tls.listen_certificate is None
            ):
                raise ValueError("listening on tls/ needs tls.listen_certificate and tls.listen_private_key")
        return self

    @property
    def locked(self) -> bool:
        """Whether this process authenticates (and, with TLS, encrypts) its links."""
        return self.user is not None or self.users_file is not None

    def secret(self) -> str | None:
        """The bus password (read from ``password_file`` if given), or None."""
        if self.password is not None:
            return self.password.get_secret_value()
        if self.password_file is None:
            return None
        path = Path(self.password_file)
        if not path.is_file():
            raise ConfigError(f"bus password_file {path}: no such file")
        lines = path.read_text(encoding="utf-8").splitlines()
        if not lines or not lines[0].strip():
            raise ConfigError(f"bus password_file {path} is empty: put the password on its first line")
        return lines[0].strip()

    def zenoh_settings(self) -> dict[str, Any]:
        """The Zenoh configuration keys (``a/b/c`` paths) this bus configuration sets."""
        settings: dict[str, Any] = {
            "mode": self.mode,
            "scouting/multicast/enabled": self.multicast_scouting,
            "transport/link/rx/max_message_size": self.max_message_bytes,
        }
        if self.listen:
            settings["listen/endpoints"] = list(self.listen)
        if self.connect:
            settings["connect/endpoints"] = list(self.connect)
            settings["connect/timeout_ms"] = self.connect_timeout_ms
        if self.tls is not None:
            for name, value in self.tls.model_dump().items():
                if value is not None:
                    settings[f"transport/link/tls/{name}"] = str(value) if isinstance(value, Path) else value
        if self.user is not None:
            settings["transport/auth/usrpwd/user"] = self.user
            settings["transport/auth/usrpwd/password"] = self.secret()
        if self.users_file is not None:
            settings["transport/auth/usrpwd/dictionary_file"] = str(self.users_file)
        return settings

    def to_zenoh(self) -> Any:
        """A ``zenoh.Config`` for this bus configuration (imports zenoh lazily)."""
        import zenoh

        config = zenoh.Config()
        for key, value in self.zenoh_settings().items():
            config.insert_json5(key, json.dumps(value))
        return config


def parse_endpoints(text: str | None) -> list[str]:
    """Comma-separated endpoint list from a CLI flag."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


def bus_config_from(
    path: Path | None,
    source: str,
    *,
    mode: str | None = None,
    listen: str | None = None,
    connect: str | None = None,
    defaults: dict[str, Any] | None = None,
) -> BusConfig:
    """A command's ``BusConfig``: ``defaults``, then the ``--bus-config`` file (YAML or JSON: TLS, user,
    password_file...), then the endpoint flags that were given (comma-separated), each over the last.

    Raises:
        ConfigError: the file is missing or invalid, or the result is (the message names the field).
    """
    from services.config import load_file, validate

    data: dict[str, Any] = dict(defaults or {})
    if path is not None:
        data.update(load_file(BusConfig, path).model_dump(exclude_unset=True))
    flags = {"mode": mode, "listen": listen, "connect": connect}
    for key, value in flags.items():
        if value is not None:
            data[key] = value if key == "mode" else parse_endpoints(value)
    return validate(BusConfig, data, source)


@contextlib.contextmanager
def open_session(config: BusConfig) -> Iterator[Any]:
    """Open a Zenoh session and always close it: an unclosed session with a callback
    subscriber keeps the process alive forever."""
    import zenoh

    session = zenoh.open(config.to_zenoh())
    try:
        yield session
    finally:
        session.close()


# --------------------------------------------------------------------------- the locked router
_LIVELINESS = ("liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def _rule(rule_id: str, messages: Iterable[str], flows: Iterable[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": list(flows),
        "permission": "allow",
        "key_exprs": list(keys),
    }


def access_control(
    vehicles: Iterable[str], grounding_users: Iterable[str] = (GROUNDING_USER,)
) -> dict[str, Any]:
    """The router's ``access_control`` block: deny by default, each vehicle its own keys only.

    A vehicle ``v`` logs in as user ``v`` (its simulator or vehicle computer and its control client share
    it). It may publish (ingress ``put``) only ``sgnav/v/camera/image_raw``, ``state``, ``episode``,
    ``cmd_vel`` and ``grounding/description``; subscribe to, and receive, only ``sgnav/v/**`` (its own results
    on ``sgnav/v/grounding/target`` among them, never another vehicle's); serve and query its own
    ``sgnav/v/sim/reset``; hold its own liveliness tokens and see the grounding service's. A grounding user
    reads every vehicle's camera and description and publishes every vehicle's results.

    The ROS 2 keys of ``zenoh-bridge-ros2dds`` (``v/camera/image_raw``, ``v/odom``, ..., see
    :mod:`services.ros2`) follow the same split: a vehicle publishes its own sensor, episode, command and
    description topics and subscribes to ``v/**``; a grounding user reads every vehicle's camera (raw and
    compressed) and description and publishes every vehicle's detections and z_t.

    Raises:
        ConfigError: a vehicle id the contract refuses, the id ``sgnav`` (the key root), or a vehicle
            named like a grounding user.
    """
    import re

    from services import ros2
    from services.contract import ROOT, VEHICLE_ID_PATTERN

    vehicles, grounding_users = list(dict.fromkeys(vehicles)), list(dict.fromkeys(grounding_users))
    for name in [*vehicles, *grounding_users]:
        if not re.fullmatch(VEHICLE_ID_PATTERN, name):
            raise ConfigError(f"bus user {name!r} is not a valid id: use 1-64 letters, digits, '_' or '-'")
    if ROOT in vehicles:
        # its ROS 2 namespace "sgnav/**" would be every vehicle's project keys
        raise ConfigError(f"vehicle id {ROOT!r} is the project's key root: choose another id")
    clash = set(vehicles) & set(grounding_users)
    if clash:
        raise ConfigError(f"{sorted(clash)[0]!r} cannot be both a vehicle and a grounding user")
    # The ROS 2 topics a vehicle's own computers publish through the bridge.
    vehicle_topics = (
        ros2.CAMERA,
        ros2.CAMERA_COMPRESSED,
        ros2.ODOM,
        ros2.EPISODE,
        ros2.CMD_VEL,
        ros2.DESCRIPTION,
    )
    rules = [
        _rule(
            "grounding-in",
            ["declare_subscriber", "put"],
            ["ingress", "egress"],
            [
                "sgnav/*/camera/image_raw",
                "sgnav/*/grounding/description",
                *(ros2.ros2_wildcard(t) for t in (ros2.CAMERA, ros2.CAMERA_COMPRESSED, ros2.DESCRIPTION)),
            ],
        ),
        _rule(
            "grounding-out",
            ["put"],
            ["ingress"],
            ["sgnav/*/grounding/target", *(ros2.ros2_wildcard(t) for t in (ros2.DETECTIONS, ros2.Z_T))],
        ),
        _rule("grounding-alive", ["liveliness_token"], ["ingress"], ["sgnav/alive/grounding/*"]),
    ]
    subjects = [{"id": "grounding", "usernames": grounding_users}]
    policies = [
        {
            "id": "grounding",
            "rules": ["grounding-in", "grounding-out", "grounding-alive"],
            "subjects": ["grounding"],
        }
    ]
    for v in vehicles:
        own = f"sgnav/{v}"
        rules += [
            _rule(
                f"{v}-publish",
                ["put"],
                ["ingress"],
                [
                    f"{own}/camera/image_raw",
                    f"{own}/state",
                    f"{own}/episode",
                    f"{own}/cmd_vel",
                    f"{own}/grounding/description",
                    *(ros2.ros2_key(v, t) for t in vehicle_topics),
                ],
            ),
            _rule(
                f"{v}-subscribe",
                ["declare_subscriber", "put"],
                ["ingress", "egress"],
                [f"{own}/**", f"{v}/**"],
            ),
            _rule(
                f"{v}-reset",
                ["declare_queryable", "query", "reply"],
                ["ingress", "egress"],
                [f"{own}/sim/reset"],
            ),
            _rule(
                f"{v}-alive",
                ["liveliness_token"],
                ["ingress", "egress"],
                [f"sgnav/alive/sim/{v}", f"sgnav/alive/control/{v}"],
            ),
            _rule(
                f"{v}-watch",
                [*_LIVELINESS],
                ["ingress", "egress"],
                ["sgnav/alive/grounding/*", f"sgnav/alive/sim/{v}", f"sgnav/alive/control/{v}"],
            ),
        ]
        subjects.append({"id": f"vehicle-{v}", "usernames": [v]})
        policies.append(
            {
                "id": f"vehicle-{v}",
                "rules": [f"{v}-publish", f"{v}-subscribe", f"{v}-reset", f"{v}-alive", f"{v}-watch"],
                "subjects": [f"vehicle-{v}"],
            }
        )
    # Zenoh's own "@/..." admin space is left out: denied, like everything no rule allows.
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    listen: list[str],
    tls: TlsConfig,
    users_file: str | Path,
    vehicles: Iterable[str],
    grounding_users: Iterable[str] = (GROUNDING_USER,),
) -> dict[str, Any]:
    """A whole locked router configuration (JSON for ``zenohd -c`` or ``zenoh.Config.from_json5``):
    router mode on ``listen`` (tls/ endpoints), users from ``users_file`` only, :func:`access_control`,
    no REST plugin, the message-size limit. Raises ``ConfigError`` for a plain or a missing endpoint."""
    if not listen or any(not e.startswith(_SECURE_SCHEMES) for e in listen):
        raise ConfigError(f"a locked router listens on tls/ (or quic/) endpoints only, not {listen!r}")
    tls_settings = {
        k: str(v) if isinstance(v, Path) else v for k, v in tls.model_dump().items() if v is not None
    }
    if "listen_certificate" not in tls_settings:
        raise ConfigError("a locked router needs tls.listen_certificate and tls.listen_private_key")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {
            "link": {"tls": tls_settings, "rx": {"max_message_size": MAX_MESSAGE_BYTES}},
            "auth": {"usrpwd": {"dictionary_file": str(users_file)}},
        },
        "access_control": access_control(vehicles, grounding_users),
    }
