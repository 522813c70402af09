"""Certificates for a farm with mutual TLS: one private CA, one certificate per role.

Dask runs the pickled code it receives, so anyone who can open a connection to a
scheduler or worker can run code on it. A farm that listens beyond loopback
therefore accepts only peers holding a certificate signed by the farm's own CA.
`write_farm_certificates` writes that CA and one certificate and key per role
into a folder (``python -m goral farm-certs DIR``):

=====================  ========================================================
``ca.pem``             the farm's CA certificate; every machine needs it
``scheduler.pem``      scheduler certificate (server and client auth, SAN hosts)
``scheduler-key.pem``  its private key (mode 0600), only on the scheduler machine
``worker.pem``         worker certificate (server and client auth: workers listen
                       for the scheduler and for each other)
``worker-key.pem``     its private key (mode 0600), on every worker machine
``client.pem``         client certificate (client auth only)
``client-key.pem``     its private key (mode 0600), where bakes are submitted from
=====================  ========================================================

The CA's private key is never written: nobody, including whoever copies the
folder, can sign another certificate for the farm. Adding a worker machine means
copying ``ca.pem``, ``worker.pem`` and ``worker-key.pem`` to it; replacing the CA
(``overwrite=True``) means copying the new files to every machine.

Dask does not check host names (it sets ``check_hostname = False`` and trusts the
dedicated CA instead), so the scheduler's host list is for other TLS tools and for
people reading the certificate; the CA is what admits a peer.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
import secrets
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from ..core.errors import FarmError

ROLES = ("scheduler", "worker", "client")
CA_FILE = "ca.pem"
DEFAULT_HOSTS = ("127.0.0.1", "localhost")

# Certificates are public; private keys are readable by their owner alone.
_CERT_MODE = 0o644
_KEY_MODE = 0o600
# Not-before is set back a little so a machine whose clock runs behind the one
# that wrote the certificates still accepts them.
_CLOCK_SKEW = datetime.timedelta(hours=1)
_DNS_LABEL = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?")

_EXTENDED_USAGES = {
    "scheduler": [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
    "worker": [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
    "client": [ExtendedKeyUsageOID.CLIENT_AUTH],
}


def cert_file(role: str) -> str:
    """File name of a role's certificate: ``worker`` -> ``worker.pem``."""
    check_role(role)
    return f"{role}.pem"


def key_file(role: str) -> str:
    """File name of a role's private key: ``worker`` -> ``worker-key.pem``."""
    check_role(role)
    return f"{role}-key.pem"


def write_farm_certificates(
    folder: Path,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = 365,
    *,
    overwrite: bool = False,
) -> dict[str, Path]:
    """Write a new farm CA and a certificate and key for each role into `folder`.

    Parameters
    ----------
    folder : Path
        Created (mode 0700) if missing.
    hosts : sequence of str
        Host names and IP addresses the scheduler is reached at; they go into
        the scheduler certificate's subject alternative names.
    days : int
        Validity of every certificate, from now.
    overwrite : bool
        Replace existing files. Without it, any existing file is refused and
        nothing is written.

    Returns
    -------
    dict of str to Path
        ``"ca"`` -> ca.pem, and for each role ``role`` -> ``role.pem`` and
        ``"role-key"`` -> ``role-key.pem``.

    Raises
    ------
    FarmError
        Bad hosts or days, a file already present, or the folder not writable.
    """
    folder = Path(folder)
    san = _subject_alt_names(hosts)
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise FarmError(f"certificates must be valid for at least 1 day, got days={days!r}")

    names = [CA_FILE] + [name for role in ROLES for name in (cert_file(role), key_file(role))]
    if folder.exists() and not folder.is_dir():
        raise FarmError(f"{folder} is not a folder: give farm-certs a folder to write into")
    if not overwrite:
        for name in names:
            if (folder / name).exists():
                raise FarmError(
                    f"{folder / name} already exists: pass --overwrite to replace the farm's "
                    f"certificates (then copy them to every machine), or choose another folder"
                )

    now = datetime.datetime.now(datetime.timezone.utc)
    not_before, not_after = now - _CLOCK_SKEW, now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _ca_certificate(ca_key, not_before, not_after)

    contents: dict[str, tuple[bytes, int]] = {CA_FILE: (_cert_pem(ca_cert), _CERT_MODE)}
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _leaf_certificate(
            role, key, ca_key, ca_cert, not_before, not_after, san if role == "scheduler" else None
        )
        contents[cert_file(role)] = (_cert_pem(cert), _CERT_MODE)
        contents[key_file(role)] = (_key_pem(key), _KEY_MODE)

    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        _write_all(folder, contents, overwrite)
    except FileExistsError as error:
        # os.link names the temporary file first and the one in the way second.
        raise FarmError(
            f"{error.filename2 or error.filename} appeared while writing: pass --overwrite "
            f"to replace it, "
            f"or choose another folder"
        ) from None
    except OSError as error:
        raise FarmError(
            f"cannot write certificates into {folder}: {error.strerror}; "
            f"choose a folder you can write to"
        ) from None

    paths = {"ca": folder / CA_FILE}
    for role in ROLES:
        paths[role] = folder / cert_file(role)
        paths[f"{role}-key"] = folder / key_file(role)
    return paths


