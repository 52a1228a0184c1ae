#!/usr/bin/env python3
"""An independent SecOC peer for the tests: the wire format of docs/secoc.md
written once more in Python, on `cryptography`'s AES-CMAC (OpenSSL).

    secoc-peer.py KEYHEX DATA_ID FV_BITS MAC_BITS AUTHENTIC_BYTES

reads lines from stdin and answers one line each:

    make FV HEXDATA     -> the secured payload of authentic HEXDATA under FV
    check FV HEXFRAME   -> "ok" if HEXFRAME is the secured payload of its
                           first AUTHENTIC_BYTES under FV, else "MISMATCH ..."

secured = data || FV' (FV_BITS) || MAC' (MAC_BITS) || zero padding, the MAC
over data id (16-bit big-endian) || data || FV (64-bit big-endian).
"""
import sys
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

def mac(key, data_id, data, fv):
    c = cmac.CMAC(algorithms.AES(key))
    c.update(data_id.to_bytes(2, "big") + data + fv.to_bytes(8, "big"))
    return c.finalize()

def secure(key, data_id, fv_bits, mac_bits, data, fv):
    tag = int.from_bytes(mac(key, data_id, data, fv)[: mac_bits // 8], "big")
    bits = fv_bits + mac_bits
    pad = (-bits) % 8
    value = (((fv & ((1 << fv_bits) - 1)) << mac_bits) | tag) << pad
    return data + value.to_bytes((bits + pad) // 8, "big")

key = bytes.fromhex(sys.argv[1])
data_id, fv_bits, mac_bits, n = (int(a) for a in sys.argv[2:6])
for line in sys.stdin:
    cmd, fv, hexdata = line.split()
    fv, data = int(fv, 16), bytes.fromhex(hexdata)
    if cmd == "check":
        # data is a whole secured payload made by the Rust side.
        ours = secure(key, data_id, fv_bits, mac_bits, data[:n], fv)
        print("ok" if ours == data else "MISMATCH " + ours.hex())
    else:
        print(secure(key, data_id, fv_bits, mac_bits, data, fv).hex())
