"""Hostile scheduler addresses and peers (loopback only): a usage line or a one-line error, never a hang.

Issue 10 item 5: malformed addresses are refused before any work; connecting and
the handshake are bounded by ``--scheduler-timeout``; a service that listens but
never speaks Dask (or speaks something else) is refused within that time.
"""
from __future__ import annotations

import socket
import threading
import time

import pytest

from vlp_sim.cli import main
from vlp_sim.data.executor import SCHEDULER_TIMEOUT_S, check_scheduler, parse_scheduler_address
from vlp_sim.errors import VlpSimError

from helpers import ROOT

SMOKE = ROOT / "experiments" / "smoke_dataset.toml"
PAPER_EXP = ROOT / "experiments" / "paper_double_led.toml"

BAD_ADDRESSES = ["tcp://127.0.0.1:99999", "tcp://127.0.0.1:0", "tcp://127.0.0.1:-1", "127.0.0.1",
                 "tcp://127.0.0.1", "http://127.0.0.1:8786", "udp://127.0.0.1:8786", "tcp://:8786",
                 "tcp://127.0.0.1:87a6", "tcp://127.0.0.1:8786/path", "tcp://user:pw@127.0.0.1:8786",
                 "tcp://127.0.0.1:8786?x=1", " ", "tcp://[::1", "inproc://x"]


@pytest.mark.parametrize("addr", BAD_ADDRESSES)
@pytest.mark.parametrize("command", ["dataset", "experiment"])
def test_malformed_address_gets_the_usage_line(tmp_path, capsys, addr, command):
    cfg = SMOKE if command == "dataset" else PAPER_EXP
    out = tmp_path / "out"
    t0 = time.monotonic()
    rc = main([command, str(cfg), "--out", str(out), "--scheduler", addr])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "expected tcp://HOST:PORT" in err[0] and repr(addr) in err[0], err[0]
    assert not out.exists()
    assert time.monotonic() - t0 < 30   # refused before any work


@pytest.mark.parametrize("value", ["0", "-3", "abc", "1e9", "nan"])
def test_bad_scheduler_timeout_is_an_argparse_error(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as e:
        main(["dataset", str(SMOKE), "--out", str(tmp_path / "o"), "--scheduler-timeout", value])
    assert e.value.code == 2
    assert "--scheduler-timeout" in capsys.readouterr().err


class Peer:
    """A loopback TCP server (127.0.0.1) that accepts and then stays silent, talks HTTP, or hangs up."""

    def __init__(self, mode: str):
        self.mode = mode
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.conns: list = []
        self.stop = False
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        self.sock.settimeout(0.2)
        while not self.stop:
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            if self.mode == "http":
                c.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
            elif self.mode == "hangup":
                c.close()
                continue
            elif self.mode == "huge_frame":
                c.sendall(b"\xff" * 8)
            self.conns.append(c)

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def close(self):
        self.stop = True
        self.thread.join(2)
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.mark.parametrize("mode,msg", [
    ("silent", "sent no Dask handshake within 2 s"),
    ("http", "not with a Dask handshake"),
    ("hangup", "closed the connection without a Dask handshake"),
    ("huge_frame", "not with a Dask handshake"),
])
@pytest.mark.parametrize("command", ["dataset", "experiment"])
def test_a_service_that_is_not_dask_is_refused_within_the_timeout(tmp_path, capsys, mode, msg, command):
    peer = Peer(mode)
    try:
        cfg = SMOKE if command == "dataset" else PAPER_EXP
        t0 = time.monotonic()
        rc = main([command, str(cfg), "--out", str(tmp_path / "out"), "--scheduler", peer.address,
                   "--scheduler-timeout", "2"])
        elapsed = time.monotonic() - t0
    finally:
        peer.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert msg in err[0] and peer.address in err[0], err[0]
    assert elapsed < 2 + 25, elapsed   # the timeout plus loading the config; never the old 400 s hang


def test_nothing_listening_is_quick(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(["dataset", str(SMOKE), "--out", str(tmp_path / "o"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot reach the Dask scheduler" in err[0]


def test_check_scheduler_api():
    assert parse_scheduler_address("tcp://127.0.0.1:8786") == ("tcp", "127.0.0.1", 8786)
    assert parse_scheduler_address("127.0.0.1:8786") == ("tcp", "127.0.0.1", 8786)
    assert parse_scheduler_address("tls://host.example:1") == ("tls", "host.example", 1)
    assert SCHEDULER_TIMEOUT_S == 30.0
    for bad in (None, 8786, b"tcp://x:1"):
        with pytest.raises(VlpSimError, match="expected tcp://HOST:PORT"):
            parse_scheduler_address(bad)
    with pytest.raises(VlpSimError, match="scheduler-timeout"):
        check_scheduler("tcp://127.0.0.1:1", timeout_s=0)


@pytest.mark.slow
def test_a_real_scheduler_passes_the_handshake_probe():
    pytest.importorskip("distributed")
    from vlp_sim.data.executor import loopback_cluster

    with loopback_cluster(1) as addr:
        check_scheduler(addr, 10.0)
