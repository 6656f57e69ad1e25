"""Python's canopen package, its BaseNode402, as the master of the emulated CiA 402 drives (a
lock-step plant-emulator --daq cia402) on SocketCAN: an independent implementation of the
drive profile checking the emulator's.

Usage: cia402_master.py IFACE EDS_DIR PERIOD_S

In order: NMT reset communication and both boot-ups; the drive's identity objects by SDO
(device type 402, cyclic synchronous torque among the supported modes, rated and max torque);
the package's own PDO reading (setup_402_state_machine) in pre-operational; NMT start; the
mode of operation set by name; the power state machine walked by name to operation enabled
with SYNCs running, each state it passed through recorded; a torque command by RPDO while
SYNCs advance the plant one period each, the TPDO positions measured; then the master's
heartbeat stopped with the abort connection option at fault: the EMCYs and the fault, a fault
reset back to operation enabled. Prints one JSON line of what it saw.
"""

import json
import queue
import struct
import sys
import time

import canopen
from canopen.profiles.p402 import BaseNode402

IFACE, EDS_DIR, PERIOD_S = sys.argv[1], sys.argv[2], float(sys.argv[3])
DRIVES = (0x21, 0x22)
MASTER = 0x01

network = canopen.Network()
network.connect(interface="socketcan", channel=IFACE)

drives = []
for n in DRIVES:
    d = BaseNode402(n, f"{EDS_DIR}/drive.eds")
    # A single-CPU guest beside a CPU hog answers slower than the package's defaults allow.
    d.TIMEOUT_SWITCH_STATE_FINAL = 10.0
    d.TIMEOUT_SWITCH_STATE_SINGLE = 5.0
    d.TIMEOUT_SWITCH_OP_MODE = 5.0
    d.TIMEOUT_CHECK_TPDO = 2.0
    d.TIMEOUT_RESET_FAULT = 5.0
    network.add_node(d)
    d.sdo.RESPONSE_TIMEOUT = 5.0
    drives.append(d)

boot = [watch(0x700 + n) for n in DRIVES]
emcy = [watch(0x080 + n) for n in DRIVES]
tpdo = [watch(0x180 + n) for n in DRIVES]

out = {"states": {}, "identity": []}
network.nmt.send_command(0x82)  # reset communication, all nodes
for n, q in zip(DRIVES, boot):
    check(expect(q, f"boot-up of 0x{n:02X}") == b"\x00", f"boot-up of 0x{n:02X}")

for d in drives:
    out["identity"].append({
        "device_type": d.sdo[0x1000].raw,
        "supported_modes": d.sdo[0x6502].raw,
        "rated_torque": d.sdo[0x6076].raw,
        "max_torque": d.sdo[0x6072].raw,
        "resolution": d.sdo[0x608F][1].raw,
    })
    d.sdo[0x1017].raw = 100  # its heartbeat, ms
for d, q in zip(drives, boot):
    # The package reads the PDOs only of a node it has heard pre-operational.
    while expect(q, f"a heartbeat of 0x{d.id:02X}") != b"\x7f":
        pass
    d.setup_402_state_machine()
    out.setdefault("rpdo_objects", []).append([v.index for v in d.rpdo[1].map])
    out.setdefault("tpdo_objects", []).append([v.index for v in d.tpdo[1].map])

for d in drives:
    d.nmt.state = "OPERATIONAL"
# The master's heartbeat, as a CANopen master sends it; the SYNCs at the loop rate.
heartbeat = network.send_periodic(0x700 + MASTER, b"\x05", 0.01)
network.sync.start(PERIOD_S)
time.sleep(0.2)

for d in drives:
    d.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    out.setdefault("op_mode", []).append(d.op_mode)

# The walk, by name: the package chooses each controlword from its own transition table.
for target in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
    for d in drives:
        d.state = target
        out["states"].setdefault(target, []).append(d.state)
# Once enabled, SYNCs one at a time: each advances the lock-step plant one period.
network.sync.stop()
time.sleep(0.1)
for q in tpdo:
    while not q.empty():
        q.get()

# Torque as a cyclic synchronous master sends it: each cycle the RPDO (the controlword still
# enable operation, the torque), then the SYNC.
# 100 per mille: 1 V, about 1000 counts a second, well short of the joints' stops in 0.6 s.
TORQUE = (100, -100)
positions = []
for k in range(60):
    for d, t in zip(drives, TORQUE):
        d.rpdo[1]["Target torque"].raw = t
        d.rpdo[1].transmit()
    network.sync.transmit()
    positions.append([struct.unpack("<Hi", expect(q, f"TPDO at SYNC {k}"))[1] for q in tpdo])
out["positions"] = positions

# The master's heartbeat falls silent while its torque keeps coming (a master whose
# heartbeat died with its thread): the drives watch it for 50 ms and fault (0x6007 = 1).
for d, t in zip(drives, TORQUE):
    d.sdo[0x1016][1].raw = (MASTER << 16) | 50
    d.sdo[0x6007].raw = 1
    d.rpdo[1]["Target torque"].raw = t
network.sync.start(PERIOD_S)


def torque_for(seconds):
    # Sent by hand each period: a PDO started periodically counts as periodic in the package
    # ever after, and its controlword setter would then leave the sending to a stopped task.
    for _ in range(round(seconds / PERIOD_S)):
        for d in drives:
            d.rpdo[1].transmit()
        time.sleep(PERIOD_S)


torque_for(0.2)
heartbeat.stop()
torque_for(0.3)
codes = [struct.unpack("<H", expect(q, f"EMCY of 0x{n:02X}")[:2])[0] for n, q in zip(DRIVES, emcy)]
out["emcy"] = codes
for d in drives:
    d.check_statusword()
    out.setdefault("after_silence", []).append(d.state)
    d.rpdo[1]["Target torque"].raw = 0
# Back: the heartbeat again, a fault reset by the package's own sequence.
heartbeat = network.send_periodic(0x700 + MASTER, b"\x05", 0.01)
for d in drives:
    d.reset_from_fault()
    out.setdefault("after_reset", []).append(d.state)

network.sync.stop()
heartbeat.stop()
for d in drives:
    d.nmt.state = "STOPPED"
time.sleep(0.1)
network.disconnect()
print(json.dumps(out), flush=True)
