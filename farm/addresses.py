"""The scheduler address a bake connects to, checked before any work: what it says and whether it is safe.

Goral bakes on ``tls://HOST:PORT`` (a farm with the client certificates from
``goral farm-certs``) or on ``tcp://HOST:PORT`` with HOST on this machine; a bare
``HOST:PORT`` means tcp://, as it does to Dask. Plain TCP to a scheduler beyond this
machine is refused as Goral's own scheduler and worker refuse to listen there: Dask runs
the pickled code it receives, so anyone on the path could run theirs on the farm, and
the farm's results could be forged on their way back. Dask's other schemes (inproc://,
ws://, ucx://) are not ones a Goral farm speaks. Nothing is resolved or contacted here.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import FarmError, GoralError
from .certs import check_farm_certificate

SCHEMES = ("tls", "tcp")
EXAMPLE = "tls://render-01:8786"
_HOST_NAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9._-]*[A-Za-z0-9])?")


class BadAddress(GoralError):
    """A scheduler address, or its certificates, that no bake could use: a set-up to
    correct (the command line's exit 2), found before any work."""


@dataclass(frozen=True)
class SchedulerAddress:
    """A parsed scheduler address; ``str()`` gives it as Dask takes it."""

    scheme: str
    host: str          # an IPv6 address without its brackets
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"

    @property
    def loopback(self) -> bool:
        from .security import is_loopback      # imports Dask: only when asked

        return is_loopback(self.host)


@dataclass(frozen=True)
class Fields:
    """How the user gave the address and the certificate folder, so that a message
    names what they typed: command-line flags or the add-on's preference fields."""

    scheduler: str            # "{}" is the value
    tls_dir: str
    add_tls_dir: str          # how to give the certificate folder
    drop_tls_dir: str


CLI = Fields(scheduler="--scheduler {}", tls_dir="--tls-dir {}",
             add_tls_dir="pass --tls-dir DIR, the farm's folder from python -m goral farm-certs",
             drop_tls_dir="drop --tls-dir")
PREFERENCES = Fields(scheduler="Scheduler '{}'", tls_dir="Certificates '{}'",
                     add_tls_dir="set Certificates to the farm's folder from goral farm-certs",
                     drop_tls_dir="clear Certificates")


def parse_scheduler(text: str, fields: Fields = CLI) -> SchedulerAddress:
    """``SCHEME://HOST:PORT`` (SCHEME tls or tcp; a bare ``HOST:PORT`` is tcp) as a
    SchedulerAddress; anything else is a BadAddress naming what is wrong and the fix."""
    text = text.strip()
    shown = fields.scheduler.format(text)
    if not text:
        raise BadAddress(f"{shown}: the address is empty: give the scheduler's, such as {EXAMPLE}")
    scheme, separator, rest = text.partition("://")
    if not separator:
        scheme, rest = "tcp", text
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        why = (" (a scheduler inside one Python process; a bake's farm is another process)"
               if scheme == "inproc" else "")
        raise BadAddress(f"{shown}: Goral bakes on tls:// or tcp:// schedulers, not {scheme}://{why}: "
                         f"give one such as {EXAMPLE}, or tcp://127.0.0.1:8786 on this machine")
    if any(mark in rest for mark in "/?#@") or any(c.isspace() for c in rest):
        raise BadAddress(f"{shown}: an address is only {scheme}://HOST:PORT, such as {EXAMPLE}: "
                         "drop the rest")
    if rest.startswith("["):
        host, bracket, port = rest[1:].partition("]")
        if not bracket or not port.startswith(":"):
            raise BadAddress(f"{shown}: an IPv6 address is written {scheme}://[ADDRESS]:PORT, "
                             f"such as {scheme}://[::1]:8786")
        port = port[1:]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise BadAddress(f"{shown}: [{host}] is not an IPv6 address: give the scheduler's "
                             "host name or address") from None
    else:
        host, colon, port = rest.rpartition(":")
        if not colon:
            raise BadAddress(f"{shown}: no port: add the scheduler's, such as {scheme}://{rest}:8786")
        if ":" in host:
            raise BadAddress(f"{shown}: an IPv6 address goes in brackets, such as {scheme}://[::1]:8786")
        if not host:
            raise BadAddress(f"{shown}: no host: give the scheduler's host name or address, "
                             f"such as {scheme}://render-01:{port or 8786}")
        if not _HOST_NAME.fullmatch(host):
            raise BadAddress(f"{shown}: {host!r} is not a host name or address: give the scheduler's, "
                             f"such as {EXAMPLE}")
    if not (port.isascii() and port.isdigit()) or not 1 <= int(port) <= 65535:
        raise BadAddress(f"{shown}: the port {port!r} is not a number from 1 to 65535: give the one the "
                         "scheduler listens on (goral scheduler prints its address; 8786 by default)")
    return SchedulerAddress(scheme, host, int(port))


def check_scheduler(text: str, tls_dir: Path | None, fields: Fields = CLI) -> SchedulerAddress:
    """`parse_scheduler`, then refuse what could not work or would not be safe: tls://
    without certificates, certificates with tcp://, plain TCP beyond this machine, and a
    certificate folder without usable client certificates (`certs.check_farm_certificate`).

    Raises
    ------
    BadAddress
        One line naming the field, the value and the fix.
    """
    address = parse_scheduler(text, fields)
    shown = fields.scheduler.format(text.strip())
    secure = f"tls://{str(address).partition('://')[2]}"
    if address.scheme == "tls" and tls_dir is None:
        raise BadAddress(f"{shown} speaks TLS, and Goral needs the farm's client certificates for it: "
                         f"{fields.add_tls_dir}")
    if address.scheme == "tcp" and tls_dir is not None:
        raise BadAddress(f"{fields.tls_dir.format(tls_dir)} is for TLS, but {shown} is plain TCP: "
                         f"use {fields.scheduler.format(secure)}, or {fields.drop_tls_dir}")
    if address.scheme == "tcp" and not address.loopback:
        raise BadAddress(f"{shown}: refusing plain TCP to a scheduler beyond this machine: Dask runs the "
                         "pickled code it receives, so anyone on the network path could run theirs on the "
                         f"farm or forge its results; use {fields.scheduler.format(secure)} "
                         f"({fields.add_tls_dir}), or a scheduler on 127.0.0.1")
    if tls_dir is not None:
        try:
            check_farm_certificate(Path(tls_dir), "client")
        except FarmError as error:
            raise BadAddress(f"{fields.tls_dir.format(tls_dir)}: {error}") from None
    return address
