"""A development certificate authority and one certificate per site identity (mutual TLS).

Every zenoh link of a secured site is TLS with client authentication: the router admits only
certificates signed by the site CA, and its access control matches each link by the certificate's
common name. The names are `ROLE.NAME` (`controller.ctl`, `building.lobby-a`, `observer.ops`,
`router.r1`, `operator.admin`: who may ask a controller to deploy a model); a building id has no dots, so a name cannot pose as another role's.

This is a development CA (a key on disk, no revocation list): a production site issues the same
names from its own PKI and keeps the CA key offline (docs/security.md).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ..controller.protocol import check_building_id
from ..errors import UsageError

ROLES = ("router", "controller", "building", "observer", "dashboard", "operator")
SITE_FILE = "site.json"  # what `certs make` issued: read by `site-config`
CA_DAYS, LEAF_DAYS = 3650, 825


@dataclass(frozen=True)
class Identity:
    role: str
    name: str

    @property
    def common_name(self) -> str:
        return f"{self.role}.{self.name}"

    def files(self, directory: Path) -> tuple[Path, Path]:
        """(certificate, private key) of this identity in `directory`."""
        return directory / f"{self.common_name}.pem", directory / f"{self.common_name}.key"


def identity(role: str, name: str) -> Identity:
    if role not in ROLES:
        raise UsageError(f"unknown role {role!r} (expected one of {', '.join(ROLES)})")
    try:
        check_building_id(name)  # the same rule for every name: one key chunk, no dots
    except ValueError:
        raise UsageError(f"{role} name {name!r}: expected 1-64 of A-Z a-z 0-9 _ -") from None
    return Identity(role, name)


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # never world-readable
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(site: str):
    key = _key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"liftshield {site} development CA")])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(ca_key, ca_cert, common_name: str | None, dns: list[str], ips: list[str],
              server: bool):
    """A certificate signed by the CA. `common_name=None` makes one with no CN at all (a test of
    what the router does with an identity it cannot read)."""
    key = _key()
    attrs = [] if common_name is None else [x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
    sans = [x509.DNSName(d) for d in dns] + [x509.IPAddress(ipaddress.ip_address(i)) for i in ips]
    now = dt.datetime.now(dt.timezone.utc)
    builder = (x509.CertificateBuilder().subject_name(x509.Name(attrs))
               .issuer_name(ca_cert.subject).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - dt.timedelta(minutes=5))
               .not_valid_after(now + dt.timedelta(days=LEAF_DAYS))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False))
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def make_site(out: Path, site: str, buildings: list[str], controllers: list[str],
              observers: list[str], routers: list[str], router_hosts: list[str],
              dashboards: list[str] = (), operators: list[str] = ()) -> dict:
    """Write ca.pem/ca.key and ROLE.NAME.pem/.key for every identity, plus site.json.
    Refuses to overwrite an existing CA: reissuing a site is a deliberate act (delete the dir)."""
    try:
        check_building_id(site)
    except ValueError:
        raise UsageError(f"--site {site!r}: expected 1-64 of A-Z a-z 0-9 _ -") from None
    if not buildings or not controllers or not routers:
        raise UsageError("a site needs at least one router, one controller and one building")
    ids = _identities(routers, controllers, buildings, observers, dashboards, operators)  # all checked first
    out.mkdir(parents=True, exist_ok=True)
    if (out / "ca.pem").exists():
        raise UsageError(f"{out / 'ca.pem'} exists: remove {out} to issue a new site "
                         f"(or `certs add` to add identities to it)")
    ca_key, ca_cert = make_ca(site)
    _write_key(out / "ca.key", ca_key)
    _write_cert(out / "ca.pem", ca_cert)
    record = {"site": site, "router_hosts": router_hosts, "identities": []}
    return _issue(out, record, ca_key, ca_cert, ids)


def add_identities(out: Path, buildings: list[str], controllers: list[str],
                   observers: list[str], dashboards: list[str] = (), operators: list[str] = ()) -> dict:
    """Issue more identities from an existing site's CA (a new building, say); the routers'
    ACL learns them when site-config renders again and the routers restart."""
    _, known = load_site(out)
    ca_key, ca_cert = load_ca(out)
    record = json.loads((out / SITE_FILE).read_text())
    new = _identities([], controllers, buildings, observers, dashboards, operators)
    clash = {i.common_name for i in new} & {i.common_name for i in known}
    if clash:
        raise UsageError(f"already issued: {', '.join(sorted(clash))}")
    return _issue(out, record, ca_key, ca_cert, new)


def _identities(routers, controllers, buildings, observers, dashboards=(), operators=()) -> list[Identity]:
    ids = ([identity("router", n) for n in routers]
           + [identity("controller", n) for n in controllers]
           + [identity("building", n) for n in buildings]
           + [identity("observer", n) for n in observers]
           + [identity("dashboard", n) for n in dashboards]
           + [identity("operator", n) for n in operators])
    names = [i.common_name for i in ids]
    if len(set(names)) != len(names):
        raise UsageError("a name appears twice in one role")
    return ids


def _issue(out: Path, record: dict, ca_key, ca_cert, ids: list[Identity]) -> dict:
    dns, ips = [], []
    for host in record["router_hosts"]:
        try:
            ips.append(str(ipaddress.ip_address(host)))
        except ValueError:
            dns.append(host)
    for i in ids:
        server = i.role == "router"  # routers are dialled, by the names in router_hosts
        key, cert = make_leaf(ca_key, ca_cert, i.common_name, dns if server else [],
                              ips if server else [], server=server)
        write_identity(out, i.common_name, key, cert)
        record["identities"].append({"role": i.role, "name": i.name,
                                     "common_name": i.common_name})
    (out / SITE_FILE).write_text(json.dumps(record, indent=2) + "\n")
    return {**record, "identities": [e for e in record["identities"]
                                     if e["common_name"] in {i.common_name for i in ids}]}


def load_site(directory: Path) -> tuple[str, list[Identity]]:
    path = directory / SITE_FILE
    if not path.is_file():
        raise UsageError(f"no {SITE_FILE} in {directory}: run `liftshield certs make` first")
    try:
        record = json.loads(path.read_text())
        ids = [identity(e["role"], e["name"]) for e in record["identities"]]
        return str(record["site"]), ids
    except (ValueError, KeyError, TypeError) as err:
        raise UsageError(f"{path}: not a site record ({err})") from None


def load_ca(directory: Path):
    """(key, certificate) of a site's CA, to issue one more identity."""
    try:
        key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
        cert = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
    except (OSError, ValueError) as err:
        raise UsageError(f"{directory}: cannot read the CA ({err})") from None
    return key, cert


def write_identity(directory: Path, stem: str, key, cert) -> tuple[Path, Path]:
    cert_path, key_path = directory / f"{stem}.pem", directory / f"{stem}.key"
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return cert_path, key_path
