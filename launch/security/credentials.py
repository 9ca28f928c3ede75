"""Per-run credentials: a certificate authority, a certificate and key per process, and the Zenoh
config file that makes each process speak mutual TLS under the fleet's access control.

Files go in a directory only the owner can enter (0700); private keys are 0600 and created
exclusively (never over an existing file). Nothing secret is ever put on a command line or in a
log: a process gets the path of its config file (``--config``), which names its key file.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from flotilla.common.formation.graph import Formation
from flotilla.common.network import access
from flotilla.common.network.placement import Placement
from flotilla.common.wire import keys

CA_FILE = "ca.pem"
OPERATOR_DIR = "operator"  # with a fleet file: DIR/operator, the operator's own directory
VALID_DAYS = 30  # a run's credentials; a multi-host fleet re-runs `flotilla keys` to renew


class CredentialsError(ValueError):
    """Credentials that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Credentials:
    """Where one process's files are."""

    name: str  # the certificate's common name, the ACL subject
    config: Path  # the Zenoh config file to pass as --config


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write_private(path: Path, data: bytes) -> None:
    # O_EXCL: never reuse (or follow a link planted at) an existing path
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


class Authority:
    """A fresh certificate authority that signs the certificates of one fleet."""

    def __init__(self) -> None:
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        self.not_before = now - datetime.timedelta(minutes=5)  # tolerate small clock skews
        self.not_after = now + datetime.timedelta(days=VALID_DAYS)
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(_name("flotilla fleet CA"))
            .issuer_name(_name("flotilla fleet CA"))
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(self.not_before)
            .not_valid_after(self.not_after)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=False, content_commitment=False, key_encipherment=False,
                    data_encipherment=False, key_agreement=False, key_cert_sign=True,
                    crl_sign=True, encipher_only=False, decipher_only=False,
                ),
                critical=True,
            )
            .sign(self.key, hashes.SHA256())
        )

    def issue(self, cn: str, hosts: Iterable[str]) -> tuple[bytes, bytes]:
        """(certificate PEM, private key PEM) for ``cn``, valid for the addresses ``hosts`` (a
        peer dialling this process checks that the address it dialled is one of them)."""
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(cn))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(self.not_before)
            .not_valid_after(self.not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.SubjectAlternativeName([_san(h) for h in dict.fromkeys(hosts)]),
                critical=False,
            )
            .add_extension(
                x509.ExtendedKeyUsage(
                    [x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                     x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(self.key, hashes.SHA256())
        )
        return _cert_pem(cert), _key_pem(key)


def zenoh_config(directory: Path, cn: str, acl: dict[str, object]) -> dict[str, object]:
    """The Zenoh config of process ``cn`` whose files are in ``directory`` (on its host; Zenoh
    reads them relative to its working directory, so the path is made absolute): TLS links
    only, mutual authentication against the fleet's CA, and the fleet's access control."""
    cert, key, ca = (str(directory / f) for f in (f"{cn}.pem", f"{cn}.key", CA_FILE))
    return {
        # none by default (Zenoh's would be every interface): the command line names them
        "listen": {"endpoints": []},
        "connect": {"endpoints": []},
        "transport": {
            "link": {
                # a tcp/ or udp/ endpoint (no authentication) is refused outright, not only
                # unused; quic/ is TLS 1.3 inside QUIC, with the same certificates
                "protocols": ["tls", "quic"],
                "tls": {
                    "root_ca_certificate": ca,
                    "listen_certificate": cert,
                    "listen_private_key": key,
                    "connect_certificate": cert,
                    "connect_private_key": key,
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                    "close_link_on_expiration": True,
                },
            }
        },
        "access_control": acl,
    }


def write_fleet(
    directory: Path,
    formation: Formation,
    fleet: str,
    observed: bool = True,
    router: bool = False,
    hosts: dict[str, str] | None = None,
    files_at: Path | None = None,
    placement: Placement | None = None,
    ros2: bool = False,
    presence: bool = False,
) -> dict[str, Credentials]:
    """Make ``directory`` (0700, must not exist) with the CA and every process's files.

    ``hosts`` maps a subject (``access.subject(v)``, ``"launcher"``, ``"observer"``, ...) to the
    address its peers dial; absent ones are on loopback. ``files_at`` is where the configs say
    the files are (default ``directory``): where they will be installed on the hosts. With a
    ``placement`` (a fleet file), every host gets a directory of its own, ``directory/<host>``,
    holding the CA's certificate and only its own processes' keys, so that each host is given
    its own secrets and no other's; ``files_at`` is then where each host installs its directory.
    ``ros2`` adds the ROS 2 view's rights and a ``ros2`` subject, whose config is a ROS 2
    bridge's (zenoh-bridge-ros2dds ``-c``): its Zenoh ``namespace`` is the view's prefix, so
    that the bridge's ROS topic /vessel_3/odom is the view's key (across hosts, its files are
    in the coordinator's directory). ``presence``: the vessels sense each other (the
    scenario's safety filter is on, common.network.access). Every fleet has an ``operator``
    (the only subject that may command it, `flotilla command`); with a ``placement`` its
    files are in ``directory/operator``.
    Returns the credentials by subject.
    """
    if placement is not None and OPERATOR_DIR in placement.hosts:
        raise CredentialsError(f"hosts.{OPERATOR_DIR}: the name of the operator's directory "
                               "in the credentials: call the host something else")
    directory.mkdir(mode=0o700, parents=False, exist_ok=False)
    os.chmod(directory, 0o700)  # whatever the umask
    fleet_grants = access.grants(formation, fleet, observed, router, ros2, presence)
    addresses = placement.addresses() if placement is not None else (hosts or {})
    ca = Authority()
    homes: dict[str, tuple[Path, Path]] = {}  # subject: (its directory here, there)
    if placement is None:
        homes = dict.fromkeys(
            (g.subject for g in fleet_grants), (directory, (files_at or directory).absolute())
        )
    else:
        for host in placement.hosts:
            here = directory / host
            here.mkdir(mode=0o700)
            there = (files_at or here).absolute()
            homes |= dict.fromkeys(placement.subjects_on(host), (here, there))
        if ros2:
            homes[access.ROS2] = homes[access.LAUNCHER]  # the coordinator's
        # the operator's machine is usually none of the fleet's hosts (a laptop ashore): its
        # files go in a directory of their own, to be given to the operator alone
        here = directory / OPERATOR_DIR
        here.mkdir(mode=0o700)
        homes[access.OPERATOR] = (here, (files_at or here).absolute())
    for here in {h for h, _ in homes.values()}:
        (here / CA_FILE).write_bytes(_cert_pem(ca.cert))
    out = {}
    for g in fleet_grants:
        if g.subject not in homes:
            continue  # not placed on any host: e.g. an observer the fleet file leaves out
        here, there = homes[g.subject]
        host = addresses.get(g.subject, "127.0.0.1")
        cert, key = ca.issue(g.subject, [host, "127.0.0.1", "localhost"])
        (here / f"{g.subject}.pem").write_bytes(cert)
        _write_private(here / f"{g.subject}.key", key)
        config = here / f"{g.subject}.json5"
        acl = access.access_control(
            fleet_grants, access.linked(formation, fleet_grants, g.subject, presence)
        )
        doc = zenoh_config(there, g.subject, acl)
        if g.subject == access.ROS2:
            doc["namespace"] = keys.ros2_prefix(fleet)
        config.write_text(json.dumps(doc, indent=1) + "\n")
        os.chmod(config, 0o600)
        out[g.subject] = Credentials(g.subject, config)
    return out


def host_credentials(
    directory: Path, placement: Placement, host: str, fleet: str
) -> dict[str, Credentials]:
    """The credentials of the processes that ``host`` runs, from a directory that
    ``flotilla keys --hosts`` wrote (``DIR/<host>``, copied to that host). Every config must be
    there, name key files that are there, and be the given fleet's."""
    if not directory.is_dir():
        raise CredentialsError(f"--keys {directory}: no such directory")
    out = {}
    for who in placement.subjects_on(host):
        config = directory / f"{who}.json5"
        try:
            text = config.read_text()
            doc = json.loads(text)
        except FileNotFoundError:
            raise CredentialsError(
                f"--keys {directory}: no {config.name}: these are not host {host!r}'s "
                f"credentials (it runs {', '.join(placement.subjects_on(host))})"
            ) from None
        except (OSError, ValueError) as exc:
            raise CredentialsError(f"--keys {config}: cannot read it: {exc}") from None
        tls = doc.get("transport", {}).get("link", {}).get("tls", {})
        for name in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
            if not Path(tls.get(name, "")).is_file():
                raise CredentialsError(
                    f"--keys {config}: names {tls.get(name)!r}, which is not on this host "
                    "(install the files where `flotilla keys --install-dir` said)"
                )
        if keys.start_key(fleet) not in text:
            raise CredentialsError(
                f"--keys {config}: made for another fleet than {fleet!r} (--fleet, or the "
                "fleet file's fleet, must be the one `flotilla keys` was given)"
            )
        out[who] = Credentials(who, config)
    return out