def check_farm_certificate(folder: Path, role: str) -> tuple[Path, Path, Path]:
    """Check that `folder` holds a usable CA, certificate and key for `role`.

    Returns ``(ca.pem, role.pem, role-key.pem)``. Raises FarmError naming the
    file and the fix when one is missing, unreadable, expired, not signed by the
    folder's CA, or when the key does not belong to the certificate; these would
    otherwise surface as an opaque TLS handshake failure on the other machine.
    """
    folder = Path(folder)
    fix = f"run python -m goral farm-certs {folder}"
    if not folder.is_dir():
        raise FarmError(f"TLS folder {folder} does not exist: {fix}")
    paths = (folder / CA_FILE, folder / cert_file(role), folder / key_file(role))
    for path in paths:
        if not path.is_file():
            raise FarmError(f"no {path.name} in {folder}: {fix}")
    return check_certificate_files(*paths, role=role, fix=fix)


def check_certificate_files(ca_path: Path, cert_path: Path, key_path: Path, role: str,
                            fix: str = "run python -m goral farm-certs DIR") -> tuple[Path, Path, Path]:
    """`check_farm_certificate` for files named one by one (as dask-jobqueue passes them)."""
    paths = ca_path, cert_path, key_path = tuple(Path(path) for path in (ca_path, cert_path, key_path))
    for path in paths:
        if not path.is_file():
            raise FarmError(f"no certificate file {path}: {fix}")
    ca = _load(ca_path, x509.load_pem_x509_certificate, fix)
    cert = _load(cert_path, x509.load_pem_x509_certificate, fix)
    key = _load(key_path, lambda data: serialization.load_pem_private_key(data, None), fix)

    now = datetime.datetime.now(datetime.timezone.utc)
    for path, c in ((ca_path, ca), (cert_path, cert)):
        if c.not_valid_after_utc < now:
            raise FarmError(
                f"{path} expired on {c.not_valid_after_utc:%Y-%m-%d}: run python -m goral "
                f"farm-certs --overwrite {ca_path.parent} and copy the files to every machine"
            )
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise FarmError(
            f"{cert_path} is not signed by {ca_path}: the files come from different runs of "
            f"farm-certs; copy ca.pem and {role} files written together"
        ) from None
    if key.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    ) != cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    ):
        raise FarmError(
            f"{key_path} is not the key of {cert_path}: copy {cert_path.name} and "
            f"{key_path.name} written together by farm-certs"
        )
    return paths


def check_role(role: str) -> None:
    """Refuse (ValueError) a role that is none of ROLES."""
    if role not in ROLES:
        raise ValueError(f"unknown farm role {role!r}; valid roles: {', '.join(ROLES)}")


