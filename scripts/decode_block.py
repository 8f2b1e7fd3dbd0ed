#!/usr/bin/env python3
"""Decode one fedaif wire block (version 1): print the header, then one `index value` line per entry."""
import struct
import sys


def decode_block(buf):
    magic, version, family, kind, enc, flags, sender, rnd, dim, count, reserved = struct.unpack_from(
        "<4sHBBBBHIII8s", buf, 0)
    if magic != b"FAIE" or version != 1:
        raise ValueError(f"not a version-1 fedaif block: magic {magic!r}, version {version}")
    if flags or any(reserved) or enc not in (1, 2):
        raise ValueError(f"bad header: flags {flags}, reserved {reserved.hex()}, encoding {enc}")
    fmt, size = ("d", 8) if enc == 1 else ("f", 4)
    voff = 32 + (2 * count + 7) // 8 * 8  # indices, then zero padding to a multiple of 8
    if len(buf) != voff + count * size:
        raise ValueError(f"block is {len(buf)} bytes, header implies {voff + count * size}")
    idx = struct.unpack_from(f"<{count}H", buf, 32)
    val = struct.unpack_from(f"<{count}{fmt}", buf, voff)
    head = dict(family=family, kind=kind, encoding=enc, sender=sender, round=rnd, dim=dim, count=count)
    return head, list(zip(idx, val))


if __name__ == "__main__":
    with open(sys.argv[1], "rb") as f:
        head, entries = decode_block(f.read())
    print(" ".join(f"{k}={v}" for k, v in head.items()))
    for i, v in entries:
        print(i, repr(v))
