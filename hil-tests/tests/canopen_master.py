"""Python's canopen package as the NMT master and SYNC producer against the emulated CANopen
plant (a lock-step plant-emulator --daq canopen) on SocketCAN: an independent implementation
of CiA 301 checking the emulator's.

Usage: canopen_master.py IFACE EDS_DIR PERIOD_S

Checks, in order: NMT reset communication and the three boot-ups; every object of each
committed EDS read by SDO (0x1008 by segmented transfer) against its type and default, and
every read-only one refusing a write with abort 0x06010002; aborts on bad writes; the PDO
mappings written by the package's own PDO configuration sequence; no PDOs before NMT start;
then RPDO1 setting +1 V and -1 V while SYNCs advance the plant one period each, the TPDO
positions following the SRV02 model of the spec. Prints one JSON line of what it measured.
"""

import json
import math
import queue
import struct
import sys
import time

import canopen
from canopen.objectdictionary import ODArray, ODRecord, datatypes
from canopen.sdo.exceptions import SdoAbortedError

IFACE, EDS_DIR, PERIOD_S = sys.argv[1], sys.argv[2], float(sys.argv[3])
IO, ENCODERS = 0x10, (0x11, 0x12)

# The spec's nominal SRV02 (pantograph-model.md): Omega/U = Km/(Tm s + 1), 4096 counts/rev.
KM, TM = 1.53, 0.0254
RAD_PER_COUNT = 2 * math.pi / 4096
# The device map's default scaling: +-10 V over +-32767 counts.
FULL_SCALE_V, FULL_SCALE_COUNTS = 10.0, 32767

network = canopen.Network()
network.connect(interface="socketcan", channel=IFACE)

io = network.add_node(IO, f"{EDS_DIR}/io-module.eds")
encoders = [network.add_node(n, f"{EDS_DIR}/encoder.eds") for n in ENCODERS]
nodes = [io, *encoders]
for n in nodes:
    n.sdo.RESPONSE_TIMEOUT = 5.0
heartbeats = {n.id: watch(0x700 + n.id) for n in nodes}
tpdos = [watch(0x180 + n) for n in ENCODERS]
emcys = [watch(0x80 + n.id) for n in nodes]

# NMT reset communication to all: each node boots (0x700 + node: [00]) to pre-operational.
network.nmt.send_command(0x82)
for n in nodes:
    check(expect(heartbeats[n.id], f"boot-up of 0x{n.id:02X}") == b"\x00", "a boot-up is [00]")

# Every object of each EDS, by SDO, against its type and default; read-only ones refuse writes.
objects_checked = 0
for n in nodes:
    for index, obj in n.object_dictionary.items():
        if not isinstance(index, int):
            continue
        subs = list(obj.values()) if isinstance(obj, (ODArray, ODRecord)) else [obj]
        for var in subs:
            raw = n.sdo.upload(var.index, var.subindex)
            if var.data_type == datatypes.VISIBLE_STRING:
                check(raw.decode() == var.default, f"0x{var.index:04X} of 0x{n.id:02X}: {raw!r}")
            else:
                size = var.STRUCT_TYPES[var.data_type].size
                check(len(raw) == size, f"0x{var.index:04X}:{var.subindex} is {len(raw)} bytes")
                check(var.decode_raw(raw) == var.default,
                      f"0x{var.index:04X}:{var.subindex} of 0x{n.id:02X}: "
                      f"{var.decode_raw(raw)} against the EDS default {var.default}")
            if var.access_type in ("ro", "const"):
                try:
                    n.sdo.download(var.index, var.subindex, raw)
                    sys.exit(f"0x{var.index:04X}:{var.subindex} ({var.access_type}) took a write")
                except SdoAbortedError as e:
                    check(e.code == 0x06010002, f"read-only abort 0x{e.code:08X}")
            objects_checked += 1

# The identity and the device types by name, as a master reads them.
check(io.sdo["Device type"].raw == 0x00080191, "the I/O module is CiA 401 with analogue outputs")
for e in encoders:
    check(e.sdo["Device type"].raw & 0xFFFF == 0x0196, "an encoder is CiA 406")
    check(e.sdo[0x6001].raw == 4096, "4096 units per revolution")
    check(e.sdo[0x1018][4].raw == e.id, "the serial number is the node-ID")
name = io.sdo["Manufacturer device name"].raw
check(len(name) > 4 and "401" in name, f"the device name by segmented upload: {name!r}")


def abort_of(write):
    try:
        write()
    except SdoAbortedError as e:
        return e.code
    sys.exit("a bad write was accepted")