def _subject_alt_names(hosts: Sequence[str]) -> list[x509.GeneralName]:
    if isinstance(hosts, str):
        raise FarmError(f"hosts must be a list of names or addresses, got the string {hosts!r}")
    if not hosts:
        raise FarmError("the scheduler certificate needs at least one host name or IP address")
    names: list[x509.GeneralName] = []
    for host in hosts:
        if isinstance(host, str):
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
                continue
            except ValueError:
                pass
        if not _is_dns_name(host):
            raise FarmError(
                f"{host!r} is neither an IP address nor a DNS host name: "
                f"give the scheduler's names as ASCII host names or IP addresses"
            )
        names.append(x509.DNSName(host))
    return names


def _is_dns_name(host: object) -> bool:
    if not isinstance(host, str) or not 0 < len(host.rstrip(".")) <= 253:
        return False
    labels = host.rstrip(".").split(".")
    if labels[0] == "*" and len(labels) > 1:
        labels = labels[1:]
    return all(_DNS_LABEL.fullmatch(label) for label in labels)


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Goral farm"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _ca_certificate(
    key: ec.EllipticCurvePrivateKey, not_before: datetime.datetime, not_after: datetime.datetime
) -> x509.Certificate:
    name = _name("Goral farm CA")
    return (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        # path_length=0: the CA signs leaf certificates only, never another CA.
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            _key_usage("key_cert_sign", "crl_sign"),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )


def _key_usage(*allowed: str) -> x509.KeyUsage:
    """A KeyUsage extension with only the named uses on (cryptography wants all nine said)."""
    uses = ("digital_signature", "content_commitment", "key_encipherment", "data_encipherment",
            "key_agreement", "key_cert_sign", "crl_sign", "encipher_only", "decipher_only")
    return x509.KeyUsage(**{use: use in allowed for use in uses})


def _leaf_certificate(
    role: str,
    key: ec.EllipticCurvePrivateKey,
    ca_key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    not_before: datetime.datetime,
    not_after: datetime.datetime,
    san: list[x509.GeneralName] | None,
) -> x509.Certificate:
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(f"goral-{role}-{secrets.token_hex(4)}"))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            _key_usage("digital_signature"),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(_EXTENDED_USAGES[role]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if san is not None:
        builder = builder.add_extension(x509.SubjectAlternativeName(san), critical=False)
    return builder.sign(ca_key, hashes.SHA256())


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    # Unencrypted: workers start unattended, and Dask's Security has no passphrase.
    # The file's mode 0600 is what protects it.
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write_all(folder: Path, contents: dict[str, tuple[bytes, int]], overwrite: bool) -> None:
    """Write every file to a temporary name first, then move them all into place.

    Each temporary file is created with its final mode (O_EXCL, so never an
    existing file), so a key is never readable by others, not even for a moment.
    Without `overwrite`, files are hard-linked into place, which fails rather than
    replaces if a file of that name appeared since the check.
    """
    temporary: dict[str, Path] = {}
    try:
        for name, (data, mode) in contents.items():
            path = folder / f".{name}.{secrets.token_hex(8)}.tmp"
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
            temporary[name] = path
            with os.fdopen(fd, "wb") as file:
                if mode == _KEY_MODE:
                    # The umask can only have removed bits; make the key exactly
                    # 0600 (owner must read it) before any data is in it.
                    os.fchmod(file.fileno(), mode)
                file.write(data)
                file.flush()
                os.fsync(file.fileno())
        for name, path in temporary.items():
            if overwrite:
                os.replace(path, folder / name)
            else:
                os.link(path, folder / name)
                path.unlink()
    finally:
        for path in temporary.values():
            path.unlink(missing_ok=True)


def _load(path: Path, parse, fix: str):
    try:
        return parse(path.read_bytes())
    except OSError as error:
        raise FarmError(f"cannot read {path}: {error.strerror}") from None
    except (ValueError, TypeError):
        raise FarmError(f"{path} is not a PEM file written by farm-certs: {fix}") from None
