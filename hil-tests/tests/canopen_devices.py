"""The plant's three CANopen devices as Python canopen LocalNodes, for the controller to
configure, start and drive: a CiA 401 I/O module (0x10) and two CiA 406 encoders (0x11, 0x12),
their object dictionaries imported from the committed EDS files (canopen/eds/). A LocalNode
answers SDO and NMT but sends neither a boot-up on a reset nor PDOs, so this script does: a
boot-up for each node on NMT reset communication, and on each SYNC while operational both
encoders' TPDO1. At the end (NMT stop of every node, or the time limit) it prints one JSON
line: what the master wrote, the NMT commands, the TPDOs sent and the RPDOs received.

argv: interface, fault ("none", "wrong-type" = encoder 0x12 of profile 0x0192,
"read-only-error-mode" = 0x6443 read-only, "missing-encoder" = no node 0x11), time limit (s),
the directory of the EDS files.
"""
import json
import os
import struct
import sys
import threading
import time

import canopen

iface, fault, limit_s, eds_dir = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]


def dictionary(node_id, eds):
    return canopen.import_od(os.path.join(eds_dir, eds), node_id)


io_od = dictionary(0x10, "io-module.eds")
if fault == "read-only-error-mode":
    for s in (1, 2):
        io_od[0x6443][s].access_type = "ro"

devices = {0x10: io_od}
for n in (0x11, 0x12):
    if n == 0x11 and fault == "missing-encoder":
        continue
    od = dictionary(n, "encoder.eds")
    if n == 0x12 and fault == "wrong-type":
        od[0x1000].default = 0x00000192
    devices[n] = od

network = canopen.Network()
network.connect(interface="socketcan", channel=iface)
nodes = {n: network.add_node(canopen.LocalNode(n, od)) for n, od in devices.items()}

lock = threading.Lock()
nmt_seen, rpdos, tpdos = [], [], []
outputs = [0, 0]
syncs = [0]
done = threading.Event()




def on_sync(can_id, data, timestamp):
    with lock:
        syncs[0] += 1
        k = syncs[0]
    for n in (0x11, 0x12):
        node = nodes.get(n)
        if node is None or node.nmt.state != "OPERATIONAL":
            continue
        # Positions a few counts about the start pose, different each SYNC (no plant: the
        # loop stays open), those of 0x12 negative: UNSIGNED32 two's complement.
        p = k % 4 if n == 0x11 else -(k % 5)
        with lock:
            tpdos.append([n, p])
        network.send_message(0x180 + n, struct.pack("<I", p % (1 << 32)))


def on_rpdo(can_id, data, timestamp):
    if nodes[0x10].nmt.state != "OPERATIONAL":
        return
    with lock:
        outputs[0], outputs[1] = struct.unpack("<hh", bytes(data[:4]))
        rpdos.append(list(outputs))


network.subscribe(0x000, nmt_handler(nodes, nmt_seen, lock, done))
network.subscribe(0x080, on_sync)
network.subscribe(0x210, on_rpdo)
print("ready", flush=True)
done.wait(limit_s)
time.sleep(0.05)

written = {}
for n, node in nodes.items():
    for index, subs in node.data_store.items():
        for sub, raw in subs.items():
            written[f"{n:02X}:{index:04X}:{sub}"] = raw.hex()
with lock:
    print(json.dumps({"written": written, "nmt": nmt_seen, "rpdo": rpdos, "tpdo": tpdos}), flush=True)
network.disconnect()
