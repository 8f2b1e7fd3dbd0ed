#!/usr/bin/env python3
"""Tap a running fedaif team: read its observer stream over iceoryx2 and decode blocks.

Usage: python3 scripts/tap.py --run RUN [--count N] [--timeout S]

The world of a team puts a copy of every block it reads (and of its own) on the observer
stream `fedaif/<RUN>/observe`, each after a 32-byte header (sequence number, length, the
stream it came from, the publisher's id; docs/wire-format.md, "Reading a live team").
The tap opens (never creates) that stream under the fedaif iceoryx2 configuration (file
prefix `fedaif_`), as one of its 4 subscribers, and prints one line per block: kind
name, sender, round, count and the entries, decoded by `decode_block` of
scripts/decode_block.py, and the stream it came from. The stream overwrites the oldest
blocks of a tap that falls behind (it never holds the team up); the tap counts them from
the gaps in the sequence numbers and says how many it lost. It exits after N blocks,
after S seconds, or as soon as the team has ended (the world's publisher has gone), with
status 0 if it decoded at least one block and 1 otherwise (2 if the stream cannot be
opened). Needs `pip install iceoryx2==0.10.0`.
"""
import argparse
import ctypes
import os
import struct
import sys
import time

sys.dont_write_bytecode = True  # leave no __pycache__ in scripts/
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from decode_block import decode_block  # noqa: E402

import iceoryx2 as iox2  # noqa: E402

# BlockKind::name() of src/wire.rs.
KINDS = {
    1: "realized",
    2: "anticipated",
    3: "planned-visits",
    4: "planned-readings",
    5: "resource-change",
    6: "snapshot",
    7: "resource-realized",
    8: "request",
}
POLL = iox2.Duration.from_millis(5)  # between polls: a tap has no doorbell of its own
NOW = iox2.Duration.from_millis(0)


def fedaif_config():
    """The iceoryx2 configuration of src/runtime/iox2.rs: default root, prefix `fedaif_`."""
    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new("fedaif_")
    return cfg


HEADER = 32  # OBSERVED_HEADER of src/runtime/iox2.rs


def open_observe(node, run):
    """Open the observer stream as it is: Rust's `[u8]` slice (alignment 1).

    `Slice[ctypes.c_uint8]` is a dynamic payload with type name "u8", size 1 (a slice of
    `ctypes.c_char` or `c_byte` would be "c_char"/"i8" and fail with IncompatibleTypes);
    the user header is "()" as on the Rust side. Only `open()` is used and no limit is
    requested, so a tap can neither create the service nor change it.
    """
    name = iox2.ServiceName.new(f"fedaif/{run}/observe")
    return (
        node.service_builder(name)
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .open()
    )


def stream_name(code):
    """The header's `stream` field: 0 the world, 1 + i robot i, 0x8000 + k tap k."""
    if code == 0:
        return "world"
    if code & 0x8000:
        return f"tap{code & 0x7FFF}"
    return f"robot{code - 1}"


def publishers(service):
    """Publishers connected to the service now (one at most: the world's)."""
    n = service.dynamic_config.number_of_publishers
    return n() if callable(n) else n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the team's run identifier")
    ap.add_argument("--count", type=int, default=0, help="stop after N blocks (0: no limit)")
    ap.add_argument("--timeout", type=float, default=10.0, help="stop after S seconds")
    args = ap.parse_args()

    node = (
        iox2.NodeBuilder.new()
        .config(fedaif_config())
        .name(iox2.NodeName.new(f"fedaif-pytap-{os.getpid()}-{args.run}"))
        .create(iox2.ServiceType.Ipc)
    )
    node.wait(NOW)  # installs iceoryx2's SIGINT/SIGTERM handler (until then SIGTERM kills)
    deadline = time.monotonic() + args.timeout
    while True:
        try:
            service = open_observe(node, args.run)
            break
        except iox2.PublishSubscribeOpenError as e:
            # The team may still be starting: retry until the deadline.
            if time.monotonic() >= deadline:
                print(f"tap: cannot open fedaif/{args.run}/observe: {e!r}", file=sys.stderr)
                return 2
            time.sleep(0.1)
    try:
        subscriber = service.subscriber_builder().create()
    except iox2.SubscriberCreateError as e:
        print(f"tap: no subscriber slot on fedaif/{args.run}/observe: {e!r}", file=sys.stderr)
        return 2
    print(f"tap: reading fedaif/{args.run}/observe", file=sys.stderr)

    decoded = bad = lost = 0
    expected = None  # the next sequence number: losses count from the first block read
    seen_publisher = False
    try:
        while time.monotonic() < deadline and not (args.count and decoded >= args.count):
            sample = subscriber.receive()
            if sample is None:
                if publishers(service) > 0:
                    seen_publisher = True
                elif seen_publisher:  # not before the world is up
                    print("tap: the team has ended (the world has gone)", file=sys.stderr)
                    break
                node.wait(POLL)  # raises NodeWaitFailure on SIGINT/SIGTERM
                continue
            seen_publisher = True
            buf = bytes(sample.payload().as_memory_view())
            sample.delete()  # return it at once: a subscriber may borrow only 2
            if len(buf) < HEADER:
                bad += 1
                print(f"tap: a sample of {len(buf)} bytes has no header", file=sys.stderr)
                continue
            seq, length, code = struct.unpack_from("<QIH", buf, 0)
            if expected is not None and seq > expected:
                lost += seq - expected
                print(f"tap: lost {seq - expected} blocks (this tap fell behind; the team was not held up)",
                      file=sys.stderr)
            expected = seq + 1
            block = buf[HEADER:HEADER + length]
            try:
                head, entries = decode_block(block)
            except (ValueError, struct.error) as e:
                bad += 1
                print(f"tap: undecodable block ({len(block)} bytes) from {stream_name(code)}: {e}",
                      file=sys.stderr)
                continue
            decoded += 1
            if decoded % 64 == 0:
                node.wait(NOW)  # a busy stream must not hide a termination request
            kind = KINDS.get(head["kind"], f"unknown-kind-{head['kind']}")
            body = " ".join(f"{i}:{v!r}" for i, v in entries)
            print(
                f"{kind} sender={head['sender']} round={head['round']} "
                f"count={head['count']} entries=[{body}] from={stream_name(code)}",
                flush=True,
            )
    except iox2.NodeWaitFailure:
        print("tap: interrupted", file=sys.stderr)
    finally:
        subscriber.delete()  # leave the observer slot free again
    print(f"tap: decoded {decoded} blocks, {bad} undecodable, lost {lost} (fell behind)", file=sys.stderr)
    return 0 if decoded > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
