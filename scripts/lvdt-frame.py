#!/usr/bin/env python3
"""Writes a cansend string for an LVDT frame of dbc/damper.dbc, computed
independently of the Rust codec (for tests and for engineers at a bench).

usage: scripts/lvdt-frame.py ID DEFLECTION_M RATE_MPS COUNTER [--bad-crc]
"""
import sys


def crc8_sae_j1850(data):
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def lvdt(can_id, deflection_m, rate_mps, counter):
    d = round(deflection_m / 1e-5) & 0xFFFF
    r = round(rate_mps / 1e-4) & 0xFFFF
    payload = [d & 0xFF, d >> 8, r & 0xFF, r >> 8, counter & 0xF, 0, 0]
    crc = crc8_sae_j1850([can_id & 0xFF, (can_id >> 8) & 0x07] + payload)
    return payload + [crc]


if __name__ == "__main__":
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    can_id = int(sys.argv[1], 16)
    data = lvdt(can_id, float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))
    if "--bad-crc" in sys.argv:
        data[7] ^= 0x5A
    print("%03X#%s" % (can_id, "".join("%02X" % b for b in data)))
