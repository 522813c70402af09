"""Farm certificates and mutual TLS: real scheduler and worker processes on loopback."""

from __future__ import annotations

import asyncio
import ipaddress
import os
import queue
import socket
import ssl
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID
from distributed import Client
from distributed.security import Security

from goral.core.errors import FarmError, GoralError
from goral.farm.certs import check_farm_certificate, write_farm_certificates
from goral.farm.security import InsecureAddress, check_listen_address, security_for

START_TIMEOUT = 30.0  # seconds for a process to start; generous for a loaded CI machine
REFUSAL_TIMEOUT = 5.0  # a refused peer must fail well within this

# Each child exits as soon as its stdin closes, so it cannot outlive a test run that
# was killed before its finalizers ran.
_WATCH_STDIN = """
import os, sys, threading
threading.Thread(target=lambda: (sys.stdin.read(), os._exit(0)), daemon=True).start()
"""

SCHEDULER = _WATCH_STDIN + """
import asyncio
from pathlib import Path
from distributed import Scheduler
from goral.farm.security import security_for

async def main():
    security = security_for("scheduler", Path(sys.argv[1]))
    async with Scheduler(
        host="127.0.0.1", port=0, protocol="tls", security=security,
        dashboard=False, dashboard_address="127.0.0.1:0",
    ) as scheduler:
        print(scheduler.address, flush=True)
        await scheduler.finished()

asyncio.run(main())
"""

# argv: scheduler address, death timeout, then either a TLS folder (through
# security_for) or explicit CA, certificate and key files.
WORKER = _WATCH_STDIN + """
import asyncio
from pathlib import Path
from distributed import Worker
from distributed.security import Security
from goral.farm.security import security_for

async def main():
    address, death_timeout, *tls = sys.argv[1:]
    if len(tls) == 1:
        security = security_for("worker", Path(tls[0]))
    else:
        ca, cert, key = tls
        security = Security(
            tls_ca_file=ca, tls_worker_cert=cert, tls_worker_key=key, require_encryption=True
        )
    try:
        async with Worker(
            address, security=security, nthreads=1, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", death_timeout=float(death_timeout),
        ) as worker:
            print("joined", worker.address, flush=True)
            await worker.finished()
    except Exception as error:
        print("refused", type(error).__name__, flush=True)
        sys.exit(3)

asyncio.run(main())
"""


class Process:
    """A child Python process whose stdout lines arrive on a queue and stderr in a file."""

    def __init__(self, script: str, args: list[str], log: Path, cwd: Path) -> None:
        self.log = log
        with open(log, "wb") as stderr:
            self.popen = subprocess.Popen(
                [sys.executable, "-P", "-c", script, *args],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=stderr,
                cwd=cwd,
                text=True,
            )
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.popen.stdout:
            self.lines.put(line.strip())

    def line(self, timeout: float = START_TIMEOUT) -> str:
        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            pytest.fail(f"no output from {self.log.stem} in {timeout} s; stderr:\n{self.stderr()}")

    def stderr(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]

    def logged(self, text: str, timeout: float = REFUSAL_TIMEOUT) -> bool:
        """Whether `text` shows up in stderr within `timeout`: the peer may see the
        refusal before the process has written its log line."""
        deadline = time.monotonic() + timeout
        while text not in self.log.read_text(errors="replace"):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait(timeout=10)
        for pipe in (self.popen.stdin, self.popen.stdout):
            pipe.close()


@pytest.fixture
def spawn(tmp_path):
    """Start child processes; every one is killed when the test ends, pass or fail."""
    started: list[Process] = []

    def start(name: str, script: str, *args: str) -> Process:
        process = Process(script, [str(a) for a in args], tmp_path / f"{name}.log", tmp_path)
        started.append(process)
        return process

    yield start
    for process in started:
        process.kill()


@pytest.fixture(scope="module")
def farm_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("farm") / "tls"
    write_farm_certificates(folder)
    return folder


@pytest.fixture(scope="module")
def other_dir(tmp_path_factory) -> Path:
    """A complete, valid set from a different CA: what another farm would have."""
    folder = tmp_path_factory.mktemp("other") / "tls"
    write_farm_certificates(folder)
    return folder


@pytest.fixture
def scheduler(spawn, farm_dir):
    """A real TLS scheduler process on 127.0.0.1; yields (address, process)."""
    process = spawn("scheduler", SCHEDULER, farm_dir)
    address = process.line()
    assert address.startswith("tls://127.0.0.1:"), address
    return address, process


@pytest.fixture
def farm(spawn, scheduler, farm_dir):
    """The scheduler with one worker holding the farm's worker certificate."""
    address, scheduler_process = scheduler
    worker = spawn("worker", WORKER, address, START_TIMEOUT, farm_dir)
    joined = worker.line()
    assert joined.startswith("joined tls://127.0.0.1:"), f"{joined}\n{worker.stderr()}"
    return address, joined.split()[1], scheduler_process


