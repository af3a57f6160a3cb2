"""Listen to one topic of the ground station's Foxglove bridge from Python, with no SDK: only the
`websockets` package (pip install websockets).

    python scripts/foxglove_listen.py ws://127.0.0.1:8765 /serial/estimate 5

prints the topic's next 5 messages, one a line: its log time (ns) and its JSON. The bridge speaks
the WebSocket subprotocol `foxglove.sdk.v1` only: a client that asks for `foxglove.websocket.v1`
alone gets HTTP 400.
"""

import json
import struct
import sys

from websockets.sync.client import connect

MESSAGE_DATA = 0x01                     # binary frame: opcode u8, subscription id u32, log time u64 (ns), payload


def listen(url: str, topic: str, count: int) -> None:
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=2**26) as ws:
        next_id = 1
        while count > 0:
            message = ws.recv(timeout=30)
            if isinstance(message, str):                # JSON: serverInfo, advertise, status, ...
                op = json.loads(message)
                if op["op"] == "advertise":
                    for channel in op["channels"]:
                        if channel["topic"] == topic:   # (advertised again, it gets a new subscription)
                            ws.send(json.dumps({"op": "subscribe",
                                                "subscriptions": [{"id": next_id, "channelId": channel["id"]}]}))
                            next_id += 1
            elif message[0] == MESSAGE_DATA:
                _, _, log_ns = struct.unpack_from("<BIQ", message)
                print(log_ns, bytes(message[13:]).decode(), flush=True)
                count -= 1


if __name__ == "__main__":
    listen(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 10)
