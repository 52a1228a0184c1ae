#!/usr/bin/env python3
"""The damper-ecu contract in python-can + cantools: the program an engineer
would write instead of the daemon, as the comparison of scripts/bench-latency.

Per LVDT frame on a configured corner: decode it through the DBC (cantools),
check its CRC (CRC-8/SAE-J1850 over the 11-bit id as two bytes, low first,
then the payload without the CRC byte) and its counter (a repeated counter is
dropped), compute eq. 12 (u = K.y) and eq. 13 (the inverse MR model), clamp
the current to the configured limits and send the semi-active setpoint with
its own counter and CRC. No timer, no fail-safe, no status frame: the frame
path only, which is what the bench compares.

usage: benches/python_peer.py [--config config/damper-ecu-per-corner.toml] [--corners N]
       benches/python_peer.py --time-frame-path N [--config ...]
           (no bus: the mean cost of N frames through answer(), the frame
           path without I/O, printed as JSON; set against
           `damper-probe frame-path`)

Needs python-can and cantools (scripts/bench-latency installs them into a
venv). Runs until SIGTERM/SIGINT; prints its frame counters on stderr then.
"""
import argparse
import math
import os
import signal
import sys
import tomllib

import cantools


def crc8_sae_j1850_table():
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


CRC_TABLE = crc8_sae_j1850_table()


def frame_crc(can_id, data, crc_byte):
    crc = 0xFF
    for b in [can_id & 0xFF, (can_id >> 8) & 0xFF] + [b for i, b in enumerate(data) if i != crc_byte]:
        crc = CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def inverse_mr_current(damper, k, deflection, rate, i_min, i_max):
    u = k[0] * deflection + k[1] * rate                             # eq. 12
    v = rate + damper["v0_over_x0_per_s"] * deflection
    direction = math.tanh(damper["a2_s_per_m"] * v)
    if not u * direction > 0:                                       # the damper cannot push that way
        return i_min
    i = (u / direction - damper["a0_n"]) / damper["a1_n_per_a"]     # eq. 13
    return min(max(i, i_min), i_max)


def load(path):
    with open(path, "rb") as f:
        config = tomllib.load(f)
    here = os.path.dirname(os.path.abspath(path))
    rel = lambda p: p if os.path.isabs(p) else os.path.join(here, p)
    with open(rel(config["vehicle"]), "rb") as f:
        damper = tomllib.load(f)["damper"]
    if "inline_gain" in config:
        k = config["inline_gain"]
    else:
        with open(rel(config["gain"]), "rb") as f:
            k = tomllib.load(f)["k"]
    db = cantools.database.load_file(rel(config["dbc"]))
    return config, damper, k, db


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="config/damper-ecu-per-corner.toml")
    parser.add_argument("--corners", type=int, default=4)
    parser.add_argument("--time-frame-path", type=int, default=0, metavar="N")
    args = parser.parse_args()
    config, damper, k, db = load(args.config)
    limits = config["limits"]
    i_min, i_max = limits["min_current_a"], limits["max_current_a"]

    corners = {}
    for c in config["corner"][: args.corners]:
        lvdt = db.get_message_by_name(c["lvdt_message"])
        command = db.get_message_by_name(c["command_message"])
        corners[lvdt.frame_id] = {
            "lvdt": lvdt,
            "command": command,
            "lvdt_crc_byte": lvdt.get_signal_by_name("CRC").start // 8,
            "command_crc_byte": command.get_signal_by_name("CRC").start // 8,
            "last_counter": None,
            "tx_counter": 0,
        }
    counts = {"answered": 0, "bad_crc": 0, "repeated": 0}

    def answer(arbitration_id, data):
        """The contract for one LVDT frame: the command frame (id, bytes) to
        send, or None (dropped and counted)."""
        corner = corners.get(arbitration_id)
        if corner is None:
            return None
        if len(data) < 8 or frame_crc(arbitration_id, data, corner["lvdt_crc_byte"]) != data[corner["lvdt_crc_byte"]]:
            counts["bad_crc"] += 1
            return None
        signals = corner["lvdt"].decode(data, decode_choices=False)
        if signals["Counter"] == corner["last_counter"]:
            counts["repeated"] += 1
            return None
        corner["last_counter"] = signals["Counter"]
        current = inverse_mr_current(damper, k, signals["Deflection"], signals["DeflectionRate"], i_min, i_max)
        command = corner["command"]
        out = bytearray(command.encode(
            {"CurrentSetpoint": current, "Mode": 1, "Counter": corner["tx_counter"], "CRC": 0}
        ))
        out[corner["command_crc_byte"]] = frame_crc(command.frame_id, out, corner["command_crc_byte"])
        corner["tx_counter"] = (corner["tx_counter"] + 1) & 0xF
        counts["answered"] += 1
        return command.frame_id, bytes(out)

    if args.time_frame_path:
        import time
        first = next(iter(corners.values()))
        lvdt = first["lvdt"]
        inputs = []
        for n in range(16):
            phase = n * 97 * 0.002
            data = bytearray(lvdt.encode({"Deflection": 0.01 * math.sin(phase), "DeflectionRate": 0.02 * math.cos(phase),
                                          "Counter": n, "CRC": 0}))
            data[first["lvdt_crc_byte"]] = frame_crc(lvdt.frame_id, data, first["lvdt_crc_byte"])
            inputs.append(bytes(data))
        started = time.perf_counter()
        for n in range(args.time_frame_path):
            answer(lvdt.frame_id, inputs[n & 15])
        seconds = time.perf_counter() - started
        assert counts["answered"] == args.time_frame_path, counts
        print(f'{{"frames": {args.time_frame_path}, "ns_per_frame": {seconds * 1e9 / args.time_frame_path:.1f}}}')
        return

    import can  # only the bus needs python-can

    bus = can.Bus(
        interface="socketcan",
        channel=config["interface"],
        can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in corners],
    )

    def stop(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    print(f"python_peer: running on {config['interface']}, {len(corners)} corner(s)", file=sys.stderr, flush=True)
    try:
        while True:
            msg = bus.recv()
            if msg.is_error_frame:
                continue
            reply = answer(msg.arbitration_id, bytes(msg.data))
            if reply is not None:
                bus.send(can.Message(arbitration_id=reply[0], data=reply[1], is_extended_id=False))
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
        print(f"python_peer: {counts}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
