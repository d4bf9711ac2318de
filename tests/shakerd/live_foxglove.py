#!/usr/bin/env python3
"""A Foxglove WebSocket client (subprotocol foxglove.sdk.v1, Python's `websockets`) against a
running `shakerd run --live`, written from the protocol's spec, not from our server's code.

It subscribes to every advertised channel, decodes every message with the schema the server
advertised (protobuf from the FileDescriptorSet, JSON validated against its JSON schema),
checks that control needs the token, sets the token, starts a short video, changes the
setpoint through a service and waits for a /control record that carries it, reads the
parameters back, optionally opens a second client that subscribes and never reads, and with
--stop ends the run through the `stop` service. Prints a JSON report on stdout; exits 1 with
the reason on stderr when the server breaks the protocol.

Usage: live_foxglove.py --url ws://127.0.0.1:PORT --token TOKEN --setpoint G
       [--seconds S] [--stall-client] [--stop]
"""

import argparse
import base64
import contextlib
import json
import struct
import sys
import time

import jsonschema
from google.protobuf import descriptor_pb2, message_factory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01
OP_SERVICE_CALL_RESPONSE = 0x03
OP_SERVICE_CALL_REQUEST = 0x02


def fail(why):
    print(why, file=sys.stderr)
    sys.exit(1)


class Client:
    def __init__(self, stack, url, max_queue=None):
        kwargs = {"subprotocols": [SUBPROTOCOL], "open_timeout": 10}
        if max_queue is not None:
            kwargs["max_queue"] = max_queue
        self.ws = stack.enter_context(connect(url, **kwargs))
        if self.ws.subprotocol != SUBPROTOCOL:
            fail(f"the server chose subprotocol {self.ws.subprotocol!r}, not {SUBPROTOCOL}")
        self.channels = {}  # id -> advert
        self.services = {}  # name -> advert
        self.decoders = {}  # channel id -> callable(bytes) -> object
        self.subs = {}  # subscription id -> channel id
        self.server_info = None
        self.texts = []  # every JSON message not otherwise handled
        self.messages = []  # (topic, log_time_ns, decoded)
        self.responses = {}  # call id -> ("ok", payload) | ("error", message)
        self.next_call = 1

    def handle(self, msg):
        if isinstance(msg, str):
            m = json.loads(msg)
            op = m.get("op")
            if op == "serverInfo":
                self.server_info = m
            elif op == "advertise":
                for ch in m["channels"]:
                    self.channels[ch["id"]] = ch
                    self.decoders[ch["id"]] = decoder(ch)
            elif op == "advertiseServices":
                for s in m["services"]:
                    self.services[s["name"]] = s
            elif op == "serviceCallFailure":
                self.responses[m["callId"]] = ("error", m["message"])
            else:
                self.texts.append(m)
            return
        op = msg[0]
        if op == OP_MESSAGE_DATA:
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            ch = self.channels[self.subs[sub]]
            decoded = self.decoders[ch["id"]](payload)
            self.messages.append((ch["topic"], log_time, decoded))
        elif op == OP_SERVICE_CALL_RESPONSE:
            _service, call, n = struct.unpack_from("<III", msg, 1)
            encoding = msg[13 : 13 + n].decode()
            payload = msg[13 + n :]
            if encoding != "json":
                fail(f"a service response in {encoding!r}, not json")
            self.responses[call] = ("ok", json.loads(payload))
        # Other binary ops (time, assets) are not used by this server.

    def pump(self, until, deadline_s, what):
        """Handle messages until `until()` holds; fail after `deadline_s`."""
        t_end = time.monotonic() + deadline_s
        while not until():
            left = t_end - time.monotonic()
            if left <= 0:
                fail(f"timed out ({deadline_s} s) waiting for {what}")
            try:
                self.handle(self.ws.recv(timeout=left))
            except TimeoutError:
                pass

    def subscribe_all(self):
        subs = []
        for k, cid in enumerate(sorted(self.channels)):
            self.subs[k + 1] = cid
            subs.append({"id": k + 1, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def call(self, name, request, deadline_s=15):
        service = self.services.get(name)
        if service is None:
            fail(f"no service {name!r}; advertised: {sorted(self.services)}")
        call = self.next_call
        self.next_call += 1
        payload = json.dumps(request).encode()
        enc = b"json"
        self.ws.send(
            struct.pack("<BIII", OP_SERVICE_CALL_REQUEST, service["id"], call, len(enc)) + enc + payload
        )
        self.pump(lambda: call in self.responses, deadline_s, f"the reply to {name}")
        return self.responses.pop(call)

    def set_parameters(self, params):
        self.ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": "set"}))

    def get_parameters(self, deadline_s=10):
        self.ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "get"}))
        found = []

        def got():
            for m in self.texts:
                if m.get("op") == "parameterValues" and m.get("id") == "get":
                    found.append(m)
                    return True
            return False

        self.pump(got, deadline_s, "the parameter values")
        self.texts.remove(found[0])
        return {p["name"]: p.get("value") for p in found[0]["parameters"]}


