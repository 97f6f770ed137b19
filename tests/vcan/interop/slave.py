#!/usr/bin/env python3
"""An independent CANopen slave for our master to bring up: the Python `canopen` package's
LocalNode built from an EDS (its SDO server, NMT slave and heartbeat producer are canopen's),
with the PDO service (CiA 301: synchronous RPDOs applied at the next SYNC, synchronous TPDOs
sent on SYNC, event-driven TPDOs sent on change) and the CiA 402 state machine and a
position-following plant written here from the standards, not from our Rust code.

    slave.py --interface vcan1 --node 7 --eds bridge/eds/hexapod-simdrive.eds

Prints "ready" once listening; on SIGTERM prints one JSON object with the object dictionary
values the master configured and what it commanded, then exits.
"""

import argparse
import json
import signal
import struct
import sys
import threading

import canopen

# CiA 402 states: (statusword mask, value) and the statusword they report.
SW = {
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021,
    "SWITCHED ON": 0x0023,
    "OPERATION ENABLED": 0x0027,
    "QUICK STOP ACTIVE": 0x0007,
}
VOLTAGE_ENABLED = 0x0010
REMOTE = 0x0200
SYNCHRONOUS = set(range(1, 241))
EVENT_DRIVEN = {0xFE, 0xFF}
SPEED_COUNTS_PER_SYNC = 400


def next_state(state, cw):
    """The CiA 402 transition a controlword commands from a state (fig. of CiA 402-2)."""
    if cw & 0x0002 == 0:  # disable voltage
        return "SWITCH ON DISABLED"
    if state == "SWITCH ON DISABLED":
        return "READY TO SWITCH ON" if cw & 0x0087 == 0x0006 else state
    if cw & 0x0004 == 0:  # quick stop
        return "QUICK STOP ACTIVE" if state == "OPERATION ENABLED" else "SWITCH ON DISABLED"
    if cw & 0x008F == 0x0006:  # shutdown
        return "READY TO SWITCH ON"
    if state == "READY TO SWITCH ON" and cw & 0x008F in (0x0007, 0x000F):
        return "SWITCHED ON" if cw & 0x008F == 0x0007 else "OPERATION ENABLED"
    if state == "SWITCHED ON" and cw & 0x008F == 0x000F:
        return "OPERATION ENABLED"
    if state == "OPERATION ENABLED" and cw & 0x008F == 0x0007:
        return "SWITCHED ON"
    return state


