"""A minimal Foxglove WebSocket client for tests: subscribes to every advertised channel and
keeps, per topic, the message count and the first few payloads (decoded where the schema allows:
JSON directly, protobuf through the advertised FileDescriptorSet)."""

from __future__ import annotations

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64), payload


def _protobuf_class(channel: dict):
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


class FoxgloveCapture:
    def __init__(self):
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}
        self.counts: dict[str, int] = {}
        self.decoded: dict[str, list] = {}
        self.error: BaseException | None = None

    def run(self, url: str, deadline_s: float, keep: int = 3) -> None:
        """Connect (retrying until the server is up), then collect until closed or deadline."""
        try:
            self._run(url, time.monotonic() + deadline_s, keep)
        except BaseException as error:  # noqa: BLE001 - reported to the test thread
            self.error = error

    def _run(self, url, deadline, keep):
        while True:
            try:
                socket = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=2.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        subscriptions: dict[int, dict] = {}
        decoders: dict[int, object] = {}
        with socket:
            while time.monotonic() < deadline:
                try:
                    frame = socket.recv(timeout=1.0)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    return
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message["op"] == "serverInfo":
                        self.server_info = message
                    elif message["op"] == "advertise":
                        request = []
                        for channel in message["channels"]:
                            sid = len(subscriptions) + 1
                            subscriptions[sid] = channel
                            self.channels[channel["topic"]] = channel
                            if channel["encoding"] == "protobuf":
                                decoders[sid] = _protobuf_class(channel)
                            request.append({"id": sid, "channelId": channel["id"]})
                        socket.send(json.dumps({"op": "subscribe", "subscriptions": request}))
                    continue
                if frame[0] != MESSAGE_DATA:
                    continue
                sid, _log_time_ns = struct.unpack_from("<IQ", frame, 1)
                channel, payload = subscriptions[sid], frame[13:]
                topic = channel["topic"]
                self.counts[topic] = self.counts.get(topic, 0) + 1
                kept = self.decoded.setdefault(topic, [])
                if len(kept) < keep or topic == "/scene":
                    value = (json.loads(payload) if channel["encoding"] == "json"
                             else decoders[sid].FromString(payload))
                    if topic == "/scene":  # keep the latest scenes, not the first empty ones
                        kept.append(value)
                        del kept[:-keep]
                    else:
                        kept.append(value)
