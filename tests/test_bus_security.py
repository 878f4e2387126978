"""The locked bus with real Zenoh sessions on loopback: TLS, user/password authentication and the router's
access control (certificates are made here, with ``cryptography`` or the openssl CLI).

A vehicle grounds over TLS through a locked router; a peer without credentials, with a wrong password or on
plain TCP cannot even join; an authenticated vehicle can neither read another vehicle's results nor inject
frames or descriptions for it.
"""

from __future__ import annotations

import datetime
import json
import queue
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.settings import StreamConfig
from grounding_service.stream import GroundingStream
from services.bus import BusConfig, TlsConfig, access_control, open_session, router_config
from services.contract import (
    LIVELINESS_GROUNDING_WILDCARD,
    DescriptionMessage,
    FrameHeader,
    GroundingMessage,
    camera_key,
    decode_message,
    description_key,
    encode_frame,
    encode_message,
    grounding_key,
)
from services.errors import ConfigError
from tests.conftest import REPO_ROOT, free_port, wait_until
from tests.test_server_support import harbour_frame, synth_backend

zenoh = pytest.importorskip("zenoh")
DESCRIPTION = "the yellow patrol boat"
WAIT_S = 20.0
PASSWORDS = {"grounding": "g-secret", "asv0": "a0-secret", "asv1": "a1-secret"}


# --------------------------------------------------------------------------- certificates made here
def make_certificates(folder: Path) -> dict[str, Path]:
    """A CA and a router certificate for localhost/127.0.0.1 (PEM files), valid for a day."""
    paths = {name: folder / f"{name}.pem" for name in ("ca", "ca_key", "router", "router_key")}
    try:
        _with_cryptography(paths)
    except ImportError:
        openssl = shutil.which("openssl")
        if openssl is None:
            pytest.skip(
                "neither the cryptography package nor the openssl CLI is available to make certificates"
            )
        _with_openssl(openssl, paths, folder)
    return paths


def _with_cryptography(paths: dict[str, Path]) -> None:
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def build(subject: str, issuer: x509.Name | None, key, signer, ca: bool, names=()):
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
        builder = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(issuer or name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if names:
            builder = builder.add_extension(x509.SubjectAlternativeName(list(names)), critical=False)
        return builder.sign(signer, hashes.SHA256())

    ca_key, router_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = build("sgnav-test-ca", None, ca_key, ca_key, True)
    router = build(
        "localhost",
        ca.subject,
        router_key,
        ca_key,
        False,
        [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))],
    )
    pem = serialization.Encoding.PEM
    for path, key in ((paths["ca_key"], ca_key), (paths["router_key"], router_key)):
        path.write_bytes(
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
        )
    paths["ca"].write_bytes(ca.public_bytes(pem))
    paths["router"].write_bytes(router.public_bytes(pem))


def _with_openssl(openssl: str, paths: dict[str, Path], folder: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, timeout=60)

    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run(
        "req",
        "-x509",
        *curve,
        "-keyout",
        str(paths["ca_key"]),
        "-out",
        str(paths["ca"]),
        "-days",
        "1",
        "-subj",
        "/CN=sgnav-test-ca",
    )
    csr, extensions = folder / "router.csr", folder / "router.ext"
    run("req", *curve, "-keyout", str(paths["router_key"]), "-out", str(csr), "-subj", "/CN=localhost")
    extensions.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    run(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(paths["ca"]),
        "-CAkey",
        str(paths["ca_key"]),
        "-CAcreateserial",
        "-out",
        str(paths["router"]),
        "-days",
        "1",
        "-extfile",
        str(extensions),
    )


# --------------------------------------------------------------------------- the locked router
@pytest.fixture(scope="module")
def locked_bus(tmp_path_factory):
    """A locked router (Zenoh's own router mode, this project's router_config) on a free TLS port."""
    folder = tmp_path_factory.mktemp("bus")
    certificates = make_certificates(folder)
    users = folder / "users.txt"
    users.write_text("".join(f"{user}:{password}\n" for user, password in PASSWORDS.items()))
    for user, password in PASSWORDS.items():
        (folder / f"{user}.password").write_text(password + "\n")
    endpoint = f"tls/localhost:{free_port()}"
    tls = TlsConfig(
        root_ca_certificate=certificates["ca"],
        listen_certificate=certificates["router"],
        listen_private_key=certificates["router_key"],
    )
    config = router_config([endpoint], tls, users, vehicles=["asv0", "asv1"])
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))):
        yield {"endpoint": endpoint, "folder": folder, "ca": certificates["ca"]}