def decoder(ch):
    """The decoder of a channel, from the schema the server advertised."""
    enc, schema_enc = ch["encoding"], ch.get("schemaEncoding")
    if enc == "protobuf":
        if schema_enc != "protobuf":
            fail(f"{ch['topic']}: protobuf messages with a {schema_enc!r} schema")
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        cls = message_factory.GetMessages(fds.file)[ch["schemaName"]]

        def dec(payload):
            m = cls()
            m.ParseFromString(payload)
            return m

        return dec
    if enc == "json":
        if schema_enc != "jsonschema":
            fail(f"{ch['topic']}: json messages with a {schema_enc!r} schema")
        schema = json.loads(ch["schema"])
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)

        def dec(payload):
            v = json.loads(payload)
            validator.validate(v)
            return v

        return dec
    fail(f"{ch['topic']}: unknown message encoding {enc!r}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--setpoint", type=float, required=True)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--stall-client", action="store_true")
    ap.add_argument("--stop", action="store_true")
    a = ap.parse_args()
    with contextlib.ExitStack() as stack:
        run(stack, a)


def run(stack, a):
    c = Client(stack, a.url)
    c.pump(
        lambda: c.server_info is not None and len(c.channels) >= 5 and len(c.services) >= 1,
        10,
        "serverInfo, the channels and the services",
    )
    c.subscribe_all()
    stalled = None
    if a.stall_client:
        # Subscribes to everything and then never reads: its queue fills, then its socket.
        stalled = Client(stack, a.url, max_queue=1)
        stalled.pump(lambda: len(stalled.channels) >= 5, 10, "the stalled client's channels")
        stalled.subscribe_all()

    t_end = time.monotonic() + a.seconds
    c.pump(lambda: time.monotonic() >= t_end, a.seconds + 5, "the first seconds of data")

    report = {"server_name": c.server_info.get("name"), "services": sorted(c.services)}
    # Control without the token is refused, by a service and by a parameter.
    kind, msg = c.call("set_setpoint", {"gamma": a.setpoint})
    if kind != "error" or "token" not in msg:
        fail(f"set_setpoint without the token was not refused: {kind} {msg}")
    report["refused_without_token"] = msg
    c.set_parameters([{"name": "setpoint", "value": a.setpoint, "type": "float64"}])
    c.pump(
        lambda: any(m.get("op") == "status" and "token" in m.get("message", "") for m in c.texts),
        10,
        "the refusal of a setpoint parameter without the token",
    )
    # The token by parameter; then the services act without repeating it.
    c.set_parameters([{"name": "token", "value": a.token}])
    kind, reply = c.call("video_start", {"duration_s": 2.0})
    if kind != "ok":
        # The token parameter may still be in flight: give it in the request.
        kind, reply = c.call("video_start", {"duration_s": 2.0, "token": a.token})
    if kind != "ok" or reply.get("ok") is not True:
        fail(f"video_start failed: {kind} {reply}")
    report["video_reply"] = reply
    kind, reply = c.call("set_setpoint", {"gamma": a.setpoint})
    if kind != "ok" or reply.get("ok") is not True:
        fail(f"set_setpoint failed: {kind} {reply}")
    report["setpoint_reply"] = reply
    # The control thread applied it at the device time of its `setpoint` event; the next
    # /control record after that time has moved (the setpoint ramps at
    # control.setpoint_rate_per_s) from the one before it towards the new setpoint.
    found = []

    def applied():
        for t, _, v in c.messages:
            if t == "/events" and v["kind"] == "setpoint" and str(a.setpoint) in v["message"]:
                found.append(v["t_s"])
                return True
        return False

    c.pump(applied, 20, "the setpoint event")
    t_cmd = found[0]
    c.pump(
        lambda: any(t == "/control" and v["t_s"] > t_cmd for t, _, v in c.messages),
        20,
        "a /control record after the setpoint event",
    )
    control = [v for t, _, v in c.messages if t == "/control"]
    before = [v["setpoint"] for v in control if v["t_s"] <= t_cmd][-1]
    nxt = next(v["setpoint"] for v in control if v["t_s"] > t_cmd)
    if nxt == before or not (min(before, a.setpoint) <= nxt <= max(before, a.setpoint)):
        fail(f"the /control record after the setpoint event has setpoint {nxt}: not moved from {before} towards {a.setpoint}")
    report["setpoint_before"], report["setpoint_next_record"] = before, nxt
    # A bad request hears why.
    kind, msg = c.call("ramp", {"gamma": a.setpoint})
    if kind != "error" or "duration_s" not in msg:
        fail(f"a ramp without duration_s was not refused with the reason: {kind} {msg}")
    report["bad_request"] = msg

    seen = []

    def carries_setpoint():
        for topic, t, v in c.messages:
            if topic == "/control" and abs(v["setpoint"] - a.setpoint) < 1e-9:
                seen.append(t)
                return True
        return False

    c.pump(carries_setpoint, 60, f"a /control record with setpoint {a.setpoint}")
    report["setpoint_seen_log_time_ns"] = seen[0]
    params = c.get_parameters()
    report["parameters"] = params
    if "token" in params:
        fail("the server sent the token back as a parameter")
    # Triggers of the video.
    c.pump(
        lambda: any(topic == "/triggers" for topic, _, _ in c.messages), 30, "a /triggers record"
    )

    if a.stop:
        kind, reply = c.call("stop", {})
        if kind != "ok" or reply.get("ok") is not True:
            fail(f"stop failed: {kind} {reply}")
        report["stop_reply"] = reply
    # Read to the end of the run (the server closes the connection), at most 120 s.
    t_end = time.monotonic() + 120
    try:
        while time.monotonic() < t_end:
            try:
                c.handle(c.ws.recv(timeout=t_end - time.monotonic()))
            except TimeoutError:
                break
    except Exception as e:  # the connection closed as the run ended
        report["closed"] = type(e).__name__

    # Counts over an interval in which every channel was subscribed, 1 s in from the
    # ends of what /control delivered.
    control_times = [t for topic, t, _ in c.messages if topic == "/control"]
    t1, t2 = control_times[0] + 1_000_000_000, control_times[-1] - 1_000_000_000
    counts, totals = {}, {}
    for topic, t, _ in c.messages:
        counts.setdefault(topic, 0)
        totals[topic] = totals.get(topic, 0) + 1
        if t1 <= t <= t2:
            counts[topic] += 1
    samples = [v for topic, _, v in c.messages if topic == "/samples"]
    report["window_ns"] = [t1, t2]
    report["counts"] = counts
    report["totals"] = totals
    report["messages"] = len(c.messages)
    report["sample_frames"] = sum(len(m.accel) for m in samples)
    report["topics"] = sorted({ch["topic"] for ch in c.channels.values()})
    if stalled is not None:
        report["stalled_client_messages"] = len(stalled.messages)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