def assert_client_refused(address: str, security: Security | None) -> None:
    """A Dask client to `address` fails to connect. It runs on an event loop of its own:
    a synchronous Client that fails keeps its IO-loop thread, and a test run that leaks
    them can starve the loops of later tests."""
    async def attempt() -> None:
        client = Client(address, security=security, timeout=REFUSAL_TIMEOUT, asynchronous=True)
        try:
            await client
        finally:
            await client.close()

    loops_before = [t for t in threading.enumerate() if t.name == "IO loop"]
    with pytest.raises(Exception):
        asyncio.run(attempt())
    assert [t for t in threading.enumerate() if t.name == "IO loop"] == loops_before


def client_security(ca: Path, cert: Path, key: Path) -> Security:
    return Security(
        tls_ca_file=str(ca), tls_client_cert=str(cert), tls_client_key=str(key),
        require_encryption=True,
    )


def raw_tls(address: str, context: ssl.SSLContext) -> Exception | None:
    """Open a bare TLS connection and read: the server's refusal, or None if it talks to us.

    Under TLS 1.3 the client finishes its half of the handshake before the server
    has checked the client's certificate, so a refusal arrives as an alert on the
    first read; a peer the server accepts gets Dask's first message, its handshake.
    Silence is neither: it comes back as the TimeoutError, which fails both checks.
    """
    host, port = address.removeprefix("tls://").rsplit(":", 1)
    assert host == "127.0.0.1"
    with socket.create_connection((host, int(port)), timeout=REFUSAL_TIMEOUT) as raw:
        with context.wrap_socket(raw) as tls:
            tls.settimeout(REFUSAL_TIMEOUT)
            try:
                data = tls.recv(1)
            except (TimeoutError, ssl.SSLError, ConnectionError) as error:
                return error
            return None if data else ConnectionError("server closed the connection")


def tls_context(ca: Path, cert: Path | None = None, key: Path | None = None) -> ssl.SSLContext:
    context = ssl.create_default_context(cafile=str(ca))
    context.check_hostname = False  # as Dask does: the farm's CA, not names, admits peers
    if cert is not None:
        context.load_cert_chain(str(cert), str(key))
    return context


# --- mutual TLS with real processes -------------------------------------------------


def test_client_with_farm_certificate_runs_a_job_on_a_tls_worker(farm, farm_dir):
    address, _, _ = farm
    security = security_for("client", farm_dir)
    with Client(address, security=security, timeout=START_TIMEOUT) as client:
        assert client.submit(sum, [1, 2]).result(timeout=START_TIMEOUT) == 3
        assert len(client.scheduler_info()["workers"]) == 1


def test_client_without_certificate_is_refused(scheduler, farm_dir):
    address, process = scheduler
    port = address.rsplit(":", 1)[1]

    # The server side: a peer that trusts the farm's CA but shows no certificate.
    refusal = raw_tls(address, tls_context(farm_dir / "ca.pem"))
    assert isinstance(refusal, ssl.SSLError) and "CERTIFICATE_REQUIRED" in str(refusal), refusal
    # Control: the same bare connection with the client certificate is kept open.
    accepted = tls_context(farm_dir / "ca.pem", farm_dir / "client.pem", farm_dir / "client-key.pem")
    assert raw_tls(address, accepted) is None

    # Dask clients without a certificate, with only the CA, or speaking plain TCP.
    for security, target in [
        (Security(), address),
        (Security(tls_ca_file=str(farm_dir / "ca.pem"), require_encryption=True), address),
        (None, f"tcp://127.0.0.1:{port}"),
    ]:
        assert_client_refused(target, security)
    assert process.logged("peer did not return a certificate")


@pytest.mark.parametrize("trust", ["farm CA", "own CA"])
def test_client_with_certificate_from_another_ca_is_refused(scheduler, farm_dir, other_dir, trust):
    address, process = scheduler
    # Trusting the farm's CA isolates the scheduler's check: the client accepts the
    # scheduler, so only the scheduler can be the one refusing.
    ca = farm_dir / "ca.pem" if trust == "farm CA" else other_dir / "ca.pem"
    security = client_security(ca, other_dir / "client.pem", other_dir / "client-key.pem")
    assert_client_refused(address, security)
    if trust == "farm CA":
        assert process.logged("certificate verify failed")


def test_worker_with_certificate_from_another_ca_cannot_join(spawn, farm, farm_dir, other_dir):
    address, worker_address, scheduler_process = farm
    intruder = spawn(
        "intruder", WORKER, address, 3,
        farm_dir / "ca.pem", other_dir / "worker.pem", other_dir / "worker-key.pem",
    )
    assert intruder.line().startswith("refused"), intruder.stderr()
    assert intruder.popen.wait(timeout=START_TIMEOUT) == 3
    assert scheduler_process.logged("certificate verify failed")

    with Client(address, security=security_for("client", farm_dir), timeout=START_TIMEOUT) as client:
        assert list(client.scheduler_info()["workers"]) == [worker_address]