def member(bus: dict, user: str | None, password: str | None = None, **options) -> BusConfig:
    """A client of the locked router: TLS with the test CA, logged in as ``user``."""
    login = {}
    if user is not None:
        login = {"user": user, "password": password} if password else {"user": user}
        if not password:
            login["password_file"] = bus["folder"] / f"{user}.password"
    return BusConfig(
        mode="client",
        connect=[options.pop("endpoint", bus["endpoint"])],
        connect_timeout_ms=options.pop("connect_timeout_ms", 5000),
        tls=options.pop("tls", TlsConfig(root_ca_certificate=bus["ca"])),
        **login,
        **options,
    )


def frame(vehicle: str, seq: int) -> bytes:
    header = FrameHeader(vehicle=vehicle, seq=seq, stamp_s=0.1 * seq, width=320, height=240)
    return encode_frame(header, harbour_frame(320, 240, seed=seq))


def test_a_vehicle_grounds_over_tls_with_auth_and_nobody_else_gets_anything(locked_bus):
    grounder = Grounder(GroundingConfig(), backend=synth_backend())
    grounder.warmup()
    config = StreamConfig(bus=member(locked_bus, "grounding"), instance="locked0", heartbeat_s=0.1)
    with GroundingStream(config, grounder) as stream, open_session(member(locked_bus, "asv0")) as vehicle:
        results: queue.Queue[GroundingMessage] = queue.Queue()
        vehicle.declare_subscriber(
            grounding_key("asv0"),
            lambda s: results.put(decode_message(GroundingMessage, s.payload.to_bytes())),
        )
        wait_until(
            lambda: list(vehicle.liveliness().get(LIVELINESS_GROUNDING_WILDCARD, timeout=1)),
            WAIT_S,
            "the grounding service's liveliness token, seen through the router's access control",
        )
        vehicle.put(
            description_key("asv0"),
            encode_message(DescriptionMessage(vehicle="asv0", description=DESCRIPTION)),
        )
        message = None
        for seq in range(100):
            vehicle.put(camera_key("asv0"), frame("asv0", seq))
            try:
                message = results.get(timeout=0.3)
                break
            except queue.Empty:
                continue
        assert message is not None, "no grounding result over the locked bus"
        assert message.vehicle == "asv0" and message.result.description == DESCRIPTION

        # Another vehicle, logged in: it sees none of asv0's traffic and cannot speak for it.
        with open_session(member(locked_bus, "asv1")) as other:
            seen: list[str] = []
            other.declare_subscriber("sgnav/**", lambda s: seen.append(str(s.key_expr)))
            other.declare_subscriber(grounding_key("asv0"), lambda s: seen.append(str(s.key_expr)))
            time.sleep(0.3)
            received = stream.stats.frames_received
            other.put(
                description_key("asv0"),
                encode_message(DescriptionMessage(vehicle="asv0", description="the red buoy")),
            )
            for seq in range(200, 210):
                other.put(camera_key("asv0"), frame("asv0", seq))  # spoofed
                vehicle.put(camera_key("asv0"), frame("asv0", seq + 1000))  # the real vehicle goes on
                time.sleep(0.03)
            wait_until(lambda: not results.empty(), WAIT_S, "asv0 still grounded")
            time.sleep(0.3)
            mine = [key for key in seen if "asv1" not in key]
            own_puts = {
                camera_key("asv0"),
                description_key("asv0"),
            }  # its own puts, echoed inside its session
            assert set(mine) <= own_puts, mine
            assert stream.sessions.current_description("asv0") == DESCRIPTION  # the spoofed one never arrived
            assert stream.stats.frames_received - received <= 10  # only asv0's own 10 frames
            grounded = []
            while not results.empty():
                grounded.append(results.get().frame_seq)
            # No spoofed frame was grounded, the vehicle's own were (a late result for one of its
            # first-phase frames may still arrive here under load).
            assert any(seq >= 1000 for seq in grounded) and not set(range(200, 210)) & set(grounded), grounded

        # No credentials, a wrong password, plain TCP, an unknown CA: the router lets none of them in.
        stranger = locked_bus["folder"] / "stranger"
        stranger.mkdir(exist_ok=True)
        for refused in (
            member(locked_bus, None, connect_timeout_ms=1000),
            member(locked_bus, "asv1", "wrong-password", connect_timeout_ms=1000),
            BusConfig(
                mode="client",
                connect=[locked_bus["endpoint"].replace("tls/", "tcp/")],
                connect_timeout_ms=1000,
                user="asv0",
                password=PASSWORDS["asv0"],
            ),
            # The right password, but it does not trust the router's certificate (another CA).
            member(
                locked_bus,
                "asv0",
                connect_timeout_ms=1000,
                tls=TlsConfig(root_ca_certificate=make_certificates(stranger)["ca"]),
            ),
        ):
            with pytest.raises(zenoh.ZError):
                open_session(refused).__enter__()
        assert stream.health_problem() is None