aborts = {
    "read_only": abort_of(lambda: setattr(io.sdo["Device type"], "raw", 1)),
    "too_long": abort_of(lambda: io.sdo.download(0x1017, 0, b"\x64\x00\x00\x00")),
    "no_object": abort_of(lambda: io.sdo.download(0x2000, 0, b"\x01")),
    "no_subindex": abort_of(lambda: io.sdo.download(0x6411, 9, b"\x01\x00")),
    "too_high": abort_of(lambda: io.sdo.download(0x6443, 1, b"\x02")),
    "mapping_of_a_valid_pdo": abort_of(lambda: encoders[0].sdo.download(0x1A00, 0, b"\x00")),
}
check(aborts == {"read_only": 0x06010002, "too_long": 0x06070012, "no_object": 0x06020000,
                 "no_subindex": 0x06090011, "too_high": 0x06090031,
                 "mapping_of_a_valid_pdo": 0x08000022}, f"abort codes {aborts}")

# The PDO mappings by the package's own sequence (invalidate, count 0, entries, count, valid).
io.rpdo.read()
io.rpdo[1].clear()
io.rpdo[1].add_variable(0x6411, 1)
io.rpdo[1].add_variable(0x6411, 2)
io.rpdo[1].trans_type = 255
io.rpdo[1].enabled = True
io.rpdo[1].save()
for e in encoders:
    e.tpdo.read()
    e.tpdo[1].clear()
    e.tpdo[1].add_variable(0x6004)
    e.tpdo[1].trans_type = 1
    e.tpdo[1].enabled = True
    e.tpdo[1].save()
    e.sdo["Producer heartbeat time"].raw = 100
check(io.sdo[0x1600][2].raw == 0x64110210, "the RPDO mapping reads back")
check(encoders[1].sdo[0x1A00][1].raw == 0x60040020, "the TPDO mapping reads back")

# No PDOs in pre-operational: this SYNC is answered by nothing.
network.sync.transmit()
time.sleep(0.3)
check(all(q.empty() for q in tpdos), "no TPDO before NMT start")

# Pre-operational heartbeats so far: from the write of 0x1017 until the first SYNC the
# lock-step emulator keeps its nodes alive on the wall clock (plant time stands still), so how
# many come depends on how fast this machine ran the SDO transfers above: none, one or more,
# every one of them the pre-operational state 0x7F (CiA 301: a producer reports its state in
# every state it is in).
pre_states = []
while not heartbeats[ENCODERS[0]].empty():
    pre_states.append(heartbeats[ENCODERS[0]].get())
check(all(s == b"\x7f" for s in pre_states), f"pre-operational heartbeats {pre_states}")

network.nmt.state = "OPERATIONAL"
counts = round(1.0 / FULL_SCALE_V * FULL_SCALE_COUNTS)
volts = counts * FULL_SCALE_V / FULL_SCALE_COUNTS
syncs = 50
positions = []
for k in range(1, syncs + 1):
    io.rpdo[1][0].raw = counts
    io.rpdo[1][1].raw = -counts
    io.rpdo[1].transmit()
    network.sync.transmit()
    positions.append([struct.unpack("<i", expect(q, f"TPDO at SYNC {k}"))[0] for q in tpdos])
# The package decoded the last TPDO through its mapping too.
check(encoders[0].tpdo[1]["Position value"].raw == positions[-1][0] & 0xFFFFFFFF,
      "the package's own TPDO decoding")

# The model from rest under a constant u, sampled at SYNC k (k periods after the first SYNC):
# theta(t) = Km u (t - Tm (1 - exp(-t/Tm))).
worst = 0.0
for k, (p1, p2) in enumerate(positions, start=1):
    t = k * PERIOD_S
    theta = KM * volts * (t - TM * (1 - math.exp(-t / TM)))
    expected = theta / RAD_PER_COUNT
    worst = max(worst, abs(p1 - expected), abs(p2 + expected))
check(worst <= 1.0, f"positions {worst:.2f} counts from the model")
rate = (positions[-1][0] - positions[-11][0]) / (10 * PERIOD_S)

# Heartbeats since NMT start: 0x05 only, from the encoders' 100 ms producer time in plant time.
states = []
while not heartbeats[ENCODERS[0]].empty():
    states.append(heartbeats[ENCODERS[0]].get())
check(states and all(s == b"\x05" for s in states), f"operational heartbeats {states}")
check(all(q.empty() for q in emcys), "no EMCY")

io.rpdo[1][0].raw = 0
io.rpdo[1][1].raw = 0
io.rpdo[1].transmit()
network.nmt.state = "STOPPED"
network.disconnect()
print(json.dumps({
    "objects_checked": objects_checked,
    "aborts": aborts,
    "final_counts": positions[-1],
    "rate_counts_per_s": rate,
    "model_rate_counts_per_s": KM * volts / RAD_PER_COUNT,
    "worst_counts_from_model": worst,
    "heartbeats": len(states),
}))
