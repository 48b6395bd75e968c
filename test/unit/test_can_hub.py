"""The CAN hub on 127.0.0.1: python-can socketcand clients exchange frames through it, a bad
client is dropped alone, and the CANopen drive and the simulated drive work over it as two
processes would (each its own socketcand connection). Waits are on received frames and
reached states; the timeouts only bound a failure."""
from __future__ import annotations

import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator

import can
import pytest

from his_control.core.errors import ConfigError
from his_control.io.canopen_drive import CanopenDrive, CanopenDriveConfig
from his_control.io.drive import DriveFeedback
from his_control.sim.can_hub import CanHub, format_frame, parse_send
from his_control.sim.cia402_drive import SimulatedCia402Drive

WAIT_S = 5.0


@pytest.fixture
def hub() -> Iterator[CanHub]:
    h = CanHub().start()
    yield h
    h.stop()


def client(hub: CanHub, channel: str = 'can0') -> can.BusABC:
    return can.Bus(interface='socketcand', host='127.0.0.1', port=hub.port, channel=channel)


def recv_id(bus: can.BusABC, can_id: int) -> can.Message:
    """The next frame with ``can_id`` (others skipped), within WAIT_S."""
    deadline = time.monotonic() + WAIT_S
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == can_id:
            return msg
    raise AssertionError(f'no frame 0x{can_id:X} within {WAIT_S} s')


def raw_client(hub: CanHub) -> socket.socket:
    """A hand-made client through the handshake, for bad input."""
    sock = socket.create_connection(('127.0.0.1', hub.port), timeout=WAIT_S)
    assert sock.recv(64) == b'< hi >'
    sock.sendall(b'< open can0 >')
    assert sock.recv(64) == b'< ok >'
    sock.sendall(b'< rawmode >')
    assert sock.recv(64) == b'< ok >'
    return sock


def wait_closed(sock: socket.socket) -> None:
    """Read until the hub closes this connection (frames relayed meanwhile are skipped)."""
    sock.settimeout(WAIT_S)
    while sock.recv(4096):
        pass


def test_frames_both_ways_and_a_third_client_sees_both(hub: CanHub) -> None:
    a, b, c = client(hub), client(hub), client(hub)
    other_channel = client(hub, 'can1')
    try:
        a.send(can.Message(arbitration_id=0x123, data=b'\x01\x02\xff', is_extended_id=False))
        b.send(can.Message(arbitration_id=0x1ABCDEF0, data=b'', is_extended_id=True))
        got_b = recv_id(b, 0x123)
        assert bytes(got_b.data) == b'\x01\x02\xff' and not got_b.is_extended_id
        assert bytes(recv_id(c, 0x123).data) == b'\x01\x02\xff'
        recv_id(c, 0x1ABCDEF0)
        # Not back to the sender, not to another channel: everything a receives up to a
        # marker frame from c is b's frame (no echo of its own), in the order sent.
        c.send(can.Message(arbitration_id=0x7FF, data=b'\x00', is_extended_id=False))
        seen = []
        deadline = time.monotonic() + WAIT_S
        while 0x7FF not in seen and time.monotonic() < deadline:
            msg = a.recv(0.5)
            if msg is not None:
                seen.append(msg.arbitration_id)
                if msg.arbitration_id == 0x1ABCDEF0:
                    assert msg.is_extended_id and msg.dlc == 0
        assert seen == [0x1ABCDEF0, 0x7FF]
        assert other_channel.recv(0) is None
    finally:
        for bus in (a, b, c, other_channel):
            bus.shutdown()


def test_malformed_input_drops_only_that_client(hub: CanHub) -> None:
    a, b = client(hub), client(hub)
    bad = raw_client(hub)
    half = raw_client(hub)
    try:
        bad.sendall(b'< send 12 2 01 >')                 # a 2-digit id: not the protocol
        wait_closed(bad)
        half.sendall(b'< send 123 2 01')                 # disconnects mid-message
        half.close()
        a.send(can.Message(arbitration_id=0x101, data=b'\x05', is_extended_id=False))
        assert recv_id(b, 0x101).data == b'\x05'
        b.send(can.Message(arbitration_id=0x102, data=b'\x06', is_extended_id=False))
        assert recv_id(a, 0x102).data == b'\x06'
        deadline = time.monotonic() + WAIT_S
        while len(hub.dropped) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert any('bad id' in r for r in hub.dropped)
        assert any('mid-message' in r for r in hub.dropped)
        assert hub.client_count == 2
    finally:
        bad.close()
        a.shutdown()
        b.shutdown()


def test_handshake_errors_and_garbage_are_dropped(hub: CanHub) -> None:
    for garbage in (b'hello\n', b'< open >', b'<' + b'x' * 300, b'< open can0 >< frame >'):
        sock = socket.create_connection(('127.0.0.1', hub.port), timeout=WAIT_S)
        try:
            assert sock.recv(64) == b'< hi >'
            sock.sendall(garbage)
            wait_closed(sock)
        finally:
            sock.close()
    assert len(hub.dropped) == 4


def test_send_parsing() -> None:
    assert parse_send('< send 123 3 1 2 ff >') == ('123', b'\x01\x02\xff')
    assert parse_send('< send 1abcdef0 0 >') == ('1ABCDEF0', b'')
    assert format_frame('123', b'\x01\xab', 12.5) == b'< frame 123 12.500000 01AB >'
    for bad in ('< send 800 0 >', '< send 123 9 >', '< send 123 2 1 >', '< send 123 1 100 >'):
        with pytest.raises(Exception):
            parse_send(bad)


