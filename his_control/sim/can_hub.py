"""A CAN bus on 127.0.0.1 for separate processes: a small socketcand-protocol hub.

Linux vcan is not available everywhere (not in containers without the module), so the
simulated drive and ``motor_drive`` meet here instead: each opens python-can's
``socketcand`` interface (``interface='socketcand', host='127.0.0.1', port=PORT,
channel='can0'``) and the hub relays every frame one client sends to every other client
on the same channel, as a bus does (not back to the sender).

The protocol, as python-can's client speaks it: the hub greets ``< hi >``; the client sends
``< open CHANNEL >`` (answer ``< ok >``) and ``< rawmode >`` (``< ok >``); then the client
sends ``< send ID LEN B0 B1 ... >`` (hex; a 3-digit id is standard, 8 digits extended) and
receives ``< frame ID SECS.USECS DATA >`` (DATA: the bytes in hex, no spaces). ``< echo >``
is answered. Anything else, or a message that does not parse, drops that client with the
reason logged; the hub and the other clients carry on.

python-can's client reads each handshake answer with one ``recv`` and compares it whole, so
a frame must not follow the last ``< ok >`` in the same read: frames for a new client are
held until it sends its first frame (proof it has read the ``< ok >``) or 0.2 s have passed.

Binds 127.0.0.1 only unless another host is given with ``allow_remote``; port 0 picks a free
port (:attr:`CanHub.port`). In-process: ``hub = CanHub().start()`` ... ``hub.stop()``; as a
process: ``python -m his_control.sim.can_hub --port N`` (prints the port it listens on).
"""
from __future__ import annotations

import argparse
import ipaddress
import logging
import re
import selectors
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from types import FrameType

from his_control.core.errors import ConfigError

_LOG = logging.getLogger(__name__)

#: Longest message accepted (a full extended frame is about 50 characters).
MAX_MESSAGE = 200
#: A client that does not read falls this far behind before it is dropped.
MAX_OUTPUT_BYTES = 1 << 20
#: Frames for a new client are held this long at most (see the module docstring).
JOIN_GRACE_S = 0.2
_CHANNEL = re.compile(r'^[A-Za-z0-9_.\-]{1,32}$')
_HEX = re.compile(r'^[0-9A-Fa-f]+$')


class ClientDropped(Exception):
    """This client broke the protocol; the message says how."""


@dataclass
class _Client:
    sock: socket.socket
    name: str
    phase: str = 'open'             # 'open' -> 'rawmode' -> 'raw'
    channel: str = ''
    inbuf: bytes = b''
    outbuf: bytearray = field(default_factory=bytearray)
    held: list[bytes] = field(default_factory=list)
    ready_at: float = 0.0           # frames are delivered from then (or its first send)
    ready: bool = False


def parse_send(message: str) -> tuple[str, bytes]:
    """``< send ID LEN B... >`` -> (ID as sent, normalised to upper case, data);
    ClientDropped naming what is wrong."""
    parts = message[1:-1].split()
    if len(parts) < 3 or parts[0] != 'send':
        raise ClientDropped(f'not a send: {message!r}')
    can_id, length_text, data_text = parts[1], parts[2], parts[3:]
    if not _HEX.match(can_id) or len(can_id) not in (3, 8):
        raise ClientDropped(f'bad id {can_id!r} (3 hex digits standard, 8 extended)')
    if int(can_id, 16) > (0x7FF if len(can_id) == 3 else 0x1FFFFFFF):
        raise ClientDropped(f'id {can_id} out of range')
    if not _HEX.match(length_text) or int(length_text, 16) > 8:
        raise ClientDropped(f'bad length {length_text!r} (0-8)')
    length = int(length_text, 16)
    if len(data_text) != length:
        raise ClientDropped(f'length {length} but {len(data_text)} data bytes')
    if any(not _HEX.match(b) or len(b) > 2 for b in data_text):
        raise ClientDropped(f'bad data bytes {data_text}')
    return can_id.upper(), bytes(int(b, 16) for b in data_text)


def format_frame(can_id: str, data: bytes, stamp: float) -> bytes:
    secs = int(stamp)
    usecs = int((stamp - secs) * 1e6)
    return f'< frame {can_id} {secs}.{usecs:06d} {data.hex().upper()} >'.encode('ascii')


