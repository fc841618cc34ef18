"""A Foxglove WebSocket protocol client, as a viewer built on the open specification speaks it,
for tests/tests/live.rs: written against the protocol's text, not against tdyn's server.

Connects offering one subprotocol (foxglove.websocket.v1 of the open specification, or the
Foxglove SDK's foxglove.sdk.v1), reads serverInfo and advertise, subscribes to every channel,
writes --ready FILE, then counts the messageData frames per channel until each channel has
--want messages (--want-rare for the channels that only carry events or seldom updates) or
--timeout seconds pass. Prints one JSON object: the negotiated subprotocol, the server's
name and per channel its schema, encoding, message count, first log time and the first
payload in base64.

Uses the `websockets` package (PyPI) and nothing else outside the standard library.
"""

import argparse
import asyncio
import base64
import json
import struct
import sys
import time

import websockets

RARE = {"/robot", "/log", "/controller_status", "/plant_status"}


async def run(args):
    async with websockets.connect(
        args.url, subprotocols=[args.subprotocol], max_size=None, open_timeout=args.timeout
    ) as ws:
        server = None
        channels = {}
        while not channels:
            msg = await asyncio.wait_for(ws.recv(), timeout=args.timeout)
            if isinstance(msg, bytes):
                continue
            m = json.loads(msg)
            if m.get("op") == "serverInfo":
                server = m
            elif m.get("op") == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
        subs = {i + 1: cid for i, cid in enumerate(sorted(channels))}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()],
                }
            )
        )
        with open(args.ready, "w") as f:
            f.write("subscribed\n")
        counts = {cid: 0 for cid in channels}
        first = {}
        deadline = time.monotonic() + args.timeout

        def done():
            return all(
                counts[c] >= (args.want_rare if channels[c]["topic"] in RARE else args.want)
                for c in channels
            )

        while not done() and time.monotonic() < deadline:
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                continue
            if not isinstance(msg, bytes) or msg[0] != 1:
                continue
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            cid = subs.get(sub)
            if cid is None:
                continue
            counts[cid] += 1
            if cid not in first:
                first[cid] = (log_time, base64.b64encode(msg[13:]).decode())
        out = {
            "subprotocol": ws.subprotocol,
            "server": (server or {}).get("name"),
            "channels": {
                c["topic"]: {
                    "schemaName": c["schemaName"],
                    "encoding": c["encoding"],
                    "schemaEncoding": c.get("schemaEncoding"),
                    "schema_bytes": len(c.get("schema", "")),
                    "messages": counts[cid],
                    "first_log_time": first.get(cid, (None, None))[0],
                    "first_payload": first.get(cid, (None, None))[1],
                }
                for cid, c in channels.items()
            },
        }
        print(json.dumps(out))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--subprotocol", required=True)
    p.add_argument("--ready", required=True)
    p.add_argument("--want", type=int, default=20)
    p.add_argument("--want-rare", type=int, default=1)
    p.add_argument("--timeout", type=float, default=120.0)
    asyncio.run(run(p.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
