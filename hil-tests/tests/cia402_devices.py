"""Two CiA 402 servo drives as Python canopen LocalNodes, for the controller to configure,
walk, drive and stop: nodes 0x21 and 0x22, their object dictionaries imported from the
committed EDS (canopen/eds/drive.eds). A LocalNode answers SDO and NMT but sends neither a
boot-up on a reset nor PDOs and has no drive profile, so this script adds them: a boot-up for
each node on NMT reset communication; the CiA 402 power state machine, written here from the
profile's table, moved by the controlword of each RPDO1 (controlword, target torque); and on
each SYNC while operational each drive's TPDO1 (statusword, position actual value). The mode
display 0x6061 reads the mode written to 0x6060. At the end (NMT stop of both, or the time
limit) it prints one JSON line: what the master wrote, the NMT commands, each drive's
controlwords and torques as they came.

argv: interface, fault ("none", or "never-enables": drive 0x22 takes no controlword), time
limit (s), the directory of the EDS files.
"""
import json
import os
import struct
import sys
import threading

import canopen

iface, fault, limit_s, eds_dir = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
DRIVES = (0x21, 0x22)

# Statuswords of the states (bit 9, remote, set), and the transitions: (state, command) ->
# state, the commands decoded from the controlword as CiA 402's table decodes them.
STATUS = {
    "switch on disabled": 0x0250,
    "ready to switch on": 0x0231,
    "switched on": 0x0233,
    "operation enabled": 0x0237,
    "quick stop active": 0x0217,
    "fault": 0x0218,
}
TRANSITIONS = {
    ("switch on disabled", "shutdown"): "ready to switch on",
    ("ready to switch on", "switch on"): "switched on",
    ("ready to switch on", "enable operation"): "operation enabled",
    ("switched on", "enable operation"): "operation enabled",
    ("operation enabled", "switch on"): "switched on",
    ("switched on", "shutdown"): "ready to switch on",
    ("operation enabled", "shutdown"): "ready to switch on",
    ("ready to switch on", "disable voltage"): "switch on disabled",
    ("switched on", "disable voltage"): "switch on disabled",
    ("operation enabled", "disable voltage"): "switch on disabled",
    ("quick stop active", "disable voltage"): "switch on disabled",
    ("ready to switch on", "quick stop"): "switch on disabled",
    ("switched on", "quick stop"): "switch on disabled",
    ("operation enabled", "quick stop"): "quick stop active",
    ("fault", "fault reset"): "switch on disabled",
}


def command(word, previous):
    if word & 0x80 and not previous & 0x80:
        return "fault reset"
    if not word & 0x02:
        return "disable voltage"
    if not word & 0x04:
        return "quick stop"
    if not word & 0x01:
        return "shutdown"
    return "enable operation" if word & 0x08 else "switch on"


network = canopen.Network()
network.connect(interface="socketcan", channel=iface)
nodes, state, previous, positions = {}, {}, {}, {}
lock = threading.Lock()
seen = {"nmt": [], "controlwords": {}, "torques": {}}
done = threading.Event()

for n in DRIVES:
    od = canopen.import_od(os.path.join(eds_dir, "drive.eds"), n)
    node = network.add_node(canopen.LocalNode(n, od))
    nodes[n], state[n], previous[n], positions[n] = node, "switch on disabled", 0, 0
    seen["controlwords"][f"{n:02X}"] = []
    seen["torques"][f"{n:02X}"] = []

    def on_read(index, subindex, od, n=n):
        if index == 0x6041:
            return STATUS[state[n]]
        if index == 0x6061:
            return nodes[n].sdo[0x6060].raw
        return None

    node.add_read_callback(on_read)




def on_rpdo(can_id, data, timestamp):
    n = can_id - 0x200
    if nodes[n].nmt.state != "OPERATIONAL":
        return
    word, torque = struct.unpack("<Hh", bytes(data[:4]))
    with lock:
        seen["controlwords"][f"{n:02X}"].append(word)
        seen["torques"][f"{n:02X}"].append(torque)
        if not (fault == "never-enables" and n == 0x22):
            state[n] = TRANSITIONS.get((state[n], command(word, previous[n])), state[n])
            if state[n] == "quick stop active":
                state[n] = "switch on disabled"  # 0 torque at once, then disabled
        previous[n] = word


def on_sync(can_id, data, timestamp):
    for n in DRIVES:
        if nodes[n].nmt.state != "OPERATIONAL":
            continue
        with lock:
            # No plant: a position that moves with the torque, so the loop stays open.
            torques = seen["torques"][f"{n:02X}"]
            positions[n] += (torques[-1] // 100) if torques else 0
            frame = struct.pack("<Hi", STATUS[state[n]], positions[n])
        network.send_message(0x180 + n, frame)


network.subscribe(0x000, nmt_handler(nodes, seen["nmt"], lock, done))
network.subscribe(0x080, on_sync)
for n in DRIVES:
    network.subscribe(0x200 + n, on_rpdo)
print("ready", flush=True)
done.wait(limit_s)

written = {}
for n, node in nodes.items():
    for index, subs in node.data_store.items():
        for sub, raw in subs.items():
            written[f"{n:02X}:{index:04X}:{sub}"] = raw.hex()
with lock:
    seen["written"] = written
    seen["final"] = {f"{n:02X}": state[n] for n in DRIVES}
    print(json.dumps(seen), flush=True)
network.disconnect()