class CanHub:
    """The hub: one selector loop on one thread, every client non-blocking."""

    def __init__(self, port: int = 0, host: str = '127.0.0.1',
                 allow_remote: bool = False) -> None:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            raise ConfigError(f'can_hub host={host!r}: not an IP address') from None
        if not loopback and not allow_remote:
            raise ConfigError(f'can_hub host={host!r}: not a loopback address; the hub has '
                              'no access control, give allow_remote to bind it anyway')
        if not 0 <= port < 65536:
            raise ConfigError(f'can_hub port={port}: must be 0..65535 (0: any free port)')
        self.host = host
        self._requested_port = port
        self.port = 0
        self._selector: selectors.BaseSelector | None = None
        self._listener: socket.socket | None = None
        self._clients: dict[socket.socket, _Client] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self.frames_relayed = 0
        self.dropped: list[str] = []   # reasons, for tests and diagnostics
        self._lock = threading.Lock()

    # -- life cycle -------------------------------------------------------------------

    def bind(self) -> CanHub:
        """Open the listening socket (``port`` is known after this)."""
        if self._listener is not None:
            return self
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self._requested_port))
        except OSError as exc:
            listener.close()
            raise ConfigError(f'can_hub: cannot listen on {self.host}:'
                              f'{self._requested_port}: {exc}') from exc
        listener.listen(16)
        listener.setblocking(False)
        self.port = listener.getsockname()[1]
        self._listener = listener
        self._selector = selectors.DefaultSelector()
        self._selector.register(listener, selectors.EVENT_READ, 'listen')
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, 'wake')
        return self

    def start(self) -> CanHub:
        """Bind and serve on a daemon thread; returns self."""
        self.bind()
        if self._thread is None:
            self._thread = threading.Thread(target=self.serve_forever, name='can-hub',
                                            daemon=True)
            self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()
        if self._wake_w is not None:
            try:
                self._wake_w.send(b'x')
            except OSError:
                pass

    def stop(self) -> None:
        """Stop serving, close every client and the listener, join the thread; safe twice."""
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        self._close_all()

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def client_count(self) -> int:
        with self._lock:
            return len(self._clients)

    def serve_forever(self) -> None:
        """The loop: accept, read, relay, write, until stop()."""
        self.bind()
        selector = self._selector
        assert selector is not None
        while not self._stop.is_set():
            try:
                events = selector.select(timeout=self._next_timeout())
            except OSError as exc:   # a closed socket under us at stop()
                if self._stop.is_set():
                    break
                _LOG.error('can_hub: select failed: %s', exc)
                time.sleep(0.01)
                continue
            for key, mask in events:
                if key.data == 'listen':
                    self._accept()
                elif key.data == 'wake':
                    self._drain_wake()
                else:
                    client = self._clients.get(key.fileobj)   # type: ignore[call-overload]
                    if client is None:
                        continue
                    if mask & selectors.EVENT_READ:
                        self._read(client)
                    if mask & selectors.EVENT_WRITE and client.sock in self._clients:
                        self._flush(client)
            self._release_held()

    # -- clients ----------------------------------------------------------------------

    def _accept(self) -> None:
        assert self._listener is not None and self._selector is not None
        try:
            sock, address = self._listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, f'{address[0]}:{address[1]}')
        with self._lock:
            self._clients[sock] = client
        self._selector.register(sock, selectors.EVENT_READ, 'client')
        _LOG.info('can_hub: %s connected', client.name)
        self._queue(client, b'< hi >')

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, f'read failed: {exc}')
            return
        if not data:
            rest = client.inbuf.strip()
            self._drop(client, 'disconnected' + (f' mid-message ({rest[:40]!r} discarded)'
                                                 if rest else ''), error=bool(rest))
            return
        self._take(client, data)

    def _take(self, client: _Client, data: bytes) -> bool:
        """Parse and relay what a client sent; False when its input got it dropped."""
        client.inbuf += data
        try:
            self._parse(client)
        except ClientDropped as exc:
            self._drop(client, str(exc), error=True)
            return False
        return True

    def _read_rest(self, client: _Client) -> None:
        """What a client sent before it went away, relayed before it is dropped.

        A write to a client that has closed fails (EPIPE, or ECONNRESET after its RST) while
        its last frames may still sit unread in the socket: a host that sends quick stop and
        disable and exits at once. Dropped unread, the drive would never get them.
        """
        while client.sock in self._clients:
            try:
                data = client.sock.recv(4096)
            except OSError:             # nothing more (would block), or reset with nothing
                return
            if not data or not self._take(client, data):
                return

    def _parse(self, client: _Client) -> None:
        while True:
            buf = client.inbuf.lstrip()
            if not buf:
                client.inbuf = b''
                return
            if not buf.startswith(b'<'):
                raise ClientDropped(f'text outside < >: {buf[:40]!r}')
            end = buf.find(b'>')
            if end < 0:
                if len(buf) > MAX_MESSAGE:
                    raise ClientDropped(f'message longer than {MAX_MESSAGE} characters')
                client.inbuf = buf
                return
            raw, client.inbuf = buf[:end + 1], buf[end + 1:]
            if b'<' in raw[1:]:
                raise ClientDropped(f'unbalanced message {raw[:40]!r}')
            try:
                message = raw.decode('ascii')
            except UnicodeDecodeError:
                raise ClientDropped(f'not ASCII: {raw[:40]!r}') from None
            self._handle(client, ' '.join(message.split()))

    def _handle(self, client: _Client, message: str) -> None:
        words = message[1:-1].split()
        if client.phase == 'open':
            if len(words) != 2 or words[0] != 'open' or not _CHANNEL.match(words[1]):
                raise ClientDropped(f'expected < open CHANNEL >, got {message!r}')
            client.channel = words[1]
            client.phase = 'rawmode'
            self._queue(client, b'< ok >')
        elif client.phase == 'rawmode':
            if words != ['rawmode']:
                raise ClientDropped(f'expected < rawmode >, got {message!r}')
            client.phase = 'raw'
            client.ready_at = time.monotonic() + JOIN_GRACE_S
            self._queue(client, b'< ok >')
        elif words == ['echo']:
            self._queue(client, b'< echo >')
        else:
            can_id, data = parse_send(message)
            client.ready = True
            self._relay(client, format_frame(can_id, data, time.time()))

    def _relay(self, sender: _Client, frame: bytes) -> None:
        self.frames_relayed += 1
        for other in list(self._clients.values()):
            if other is sender or other.phase != 'raw' or other.channel != sender.channel:
                continue
            if other.ready:
                self._queue(other, frame)
            else:
                other.held.append(frame)

    def _release_held(self) -> None:
        now = time.monotonic()
        for client in list(self._clients.values()):
            if client.phase == 'raw' and not client.ready and now >= client.ready_at:
                client.ready = True
            if client.ready and client.held:
                held, client.held = client.held, []
                for frame in held:
                    self._queue(client, frame)

    def _next_timeout(self) -> float:
        waiting = [c.ready_at for c in self._clients.values()
                   if c.phase == 'raw' and not c.ready]
        if not waiting:
            return 0.5
        return max(0.0, min(waiting) - time.monotonic()) + 0.001

    def _queue(self, client: _Client, message: bytes) -> None:
        if client.sock not in self._clients:
            return
        client.outbuf += message
        if len(client.outbuf) > MAX_OUTPUT_BYTES:
            self._drop(client, f'not reading ({len(client.outbuf)} bytes waiting)', True)
            return
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        assert self._selector is not None
        try:
            while client.outbuf:
                sent = client.sock.send(client.outbuf)
                del client.outbuf[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self._read_rest(client)
            self._drop(client, f'write failed: {exc}')
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbuf else 0)
        try:
            self._selector.modify(client.sock, events, 'client')
        except (KeyError, ValueError):
            pass

    def _drop(self, client: _Client, reason: str, error: bool = False) -> None:
        with self._lock:
            if self._clients.pop(client.sock, None) is None:
                return
        (_LOG.warning if error else _LOG.info)('can_hub: %s dropped: %s', client.name, reason)
        if error:
            self.dropped.append(f'{client.name}: {reason}')
        if self._selector is not None:
            try:
                self._selector.unregister(client.sock)
            except (KeyError, ValueError):
                pass
        try:
            client.sock.close()
        except OSError:
            pass

    def _drain_wake(self) -> None:
        assert self._wake_r is not None
        try:
            while self._wake_r.recv(64):
                pass
        except (BlockingIOError, OSError):
            pass

    def _close_all(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client, 'hub stopped')
        for sock in (self._listener, self._wake_r, self._wake_w):
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass
        if self._selector is not None:
            self._selector.close()
        self._listener = self._wake_r = self._wake_w = None
        self._selector = None


def main(argv: list[str] | None = None) -> int:
    """``python -m his_control.sim.can_hub [--port N] [--host H --allow-remote]``."""
    parser = argparse.ArgumentParser(description='A CAN bus on 127.0.0.1 (socketcand '
                                     'protocol) for python-can socketcand clients.')
    parser.add_argument('--port', type=int, default=0, help='TCP port; 0 = any free one')
    parser.add_argument('--host', default='127.0.0.1', help='address to bind (loopback)')
    parser.add_argument('--allow-remote', action='store_true',
                        help='allow a non-loopback --host (no access control!)')
    parser.add_argument('--verbose', action='store_true', help='log every connection')
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format='%(asctime)s %(levelname)s %(message)s')
    try:
        hub = CanHub(args.port, args.host, args.allow_remote).bind()
    except ConfigError as exc:
        print(f'can_hub: {exc}', file=sys.stderr)
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        hub.request_stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f'can_hub listening on {hub.host}:{hub.port}', flush=True)
    hub.serve_forever()
    hub.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())
