"""A Foxglove WebSocket server for serialized ROS 2 messages (the ``foxglove-sdk`` package).

The bag writer's counterpart for a live view: it takes a topic, its type name, its full
``ros2msg`` schema text (:func:`his_control.recording.schemas.full_schema`) and CDR bytes as
they came off the wire, and serves them to Foxglove / Lichtblick clients without decoding them.
No ROS import: the node (``his_control.ros.live_view``) does the subscribing.

Threads: the SDK calls the listener from its own threads (a Tokio runtime). The listener here
only notes what clients want, under a lock (:meth:`LiveServer.wanted`,
:meth:`LiveServer.take_client_messages`); the node acts on it from its own executor. The SDK
warns that calling the server from inside a listener callback may deadlock, so nothing here
does.

Protocol: foxglove-sdk 0.30.3 accepts the WebSocket subprotocols ``foxglove.sdk.v1`` and
``foxglove.sdk.v1.1`` and refuses the handshake of a client that asks only for the older
``foxglove.websocket.v1`` (what ``@foxglove/ws-protocol`` 0.8.0's ``SUPPORTED_SUBPROTOCOL``
says); the messages of ``foxglove.sdk.v1`` are those of ``foxglove.websocket.v1``.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.websocket import Capability, ChannelView, Client, ClientChannel, ServerListener

#: Schema and message encodings of every channel: ROS 2 message definitions, CDR payloads.
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'


class LiveServerError(Exception):
    """The server could not start (port taken, bad address) or a channel not be made."""


@dataclass(frozen=True)
class ServerOptions:
    """How the server is started (what :class:`~his_control.recording.live_view.LiveViewParams`
    says, less the topic selection)."""

    host: str = '127.0.0.1'
    port: int = 8765
    name: str = 'his_control'
    client_publish: bool = False
    parameters: bool = False
    time: bool = False
    backlog: int = 256


@dataclass
class ClientMessage:
    """A message a client sent on a channel it advertised (client publish)."""

    client_id: int
    topic: str
    schema_name: str
    encoding: str
    data: bytes


@dataclass
class _Shared:
    """What the listener notes for the node, guarded by ``lock``."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    #: topic -> ids of the clients subscribed to it
    subscribers: dict[str, set[int]] = field(default_factory=dict)
    #: (client id, client channel id) -> the channel the client advertised
    advertised: dict[tuple[int, int], ClientChannel] = field(default_factory=dict)
    inbox: list[ClientMessage] = field(default_factory=list)
    inbox_dropped: int = 0
    version: int = 0


_INBOX_MAX = 1000

ParamHandler = Callable[[list[str]], list[foxglove.Parameter]]
SetParamHandler = Callable[[list[foxglove.Parameter]], list[foxglove.Parameter]]


class _Listener(ServerListener):
    """The SDK's ServerListener: notes subscriptions and client messages, nothing else."""

    def __init__(self, shared: _Shared, on_change: Callable[[], None] | None,
                 get_params: ParamHandler | None, set_params: SetParamHandler | None) -> None:
        self._s = shared
        self._on_change = on_change
        self._get_params = get_params
        self._set_params = set_params

    def _changed(self) -> None:
        self._s.version += 1
        if self._on_change is not None:
            self._on_change()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._s.lock:
            self._s.subscribers.setdefault(channel.topic, set()).add(client.id)
            self._changed()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._s.lock:
            ids = self._s.subscribers.get(channel.topic)
            if ids is not None:
                ids.discard(client.id)
                if not ids:
                    del self._s.subscribers[channel.topic]
            self._changed()

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        with self._s.lock:
            self._s.advertised[(client.id, channel.id)] = channel
            self._changed()

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self._s.lock:
            self._s.advertised.pop((client.id, client_channel_id), None)
            self._changed()

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        with self._s.lock:
            channel = self._s.advertised.get((client.id, client_channel_id))
            if channel is None:
                return
            if len(self._s.inbox) >= _INBOX_MAX:
                self._s.inbox_dropped += 1
                return
            self._s.inbox.append(ClientMessage(client.id, channel.topic, channel.schema_name,
                                               channel.encoding, bytes(data)))
            self._changed()

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        return self._get_params(param_names) if self._get_params is not None else []

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        return self._set_params(parameters) if self._set_params is not None else []


