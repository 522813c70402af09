"""Scheduler addresses and their certificates, checked before a bake does any work
(string checks and certificate files only: nothing is resolved or contacted)."""

from __future__ import annotations

from pathlib import Path

import pytest

from goral.core.errors import FarmError, GoralError
from goral.farm.addresses import (CLI, PREFERENCES, BadAddress, SchedulerAddress, check_scheduler,
                                  parse_scheduler)
from goral.farm.certs import write_farm_certificates


@pytest.fixture(scope="module")
def farm_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("farm-tls")
    write_farm_certificates(folder, hosts=("127.0.0.1", "localhost"), days=2)
    return folder


@pytest.mark.parametrize("text, scheme, host, port", [
    ("tls://render-01:8786", "tls", "render-01", 8786),
    ("  TLS://Render-01.example.org:8786 ", "tls", "Render-01.example.org", 8786),
    ("tcp://127.0.0.1:1", "tcp", "127.0.0.1", 1),
    ("tcp://[::1]:65535", "tcp", "::1", 65535),
    ("127.0.0.1:8786", "tcp", "127.0.0.1", 8786),          # bare HOST:PORT is tcp://, as in Dask
])
def test_a_well_formed_address_parses_into_scheme_host_and_port(text, scheme, host, port):
    address = parse_scheduler(text)
    assert address == SchedulerAddress(scheme, host, port)
    assert parse_scheduler(str(address)) == address          # str() is an address Dask takes


@pytest.mark.parametrize("text, says", [
    ("tcp://host:port", "the port 'port' is not a number from 1 to 65535"),
    ("tcp://render-01:0", "the port '0' is not a number from 1 to 65535"),
    ("tcp://render-01:65536", "the port '65536' is not a number from 1 to 65535"),
    ("tcp://render-01:-1", "the port '-1' is not a number"),
    ("tcp://render-01:８７８６", "not a number"),              # full-width digits: isdigit, not a port
    ("tcp://render-01", "no port: add the scheduler's, such as tcp://render-01:8786"),
    ("tcp://:8786", "no host"),
    ("tls://", "no port"),
    ("", "the address is empty"),
    ("inproc://10.0.0.2/1234/1", "not inproc://"),
    ("ws://render-01:8786", "Goral bakes on tls:// or tcp:// schedulers, not ws://"),
    ("ucx://render-01:8786", "not ucx://"),
    ("tcp://render-01:8786/status", "drop the rest"),
    ("tcp://user@render-01:8786", "drop the rest"),
    ("tcp://render 01:8786", "drop the rest"),
    ("tcp://::1:8786", "an IPv6 address goes in brackets"),
    ("tcp://[::1]8786", "an IPv6 address is written"),
    ("tcp://[render-01]:8786", "is not an IPv6 address"),
    ("tcp://render_01!:8786", "is not a host name or address"),
])
def test_a_malformed_address_is_one_line_naming_the_flag_the_value_and_the_fix(text, says):
    with pytest.raises(BadAddress) as caught:
        parse_scheduler(text)
    message = str(caught.value)
    assert message.startswith(f"--scheduler {text.strip()}:"), message
    assert says in message and "\n" not in message, message


def test_an_address_error_is_a_usage_error_not_a_farm_failure():
    """main() turns a GoralError into exit 2 and a FarmError into exit 3: nothing was
    contacted, so a bad address is the user's to correct (2)."""
    assert issubclass(BadAddress, GoralError) and not issubclass(BadAddress, FarmError)


@pytest.mark.parametrize("text", ["tcp://127.0.0.1:8786", "tcp://127.0.0.5:8786", "tcp://localhost:8786",
                                  "tcp://[::1]:8786", "127.0.0.1:8786"])
def test_plain_tcp_on_this_machine_needs_no_certificates(text):
    assert check_scheduler(text, None).scheme == "tcp"


@pytest.mark.parametrize("text", ["tcp://10.0.0.2:8786", "tcp://render-01:8786", "render-01:8786",
                                  "tcp://0.0.0.0:8786", "tcp://[2001:db8::1]:8786"])
def test_plain_tcp_to_a_scheduler_beyond_this_machine_is_refused_as_the_worker_refuses_it(text):
    with pytest.raises(BadAddress) as caught:
        check_scheduler(text, None)
    message = str(caught.value)
    assert message.startswith(f"--scheduler {text}: refusing plain TCP"), message
    assert "pickled code" in message and "--tls-dir DIR" in message and "--scheduler tls://" in message


def test_tls_needs_the_client_certificates(farm_dir):
    with pytest.raises(BadAddress, match=r"^--scheduler tls://127\.0\.0\.1:8786 speaks TLS.*pass --tls-dir DIR"):
        check_scheduler("tls://127.0.0.1:8786", None)
    assert check_scheduler("tls://render-01:8786", farm_dir) == SchedulerAddress("tls", "render-01", 8786)


def test_certificates_with_plain_tcp_are_a_contradiction_named_with_both_fixes(farm_dir):
    with pytest.raises(BadAddress) as caught:
        check_scheduler("tcp://127.0.0.1:8786", farm_dir)
    message = str(caught.value)
    assert message.startswith(f"--tls-dir {farm_dir} is for TLS, but --scheduler tcp://127.0.0.1:8786 is plain TCP")
    assert "use --scheduler tls://127.0.0.1:8786, or drop --tls-dir" in message


@pytest.mark.parametrize("spoil, says", [
    (lambda folder: (folder / "client.pem").unlink(), "no client.pem in"),
    (lambda folder: (folder / "client-key.pem").unlink(), "no client-key.pem in"),
    (lambda folder: (folder / "ca.pem").unlink(), "no ca.pem in"),
    (lambda folder: (folder / "client.pem").write_text("not a certificate"), "client.pem"),
])
def test_a_certificate_folder_without_usable_client_files_is_named_with_the_file(tmp_path, spoil, says):
    folder = tmp_path / "tls"
    write_farm_certificates(folder, hosts=("127.0.0.1",), days=2)
    spoil(folder)
    with pytest.raises(BadAddress) as caught:
        check_scheduler("tls://127.0.0.1:8786", folder)
    message = str(caught.value)
    assert message.startswith(f"--tls-dir {folder}: ") and says in message and "\n" not in message, message


def test_a_missing_certificate_folder_is_named(tmp_path):
    with pytest.raises(BadAddress, match=r"^--tls-dir .*nowhere: TLS folder .*nowhere does not exist"):
        check_scheduler("tls://127.0.0.1:8786", tmp_path / "nowhere")


def test_the_add_on_gets_the_same_checks_in_the_words_of_its_preference_fields(tmp_path):
    cases = [("tcp://host:port", None, "Scheduler 'tcp://host:port': the port 'port' is not a number"),
             ("tls://127.0.0.1:8786", None, "set Certificates to the farm's folder"),
             ("tcp://127.0.0.1:8786", tmp_path, f"Certificates '{tmp_path}' is for TLS"),
             ("tcp://10.0.0.2:8786", None, "use Scheduler 'tls://10.0.0.2:8786'"),
             ("tls://127.0.0.1:8786", tmp_path, f"Certificates '{tmp_path}': no ca.pem in")]
    for text, folder, says in cases:
        with pytest.raises(BadAddress) as caught:
            check_scheduler(text, folder, PREFERENCES)
        message = str(caught.value)
        assert says in message and "--" not in message, message
    assert CLI != PREFERENCES