def test_the_access_control_block_is_deny_by_default_and_per_vehicle():
    block = access_control(["asv0", "asv7"])
    assert block["enabled"] and block["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in block["rules"]}
    assert rules["asv7-publish"]["key_exprs"][:5] == [
        "sgnav/asv7/camera/image_raw",
        "sgnav/asv7/state",
        "sgnav/asv7/episode",
        "sgnav/asv7/cmd_vel",
        "sgnav/asv7/grounding/description",
    ]
    assert rules["asv7-publish"]["key_exprs"][5:] == [  # the ROS 2 bridge keys of its own topics
        "asv7/camera/image_raw",
        "asv7/camera/image_raw/compressed",
        "asv7/odom",
        "asv7/episode",
        "asv7/cmd_vel",
        "asv7/grounding/description",
    ]
    assert rules["asv7-subscribe"]["key_exprs"] == ["sgnav/asv7/**", "asv7/**"]
    assert "*/camera/image_raw/compressed" in rules["grounding-in"]["key_exprs"]
    assert rules["grounding-out"]["key_exprs"] == [
        "sgnav/*/grounding/target",
        "*/grounding/detections",
        "*/grounding/z_t",
    ]
    assert all(rule["permission"] == "allow" for rule in block["rules"])
    assert not [
        key
        for rule in block["rules"]
        if rule["id"].startswith("asv7")
        for key in rule["key_exprs"]
        if "asv0" in key
    ]
    with pytest.raises(ConfigError, match="both"):
        access_control(["grounding"])
    with pytest.raises(ConfigError, match="valid id"):
        access_control(["a b"])
    with pytest.raises(ConfigError, match="key root"):
        access_control(["sgnav"])


def test_bus_config_refuses_half_locked_settings(tmp_path):
    ca = tmp_path / "ca.pem"
    with pytest.raises(ValueError, match="needs tls"):
        BusConfig(connect=["tls/localhost:7447"])
    with pytest.raises(ValueError, match="plain text"):
        BusConfig(connect=["tcp/localhost:7447"], tls=TlsConfig(root_ca_certificate=ca))
    with pytest.raises(ValueError, match="no password"):
        BusConfig(user="asv0")
    with pytest.raises(ValueError, match="listen_certificate"):
        BusConfig(listen=["tls/0.0.0.0:7447"], tls=TlsConfig(root_ca_certificate=ca))
    with pytest.raises(ConfigError, match="no such file"):
        BusConfig(user="asv0", password_file=tmp_path / "missing").to_zenoh()
    locked = BusConfig(
        connect=["tls/localhost:7447"], tls=TlsConfig(root_ca_certificate=ca), user="a", password="s3cr3t-pw"
    )
    settings = locked.zenoh_settings()
    assert settings["transport/link/tls/root_ca_certificate"] == str(ca)
    assert settings["transport/auth/usrpwd/user"] == "a" and locked.locked
    assert "s3cr3t-pw" not in repr(locked)  # the password stays out of logs and reprs
    assert BusConfig().zenoh_settings()["transport/link/rx/max_message_size"] == 64 * 1024 * 1024


def _json5_body(path: Path) -> dict:
    """The file's JSON (its ``//`` comment lines removed)."""
    return json.loads(
        "\n".join(line for line in path.read_text().splitlines() if not line.lstrip().startswith("//"))
    )


def test_the_shipped_secure_router_config_is_router_config_for_the_compose_fleet():
    shipped = _json5_body(REPO_ROOT / "services" / "zenoh" / "router-secure.json5")
    tls = TlsConfig(
        root_ca_certificate=Path("/etc/zenoh/tls/ca.pem"),
        listen_certificate=Path("/etc/zenoh/tls/router.pem"),
        listen_private_key=Path("/etc/zenoh/tls/router-key.pem"),
    )
    expected = router_config(["tls/0.0.0.0:7447"], tls, "/etc/zenoh/users.txt", vehicles=["asv0"])
    assert shipped == expected
    zenoh.Config.from_json5(json.dumps(shipped))  # and Zenoh accepts it


def test_the_default_router_config_has_no_rest_plugin_and_bounds_messages():
    text = (REPO_ROOT / "services" / "zenoh" / "router.json5").read_text()
    config = zenoh.Config.from_file(str(REPO_ROOT / "services" / "zenoh" / "router.json5"))
    assert json.loads(config.get_json("plugins")) == {} and not re.search(r"^\s*rest\s*:", text, re.M)
    assert json.loads(config.get_json("transport/link/rx/max_message_size")) == 64 * 1024 * 1024


def test_a_locked_bus_is_configured_from_the_server_config_file(tmp_path):
    from grounding_service.stream_cli import build_stream_config

    (tmp_path / "pw").write_text("g-secret\n")
    path = tmp_path / "server.yaml"
    path.write_text(
        "stream:\n  bus:\n    mode: client\n    connect: [tls/router:7447]\n"
        f"    tls: {{root_ca_certificate: {tmp_path / 'ca.pem'}}}\n    user: grounding\n"
        f"    password_file: {tmp_path / 'pw'}\n"
    )
    bus = build_stream_config(path).stream.bus
    assert bus.locked and bus.mode == "client" and bus.secret() == "g-secret"
    assert bus.zenoh_settings()["connect/endpoints"] == ["tls/router:7447"]


def test_ros2_bridge_keys_follow_the_same_split(locked_bus):
    """The zenoh-bridge-ros2dds keys: a vehicle's own topics reach the grounding user; another vehicle
    neither sees them nor speaks for it (raw payloads: the router decides on keys alone)."""
    from services import ros2

    with (
        open_session(member(locked_bus, "grounding")) as grounding,
        open_session(member(locked_bus, "asv0")) as vehicle,
        open_session(member(locked_bus, "asv1")) as other,
    ):
        at_grounding: queue.Queue[str] = queue.Queue()
        at_vehicle: queue.Queue[bytes] = queue.Queue()
        at_other: list[bytes] = []  # payloads: its own spoofed puts echo inside its session
        grounding.declare_subscriber(
            ros2.ros2_wildcard(ros2.CAMERA), lambda s: at_grounding.put(str(s.key_expr))
        )
        vehicle.declare_subscriber(
            ros2.ros2_key("asv0", ros2.CMD_VEL), lambda s: at_vehicle.put(s.payload.to_bytes())
        )
        other.declare_subscriber("asv0/**", lambda s: at_other.append(s.payload.to_bytes()))
        other.declare_subscriber(
            ros2.ros2_wildcard(ros2.ODOM), lambda s: at_other.append(s.payload.to_bytes())
        )
        time.sleep(0.3)
        for _ in range(20):
            vehicle.put(ros2.ros2_key("asv0", ros2.CAMERA), b"image")
            vehicle.put(ros2.ros2_key("asv0", ros2.ODOM), b"odom")
            other.put(ros2.ros2_key("asv0", ros2.CMD_VEL), b"spoofed")
            grounding.put(ros2.ros2_key("asv0", ros2.Z_T), b"z")
            time.sleep(0.03)
            if not at_grounding.empty():
                break
        vehicle.put(ros2.ros2_key("asv0", ros2.CMD_VEL), b"own")
        assert at_grounding.get(timeout=WAIT_S) == "asv0/camera/image_raw"
        assert at_vehicle.get(timeout=WAIT_S) == b"own"  # the spoofed commands never arrived
        time.sleep(0.3)
        assert at_vehicle.empty()
        assert set(at_other) <= {b"spoofed"}, set(at_other)