def test_binds_loopback_only_unless_allowed() -> None:
    with pytest.raises(ConfigError, match='loopback'):
        CanHub(host='0.0.0.0')
    with pytest.raises(ConfigError):
        CanHub(host='not-an-address')
    hub = CanHub().bind()
    try:
        assert hub.port > 0
    finally:
        hub.stop()
        hub.stop()


def test_runs_as_a_process() -> None:
    proc = subprocess.Popen([sys.executable, '-m', 'his_control.sim.can_hub', '--port', '0'],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith('can_hub listening on 127.0.0.1:'), line
        port = int(line.rsplit(':', 1)[1])
        a = can.Bus(interface='socketcand', host='127.0.0.1', port=port, channel='can0')
        b = can.Bus(interface='socketcand', host='127.0.0.1', port=port, channel='can0')
        try:
            a.send(can.Message(arbitration_id=0x321, data=b'\x09', is_extended_id=False))
            assert recv_id(b, 0x321).data == b'\x09'
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        proc.terminate()
        assert proc.wait(timeout=WAIT_S) == 0
        if proc.stdout is not None:
            proc.stdout.close()


def poll_until(drive: CanopenDrive, predicate: object) -> DriveFeedback:
    deadline = time.monotonic() + WAIT_S
    while True:
        fb = drive.poll(time.monotonic_ns())
        if callable(predicate) and predicate(fb):
            return fb
        if time.monotonic() > deadline:
            raise AssertionError(f'not reached: {fb}')
        time.sleep(0.01)


# When the hub goes, python-can's cyclic task sending the simulated drive's heartbeat dies
# with BrokenPipeError in its own thread (it has no error handler); that is the bus down.
@pytest.mark.filterwarnings('ignore::pytest.PytestUnhandledThreadExceptionWarning')
def test_canopen_drive_and_simulated_drive_over_the_hub(hub: CanHub) -> None:
    """As motor_drive and the simulated rig in two processes: each on its own connection."""
    sim = SimulatedCia402Drive(client(hub), 7).start()
    config = CanopenDriveConfig(interface='socketcand', host='127.0.0.1', port=hub.port,
                                channel='can0', node_id=7, heartbeat_period_ms=50,
                                heartbeat_timeout_s=0.5, tpdo_period_ms=20,
                                pdo_timeout_s=0.5, sdo_timeout_s=1.0)
    drive = CanopenDrive(config)
    try:
        identity = drive.open(time.monotonic_ns())
        assert 'socketcand can0@127.0.0.1' in identity.description
        drive.enable(time.monotonic_ns(), WAIT_S)
        drive.set_velocity(12.0, time.monotonic_ns())
        assert sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - 12.0) < 1e-2, WAIT_S)
        sim.set_feedback(1.5, 11.0)
        # Velocity (TPDO1) and position (TPDO2) come in separate frames: wait for both.
        fb = poll_until(drive, lambda fb: abs(fb.velocity_rad_s - 11.0) < 1e-2 and
                        abs(fb.position_rad - 1.5) < 1e-2)
        assert fb.enabled and fb.position_rad == pytest.approx(1.5, abs=1e-2)
        # The bus goes down under both: the drive reports the heartbeat lost.
        hub.stop()
        poll_until(drive, lambda fb: any('heartbeat lost' in p for p in fb.problems))
    finally:
        drive.close()
        sim.stop()


def test_the_last_frames_of_a_client_that_left_are_relayed() -> None:
    """A host sends its last frames (quick stop, disable) and exits; the hub then fails to
    write a drive's TPDO to it. Those frames must still reach the drive: the hub reads what
    the client sent before it drops it. Driven step by step (no serving thread), so the order
    is the bad one every time: the write before the read."""
    hub = CanHub().bind()
    try:
        socks = []
        for _ in range(2):
            s = socket.create_connection(('127.0.0.1', hub.port), timeout=WAIT_S)
            hub._accept()
            socks.append(s)
        host, drive = socks
        clients = {c.sock.getpeername(): c for c in hub._clients.values()}
        c_host, c_drive = clients[host.getsockname()], clients[drive.getsockname()]
        for sock, c in ((host, c_host), (drive, c_drive)):
            assert sock.recv(64) == b'< hi >'
            for line in (b'< open can0 >', b'< rawmode >'):
                sock.sendall(line)
                hub._read(c)
                assert sock.recv(64) == b'< ok >'
            c.ready = True
        host.sendall(b'< send 204 2 0F 00 >< send 204 2 00 00 >')   # enable, then disable
        host.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack('ii', 1, 0))
        host.close()                                  # gone at once (RST)
        hub._relay(c_drive, format_frame('184', b'\x27\x06', 1.0))   # a TPDO to the host
        assert c_host.sock not in hub._clients        # the write failed: dropped
        drive.settimeout(WAIT_S)
        got = b''
        while got.count(b'>') < 2:
            got += drive.recv(4096)
        assert got.count(b'< frame 204 ') == 2 and got.endswith(b' 0000 >'), got
    finally:
        for s in socks:
            s.close()
        hub.stop()
