#!/usr/bin/env python3
"""Writes a cansend string for an LVDT frame, computed independently of the
Rust codec (for tests and for engineers at a bench).

usage: scripts/lvdt-frame.py ID DEFLECTION_M RATE_MPS COUNTER [--bad-crc]
           per-corner layout, dbc/damper.dbc (ID 110..113: LVDT_FL..LVDT_RR)
       scripts/lvdt-frame.py --packed front|rear DEFL_L RATE_L DEFL_R RATE_R COUNTER [--bad-crc]
           packed layout, dbc/damper-packed.dbc: LVDT_FRONT (100, FL and FR)
           or LVDT_REAR (101, RL and RR); L is the left corner, R the right
"""
import sys


def crc8_sae_j1850(data):
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def with_crc(can_id, payload):
    """The payload and its CRC byte: CRC-8/SAE-J1850 over the 11-bit id as two
    bytes (low first), then the payload bytes."""
    crc = crc8_sae_j1850([can_id & 0xFF, (can_id >> 8) & 0x07] + payload)
    return payload + [crc]


def lvdt(can_id, deflection_m, rate_mps, counter):
    """dbc/damper.dbc: Deflection 0|16@1- (1e-5 m), DeflectionRate 16|16@1-
    (1e-4 m/s), Counter 32|4, CRC byte 7."""
    d = round(deflection_m / 1e-5) & 0xFFFF
    r = round(rate_mps / 1e-4) & 0xFFFF
    return with_crc(can_id, [d & 0xFF, d >> 8, r & 0xFF, r >> 8, counter & 0xF, 0, 0])


# dbc/damper-packed.dbc, LVDT_FRONT (0x100) and LVDT_REAR (0x101), 8 bytes,
# little-endian (Intel) signals: (start bit, length, signed, factor) of
# Deflection_L, DeflectionRate_L, Deflection_R, DeflectionRate_R, Counter;
# CRC 56|8 (byte 7).
PACKED_IDS = {"front": 0x100, "rear": 0x101}
PACKED_SIGNALS = [
    (0, 13, True, 2e-5),      # Deflection_FL / _RL, m
    (13, 13, True, 0.000625),  # DeflectionRate_FL / _RL, m/s
    (26, 13, True, 2e-5),     # Deflection_FR / _RR
    (39, 13, True, 0.000625),  # DeflectionRate_FR / _RR
    (52, 4, False, 1),        # Counter
]


def raw_of(value, length, signed, factor):
    raw = round(value / factor)
    lo, hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    if not lo <= raw <= hi:
        sys.exit(f"lvdt-frame.py: {value} is outside the signal's range "
                 f"({lo * factor:g} to {hi * factor:g})")
    return raw & ((1 << length) - 1)


def lvdt_packed(axle, defl_l, rate_l, defl_r, rate_r, counter):
    can_id = PACKED_IDS[axle]
    bits = 0
    for (start, length, signed, factor), value in zip(
            PACKED_SIGNALS, [defl_l, rate_l, defl_r, rate_r, counter & 0xF]):
        bits |= raw_of(value, length, signed, factor) << start
    return can_id, with_crc(can_id, [(bits >> (8 * i)) & 0xFF for i in range(7)])


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--bad-crc"]
    if args[:1] == ["--packed"]:
        if len(args) != 7 or args[1] not in PACKED_IDS:
            sys.exit(__doc__)
        can_id, data = lvdt_packed(args[1], *map(float, args[2:6]), int(args[6]))
    else:
        if len(args) != 4:
            sys.exit(__doc__)
        can_id = int(args[0], 16)
        data = lvdt(can_id, float(args[1]), float(args[2]), int(args[3]))
    if "--bad-crc" in sys.argv:
        data[7] ^= 0x5A
    print("%03X#%s" % (can_id, "".join("%02X" % b for b in data)))
