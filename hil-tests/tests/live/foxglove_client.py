"""A Foxglove WebSocket client written against the published foxglove.websocket.v1 protocol
(JSON control messages; binary messages: opcode 1 = message data with subscription id and log
time, opcode 2 = time), with the `websockets` package and the protobuf descriptors the server
advertises. It prints what it saw as one JSON object.

argv: url, mode (watch: read everything and set gains; stall: one client that subscribes to
everything and never reads, and one that checks the lock-step refusal), then for watch the
cycle topic, the events topic and the gain changes as NAME=VALUE.
"""

import asyncio
import base64
import json
import struct
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def open_connection(url, deadline, **kw):
    """Connect, retrying while the server is not up yet."""
    while True:
        try:
            return await connect(url, subprotocols=SUBPROTOCOLS, max_size=None, **kw)
        except Exception:  # refused while the server starts, or reset by the port check
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)


def decoder(channel):
    """A function from payload bytes to a dict, from the channel's advertised schema."""
    if channel["encoding"] == "json":
        return lambda data: json.loads(data)
    assert channel["encoding"] == "protobuf", channel
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return lambda data: cls.FromString(data)


async def handshake(ws, deadline):
    """serverInfo and the advertised channels."""
    info, channels = None, {}
    while info is None or not channels:
        raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
        if not isinstance(raw, str):
            continue  # a time message before the channels
        msg = json.loads(raw)
        if msg["op"] == "serverInfo":
            info = msg
        elif msg["op"] == "advertise":
            for c in msg["channels"]:
                channels[c["id"]] = c
    return info, channels


async def subscribe(ws, channels):
    subs = [{"id": i, "channelId": cid} for i, cid in enumerate(sorted(channels))]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return {s["id"]: channels[s["channelId"]] for s in subs}


async def watch(url, cycle_topic, events_topic, changes):
    out = {"cycles": [], "joints": {}, "events": [], "can": {}, "errors": [], "replies": {}}
    try:
        await watch_into(out, url, cycle_topic, events_topic, changes)
    except ConnectionClosed:
        pass  # the server stopped without a close frame: the run is over
    print(json.dumps(out))


async def watch_into(out, url, cycle_topic, events_topic, changes):
    deadline = time.monotonic() + 60
    async with await open_connection(url, deadline) as ws:
        info, channels = await handshake(ws, deadline)
        out["capabilities"] = info["capabilities"]
        out["topics"] = sorted(c["topic"] for c in channels.values())
        by_sub = await subscribe(ws, channels)
        decoders = {sid: decoder(c) for sid, c in by_sub.items()}
        await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "get"}))
        asked = False
        try:
            while time.monotonic() < deadline:
                raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "parameterValues":
                        out["replies"][msg.get("id", "")] = {
                            p["name"]: p.get("value") for p in msg["parameters"]
                        }
                    elif msg["op"] == "status" and msg["level"] == 2:
                        out["errors"].append(msg["message"])
                    continue
                if raw[0] != 1:
                    continue
                sid, log_time = struct.unpack_from("<IQ", raw, 1)
                topic = by_sub[sid]["topic"]
                m = decoders[sid](raw[13:])
                if topic == cycle_topic:
                    out["cycles"].append([m.cycle, log_time, list(m.theta_hat)])
                    if not asked and len(out["cycles"]) >= 50:
                        asked = True
                        for i, change in enumerate(changes):
                            name, value = change.split("=")
                            await ws.send(json.dumps({
                                "op": "setParameters",
                                "parameters": [{"name": name, "value": float(value), "type": "float64"}],
                                "id": f"set{i}",
                            }))
                elif topic == events_topic:
                    out["events"].append([m.kind, m.detail])
                elif topic == "/live/joints/measured":
                    out["joints"][str(log_time)] = [j.position for j in m.joints]
                elif topic.startswith("/live/can/"):
                    out["can"].setdefault(topic, m)
        except ConnectionClosed:
            pass  # the run is over: the server stopped


async def stall(url):
    """A client that subscribes to everything and then never reads, and one that asks for a
    gain change in a lock-step run and gets the refusal, and sees the simulated clock."""
    out = {"errors": [], "time_messages": 0}
    try:
        await stall_into(out, url)
    except ConnectionClosed:
        pass  # the server stopped without a close frame: the run is over
    print(json.dumps(out))


async def stall_into(out, url):
    deadline = time.monotonic() + 60
    # max_queue=1: once one message waits unread, the library stops reading the socket.
    stalled = await open_connection(url, deadline, max_queue=1)
    _, channels = await handshake(stalled, deadline)
    await subscribe(stalled, channels)
    async with await open_connection(url, deadline) as ws:
        info, _ = await handshake(ws, deadline)
        out["capabilities"] = info["capabilities"]
        await ws.send(json.dumps({
            "op": "setParameters",
            "parameters": [{"name": "smc.k", "value": 3.0, "type": "float64"}],
            "id": "set",
        }))
        try:
            while time.monotonic() < deadline:
                raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "status" and msg["level"] == 2:
                        out["errors"].append(msg["message"])
                elif raw[0] == 2:
                    out["time_messages"] += 1
        except ConnectionClosed:
            pass  # the run is over: the server stopped
    # Whether the server dropped the stalled one or not, it never read.


if __name__ == "__main__":
    url, mode = sys.argv[1], sys.argv[2]
    if mode == "watch":
        asyncio.run(watch(url, sys.argv[3], sys.argv[4], sys.argv[5:]))
    else:
        asyncio.run(stall(url))
