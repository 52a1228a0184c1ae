#!/usr/bin/env python3
"""Writes a synthetic `candump -L` log of the shipped packed layout
(dbc/damper-packed.dbc) to standard output: every millisecond LVDT_FRONT,
LVDT_REAR and DAMPER_CMD, every 100 ms ECU_STATUS, with valid CRCs and
counters, the deflections a 1.6 s sine, the setpoints semi-active; one frame
in 10 007 with a wrong CRC and one period in 50 021 missing (a counter gap),
so that every path of `damper-lab decode` is taken. For benchmarks and
tests of the decoder on logs of any length (scripts/bench-decode).

usage: scripts/candump-log.py LINES > FILE
"""
import importlib.util
import math
import os
import sys

here = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("lvdt_frame", os.path.join(here, "lvdt-frame.py"))
lvdt_frame = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lvdt_frame)

CYCLE = 1600  # periods: a multiple of the 4-bit counters' 16
CMD_ID = 0x108
STATUS_ID = 0x130


def hexs(data):
    return "".join("%02X" % b for b in data)


def command(counter, phase):
    """DAMPER_CMD: four 11-bit setpoints (1 mA) at bits 0, 11, 22, 33, modes at
    44-51 (1 = semi-active), Counter 52|4, CRC byte 7."""
    bits = 0
    for corner in range(4):
        current = 0.9 + 0.8 * math.sin(phase + corner)
        bits |= (round(current / 0.001) & 0x7FF) << (11 * corner)
        bits |= 1 << (44 + 2 * corner)
    bits |= (counter & 0xF) << 52
    return lvdt_frame.with_crc(CMD_ID, [(bits >> (8 * i)) & 0xFF for i in range(7)])


def status(counter):
    """ECU_STATUS: all four corners ok (1), Counter 56|4 (no CRC)."""
    return [0x55, 0, 0, 0, 0, 0, 0, counter & 0xF]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    lines = int(sys.argv[1])
    front, rear, cmd = [], [], []
    for i in range(CYCLE):
        phase = 2 * math.pi * i / CYCLE
        d, r = 0.03 * math.sin(phase), 0.03 * 2 * math.pi / 1.6 * math.cos(phase)
        front.append("100#" + hexs(lvdt_frame.lvdt_packed("front", d, r, -d, -r, i)[1]))
        rear.append("101#" + hexs(lvdt_frame.lvdt_packed("rear", d / 2, r / 2, -d / 2, -r / 2, i)[1]))
        cmd.append("108#" + hexs(command(i, phase)))
    out = sys.stdout
    written, period, frame_no = 0, 0, 0
    t0 = 1_700_000_000.0
    chunk = []
    while written < lines:
        t = "(%.6f) vcan0 " % (t0 + period * 0.001)
        k = period % CYCLE
        if period % 50_021 != 50_020:  # one period lost now and then
            for frame in (front[k], rear[k], cmd[k]):
                frame_no += 1
                if frame_no % 10_007 == 0:
                    frame = frame[:-2] + "%02X" % (int(frame[-2:], 16) ^ 0x5A)
                chunk.append(t + frame + "\n")
            if period % 100 == 0:
                chunk.append(t + "130#" + hexs(status(period // 100)) + "\n")
        period += 1
        if len(chunk) >= 10_000 or written + len(chunk) >= lines:
            chunk = chunk[: lines - written]
            out.write("".join(chunk))
            written += len(chunk)
            chunk = []


if __name__ == "__main__":
    main()
