"""The plant's three CANopen devices as Python canopen LocalNodes, for the controller to
configure, start and drive: a CiA 401 I/O module (0x10) and two CiA 406 encoders (0x11, 0x12),
built from minimal object dictionaries. A LocalNode answers SDO and NMT but sends neither a
boot-up on a reset nor PDOs, so this script does: a boot-up for each node on NMT reset
communication, and on each SYNC while operational both encoders' TPDO1. At the end (NMT stop of every node, or the time limit) it prints
one JSON line: what the master wrote, the NMT commands, the TPDOs sent and the RPDOs received.

argv: interface, fault ("none", "wrong-type" = encoder 0x12 of profile 0x0192,
"read-only-error-mode" = 0x6443 read-only, "missing-encoder" = no node 0x11), time limit (s).
"""
import json
import struct
import sys
import threading
import time

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, ObjectDictionary
from canopen.objectdictionary import datatypes as dt

iface, fault, limit_s = sys.argv[1], sys.argv[2], float(sys.argv[3])


def var(name, index, sub, data_type, access="rw", default=None):
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    return v


def group(kind, name, index, members):
    g = kind(name, index)
    g.add_member(var("Highest sub-index supported", index, 0, dt.UNSIGNED8, "ro", len(members)))
    for m in members:
        g.add_member(m)
    return g


def dictionary(node_id, device_type):
    od = ObjectDictionary()
    od.add_object(var("Device type", 0x1000, 0, dt.UNSIGNED32, "ro", device_type))
    od.add_object(var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, "rw", 0))
    od.add_object(group(ODRecord, "Identity", 0x1018, [
        var("Vendor-ID", 0x1018, 1, dt.UNSIGNED32, "ro", 0x00ABCDEF),
        var("Product code", 0x1018, 2, dt.UNSIGNED32, "ro", node_id),
        var("Revision number", 0x1018, 3, dt.UNSIGNED32, "ro", 0x00010000),
        var("Serial number", 0x1018, 4, dt.UNSIGNED32, "ro", 1000 + node_id),
    ]))
    return od


def pdo_objects(od, comm, mapping, entries):
    od.add_object(group(ODRecord, "PDO communication", comm, [
        var("COB-ID", comm, 1, dt.UNSIGNED32, "rw", 0x80000000),
        var("Transmission type", comm, 2, dt.UNSIGNED8, "rw", 0xFF),
    ]))
    m = ODRecord("PDO mapping", mapping)
    m.add_member(var("Number of mapped objects", mapping, 0, dt.UNSIGNED8, "rw", 0))
    for s in range(1, entries + 1):
        m.add_member(var(f"Mapped object {s}", mapping, s, dt.UNSIGNED32, "rw", 0))
    od.add_object(m)


io_od = dictionary(0x10, 0x00080191)
pdo_objects(io_od, 0x1400, 0x1600, 2)
io_od.add_object(group(ODArray, "Consumer heartbeat time", 0x1016, [
    var("Consumer 1", 0x1016, 1, dt.UNSIGNED32, "rw", 0)]))
io_od.add_object(group(ODArray, "Write analogue output 16-bit", 0x6411, [
    var(f"Output {s}", 0x6411, s, dt.INTEGER16, "rw", 0) for s in (1, 2)]))
error_mode_access = "ro" if fault == "read-only-error-mode" else "rw"
io_od.add_object(group(ODArray, "Analogue output error mode", 0x6443, [
    var(f"Output {s}", 0x6443, s, dt.UNSIGNED8, error_mode_access, 0) for s in (1, 2)]))
io_od.add_object(group(ODArray, "Analogue output error value", 0x6444, [
    var(f"Output {s}", 0x6444, s, dt.INTEGER32, "rw", 0) for s in (1, 2)]))

devices = {0x10: io_od}
for n in (0x11, 0x12):
    if n == 0x11 and fault == "missing-encoder":
        continue
    od = dictionary(n, 0x00000192 if (n == 0x12 and fault == "wrong-type") else 0x00020196)
    pdo_objects(od, 0x1800, 0x1A00, 1)
    od.add_object(var("Measuring units per revolution", 0x6001, 0, dt.UNSIGNED32, "rw", 4096))
    od.add_object(var("Position value", 0x6004, 0, dt.UNSIGNED32, "ro", 0))
    devices[n] = od

network = canopen.Network()
network.connect(interface="socketcan", channel=iface)
nodes = {n: network.add_node(canopen.LocalNode(n, od)) for n, od in devices.items()}

lock = threading.Lock()
nmt_seen, rpdos, tpdos = [], [], []
outputs = [0, 0]
syncs = [0]
done = threading.Event()


def on_nmt(can_id, data, timestamp):
    command, target = data[0], data[1]
    with lock:
        nmt_seen.append([command, target])
    for n, node in nodes.items():
        if target not in (0, n):
            continue
        if command == 0x82:
            # A reset device boots again: boot-up, then pre-operational with its heartbeat.
            node.nmt.send_command(0x82)
            node.nmt.send_command(0x80)
    with lock:
        stopped = {t for c, t in nmt_seen if c == 0x02}
    if stopped >= set(nodes):
        done.set()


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


network.subscribe(0x000, on_nmt)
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
