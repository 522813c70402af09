"""Who may talk to the farm: loopback only, or mutual TLS with the farm's own CA.

Dask runs the pickled code it receives. A scheduler or worker listening beyond
this machine without mutual TLS is therefore remote code execution for anyone who
can reach the port; `check_listen_address` refuses that, and `security_for` builds
the Dask `Security` that admits only peers with a certificate from `farm-certs`.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from distributed.security import Security

from ..core.errors import FarmError
from .certs import ROLES, check_certificate_files, check_farm_certificate, check_role


class InsecureAddress(FarmError):
    """A farm process was asked to listen beyond loopback without mutual TLS."""


def security_for(role: str, tls_dir: Path | None) -> Security | None:
    """Dask `Security` for `role` from the files `farm-certs` wrote into `tls_dir`.

    Parameters
    ----------
    role : {"scheduler", "worker", "client"}
    tls_dir : Path or None
        Folder with ca.pem, ``role``.pem and ``role``-key.pem; None means no TLS
        (loopback only, see `check_listen_address`) and returns None.

    Raises
    ------
    ValueError
        An unknown role.
    FarmError
        A file is missing, unreadable, expired, from another CA, or a key does
        not match its certificate; the message names the file and the fix.
    """
    check_role(role)
    if tls_dir is None:
        return None
    return _security({role: check_farm_certificate(Path(tls_dir), role)})


def security_from_files(role: str, ca_file: Path, cert: Path, key: Path) -> Security:
    """`security_for` from three files named one by one, as dask-jobqueue's job scripts
    pass them to a worker (``--tls-ca-file``, ``--tls-cert``, ``--tls-key``)."""
    check_role(role)
    return _security({role: check_certificate_files(ca_file, cert, key, role)})


def head_node_security(tls_dir: Path) -> Security:
    """What a process that starts the farm's scheduler and submits its workers holds, as a
    dask-jobqueue cluster does: the scheduler's certificate to listen with, the client's
    to talk to it, and the workers' to put in their job scripts."""
    return _security({role: check_farm_certificate(Path(tls_dir), role) for role in ROLES})


def _security(files: dict[str, tuple[Path, Path, Path]]) -> Security:
    """Dask `Security` from each role's checked (ca.pem, cert, key); one CA signs them all."""
    certificates = {}
    for role, (ca, cert, key) in files.items():
        certificates[f"tls_{role}_cert"], certificates[f"tls_{role}_key"] = str(cert), str(key)
    return Security(tls_ca_file=str(ca), **certificates, require_encryption=True)


def is_loopback(host: str) -> bool:
    """Whether `host` names this machine only: 127.0.0.0/8, ::1 or ``localhost``.

    Nothing is resolved: any other host name counts as reaching beyond loopback,
    since what it resolves to can change. An empty host means every interface.
    """
    host = host.strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


def check_listen_address(host: str, tls_dir: Path | None) -> None:
    """Refuse to listen on a non-loopback `host` unless mutual TLS is configured.

    Raises
    ------
    InsecureAddress
        `host` is not loopback and `tls_dir` is None.
    """
    if tls_dir is not None or is_loopback(host):
        return
    shown = repr(host) if host.strip() else "every interface (empty host)"
    raise InsecureAddress(
        f"refusing to listen on {shown} without TLS: Dask executes the pickled code it "
        f"receives, so a port open beyond this machine without mutual TLS is remote code "
        f"execution for anyone who reaches it; run python -m goral farm-certs DIR and pass "
        f"--tls-dir DIR, or listen on 127.0.0.1"
    )
