# Shared by the Python canopen scripts of the vcan tests: the test that runs a script prepends
# this to it. Waiting for frames and checking (the masters), and a device's answer to NMT (the
# devices). `network` is the script's canopen.Network, looked up when a helper is called.

import queue
import sys

frames = {}  # COB-ID -> queue of payloads


def watch(cob_id):
    q = frames.setdefault(cob_id, queue.Queue())
    network.subscribe(cob_id, lambda _id, data, _ts: q.put(bytes(data)))
    return q


def expect(q, what, timeout=10.0):
    try:
        return q.get(timeout=timeout)
    except queue.Empty:
        sys.exit(f"no {what} within {timeout} s")


def check(ok, what):
    if not ok:
        sys.exit(f"check failed: {what}")


def nmt_handler(nodes, seen, lock, done):
    """The devices' NMT: each command recorded in `seen` as [command, target]; a reset device
    boots again (boot-up, then pre-operational with its heartbeat); `done` is set once every
    node of `nodes` (node-ID -> LocalNode) has been told to stop."""

    def on_nmt(can_id, data, timestamp):
        command, target = data[0], data[1]
        with lock:
            seen.append([command, target])
        for n, node in nodes.items():
            if target not in (0, n):
                continue
            if command == 0x82:
                node.nmt.send_command(0x82)
                node.nmt.send_command(0x80)
        with lock:
            stopped = {t for c, t in seen if c == 0x02}
        if stopped >= set(nodes):
            done.set()

    return on_nmt
