#!/usr/bin/env python3
"""An independent CiA 402 master (the Python `canopen` package on python-can's SocketCAN) that
brings up one of our simulated drives from its EDS and commands it in Cyclic Synchronous
Position mode. Prints one JSON object with what it saw; exits non-zero on any failure.

    master.py --interface vcan0 --node 5 --eds bridge/eds/hexapod-simdrive.eds
"""

import argparse
import json
import sys
import time

import canopen
from canopen.profiles.p402 import BaseNode402

SYNC_PERIOD_S = 0.01


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", required=True)
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--eds", required=True)
    parser.add_argument("--move-counts", type=int, default=2000)
    args = parser.parse_args()

    report = {}
    network = canopen.Network()
    network.connect(interface="socketcan", channel=args.interface)
    node = BaseNode402(args.node, args.eds)
    network.add_node(node)
    try:
        node.nmt.state = "PRE-OPERATIONAL"
        time.sleep(0.1)
        report["device_type"] = node.sdo["Device type"].raw
        report["vendor_id"] = node.sdo[0x1018][1].raw
        report["supported_modes"] = node.sdo["Supported drive modes"].raw
        # Abort codes, as CiA 301 gives them.
        try:
            node.sdo["Statusword"].raw = 0
            report["write_read_only_abort"] = None
        except canopen.SdoAbortedError as e:
            report["write_read_only_abort"] = e.code
        try:
            node.sdo.upload(0x2000, 0)
            report["missing_object_abort"] = None
        except canopen.SdoAbortedError as e:
            report["missing_object_abort"] = e.code

        # PDO mapping through canopen's own PDO machinery (SDO writes in CiA 301's order:
        # invalidate, map, validate).
        node.tpdo.read()
        node.rpdo.read()
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable("Controlword")
        rpdo.add_variable("Target position")
        rpdo.trans_type = 1
        rpdo.enabled = True
        tpdo = node.tpdo[1]
        tpdo.clear()
        tpdo.add_variable("Statusword")
        tpdo.add_variable("Position actual value")
        tpdo.trans_type = 1
        tpdo.enabled = True
        for k in (2,):
            node.tpdo[k].clear()
            node.tpdo[k].enabled = False
            node.rpdo[k].clear()
            node.rpdo[k].enabled = False
        node.rpdo.save()
        node.tpdo.save()
        node.sdo["Producer heartbeat time"].raw = 100
        node.sdo["Modes of operation"].raw = 8
        report["mode_display"] = node.sdo["Modes of operation display"].raw
        report["mapping_read_back"] = [
            node.sdo[0x1600][1].raw,
            node.sdo[0x1600][2].raw,
            node.sdo[0x1A00][1].raw,
            node.sdo[0x1A00][2].raw,
        ]

        node.setup_402_state_machine(read_pdos=False)
        node.nmt.state = "OPERATIONAL"
        # The first heartbeat may predate the start command: wait for one that follows it.
        deadline = time.monotonic() + 3.0
        state = None
        while state != "OPERATIONAL" and time.monotonic() < deadline:
            state = node.nmt.wait_for_heartbeat(timeout=2.0)
        report["heartbeat_state"] = state
        network.sync.start(SYNC_PERIOD_S)
        start = node.tpdo[1]["Position actual value"]
        tpdo.wait_for_reception(timeout=2.0)
        position = start.raw
        report["start_counts"] = position
        # Hold the present position while enabling (CSP: the target is latched every SYNC).
        rpdo["Target position"].raw = position
        rpdo["Controlword"].raw = 0
        rpdo.start(SYNC_PERIOD_S)
        states = []
        for target in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
            node.state = target
            states.append(node.state)
        report["states"] = states

        # A ramp of move-counts in 1 s, then hold; the drive follows.
        steps = int(1.0 / SYNC_PERIOD_S)
        for k in range(1, steps + 1):
            rpdo["Target position"].raw = position + args.move_counts * k // steps
            time.sleep(SYNC_PERIOD_S)
        deadline = time.monotonic() + 3.0
        final = None
        while time.monotonic() < deadline:
            tpdo.wait_for_reception(timeout=1.0)
            final = tpdo["Position actual value"].raw
            if final == position + args.move_counts:
                break
        report["final_counts"] = final
        report["target_counts"] = position + args.move_counts
        node.state = "SWITCH ON DISABLED"
        report["disabled_state"] = node.state
        ok = (
            report["states"][-1] == "OPERATION ENABLED"
            and report["final_counts"] == report["target_counts"]
        )
    except Exception as e:  # report what failed, then fail
        report["error"] = f"{type(e).__name__}: {e}"
        ok = False
    finally:
        network.sync.stop()
        for pdo in (node.rpdo[1],):
            try:
                pdo.stop()
            except Exception:
                pass
        network.disconnect()
    print(json.dumps(report))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