def test_worker_listener_refuses_peers_without_a_farm_certificate(farm, farm_dir, other_dir):
    # Workers listen too (for the scheduler and for each other), with the same rules.
    _, worker_address, _ = farm
    ca = farm_dir / "ca.pem"
    no_cert = raw_tls(worker_address, tls_context(ca))
    assert isinstance(no_cert, ssl.SSLError) and "CERTIFICATE_REQUIRED" in str(no_cert), no_cert
    foreign = raw_tls(
        worker_address, tls_context(ca, other_dir / "client.pem", other_dir / "client-key.pem")
    )
    assert isinstance(foreign, ssl.SSLError) and "UNKNOWN_CA" in str(foreign), foreign
    own = tls_context(ca, farm_dir / "client.pem", farm_dir / "client-key.pem")
    assert raw_tls(worker_address, own) is None


# --- listen addresses (string checks only: nothing is resolved or contacted) --------


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.5", "::1", "[::1]", "localhost", "LocalHost"])
@pytest.mark.parametrize("tls", [False, True])
def test_loopback_addresses_are_accepted_with_or_without_tls(host, tls, tmp_path):
    check_listen_address(host, tmp_path if tls else None)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::", "farm01.example", ""])
def test_open_addresses_need_tls(host, tmp_path):
    with pytest.raises(InsecureAddress) as error:
        check_listen_address(host, None)
    message = str(error.value)
    assert isinstance(error.value, GoralError) and isinstance(error.value, FarmError)
    assert "\n" not in message
    assert "pickled code" in message and "remote code execution" in message
    assert "goral farm-certs DIR" in message and "--tls-dir DIR" in message
    check_listen_address(host, tmp_path)


