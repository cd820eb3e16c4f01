"""The gate's decisions on a WebSocket upgrade request, without sockets: which Origin and
Host headers are let in (the Foxglove app, loopback pages, programs that send no Origin)."""

import pytest

from uwr_bag.foxglove_gate import DEFAULT_ORIGINS, refusal, request_headers


def _head(*headers: str) -> bytes:
    return ('GET / HTTP/1.1\r\n' + ''.join(f'{line}\r\n' for line in headers)).encode()


@pytest.mark.parametrize('headers', [
    ('Host: 127.0.0.1:8765',),  # a program: no Origin
    ('Host: localhost:8765', 'Origin: http://localhost:3000'),
    ('Host: [::1]:8765', 'Origin: http://[::1]:8080'),
    ('Host: 127.0.0.1:8765', 'Origin: https://app.foxglove.dev'),
    ('Host: 127.0.0.2', 'Origin: http://127.0.0.1'),
    ('host: 127.0.0.1', 'ORIGIN: HTTPS://APP.FOXGLOVE.DEV'),  # names and values any case
])
def test_loopback_hosts_and_allowed_origins_are_let_in(headers):
    assert refusal(request_headers(_head(*headers)), DEFAULT_ORIGINS, ()) is None


@pytest.mark.parametrize('headers, reason', [
    (('Host: attacker.example',), "Host 'attacker.example' is not allowed"),
    (('Host: attacker.example:8765', 'Origin: http://attacker.example'), 'Host'),
    (('Host: 127.0.0.1.attacker.example',), 'Host'),
    (('Host: 127.0.0.1', 'Origin: http://evil.example'), "Origin 'http://evil.example'"),
    (('Host: 127.0.0.1', 'Origin: https://app.foxglove.dev.evil.example'), 'Origin'),
    (('Host: 127.0.0.1', 'Origin: http://app.foxglove.dev'), 'Origin'),  # not https
    (('Host: 127.0.0.1', 'Origin: null'), 'Origin'),  # a sandboxed frame, a file:// page
    (('Origin: http://127.0.0.1',), 'no Host header'),
])
def test_other_hosts_and_origins_are_refused(headers, reason):
    assert reason in refusal(request_headers(_head(*headers)), DEFAULT_ORIGINS, ())


def test_a_host_named_in_the_allow_list_is_let_in():
    headers = request_headers(_head('Host: robot-station.local:8765'))
    assert refusal(headers, DEFAULT_ORIGINS, ('robot-station.local',)) is None
    assert refusal(headers, DEFAULT_ORIGINS, ()) is not None


@pytest.mark.parametrize('head', [
    b'\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03',  # a TLS hello
    b'GET /\r\nHost: 127.0.0.1',
    _head('Host: 127.0.0.1', 'Host: attacker.example'),  # two Hosts: which one is meant?
    _head('Host 127.0.0.1'),
    _head(' Host: 127.0.0.1'),
])
def test_what_is_not_an_http_request_is_refused(head):
    with pytest.raises(ValueError):
        request_headers(head)