class Slave:
    def __init__(self, network, node_id, eds):
        self.network = network
        self.node = canopen.LocalNode(node_id, eds)
        network.add_node(self.node)
        self.lock = threading.Lock()
        self.state = "SWITCH ON DISABLED"
        self.position = 0
        self.target = 0
        self.pending_rpdo = {}
        self.controlwords = []
        self.nmt_commands = []
        self.targets = []
        self.syncs = 0
        self.set_statusword()
        self.node.add_write_callback(self.on_write)
        network.subscribe(0x080, self.on_sync)
        network.subscribe(0x000, self.on_nmt)
        for k in range(2):
            network.subscribe(0x200 + 0x100 * k + node_id, self.on_rpdo)

    def raw(self, index, subindex):
        obj = self.node.sdo[index]
        return obj.raw if not hasattr(obj, "__getitem__") else obj[subindex].raw

    def set_statusword(self):
        sw = SW[self.state] | REMOTE
        if self.state != "SWITCH ON DISABLED":
            sw |= VOLTAGE_ENABLED
        self.node.sdo["Statusword"].raw = sw
        self.node.sdo["Position actual value"].raw = self.position
        return sw

    def on_write(self, index, subindex, od, data):
        if index == 0x6040:
            (cw,) = struct.unpack("<H", data)
            with self.lock:
                if not self.controlwords or self.controlwords[-1] != cw:
                    self.controlwords.append(cw)
                before = self.state
                self.state = next_state(self.state, cw)
                if self.state == "OPERATION ENABLED" and before != self.state:
                    self.target = self.position  # enabling holds the position
            self.set_statusword()
            if self.state != before:
                self.send_event_tpdos()

    def on_nmt(self, can_id, data, timestamp):
        if len(data) == 2 and data[1] in (0, self.node.id):
            self.nmt_commands.append(data[0])

    def mapping(self, index):
        n = self.raw(index, 0)
        return [self.raw(index, s) for s in range(1, n + 1)]

    def on_rpdo(self, can_id, data, timestamp):
        k = (can_id - self.node.id - 0x200) // 0x100
        cob = self.raw(0x1400 + k, 1)
        if cob & 0x8000_0000 or self.node.nmt.state != "OPERATIONAL":
            return
        self.pending_rpdo[k] = bytes(data)
        if self.raw(0x1400 + k, 2) in EVENT_DRIVEN:
            self.apply_rpdo(k)

    def apply_rpdo(self, k):
        data = self.pending_rpdo.pop(k, None)
        if data is None:
            return
        offset = 0
        for entry in self.mapping(0x1600 + k):
            index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            size = bits // 8
            field = data[offset : offset + size]
            offset += size
            if len(field) < size:
                return  # too short for its mapping: ignored, as CiA 301 allows
            if index == 0x607A:
                (value,) = struct.unpack("<i", field)
                self.targets.append(value)
            self.node.set_data(index, subindex, field)

    def on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.syncs += 1
        for k in range(2):
            if self.raw(0x1400 + k, 2) in SYNCHRONOUS:
                self.apply_rpdo(k)
        with self.lock:
            if self.state == "OPERATION ENABLED":
                self.target = self.raw(0x607A, 0)
                step = max(-SPEED_COUNTS_PER_SYNC, min(SPEED_COUNTS_PER_SYNC, self.target - self.position))
                self.position += step
        self.set_statusword()
        for k in range(2):
            if self.raw(0x1800 + k, 2) in SYNCHRONOUS:
                self.send_tpdo(k)

    def send_event_tpdos(self):
        if self.node.nmt.state != "OPERATIONAL":
            return
        for k in range(2):
            if self.raw(0x1800 + k, 2) in EVENT_DRIVEN:
                self.send_tpdo(k)

    def send_tpdo(self, k):
        cob = self.raw(0x1800 + k, 1)
        if cob & 0x8000_0000:
            return
        payload = b""
        for entry in self.mapping(0x1A00 + k):
            index, subindex = entry >> 16, (entry >> 8) & 0xFF
            payload += self.node.get_data(index, subindex)
        self.network.send_message(cob & 0x7FF, payload)

    def report(self):
        return {
            "nmt_commands": self.nmt_commands,
            "nmt_state": self.node.nmt.state,
            "mode": self.raw(0x6060, 0),
            "limits": [self.raw(0x607D, 1), self.raw(0x607D, 2)],
            "following_window": self.raw(0x6065, 0),
            "heartbeat_ms": self.raw(0x1017, 0),
            "rpdo1_mapping": self.mapping(0x1600),
            "tpdo1_mapping": self.mapping(0x1A00),
            "tpdo2_mapping": self.mapping(0x1A01),
            "tpdo2_transmission": self.raw(0x1801, 2),
            "controlwords": self.controlwords,
            "state": self.state,
            "position": self.position,
            "targets": self.targets[-1:] + self.targets[:1],
            "syncs": self.syncs,
        }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", required=True)
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--eds", required=True)
    args = parser.parse_args()
    network = canopen.Network()
    network.connect(interface="socketcan", channel=args.interface)
    slave = Slave(network, args.node, args.eds)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    slave.node.nmt.state = "PRE-OPERATIONAL"  # boot-up message, then pre-operational
    print("ready", flush=True)
    done.wait()
    print(json.dumps(slave.report()), flush=True)
    network.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