def test_a_worker_of_a_farm_beyond_this_machine_needs_tls():
    """Its own listener would be open on the network: refused at once, exit 2, before it
    listens or connects (192.0.2.1 is a documentation address nobody answers on)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "goral", "worker", "--scheduler", "tcp://192.0.2.1:8786"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("goral: error: refusing to join tcp://192.0.2.1:8786 without TLS") and "--tls-dir" in last


def test_tls_files_named_one_by_one_as_dask_jobqueue_does_are_checked_like_a_folder(farm_dir, other_dir, capsys):
    """A worker's job script from dask-jobqueue names ca, certificate and key one by one;
    files that do not belong together are refused naming one, exit 2, before connecting."""
    from goral.cli import main

    code = main(["worker", "tls://192.0.2.1:8786", "--tls-ca-file", str(other_dir / "ca.pem"),
                 "--tls-cert", str(farm_dir / "worker.pem"), "--tls-key", str(farm_dir / "worker-key.pem")])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "\n" not in last
    assert last == (f"goral: error: {farm_dir / 'worker.pem'} is not signed by {other_dir / 'ca.pem'}: the files "
                    "come from different runs of farm-certs; copy ca.pem and worker files written together")


# --- the files -----------------------------------------------------------------------


ALL_FILES = [
    "ca.pem", "scheduler.pem", "scheduler-key.pem", "worker.pem", "worker-key.pem",
    "client.pem", "client-key.pem",
]


def test_files_are_written_where_documented_with_private_keys_0600(tmp_path):
    old_umask = os.umask(0)  # a permissive umask must not loosen the keys
    try:
        paths = write_farm_certificates(tmp_path / "a" / "b")
    finally:
        os.umask(old_umask)
    folder = tmp_path / "a" / "b"
    assert sorted(p.name for p in folder.iterdir()) == sorted(ALL_FILES)
    assert {name: p.name for name, p in paths.items()} == {
        "ca": "ca.pem",
        "scheduler": "scheduler.pem", "scheduler-key": "scheduler-key.pem",
        "worker": "worker.pem", "worker-key": "worker-key.pem",
        "client": "client.pem", "client-key": "client-key.pem",
    }
    for name in ALL_FILES:
        mode = stat.S_IMODE((folder / name).stat().st_mode)
        if name.endswith("-key.pem"):
            assert mode == 0o600, f"{name}: {oct(mode)}"
            assert b"PRIVATE KEY" in (folder / name).read_bytes()
        else:
            assert mode == 0o644, f"{name}: {oct(mode)}"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700


def test_keys_stay_owner_readable_under_a_umask_that_strips_owner_bits(tmp_path):
    old_umask = os.umask(0o277)
    try:
        write_farm_certificates(tmp_path)
    finally:
        os.umask(old_umask)
    for role in ("scheduler", "worker", "client"):
        assert stat.S_IMODE((tmp_path / f"{role}-key.pem").stat().st_mode) == 0o600


def test_certificates_have_the_roles_and_constraints_of_the_farm(tmp_path):
    write_farm_certificates(tmp_path, hosts=["127.0.0.1", "localhost", "farm01.example", "::1"], days=30)

    def load(name):
        return x509.load_pem_x509_certificate((tmp_path / name).read_bytes())

    ca = load("ca.pem")
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert constraints.critical and constraints.value.ca
    assert ca.extensions.get_extension_for_class(x509.KeyUsage).value.key_cert_sign
    assert ca.subject == ca.issuer
    lifetime = ca.not_valid_after_utc - ca.not_valid_before_utc
    assert 30 * 86400 <= lifetime.total_seconds() <= 30 * 86400 + 2 * 3600

    usages = {
        "scheduler": {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH},
        "worker": {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH},
        "client": {ExtendedKeyUsageOID.CLIENT_AUTH},
    }
    for role, expected in usages.items():
        cert = load(f"{role}.pem")
        cert.verify_directly_issued_by(ca)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == expected
        check_farm_certificate(tmp_path, role)

    san = load("scheduler.pem").extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "farm01.example"]
    assert san.get_values_for_type(x509.IPAddress) == [
        ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1")
    ]


def test_existing_files_are_not_overwritten_unless_asked(tmp_path):
    write_farm_certificates(tmp_path)
    before = {name: (tmp_path / name).read_bytes() for name in ALL_FILES}
    with pytest.raises(FarmError) as error:
        write_farm_certificates(tmp_path)
    message = str(error.value)
    assert "\n" not in message and str(tmp_path / "ca.pem") in message and "--overwrite" in message
    assert {name: (tmp_path / name).read_bytes() for name in ALL_FILES} == before

    # One file present is enough to refuse, and nothing else is written.
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "worker-key.pem").write_text("mine")
    with pytest.raises(FarmError, match="worker-key.pem already exists"):
        write_farm_certificates(lone)
    assert [p.name for p in lone.iterdir()] == ["worker-key.pem"]

    write_farm_certificates(tmp_path, overwrite=True)
    after = {name: (tmp_path / name).read_bytes() for name in ALL_FILES}
    assert all(after[name] != before[name] for name in ALL_FILES)
    assert stat.S_IMODE((tmp_path / "client-key.pem").stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == sorted(ALL_FILES)


@pytest.mark.parametrize(
    "hosts, days",
    [([], 365), (["bad host"], 365), (["ünïcode.example"], 365), ("127.0.0.1", 365), (["::1"], 0)],
)
def test_bad_hosts_and_days_are_refused_before_writing(tmp_path, hosts, days):
    with pytest.raises(FarmError):
        write_farm_certificates(tmp_path / "out", hosts=hosts, days=days)
    assert not (tmp_path / "out").exists()


# --- security_for ------------------------------------------------------------------


def test_security_for_each_role_uses_that_roles_files(farm_dir):
    assert security_for("worker", None) is None
    for role in ("scheduler", "worker", "client"):
        security = security_for(role, farm_dir)
        assert security.require_encryption
        tls = security.get_tls_config_for_role(role)
        assert tls["ca_file"] == str(farm_dir / "ca.pem")
        assert tls["cert"] == str(farm_dir / f"{role}.pem")
        assert tls["key"] == str(farm_dir / f"{role}-key.pem")
    with pytest.raises(ValueError, match="scheduler, worker, client"):
        security_for("nanny", farm_dir)


def test_security_for_names_the_missing_file_and_the_fix(tmp_path, farm_dir, other_dir):
    with pytest.raises(FarmError, match="does not exist: run python -m goral farm-certs"):
        security_for("worker", tmp_path / "nowhere")

    folder = tmp_path / "tls"
    write_farm_certificates(folder)
    (folder / "worker.pem").unlink()
    with pytest.raises(FarmError) as error:
        security_for("worker", folder)
    assert str(error.value) == f"no worker.pem in {folder}: run python -m goral farm-certs {folder}"
    security_for("client", folder)  # the other roles' files are still fine

    # A certificate copied from another farm, or a key that is not its certificate's.
    (folder / "worker.pem").write_bytes((other_dir / "worker.pem").read_bytes())
    with pytest.raises(FarmError, match="is not signed by"):
        security_for("worker", folder)
    (folder / "worker.pem").write_bytes((farm_dir / "worker.pem").read_bytes())
    (folder / "ca.pem").write_bytes((farm_dir / "ca.pem").read_bytes())
    with pytest.raises(FarmError, match="is not the key of"):
        security_for("worker", folder)
    (folder / "worker-key.pem").write_text("not a key")
    with pytest.raises(FarmError, match="is not a PEM file"):
        security_for("worker", folder)