class LiveServer:
    """One Foxglove WebSocket server with a channel per served topic (its own SDK context)."""

    def __init__(self, options: ServerOptions, on_change: Callable[[], None] | None = None,
                 get_params: ParamHandler | None = None,
                 set_params: SetParamHandler | None = None) -> None:
        """Start serving on ``options.host``:``options.port``; LiveServerError if it cannot.

        ``on_change`` is called (from an SDK thread, under the listener's lock: it must only
        wake the caller, e.g. trigger a guard condition) when clients subscribe, unsubscribe,
        advertise or send. ``get_params``/``set_params`` answer the parameter requests (with
        ``options.parameters`` only; called from an SDK thread).
        """
        self.options = options
        self._shared = _Shared()
        self._context = Context()
        self._channels: dict[str, Channel] = {}
        self._types: dict[str, str] = {}
        capabilities = []
        if options.client_publish:
            capabilities.append(Capability.ClientPublish)
        if options.parameters:
            capabilities.append(Capability.Parameters)
        if options.time:
            capabilities.append(Capability.Time)
        try:
            self._server = foxglove.start_server(
                name=options.name, host=options.host, port=options.port,
                capabilities=capabilities,
                server_listener=_Listener(self._shared, on_change, get_params, set_params),
                supported_encodings=[MESSAGE_ENCODING], context=self._context,
                message_backlog_size=options.backlog)
        except Exception as exc:   # the SDK raises its own (Rust) error types
            raise LiveServerError(f'cannot serve on {options.host}:{options.port}: '
                                  f'{exc}') from None
        self.port = int(self._server.port)
        self.closed = False

    # --- channels --------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, schema_text: str) -> None:
        """Advertise ``topic`` (type ``pkg/msg/Type``, its full ``ros2msg`` definition)."""
        if topic in self._channels:
            return
        try:
            self._channels[topic] = Channel(
                topic, schema=Schema(name=type_name, encoding=SCHEMA_ENCODING,
                                     data=schema_text.encode()),
                message_encoding=MESSAGE_ENCODING, context=self._context)
        except Exception as exc:
            raise LiveServerError(f'cannot advertise {topic}: {exc}') from None
        self._types[topic] = type_name

    def remove_topic(self, topic: str) -> None:
        """Stop advertising ``topic`` (clients see it go)."""
        channel = self._channels.pop(topic, None)
        self._types.pop(topic, None)
        if channel is not None:
            channel.close()

    @property
    def topics(self) -> dict[str, str]:
        """Advertised topics and their type names."""
        return dict(self._types)

    def logger(self, topic: str) -> Callable[..., Any]:
        """The fast path for ``topic``: ``log(cdr_bytes, log_time_ns)`` (KeyError if not
        advertised). The bytes go to every subscribed client as they are."""
        return self._channels[topic].base.log

    # --- what clients want ------------------------------------------------------------------
    def wanted(self) -> dict[str, int]:
        """Topics with subscribed clients, and how many clients each."""
        with self._shared.lock:
            return {t: len(ids) for t, ids in self._shared.subscribers.items() if ids}

    def clients(self) -> int:
        """Clients subscribed to at least one channel (the SDK reports no bare connection)."""
        with self._shared.lock:
            return len(set().union(*self._shared.subscribers.values())) \
                if self._shared.subscribers else 0

    def version(self) -> int:
        """A counter that moves whenever clients change what they want or send something."""
        return self._shared.version

    def advertised_by_clients(self) -> list[ClientChannel]:
        """Channels clients advertised for publishing (client publish only)."""
        with self._shared.lock:
            return list(self._shared.advertised.values())

    def take_client_messages(self) -> tuple[list[ClientMessage], int]:
        """Messages clients sent since the last call, and how many were dropped (a full
        inbox)."""
        with self._shared.lock:
            inbox, self._shared.inbox = self._shared.inbox, []
            dropped, self._shared.inbox_dropped = self._shared.inbox_dropped, 0
        return inbox, dropped

    # --- server -----------------------------------------------------------------------------
    def broadcast_time(self, t_ns: int) -> None:
        """Tell clients the server's time (sim time; with ``options.time``)."""
        if not self.closed and self.options.time:
            self._server.broadcast_time(int(t_ns))

    def publish_parameters(self, parameters: list[foxglove.Parameter]) -> None:
        """Send parameter values to the clients subscribed to them."""
        if not self.closed and self.options.parameters:
            self._server.publish_parameter_values(parameters)

    def close(self) -> None:
        """Stop the server (idempotent): clients are disconnected."""
        if self.closed:
            return
        self.closed = True
        for topic in list(self._channels):
            self.remove_topic(topic)
        self._server.stop()
